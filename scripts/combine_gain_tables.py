#!/usr/bin/env python3
"""One table per target from two ``avplug-bench rollouts`` runs on the same scenes and seeds (issue 14): one with
``--planner-param graspability_gain=true`` (every policy), one of AVPLUG with the gain off. The gain-off AVPLUG
records are relabelled ``avplug_no_gain`` ("AVPLUG, gain off"), so the p column of every other row is the paired
one-sided Wilcoxon p-value that AVPLUG *with* the gain needs fewer steps (report_table.summarize).

    .venv/bin/python scripts/combine_gain_tables.py --gain-on DIR [DIR ...] [--gain-off DIR] [--out T.md] [--compact]

``--gain-on`` takes one run or several on the same scenes and seeds that together hold every policy (AVPLUG with the
gain, and the baselines run one ``--policy`` at a time); a policy that two of them hold for the same rollout is an
error, since the table would count it twice.

``--compact``: one row per (target, scene, tier): AVPLUG's median steps with / without the gain (p: the gain takes
fewer), each baseline's median steps with its p-value against AVPLUG with the gain, extraction success and median
travel with / without, and "travels more": the paired one-sided Wilcoxon p-value that the gain travels farther (the
rollouts where both found a grasp; issue 14's "travel no worse": a small p would say the gain costs travel), and,
where a gain-on run folder holds ``solvable_any_aim.json`` (``avplug-bench solvable DIR --aims any``) or else
``solvable.json`` (``avplug-bench solvable DIR``, the lattice's two aims), "extracted of solvable": the any-aim
search tries far more views, so it is used when both exist.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional

from avplug_nodes.tools.cli import one_line_error
from sim_bridge.bench.report_table import (format_table, load_results, summarize, target_label, target_of,
                                           wilcoxon_less)
from sim_bridge.bench.solvable import extracted_of_solvable_text


def _f(v, d=1):
    return '—' if v is None else f'{v:.{d}f}'


def _p(v):
    return '—' if v is None else ('<0.001' if v < 0.001 else f'{v:.3f}')


def travel_more_p(records: list[dict]) -> dict:
    """(target, scene, tier) -> paired one-sided Wilcoxon p that AVPLUG with the gain travels farther than without it
    (pairs: the same rollout index, both with a found grasp and a travel)."""
    runs: dict = {}
    for r in records:
        if r['policy'] in ('avplug', 'avplug_no_gain') and r.get('grasp_found') and r.get('distance_m') is not None:
            runs.setdefault((target_of(r), r['scene'], int(r['tier'])), {}).setdefault(r['policy'], {})[
                int(r.get('index', 0))] = float(r['distance_m'])
    out = {}
    for key, pol in runs.items():
        on, off = pol.get('avplug', {}), pol.get('avplug_no_gain', {})
        common = sorted(set(on) & set(off))
        out[key] = wilcoxon_less([off[i] for i in common], [on[i] for i in common]) if common else None
    return out


def compact_table(rows: list[dict], travel_p: Optional[dict] = None, solvable: Optional[dict] = None) -> str:
    """One line per (target, scene, tier) from ``summarize`` rows (module docstring); ``travel_p``: from
    ``travel_more_p``; ``solvable``: (target, scene, tier) -> an ``avplug-bench solvable`` row of the gain-on AVPLUG
    run, which adds the column "extracted of solvable" (its misses no lattice view can solve left out)."""
    travel_p = travel_p or {}
    by = {}
    for r in rows:
        by.setdefault((r['target'], r['scene'], r['tier']), {})[r['policy']] = r
    out = ['| Target | Scene | Tier | AVPLUG steps: gain / off (p) | GridSearch (p) | Random (p) | NBV (p) | '
           'extracted: gain / off | travel [m]: gain / off | travels more (p) |' + (
               ' extracted of solvable: gain |' if solvable else ''),
           '|---|---|---|---:|---:|---:|---:|---:|---:|---:|' + ('---:|' if solvable else '')]
    for (target, scene, tier), pol in by.items():
        on, off = pol.get('avplug'), pol.get('avplug_no_gain')

        def base(name):
            r = pol.get(name)
            return '—' if r is None else f"{_f(r['steps_median'])} ({_p(r['p_vs_avplug'])})"

        def both(key, fmt):
            return ' / '.join(fmt(r[key]) if r is not None else '—' for r in (on, off))

        gain_p = '' if off is None else f" ({_p(off['p_vs_avplug'])})"
        out.append(f"| {target_label(target)} | {scene.capitalize()} | {tier} | "
                   f"{both('steps_median', _f)}{gain_p} | {base('gridsearch')} | {base('random')} | {base('nbv')} | "
                   f"{both('success_rate', lambda v: f'{100 * v:.0f} %')} | "
                   f"{both('distance_median_m', lambda v: _f(v, 2))} | {_p(travel_p.get((target, scene, tier)))} |"
                   + (f" {extracted_of_solvable_text(solvable.get((target, scene, tier)))} |" if solvable else ''))
    return '\n'.join(out)


def load_solvable(paths: list[Path]) -> dict:
    """(target, scene, tier) -> row of each run's ``solvable_any_aim.json``, else ``solvable.json`` (``avplug-bench
    solvable [--aims any]``) of AVPLUG, if any."""
    import json

    out = {}
    for path in paths:
        f = next((Path(path) / name for name in ('solvable_any_aim.json', 'solvable.json')
                  if (Path(path) / name).is_file()), None)
        if f is not None:
            data = json.loads(f.read_text())
            if data.get('summary', {}).get('policy', 'avplug') == 'avplug':
                out.update({(r['target'], r['scene'], int(r['tier'])): r for r in data.get('configs', [])})
    return out


def load(path: Path) -> list[dict]:
    return list(load_results(path)['rollouts'])


def rollout_key(record: dict) -> tuple:
    """What identifies one rollout of one policy: (target, scene, tier, rollout index, policy)."""
    return (target_of(record), record['scene'], int(record['tier']), int(record.get('index', 0)), record['policy'])


def load_runs(paths: list[Path]) -> list[dict]:
    """The records of several runs, concatenated; ValueError naming the two runs if a rollout key repeats."""
    seen: dict[tuple, Path] = {}
    records = []
    for path in paths:
        for r in load(path):
            key = rollout_key(r)
            if key in seen:
                raise ValueError(f'{path} and {seen[key]} both hold {key[4]} on {key[0]} {key[1]} tier {key[2]} '
                                 f'#{key[3]}')
            seen[key] = path
            records.append(r)
    return records


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.error = one_line_error('combine_gain_tables.py')  # a bad argument: one line, exit 2
    ap.add_argument('--gain-on', required=True, type=Path, nargs='+',
                    help='the gain-on run(s): together every policy, each once per rollout')
    ap.add_argument('--gain-off', type=Path, default=None,
                    help='the AVPLUG run with the gain off (left out: its columns are empty)')
    ap.add_argument('--out', type=Path, default=None)
    ap.add_argument('--compact', action='store_true', help='one row per configuration')
    args = ap.parse_args(argv)
    try:
        on = load_runs(args.gain_on)
        gain_off = load(args.gain_off) if args.gain_off is not None else []
        solvable = load_solvable(args.gain_on)
    except (FileNotFoundError, ValueError) as exc:  # ValueError: a repeated rollout, or unreadable JSON
        print(f'combine_gain_tables: {exc}', file=sys.stderr)
        return 2
    off = [{**r, 'policy': 'avplug_no_gain'} for r in gain_off if r['policy'] == 'avplug']
    rows = summarize(on + off)
    text = (compact_table(rows, travel_more_p(on + off), solvable) if args.compact
            else format_table(rows))
    if args.out:
        args.out.write_text(text + '\n')
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
