#!/usr/bin/env python3
"""Re-run, with the code as it is now, the rollouts of a benchmark run that ended with a given failure.

A change that acts only where an episode used to end one way (for example the view planner's
``release_target_seen_when_stuck``, which acts only where the plan after a map reset found no view, i.e. where the
episode ended "no view left") leaves every other rollout as it was, since a rollout is deterministic in its seed.
This script re-runs the affected rollouts of DIR (an `avplug-bench rollouts` output folder) with the run's own
settings and prints one JSON line per rollout (before / after), then one line per configuration with its extraction
before and after. ``--check-unaffected N`` also re-runs N other rollouts of the policy (those with the most map
recoveries first: they pass through the code next to such a change) and reports whether their records are unchanged
(every field but the timings): the evidence that the change acts only where it should.

Usage: .venv/bin/python scripts/rerun_rollouts.py DIR [--failure-prefix "no view left"] [--policy avplug]
       [--check-unaffected 2] [--jobs 2]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from collections import defaultdict
from pathlib import Path

from avplug_nodes.tools.cli import int_at_least, one_line_error

TIMING_FIELDS = frozenset({'plan_ms', 'plan_ms_median', 'wall_s', 'setup_s', 'traceback'})
SHOWN_FIELDS = ('scene', 'tier', 'target', 'index', 'success', 'grasp_found', 'steps', 'failure', 'recoveries')
CONFIG_FIELDS = ('max_steps', 'oracle', 'detector', 'sensing', 'arm', 'planner_params', 'episode_params',
                 'grasp_params')


def rollout_config(record: dict, summary: dict) -> dict:
    """The ``RolloutConfig`` fields that reproduce ``record`` (its own values first, then the run's summary)."""
    cfg = {'scene': record['scene'], 'tier': int(record['tier']), 'policy': record['policy'],
           'seed': int(record['seed']), 'index': int(record.get('index', 0)),
           'target': record.get('target') or 'a19_bulb', 'scene_file': summary.get('scene_file')}
    for name in CONFIG_FIELDS:
        value = record.get(name, summary.get(name))
        if value is not None:
            cfg[name] = dict(value) if isinstance(value, dict) else value
    return cfg


def differing_fields(old: dict, new: dict) -> list[str]:
    """The fields (timings aside) whose values differ between two records of one rollout."""
    keys = (set(old) | set(new)) - TIMING_FIELDS
    return sorted(k for k in keys if old.get(k) != new.get(k))


def _run(cfg: dict) -> dict:
    from sim_bridge.inprocess import run_rollout_safe

    return run_rollout_safe(cfg)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.error = one_line_error('rerun_rollouts.py')
    parser.add_argument('results', type=Path, help='an avplug-bench rollouts output folder')
    parser.add_argument('--failure-prefix', default='no view left', help='re-run the rollouts whose failure starts so')
    parser.add_argument('--policy', default='avplug')
    parser.add_argument('--check-unaffected', type=int_at_least(0), default=0, metavar='N',
                        help='also re-run N other rollouts of the policy, most map recoveries first, and compare '
                             'them field by field')
    parser.add_argument('--jobs', type=int_at_least(1), default=1)
    args = parser.parse_args(argv)
    from sim_bridge.bench.report_table import load_results

    try:
        data = load_results(args.results)
    except FileNotFoundError as exc:
        parser.error(str(exc))
    summary = data.get('summary', {})
    records = [r for r in data['rollouts'] if r['policy'] == args.policy]
    affected = [r for r in records if (r.get('failure') or '').startswith(args.failure_prefix)]
    affected_ids = {id(r) for r in affected}
    # the strongest check: rollouts that went through map recoveries (the path the release sits on) first
    others = sorted((r for r in records if id(r) not in affected_ids), key=lambda r: -int(r.get('recoveries') or 0))
    others = others[:args.check_unaffected]
    jobs = [(r, True) for r in affected] + [(r, False) for r in others]
    configs = [rollout_config(r, summary) for r, _ in jobs]
    os.environ.setdefault('NUMBA_THREADING_LAYER', 'workqueue')
    if args.jobs > 1 and len(configs) > 1:
        import multiprocessing

        with multiprocessing.get_context('spawn').Pool(args.jobs) as pool:
            results = pool.imap(_run, configs)
            new_records = [_emit(old, is_affected, new) for (old, is_affected), new in zip(jobs, results)]
    else:
        new_records = [_emit(old, is_affected, _run(cfg)) for (old, is_affected), cfg in zip(jobs, configs)]
    per_config = defaultdict(lambda: {'rollouts': 0, 'extracted_before': 0, 'extracted_after': 0, 'rerun': 0})
    changed = {id(old): new for (old, _), new in zip(jobs[:len(affected)], new_records[:len(affected)])}
    for r in records:
        row = per_config[(r.get('target') or 'a19_bulb', r['scene'], int(r['tier']))]
        row['rollouts'] += 1
        row['extracted_before'] += int(bool(r.get('success')))
        new = changed.get(id(r), r)
        row['extracted_after'] += int(bool(new.get('success')))
        row['rerun'] += int(id(r) in changed)
    for (target, scene, tier), row in sorted(per_config.items()):
        if row['rerun']:
            print(json.dumps({'target': target, 'scene': scene, 'tier': tier, **row}))
    unaffected_same = [not differing_fields(old, new) for (old, a), new in zip(jobs, new_records) if not a]
    print(json.dumps({'results': str(args.results), 'policy': args.policy, 'failure_prefix': args.failure_prefix,
                      'rerun': len(affected), 'now_extracted': sum(int(bool(n.get('success')))
                                                                   for n in new_records[:len(affected)]),
                      'unaffected_checked': len(unaffected_same), 'unaffected_unchanged': sum(unaffected_same)}))
    return 0


def _emit(old: dict, is_affected: bool, new: dict) -> dict:
    line = {'affected': is_affected, 'before': {k: old.get(k) for k in SHOWN_FIELDS},
            'after': {k: new.get(k) for k in SHOWN_FIELDS}}
    if not is_affected:
        line['differing_fields'] = differing_fields(old, new)
    print(json.dumps(line), flush=True)
    return new


if __name__ == '__main__':
    from avplug_nodes import shutdown

    shutdown.install()  # Ctrl-C / SIGTERM: exit 0 at once, the lines printed so far kept (flushed)
    sys.exit(main())
