"""Table 4.1 and Fig. 4.2 of the seed from rollout records (``results.json``), as pure functions plus plotting.

A rollout record is the CONTRACT ``results.json`` entry: ``scene, tier, policy, seed, success, steps, distance_m
(metres on V), plan_ms (list, one per planning call), failure`` plus extras (``extraction_success``,
``objects_disturbed``, ``recoveries``, ...). ``summarize(records)`` groups them by (scene, tier, policy) and gives, like
the seed's Table 4.1, the median and interquartile range of steps and of distance **over successful rollouts only**,
the success rate over all rollouts, and the median of every per-step plan time of the configuration.

Statistics: median and IQR use ``numpy.percentile`` with its default linear interpolation (IQR = P75 - P25); a group
without a successful rollout has ``None`` medians (shown as an em dash).
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, Optional, Sequence

import numpy as np

SCENE_ORDER = ('tabletop', 'counter', 'physical_counter')
POLICY_ORDER = ('gridsearch', 'avplug')  # the seed lists GridSearch first in each tier
POLICY_LABEL = {'gridsearch': 'GridSearch', 'avplug': 'AVPLUG'}


def _median(values: Sequence[float]) -> Optional[float]:
    return float(np.median(values)) if len(values) else None


def _iqr(values: Sequence[float]) -> Optional[float]:
    if not len(values):
        return None
    q75, q25 = np.percentile(np.asarray(values, dtype=np.float64), [75.0, 25.0])
    return float(q75 - q25)


def _group_key(record: dict) -> tuple:
    scene = str(record['scene'])
    scene_rank = SCENE_ORDER.index(scene) if scene in SCENE_ORDER else len(SCENE_ORDER)
    policy = str(record['policy'])
    policy_rank = POLICY_ORDER.index(policy) if policy in POLICY_ORDER else len(POLICY_ORDER)
    return (scene_rank, scene, int(record['tier']), policy_rank, policy)


def summarize(records: Iterable[dict]) -> list[dict]:
    """Rollout records -> one row per (scene, tier, policy), in the seed's order (scene, tier, GridSearch first).

    Row keys: scene, tier, policy, rollouts, successes, success_rate (0..1), steps_median, steps_iqr,
    distance_median_m, distance_iqr_m (successful rollouts only; None when there is none), plan_ms_median (over every
    plan call of the group's rollouts; None when none planned), extraction_rate (over successful rollouts that
    executed a grasp; None when none did), disturbed_mean (objects disturbed per executed grasp), recoveries_total,
    failures ({reason: count}).
    """
    groups: dict[tuple, list[dict]] = {}
    for rec in records:
        groups.setdefault(_group_key(rec), []).append(rec)
    rows = []
    for key in sorted(groups):
        recs = groups[key]
        ok = [r for r in recs if r.get('success')]
        steps = [float(r['steps']) for r in ok]
        dist = [float(r['distance_m']) for r in ok]
        plan = [float(t) for r in recs for t in (r.get('plan_ms') or [])]
        executed = [r for r in ok if r.get('extraction_success') is not None]
        failures: dict[str, int] = {}
        for r in recs:
            if not r.get('success'):
                reason = str(r.get('failure') or 'unknown')
                failures[reason] = failures.get(reason, 0) + 1
        rows.append({
            'scene': key[1], 'tier': key[2], 'policy': key[4],
            'rollouts': len(recs), 'successes': len(ok), 'success_rate': len(ok) / len(recs),
            'steps_median': _median(steps), 'steps_iqr': _iqr(steps),
            'distance_median_m': _median(dist), 'distance_iqr_m': _iqr(dist),
            'plan_ms_median': _median(plan),
            'extraction_rate': (sum(bool(r['extraction_success']) for r in executed) / len(executed)
                                if executed else None),
            'disturbed_mean': (float(np.mean([float(r.get('objects_disturbed') or 0) for r in executed]))
                               if executed else None),
            'recoveries_total': int(sum(int(r.get('recoveries') or 0) for r in recs)),
            'failures': failures,
        })
    return rows


def _fmt(value: Optional[float], digits: int = 1) -> str:
    return '—' if value is None else f'{value:.{digits}f}'


def format_table(rows: Sequence[dict]) -> str:
    """Markdown table in the layout of the seed's Table 4.1, plus success, plan time and extraction columns."""
    lines = [
        '| Scene | Tier | Policy | Steps median | Steps IQR | Distance median [m] | Distance IQR [m] | Success '
        '| Plan median [ms] | Extracted | Disturbed/grasp | Recoveries |',
        '|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|',
    ]
    for row in rows:
        extraction = '—' if row['extraction_rate'] is None else f"{100.0 * row['extraction_rate']:.0f} %"
        lines.append(
            f"| {row['scene'].capitalize()} | {row['tier']} | {POLICY_LABEL.get(row['policy'], row['policy'])} "
            f"| {_fmt(row['steps_median'])} | {_fmt(row['steps_iqr'])} "
            f"| {_fmt(row['distance_median_m'], 2)} | {_fmt(row['distance_iqr_m'], 2)} "
            f"| {100.0 * row['success_rate']:.0f} % ({row['successes']}/{row['rollouts']}) "
            f"| {_fmt(row['plan_ms_median'])} | {extraction} | {_fmt(row['disturbed_mean'], 2)} "
            f"| {row['recoveries_total']} |")
    return '\n'.join(lines) + '\n'


def plot_boxes(records: Sequence[dict], metric: str, path: Path) -> None:
    """Fig. 4.2-style horizontal box plots of ``metric`` ('steps' or 'distance_m') for successful rollouts.

    One panel per policy (GridSearch's axis has its own, wider scale, as in the seed), one box per scene x tier.
    """
    import matplotlib

    matplotlib.use('Agg')  # headless: no display on the bench machines
    import matplotlib.pyplot as plt

    policies = sorted({str(r['policy']) for r in records},
                      key=lambda p: POLICY_ORDER.index(p) if p in POLICY_ORDER else len(POLICY_ORDER))
    labels = sorted({(str(r['scene']), int(r['tier'])) for r in records},
                    key=lambda st: (SCENE_ORDER.index(st[0]) if st[0] in SCENE_ORDER else 99, st[0], st[1]))
    fig, axes = plt.subplots(1, max(1, len(policies)), figsize=(5.0 * max(1, len(policies)), 0.5 * len(labels) + 1.5),
                             squeeze=False, sharey=True)
    unit = 'Steps to success' if metric == 'steps' else 'Distance travelled on V [m]'
    for ax, policy in zip(axes[0], policies):
        data = [[float(r[metric]) for r in records
                 if r['policy'] == policy and (r['scene'], int(r['tier'])) == st and r.get('success')]
                for st in labels]
        # matplotlib cannot draw an empty box; a NaN-only box keeps the row in place and draws nothing
        data = [d if d else [np.nan] for d in data]
        ax.boxplot(data, orientation='horizontal', tick_labels=[f'{s} T{t}' for s, t in labels], showfliers=True)
        ax.set_title(POLICY_LABEL.get(policy, policy))
        ax.set_xlabel(unit)
        ax.set_xlim(left=0.0)
        ax.grid(axis='x', alpha=0.3)
    fig.suptitle(f'{unit} of successful rollouts')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
