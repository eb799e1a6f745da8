#!/usr/bin/env python3
"""How GridSearch's steps follow the scenes' difficulty (issue 11: which protocol difference keeps GridSearch off the
seed's 14.5-20 steps). One row per (target, scene, tier) over one or more ``avplug-bench rollouts`` output folders:
the mean fraction of the GridSearch lattice from which the oracle grasps the target (the run's difficulty probes,
``report_table.difficulty``), GridSearch's median steps over the rollouts that found a grasp (the seed's Table 4.1
convention) and over every rollout (a rollout without a grasp counts H + 1, as in the p-values), and Spearman's rank
correlation between the fraction and the all-rollout median over the rows that have both.

    .venv/bin/python scripts/gridsearch_vs_difficulty.py DIR [DIR ...] [--max-steps 212] [--out table.md]

Each DIR holds ``results.json`` or ``results.json.gz`` (with ``rollouts`` and ``probes``).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from avplug_nodes.tools.cli import one_line_error
from sim_bridge.bench.report_table import difficulty, load_results, paired_steps, target_label, target_of


def rows(records: list[dict], probes: list[dict], max_steps: int) -> list[dict]:
    """Per configuration with GridSearch rollouts: target, scene, tier, lattice_graspable (None without probes),
    gridsearch_rollouts, found_median (None if none found a grasp), all_median (no grasp: max_steps + 1)."""
    out = []
    for d in difficulty(records, probes):
        steps = paired_steps(records, d['scene'], d['tier'], 'gridsearch', max_steps, target=d['target'])
        if not steps:
            continue
        found = [float(r['steps']) for r in records
                 if r['policy'] == 'gridsearch' and r.get('grasp_found')
                 and (target_of(r), r['scene'], int(r['tier'])) == (d['target'], d['scene'], d['tier'])]
        out.append({'target': d['target'], 'scene': d['scene'], 'tier': d['tier'],
                    'lattice_graspable': d['lattice_graspable'], 'gridsearch_rollouts': len(steps),
                    'found_median': float(np.median(found)) if found else None,
                    'all_median': float(np.median(list(steps.values())))})
    return out


def spearman(table: list[dict]) -> tuple[float, float, int]:
    """(rho, two-sided p, n) between lattice_graspable and all_median over the rows that have a fraction."""
    from scipy.stats import spearmanr

    pairs = [(r['lattice_graspable'], r['all_median']) for r in table if r['lattice_graspable'] is not None]
    if len(pairs) < 3:
        raise ValueError(f'{len(pairs)} configurations with difficulty probes; a rank correlation needs 3')
    res = spearmanr([p[0] for p in pairs], [p[1] for p in pairs])
    return float(res.statistic), float(res.pvalue), len(pairs)


def format_rows(table: list[dict], max_steps: int) -> str:
    lines = ['| Target | Scene | Tier | lattice views with a grasp | GridSearch rollouts | GridSearch median steps '
             f'(found) | (all, no grasp = {max_steps + 1}) |', '|---|---|---|---:|---:|---:|---:|']
    for r in sorted(table, key=lambda r: -(r['lattice_graspable'] or -1.0)):
        frac = '—' if r['lattice_graspable'] is None else f"{100.0 * r['lattice_graspable']:.0f} %"
        found = '—' if r['found_median'] is None else f"{r['found_median']:.1f}"
        lines.append(f"| {target_label(r['target'])} | {r['scene'].capitalize()} | {r['tier']} | {frac} | "
                     f"{r['gridsearch_rollouts']} | {found} | {r['all_median']:.1f} |")
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.error = one_line_error('gridsearch_vs_difficulty.py')  # a bad argument: one line, exit 2
    parser.add_argument('runs', nargs='+', type=Path, help='avplug-bench rollouts output folders')
    parser.add_argument('--max-steps', type=int, default=212, help='the runs\' H (default: the seed\'s 212)')
    parser.add_argument('--out', type=Path, help='also write the table here')
    args = parser.parse_args(argv)
    records: list[dict] = []
    probes: list[dict] = []
    try:
        for folder in args.runs:
            data = load_results(folder)
            records += data.get('rollouts', [])
            probes += data.get('probes', [])
        table = rows(records, probes, args.max_steps)
        rho, p, n = spearman(table)
    except (OSError, ValueError, KeyError) as exc:
        print(f'gridsearch_vs_difficulty: {exc}', file=sys.stderr)
        return 2
    text = format_rows(table, args.max_steps) + \
        f'\nSpearman rank correlation, lattice fraction vs all-rollout median: rho = {rho:.2f}, p = {p:.1e}, n = {n}\n'
    sys.stdout.write(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
