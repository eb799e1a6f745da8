#!/usr/bin/env python3
"""Does a change help? Two ``avplug-bench rollouts`` runs of one policy on the same scenes, seeds and start views
(a baseline A and a variant B, e.g. the same command with and without a ``--planner-param``), compared rollout by
rollout, one row per (target, scene, tier).

Per configuration: paired rollouts (the same index in both; a pair whose seeds differ is an error: the runs are not
comparable), median steps of each (over the rollouts that found a grasp) and the paired one-sided Wilcoxon p-values
that B takes fewer steps and that B takes more (a rollout without a grasp counted at ``--max-steps`` + 1), executed
extraction of each and the rollouts only one of them extracted, median travel of each, and the median plan time of
each (over all plans; runs under different load are not a timing comparison). Below it, one line per target pooling
its configurations: the pairs whose records are the same (steps, extraction, travel), how many B takes fewer and
more steps in, the paired one-sided Wilcoxon p over all of them, the extractions, and over the pairs both extracted
the mean steps and the median travel of each. The table is printed and, with ``--out``, written.

Usage: .venv/bin/python scripts/compare_runs.py A_DIR B_DIR [--policy avplug] [--label-a base] [--label-b variant]
       [--max-steps 212] [--out T.md]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional

import numpy as np

from avplug_nodes.tools.cli import int_at_least, one_line_error
from sim_bridge.bench.report_table import (config_rank, load_results, ranked_steps, target_label, target_of,
                                           wilcoxon_less)


def _median(values) -> Optional[float]:
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def _plan_ms(record: dict) -> list[float]:
    return [float(v) for v in record.get('plan_ms') or []]


def paired_configs(a_records: list[dict], b_records: list[dict], policy: str) -> dict:
    """(target, scene, tier) -> the (A record, B record) pairs of the policy's rollouts in both runs, by index.
    Raises ValueError when a pair's seeds differ."""
    def by_key(records):
        return {(target_of(r), r['scene'], int(r['tier']), int(r.get('index', 0))): r
                for r in records if r['policy'] == policy}

    a, b = by_key(a_records), by_key(b_records)
    configs: dict = {}
    for key in sorted(set(a) & set(b)):
        ra, rb = a[key], b[key]
        if int(ra['seed']) != int(rb['seed']):
            raise ValueError(f'{key[0]} {key[1]} tier {key[2]} #{key[3]}: seed {ra["seed"]} in A, {rb["seed"]} in B; '
                             'the runs are not on the same scenes')
        configs.setdefault(key[:3], []).append((ra, rb))
    return configs


def compare(a_records: list[dict], b_records: list[dict], policy: str, max_steps: int) -> list[dict]:
    """One dict per configuration of the pairs (module docstring). Raises ValueError when a pair's seeds differ."""
    configs = paired_configs(a_records, b_records, policy)
    rows = []
    for cfg in sorted(configs, key=config_rank):
        pairs = configs[cfg]

        sa, sb = [ranked_steps(ra, max_steps) for ra, _ in pairs], [ranked_steps(rb, max_steps) for _, rb in pairs]
        ea = [bool(ra.get('success')) for ra, _ in pairs]
        eb = [bool(rb.get('success')) for _, rb in pairs]
        rows.append({'target': cfg[0], 'scene': cfg[1], 'tier': cfg[2], 'pairs': len(pairs),
                     'steps_a': _median([ra['steps'] for ra, _ in pairs if ra.get('grasp_found')]),
                     'steps_b': _median([rb['steps'] for _, rb in pairs if rb.get('grasp_found')]),
                     'p_b_fewer': wilcoxon_less(sb, sa), 'p_b_more': wilcoxon_less(sa, sb),
                     'extracted_a': sum(ea), 'extracted_b': sum(eb),
                     'only_a': sum(x and not y for x, y in zip(ea, eb)),
                     'only_b': sum(y and not x for x, y in zip(ea, eb)),
                     'travel_a': _median([ra.get('distance_m') for ra, _ in pairs if ra.get('grasp_found')]),
                     'travel_b': _median([rb.get('distance_m') for _, rb in pairs if rb.get('grasp_found')]),
                     'plan_ms_a': _median([v for ra, _ in pairs for v in _plan_ms(ra)]),
                     'plan_ms_b': _median([v for _, rb in pairs for v in _plan_ms(rb)])})
    return rows


def pooled(a_records: list[dict], b_records: list[dict], policy: str, max_steps: int) -> list[dict]:
    """One dict per target over all its configurations (module docstring)."""
    by_target: dict = {}
    for (target, _, _), pairs in paired_configs(a_records, b_records, policy).items():
        by_target.setdefault(target, []).extend(pairs)

    def outcome(r):
        return ranked_steps(r, max_steps), bool(r.get('success')), round(float(r.get('distance_m') or 0.0), 6)

    out = []
    for target, pairs in sorted(by_target.items()):
        sa = np.array([ranked_steps(ra, max_steps) for ra, _ in pairs])
        sb = np.array([ranked_steps(rb, max_steps) for _, rb in pairs])
        both = [(ra, rb) for ra, rb in pairs if ra.get('success') and rb.get('success')]
        out.append({'target': target, 'pairs': len(pairs),
                    'same': sum(outcome(ra) == outcome(rb) for ra, rb in pairs),
                    'b_fewer': int((sb < sa).sum()), 'b_more': int((sb > sa).sum()),
                    'p_b_fewer': wilcoxon_less(list(sb), list(sa)),
                    'extracted_a': sum(bool(ra.get('success')) for ra, _ in pairs),
                    'extracted_b': sum(bool(rb.get('success')) for _, rb in pairs),
                    'both': len(both),
                    'mean_steps_a': float(np.mean([ra['steps'] for ra, _ in both])) if both else None,
                    'mean_steps_b': float(np.mean([rb['steps'] for _, rb in both])) if both else None,
                    'travel_a': _median([ra.get('distance_m') for ra, _ in both]),
                    'travel_b': _median([rb.get('distance_m') for _, rb in both])})
    return out


def format_pooled(rows: list[dict], label_a: str, label_b: str) -> str:
    def f(v, digits):
        return '—' if v is None else f'{v:.{digits}f}'

    lines = []
    for r in rows:
        p = '—' if r['p_b_fewer'] is None else f"{r['p_b_fewer']:.2g}"
        lines.append(f"{target_label(r['target'])}, all configurations: {r['same']} of {r['pairs']} pairs the same; "
                     f"{label_b} fewer steps in {r['b_fewer']}, more in {r['b_more']} (p {label_b} fewer = {p}); "
                     f"extracted {r['extracted_a']} / {r['extracted_b']}; extracted by both ({r['both']}): mean steps "
                     f"{f(r['mean_steps_a'], 2)} / {f(r['mean_steps_b'], 2)}, median travel "
                     f"{f(r['travel_a'], 3)} / {f(r['travel_b'], 3)} m ({label_a} / {label_b})")
    return '\n'.join(lines) + '\n'


def format_rows(rows: list[dict], label_a: str, label_b: str) -> str:
    def f(v, digits=1):
        return '—' if v is None else f'{v:.{digits}f}'

    def p(v):
        return '—' if v is None else ('<0.001' if v < 1e-3 else f'{v:.3f}')

    ab = f'{label_a} / {label_b}'
    lines = [f'| Target | Scene | Tier | pairs | steps: {ab} | p ({label_b} fewer) | p ({label_b} more) | '
             f'extracted: {ab} | only {label_a} / only {label_b} | travel [m]: {ab} | plan [ms]: {ab} |',
             '|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|']
    for r in rows:
        n = r['pairs']
        lines.append(f"| {target_label(r['target'])} | {r['scene'].capitalize()} | {r['tier']} | {n} "
                     f"| {f(r['steps_a'])} / {f(r['steps_b'])} | {p(r['p_b_fewer'])} | {p(r['p_b_more'])} "
                     f"| {100 * r['extracted_a'] / n:.0f} % / {100 * r['extracted_b'] / n:.0f} % "
                     f"| {r['only_a']} / {r['only_b']} | {f(r['travel_a'], 2)} / {f(r['travel_b'], 2)} "
                     f"| {f(r['plan_ms_a'])} / {f(r['plan_ms_b'])} |")
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.error = one_line_error('compare_runs.py')
    parser.add_argument('a', type=Path, help='the baseline run folder')
    parser.add_argument('b', type=Path, help='the variant run folder')
    parser.add_argument('--policy', default='avplug')
    parser.add_argument('--label-a', default='A')
    parser.add_argument('--label-b', default='B')
    parser.add_argument('--max-steps', type=int_at_least(1), default=212)
    parser.add_argument('--out', type=Path, default=None)
    args = parser.parse_args(argv)
    try:
        a, b = load_results(args.a), load_results(args.b)
    except FileNotFoundError as exc:
        parser.error(str(exc))
    try:
        rows = compare(a.get('rollouts') or [], b.get('rollouts') or [], args.policy, args.max_steps)
    except ValueError as exc:
        parser.error(str(exc))
    if not rows:
        parser.error(f'no {args.policy} rollout is in both runs')
    table = format_rows(rows, args.label_a, args.label_b) + '\n' + format_pooled(
        pooled(a.get('rollouts') or [], b.get('rollouts') or [], args.policy, args.max_steps), args.label_a,
        args.label_b)
    print(table, end='')
    if args.out is not None:
        args.out.write_text(table)
    return 0


if __name__ == '__main__':
    sys.exit(main())
