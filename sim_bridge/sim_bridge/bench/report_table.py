"""Table 4.1 and Fig. 4.2 of the seed from rollout records (``results.json``), as pure functions plus plotting.

A rollout record is the CONTRACT ``results.json`` entry: ``scene, tier, policy, seed, oracle, sensing, arm,
grasp_found, success, steps, distance_m (metres on V), plan_ms (list, one per planning call), failure`` plus extras
(``index``, ``objects_disturbed``, ``recoveries``, ``initially_visible``, ...) and ``target`` (the known target's
kind; a record without one is the seed's ``a19_bulb``). ``summarize(records)`` groups them by (target, scene, tier,
policy) and gives:

* ``success_rate``: the target came out (found **and** extracted; the table's lead column); ``found_rate``: a grasp
  was found (the seed's success, beside it);
* like the seed's Table 4.1, the median and interquartile range of steps and of distance over the rollouts that
  found a grasp (the seed's "successful rollouts");
* the median of every per-step plan time of the configuration;
* ``p_vs_avplug``: for a baseline, the one-sided paired Wilcoxon signed-rank p-value of "AVPLUG needs fewer steps"
  (``scipy.stats.wilcoxon(avplug, baseline, alternative='less')``, zero differences dropped), pairs = the same
  scene and start view (same ``index``); a rollout that found no grasp counts ``max_steps + 1`` steps (worse than
  any that did). 1.0 when every pair ties; None for AVPLUG itself or without pairs.

``difficulty(records, probes)``: per (target, scene, tier), the fraction of rollouts whose target starts fully
occluded and the fraction of the GridSearch lattice from which the target is graspable (probed on a sample of the
scenes, see ``rollouts.probe_lattice``).

Tables: a Target column leads as soon as any row's target is not the bulb; bulb-only tables keep the seed's layout.

Statistics: median and IQR use ``numpy.percentile`` with its default linear interpolation (IQR = P75 - P25); a group
without a found grasp has ``None`` medians (shown as an em dash).
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, Optional, Sequence

import numpy as np

SCENE_ORDER = ('tabletop', 'counter', 'physical_counter')
# 'avplug_no_gain' is not a policy of the bench: the label of AVPLUG records run with graspability_gain=false when
# they are tabulated beside the gain's (scripts/combine_gain_tables.py)
POLICY_ORDER = ('gridsearch', 'random', 'nbv', 'avplug_no_gain', 'avplug')  # the seed lists GridSearch first
POLICY_LABEL = {'gridsearch': 'GridSearch', 'random': 'Random', 'nbv': 'NBV', 'avplug_no_gain': 'AVPLUG, gain off',
                'avplug': 'AVPLUG'}
DEFAULT_TARGET = 'a19_bulb'
TARGET_ORDER = ('a19_bulb', 'mug', 'cracker_box', 'mustard_bottle')  # sim_bridge.objects.TARGET_KINDS
TARGET_LABEL = {'a19_bulb': 'A19 bulb', 'mug': 'Mug', 'cracker_box': 'Cracker box', 'mustard_bottle': 'Mustard bottle'}


def load_results(folder: Path) -> dict:
    """An ``avplug-bench rollouts`` output folder's results: ``results.json``, or the ``results.json.gz`` that
    ``docs/`` keeps (``{"rollouts": [...], "probes": [...], ...}``); FileNotFoundError without either."""
    import gzip
    import json

    folder = Path(folder)
    for name, opener in (('results.json', open), ('results.json.gz', gzip.open)):
        if (folder / name).is_file():
            with opener(folder / name, 'rt') as fh:
                return json.load(fh)
    raise FileNotFoundError(f'{folder}: no results.json or results.json.gz')


def target_of(record: dict) -> str:
    """The record's (or row's) target kind; records from before targets existed are the bulb's."""
    return str(record.get('target') or DEFAULT_TARGET)


def _target_rank(target: str) -> tuple:
    return (TARGET_ORDER.index(target) if target in TARGET_ORDER else len(TARGET_ORDER), target)


def _median(values: Sequence[float]) -> Optional[float]:
    return float(np.median(values)) if len(values) else None


def _iqr(values: Sequence[float]) -> Optional[float]:
    if not len(values):
        return None
    q75, q25 = np.percentile(np.asarray(values, dtype=np.float64), [75.0, 25.0])
    return float(q75 - q25)


def config_rank(config: tuple) -> tuple:
    """Sort key of a (target, scene, tier) configuration: table order (targets, then scenes as TARGET_ORDER and
    SCENE_ORDER list them, unknown ones after by name, then tier)."""
    target, scene, tier = config
    scene_rank = SCENE_ORDER.index(scene) if scene in SCENE_ORDER else len(SCENE_ORDER)
    return (*_target_rank(target), scene_rank, scene, int(tier))


def _group_key(record: dict) -> tuple:
    """(target rank, target, scene rank, scene, tier, policy rank, policy): table order."""
    policy = str(record['policy'])
    policy_rank = POLICY_ORDER.index(policy) if policy in POLICY_ORDER else len(POLICY_ORDER)
    return (*config_rank((target_of(record), str(record['scene']), record['tier'])), policy_rank, policy)


def ranked_steps(record: dict, max_steps: int) -> float:
    """A rollout's steps as the paired tests rank them: one that found no grasp counts ``max_steps + 1``."""
    return float(record['steps']) if record.get('grasp_found') else float(max_steps + 1)


def paired_steps(records: Sequence[dict], scene: str, tier: int, policy: str, max_steps: int,
                 target: str = DEFAULT_TARGET) -> dict[int, float]:
    """index -> steps of one configuration's rollouts (``ranked_steps``)."""
    return {int(r.get('index', 0)): ranked_steps(r, max_steps)
            for r in records
            if (r['scene'], int(r['tier']), r['policy'], target_of(r)) == (scene, tier, policy, target)}


def wilcoxon_less(a: Sequence[float], b: Sequence[float]) -> Optional[float]:
    """One-sided paired Wilcoxon signed-rank p-value that ``a`` is smaller than ``b`` (None without pairs, 1.0
    when every pair ties)."""
    from scipy.stats import wilcoxon

    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if len(a) == 0:
        return None
    if np.all(a == b):
        return 1.0
    return float(wilcoxon(a, b, alternative='less').pvalue)


def summarize(records: Iterable[dict], max_steps: int = 212) -> list[dict]:
    """Rollout records -> one row per (target, scene, tier, policy), in the seed's order (target, scene, tier,
    GridSearch first).

    Row keys: target, scene, tier, policy, rollouts, successes, success_rate (0..1, found and extracted), found,
    found_rate (the seed's success), steps_median, steps_iqr, distance_median_m, distance_iqr_m (rollouts that found
    a grasp; None when none did), plan_ms_median (over every plan call; None when none planned), disturbed_mean
    (objects disturbed per executed grasp; None when none was executed), recoveries_total, refusals_total (moves the
    arm refused: unreachable views, never counted as steps), unsettled (rollouts on a
    scene that never settled), p_vs_avplug (module docstring), failures ({reason: count}).
    """
    records = list(records)
    groups: dict[tuple, list[dict]] = {}
    for rec in records:
        groups.setdefault(_group_key(rec), []).append(rec)
    rows = []
    for key in sorted(groups):
        recs = groups[key]
        target, scene, tier, policy = key[1], key[3], key[4], key[6]
        found = [r for r in recs if r.get('grasp_found')]
        steps = [float(r['steps']) for r in found]
        dist = [float(r['distance_m']) for r in found]
        plan = [float(t) for r in recs for t in (r.get('plan_ms') or [])]
        executed = [r for r in found if r.get('success') is not None]
        failures: dict[str, int] = {}
        for r in recs:
            if not r.get('success'):
                reason = str(r.get('failure') or ('not executed' if r.get('grasp_found') else 'unknown'))
                failures[reason] = failures.get(reason, 0) + 1
        p_value = None
        if policy != 'avplug' and (target, scene, tier, 'avplug') in {(k[1], k[3], k[4], k[6]) for k in groups}:
            mine = paired_steps(records, scene, tier, policy, max_steps, target)
            theirs = paired_steps(records, scene, tier, 'avplug', max_steps, target)
            common = sorted(set(mine) & set(theirs))
            p_value = wilcoxon_less([theirs[i] for i in common], [mine[i] for i in common])
        successes = sum(bool(r.get('success')) for r in recs)
        rows.append({
            'target': target, 'scene': scene, 'tier': tier, 'policy': policy,
            'rollouts': len(recs), 'successes': successes, 'success_rate': successes / len(recs),
            'found': len(found), 'found_rate': len(found) / len(recs),
            'steps_median': _median(steps), 'steps_iqr': _iqr(steps),
            'distance_median_m': _median(dist), 'distance_iqr_m': _iqr(dist),
            'plan_ms_median': _median(plan),
            'disturbed_mean': (float(np.mean([float(r.get('objects_disturbed') or 0) for r in executed]))
                               if executed else None),
            'recoveries_total': int(sum(int(r.get('recoveries') or 0) for r in recs)),
            'refusals_total': int(sum(int(r.get('refusals') or 0) for r in recs)),
            'unsettled': int(sum(r.get('scene_settled') is False for r in recs)),
            'p_vs_avplug': p_value,
            'failures': failures,
        })
    return rows


def difficulty(records: Iterable[dict], probes: Iterable[dict] = ()) -> list[dict]:
    """Per (target, scene, tier): target, scene, tier, rollouts (distinct start views), fully_occluded_fraction
    (target not visible from the start view), lattice_graspable (mean fraction of the GridSearch lattice views from which the target is graspable over
    the probed scenes), lattice_graspable_min / _max, probed_scenes (module docstring)."""
    starts: dict[tuple, dict[int, bool]] = {}
    for r in records:
        if r.get('initially_visible') is not None:
            starts.setdefault((target_of(r), r['scene'], int(r['tier'])), {})[int(r.get('index', 0))] = \
                bool(r['initially_visible'])
    fractions: dict[tuple, list[float]] = {}
    for p in probes:
        if p.get('graspable_fraction') is not None:
            fractions.setdefault((target_of(p), p['scene'], int(p['tier'])), []).append(float(p['graspable_fraction']))
    out = []
    keys = sorted(set(starts) | set(fractions),
                  key=config_rank)
    for k in keys:
        vis = list(starts.get(k, {}).values())
        fr = fractions.get(k, [])
        out.append({'target': k[0], 'scene': k[1], 'tier': k[2], 'rollouts': len(vis),
                    'fully_occluded_fraction': (sum(not v for v in vis) / len(vis)) if vis else None,
                    'lattice_graspable': float(np.mean(fr)) if fr else None,
                    'lattice_graspable_min': float(np.min(fr)) if fr else None,
                    'lattice_graspable_max': float(np.max(fr)) if fr else None, 'probed_scenes': len(fr)})
    return out


def _fmt(value: Optional[float], digits: int = 1) -> str:
    return '—' if value is None else f'{value:.{digits}f}'


def _pct(value: Optional[float]) -> str:
    return '—' if value is None else f'{100.0 * value:.0f} %'


def _p(value: Optional[float]) -> str:
    if value is None:
        return '—'
    return f'{value:.1e}' if value < 1e-3 else f'{value:.3f}'


def target_label(target: str) -> str:
    """'A19 bulb', 'Mug', ... (a scene file's own target kind as it is)."""
    return TARGET_LABEL.get(target, target)


def _shows_target(rows: Sequence[dict]) -> bool:
    """Whether a table needs its Target column: some row's target is not the bulb."""
    return any(target_of(r) != DEFAULT_TARGET for r in rows)


def format_table(rows: Sequence[dict]) -> str:
    """Markdown table: success (extracted) first, the seed's found rate beside it, then Table 4.1's columns; a
    leading Target column when not every row is the bulb's."""
    lead, rule = ('| Target ', '|---') if _shows_target(rows) else ('', '')
    lines = [
        lead + '| Scene | Tier | Policy | Success (extracted) | Grasp found (seed) | Steps median | Steps IQR '
        '| Distance median [m] | Distance IQR [m] | p (AVPLUG fewer steps) | Plan median [ms] | Disturbed/grasp '
        '| Recoveries | Refused moves |',
        rule + '|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|',
    ]
    for row in rows:
        lines.append(
            (f'| {target_label(target_of(row))} ' if lead else '') +
            f"| {row['scene'].capitalize()} | {row['tier']} | {POLICY_LABEL.get(row['policy'], row['policy'])} "
            f"| {100.0 * row['success_rate']:.0f} % ({row['successes']}/{row['rollouts']}) "
            f"| {100.0 * row['found_rate']:.0f} % ({row['found']}/{row['rollouts']}) "
            f"| {_fmt(row['steps_median'])} | {_fmt(row['steps_iqr'])} "
            f"| {_fmt(row['distance_median_m'], 2)} | {_fmt(row['distance_iqr_m'], 2)} "
            f"| {_p(row['p_vs_avplug'])} | {_fmt(row['plan_ms_median'])} | {_fmt(row['disturbed_mean'], 2)} "
            f"| {row['recoveries_total']} | {row['refusals_total']} |")
    return '\n'.join(lines) + '\n'


def format_difficulty(rows: Sequence[dict]) -> str:
    """Markdown table of ``difficulty``'s rows (a leading Target column as in ``format_table``)."""
    lead, rule = ('| Target ', '|---') if _shows_target(rows) else ('', '')
    lines = [lead + '| Scene | Tier | Target fully occluded at start | Lattice views with a grasp (mean, min-max) '
             '| Probed scenes |', rule + '|---|---|---:|---:|---:|']
    for r in rows:
        span = ('' if r['lattice_graspable'] is None else
                f" ({_pct(r['lattice_graspable_min'])}-{_pct(r['lattice_graspable_max'])})")
        lines.append((f'| {target_label(target_of(r))} ' if lead else '') +
                     f"| {r['scene'].capitalize()} | {r['tier']} | {_pct(r['fully_occluded_fraction'])} "
                     f"| {_pct(r['lattice_graspable'])}{span} | {r['probed_scenes']} |")
    return '\n'.join(lines) + '\n'


def plot_boxes(records: Sequence[dict], metric: str, path: Path) -> None:
    """Fig. 4.2-style horizontal box plots of ``metric`` ('steps' or 'distance_m') for rollouts that found a grasp.

    One panel per policy (each axis its own scale, as the seed's GridSearch panel), one box per scene x tier (x
    target, when there are several).
    """
    import matplotlib

    matplotlib.use('Agg')  # headless: no display on the bench machines
    import matplotlib.pyplot as plt

    policies = sorted({str(r['policy']) for r in records},
                      key=lambda p: POLICY_ORDER.index(p) if p in POLICY_ORDER else len(POLICY_ORDER))
    labels = sorted({(target_of(r), str(r['scene']), int(r['tier'])) for r in records},
                    key=config_rank)
    several = len({k[0] for k in labels}) > 1
    fig, axes = plt.subplots(1, max(1, len(policies)), figsize=(5.0 * max(1, len(policies)), 0.5 * len(labels) + 1.5),
                             squeeze=False, sharey=True)
    unit = 'Steps to a grasp' if metric == 'steps' else 'Distance travelled on V [m]'
    for ax, policy in zip(axes[0], policies):
        data = [[float(r[metric]) for r in records
                 if r['policy'] == policy and (target_of(r), r['scene'], int(r['tier'])) == st and r.get('grasp_found')]
                for st in labels]
        # matplotlib cannot draw an empty box; a NaN-only box keeps the row in place and draws nothing
        data = [d if d else [np.nan] for d in data]
        ticks = [(f'{target_label(g)} ' if several else '') + f'{s} T{t}' for g, s, t in labels]
        ax.boxplot(data, orientation='horizontal', tick_labels=ticks, showfliers=True)
        ax.set_title(POLICY_LABEL.get(policy, policy))
        ax.set_xlabel(unit)
        ax.set_xlim(left=0.0)
        ax.grid(axis='x', alpha=0.3)
    fig.suptitle(f'{unit} (rollouts that found a grasp)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
