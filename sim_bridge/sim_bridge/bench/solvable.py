"""`avplug-bench solvable DIR`: which of a rollouts run's misses no view of the GridSearch lattice could have solved.

A rollout that did not extract its target either chose badly or met a scene where, at the scene's start state, the
target is graspable from no view of V at all (a mug on the counter that stands with every sealable face turned away
from the slice of V under the cabinet). Success rates mix the two. For every rollout of ``--policy`` (default
AVPLUG) in DIR's ``results.json`` (or ``.gz``) that did not extract the target, this rebuilds the scene and goes
through the GridSearch lattice's camera positions in raster order at ``--stride`` (default 1: every position), each
twice: looking at the worksurface centre (GridSearch's view) and looking at the target's true centre (what a policy
that aims its camera at the target could do best from there). From each pose the camera can take (free of the scene,
reachable by the run's arm) it asks the run's own judge, as the difficulty probe does (``rollouts.probe_lattice``: an
episode's first grasp plan from that frame), and stops at the first graspable pose. A miss with none is *unsolvable
on the lattice*. A rollout that extracted its target is solvable by definition, so

    extracted of solvable = extracted / (rollouts - unsolvable misses).

The lattice is a 5-degree sample of V (630 tabletop / 259 counter positions); a policy whose views lie between
lattice points, or aim elsewhere, could still find a grasp, and a noisy sensor's judgement is of one frame per pose
(``--draws N``: of N frames, fresh noise draws, graspable when any is; written to DIR/solvable_drawsN.json and .md),
so "unsolvable" is evidence, not proof. ``--aims any`` (runs judged by the Dex-Net 3.0 oracle) searches far more
aims instead: the grasp-driven search of ``sim_bridge.bench.aim_search`` (positions uniform on V besides the lattice's,
a 5 cm grid of look-at points over the worksurface plus the aim through the target, only views that could offer one
of the oracle's grasps rendered), and writes DIR/solvable_any_aim.json and .md, leaving the lattice's files as they
are. Only scenes the run built from the tiers are probed (a scene-file run is
refused). The probes run in the benchmark's worker pool (``--jobs``); a stop (Ctrl-C / SIGTERM) writes what was
probed.

Writes DIR/solvable.json (``{"probes": [...], "configs": [...], "summary": {...}}``) and DIR/solvable.md, and prints
the table and, as its last stdout line, a JSON summary.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from avplug_nodes import shutdown
from avplug_nodes.tools.cli import int_at_least

SOLVABLE_STRIDE = 1  # every lattice position: a miss is called unsolvable only if the whole lattice fails
AIMS = ('lattice', 'any')
OUTPUT_STEM = {'lattice': 'solvable', 'any': 'solvable_any_aim'}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sim_bridge.bench.rollouts import POLICIES

    parser.add_argument('results', type=Path, help='an `avplug-bench rollouts` output folder')
    parser.add_argument('--policy', default='avplug', choices=POLICIES, help="whose misses are probed")
    parser.add_argument('--stride', type=int_at_least(1), default=SOLVABLE_STRIDE,
                        help='probe every N-th lattice view (default 1: all of them)')
    parser.add_argument('--aims', default='lattice', choices=AIMS,
                        help="lattice: the lattice's positions, each looking at the worksurface centre and through the "
                             "target (default); any: the any-aim search (dexnet3 runs only)")
    parser.add_argument('--draws', type=int_at_least(1), default=1,
                        help='realistic-sensing runs: frames judged per lattice pose, each a fresh draw of the '
                             "sensor's noise; a pose counts as graspable when any of them is (default 1). With more "
                             "than one, the files are solvable_draws<N>.json and .md, beside the one-frame probe's")
    parser.add_argument('--jobs', type=int_at_least(0), default=max(1, os.cpu_count() or 1),
                        help='parallel worker processes (0: run in this process)')


def miss_probes(records: Sequence[dict], summary: dict, policy: str, stride: int, aims: str = 'lattice',
                draws: int = 1) -> list[dict]:
    """One early-stopping probe per rollout of ``policy`` that did not extract its target (``aims`` 'lattice': the
    lattice walk; 'any': the any-aim search), with the run's oracle, sensing, detector and grasp parameters (a
    record's own value first); ``draws``: frames judged per lattice pose (``rollouts.probe_lattice``)."""
    from sim_bridge.bench.report_table import target_of

    probes = []
    for r in records:
        if r['policy'] != policy or r.get('success'):
            continue
        probes.append({'probe': 'any_aim' if aims == 'any' else 'lattice', 'stop_at_first': True,
                       'stride': int(stride), 'draws': int(draws),
                       'scene': r['scene'], 'tier': int(r['tier']), 'target': target_of(r),
                       'seed': int(r['seed']), 'index': int(r.get('index', 0)),
                       'oracle': r.get('oracle') or summary.get('oracle') or 'dexnet3',
                       'sensing': r.get('sensing') or summary.get('sensing') or 'ideal',
                       'detector': r.get('detector') or summary.get('detector') or 'ground_truth',
                       'arm': r.get('arm') or summary.get('arm') or 'floating',
                       'grasp_params': dict(r.get('grasp_params') or summary.get('grasp_params') or {}),
                       'miss_failure': r.get('failure')})
    return probes


def tabulate(records: Sequence[dict], probes: Sequence[dict], policy: str) -> list[dict]:
    """Per (target, scene, tier) of ``policy``'s records: rollouts, extracted, misses, probed (misses with a probe
    that ran), unsolvable (probed misses with no graspable lattice view, and their rollout indices), and
    extracted_of_solvable = extracted / (rollouts - unsolvable)."""
    from sim_bridge.bench.report_table import config_rank, target_of

    rows: dict[tuple, dict] = {}
    for r in records:
        if r['policy'] != policy:
            continue
        key = (target_of(r), r['scene'], int(r['tier']))
        row = rows.setdefault(key, {'target': key[0], 'scene': key[1], 'tier': key[2], 'rollouts': 0,
                                    'extracted': 0, 'misses': 0, 'probed': 0, 'unsolvable': 0,
                                    'unsolvable_indices': [], 'not_probed': []})
        row['rollouts'] += 1
        row['extracted' if r.get('success') else 'misses'] += 1
    for p in probes:
        row = rows.get((target_of(p), p['scene'], int(p['tier'])))
        if row is None:
            continue
        if p.get('solvable') is None:  # the probe did not run: the scene did not settle, or it crashed
            row['not_probed'].append({'index': p['index'], 'reason': p.get('failure')})
            continue
        row['probed'] += 1
        if not p['solvable']:
            row['unsolvable'] += 1
            row['unsolvable_indices'].append(int(p['index']))
    for row in rows.values():
        row['unsolvable_indices'].sort()
        solvable = row['rollouts'] - row['unsolvable']
        row['extracted_of_solvable'] = row['extracted'] / solvable if solvable else None
    return [rows[k] for k in sorted(rows, key=config_rank)]


def extracted_of_solvable_text(row: Optional[dict]) -> str:
    """'97 % (94/97)' for a ``tabulate`` row, '—' for none or no solvable scene."""
    if row is None or row.get('extracted_of_solvable') is None:
        return '—'
    return f"{100.0 * row['extracted_of_solvable']:.0f} % ({row['extracted']}/{row['rollouts'] - row['unsolvable']})"


def format_solvable(rows: Sequence[dict], searched: str = 'lattice') -> str:
    """Markdown table of ``tabulate``'s rows; ``searched`` names the probe ('lattice', 'any aim'). "Best possible"
    is the extraction a policy that solved every scene not shown unsolvable would reach (an upper bound only as far
    as the probe's verdicts are)."""
    from sim_bridge.bench.report_table import target_label

    column = 'Unsolvable on the lattice' if searched == 'lattice' else f'Unsolvable, {searched}'
    lines = [f'| Target | Scene | Tier | Extracted | Misses | Probed | {column} | Best possible | '
             'Extracted of solvable |',
             '|---|---|---|---:|---:|---:|---|---:|---:|']
    for r in rows:
        idx = ', '.join(f'#{i}' for i in r['unsolvable_indices'])
        of = extracted_of_solvable_text(r)
        n, solvable = max(1, r['rollouts']), r['rollouts'] - r['unsolvable']
        lines.append(f"| {target_label(r['target'])} | {r['scene'].capitalize()} | {r['tier']} "
                     f"| {100.0 * r['extracted'] / n:.0f} % ({r['extracted']}/{r['rollouts']}) "
                     f"| {r['misses']} | {r['probed']} | {r['unsolvable']}{f' ({idx})' if idx else ''} "
                     f"| {100.0 * solvable / n:.0f} % ({solvable}/{r['rollouts']}) | {of} |")
    return '\n'.join(lines) + '\n'


def _fail(message: str) -> int:
    print(f'avplug-bench solvable: error: {message}', file=sys.stderr)
    return 2


def main(args: argparse.Namespace) -> int:
    from sim_bridge.bench.report_table import load_results
    from sim_bridge.bench.rollouts import _Progress, run_keeping_results, run_local

    try:
        run = load_results(args.results)
    except FileNotFoundError as exc:
        return _fail(str(exc))
    except (ValueError, OSError) as exc:  # json.JSONDecodeError; gzip.BadGzipFile is an OSError
        return _fail(f'{args.results}: unreadable results: {exc}')
    records, summary = list(run.get('rollouts') or []), dict(run.get('summary') or {})
    if summary.get('scene_file') or any(r.get('scene_file') for r in records):
        return _fail(f'{args.results} is a scene-file run; only the tiers\' generated scenes can be rebuilt and probed')
    if not any(r['policy'] == args.policy for r in records):
        return _fail(f'{args.results} holds no {args.policy} rollouts')

    if args.aims == 'any' and (summary.get('oracle') or 'dexnet3') != 'dexnet3':
        return _fail(f"--aims any needs a run judged by the dexnet3 oracle (its grasps are known before any view); "
                     f"{args.results} was judged by {summary.get('oracle')!r}")
    if args.draws > 1 and (args.aims != 'lattice' or (summary.get('sensing') or 'ideal') != 'realistic'):
        return _fail(f"--draws {args.draws} needs a lattice probe of a realistic-sensing run (an ideal sensor gives "
                     f"the same frame every time); {args.results} was sensed {summary.get('sensing') or 'ideal'!r}")

    t0 = time.monotonic()
    tasks = miss_probes(records, summary, args.policy, args.stride, args.aims, args.draws)
    progress = _Progress(len(tasks), label='avplug-bench solvable', missed='unsolvable')
    slots: list[Optional[list]] = [None] * len(tasks)
    with shutdown.deferred():  # writing the results is never cut short
        interrupted = run_keeping_results(lambda: run_local(tasks, args.jobs, progress, slots), progress)
        probes = [p for results in slots if results for p in results]
        rows = tabulate(records, probes, args.policy)
        out_summary = {'policy': args.policy, 'aims': args.aims, 'stride': args.stride, 'draws': args.draws,
                       'misses': len(tasks),
                       'probed': len(probes), 'interrupted': interrupted, 'wall_s': round(time.monotonic() - t0, 1),
                       'jobs': args.jobs, 'results': str(args.results)}
        stem = OUTPUT_STEM[args.aims] + (f'_draws{args.draws}' if args.draws > 1 else '')
        shutdown.write_text_atomic(args.results / f'{stem}.json', json.dumps(
            {'probes': probes, 'configs': rows, 'summary': out_summary}, indent=1) + '\n')
        table = format_solvable(rows, 'lattice' if args.aims == 'lattice' else 'any aim')
        frames = f', {args.draws} frames per pose, graspable when any is' if args.draws > 1 else ''
        how = (f'on the GridSearch lattice (stride {args.stride}{frames}, stop at the first graspable view)'
               if args.aims == 'lattice' else 'with the any-aim search (stop at the first graspable view)')
        header = (f"Misses of {args.policy} probed {how}, oracle {summary.get('oracle', 'dexnet3')}: {len(probes)} "
                  f"of {len(tasks)} misses, {out_summary['wall_s']:.0f} s wall, {args.jobs} jobs."
                  + (f' Interrupted by {interrupted}.' if interrupted else '') + '\n\n')
        shutdown.write_text_atomic(args.results / f'{stem}.md', header + table)
        print(table)
        print(json.dumps({'solvable_json': str(args.results / f'{stem}.json'), **out_summary,
                          'unsolvable': sum(r['unsolvable'] for r in rows)}))
    return 0
