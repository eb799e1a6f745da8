"""Table 4.1 computation (report_table.summarize / format_table) against an independent reference, and the
`avplug-bench rollouts` argument checks (no simulator needed)."""
from __future__ import annotations

import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.bench.report_table import difficulty, format_difficulty, format_table, plot_boxes, summarize

from bench_scripts import load_script

BENCH = [sys.executable, '-m', 'sim_bridge.bench.cli']  # avplug-bench of the venv running the tests


def reference_rows(records: list[dict]) -> dict:
    """Median / IQR with the standard library (inclusive quartiles = numpy's linear interpolation)."""
    out = {}
    for key in sorted({(r['scene'], r['tier'], r['policy']) for r in records}):
        group = [r for r in records if (r['scene'], r['tier'], r['policy']) == key]
        ok = [r for r in group if r['grasp_found']]  # steps and distance: rollouts that found a grasp

        def med_iqr(values):
            if not values:
                return None, None
            if len(values) == 1:
                return float(values[0]), 0.0
            q1, _, q3 = statistics.quantiles(values, n=4, method='inclusive')
            return statistics.median(values), q3 - q1

        plan = [t for r in group for t in r['plan_ms']]
        out[key] = {
            'steps': med_iqr([r['steps'] for r in ok]),
            'distance': med_iqr([r['distance_m'] for r in ok]),
            'success_rate': sum(bool(r['success']) for r in group) / len(group),
            'found_rate': len(ok) / len(group),
            'plan': statistics.median(plan) if plan else None,
        }
    return out


def assert_rows_match_reference(rows: list[dict], records: list[dict]) -> None:
    ref = reference_rows(records)
    assert {(r['scene'], r['tier'], r['policy']) for r in rows} == set(ref)
    for row in rows:
        exp = ref[(row['scene'], row['tier'], row['policy'])]
        for got, want in ((row['steps_median'], exp['steps'][0]), (row['steps_iqr'], exp['steps'][1]),
                          (row['distance_median_m'], exp['distance'][0]), (row['distance_iqr_m'], exp['distance'][1]),
                          (row['plan_ms_median'], exp['plan'])):
            if want is None:
                assert got is None
            else:
                assert got == pytest.approx(want, rel=1e-12, abs=1e-12)
        assert row['success_rate'] == pytest.approx(exp['success_rate'])
        assert row['found_rate'] == pytest.approx(exp['found_rate'])


def _synthetic_records(rng: np.random.Generator) -> list[dict]:
    recs = []
    for scene in ('tabletop', 'counter'):
        for tier in (1, 2, 3):
            n = int(rng.integers(3, 12))
            for policy in ('avplug', 'gridsearch', 'random', 'nbv'):
                for i in range(n):  # the same indices for every policy: paired
                    found = bool(rng.random() < 0.8)
                    extracted = found and bool(rng.random() < 0.9)
                    recs.append({'scene': scene, 'tier': tier, 'policy': policy, 'seed': i, 'index': i,
                                 'grasp_found': found, 'success': extracted,
                                 'steps': int(rng.integers(0, 40)), 'distance_m': float(rng.uniform(0, 3)),
                                 'plan_ms': list(rng.uniform(1, 80, int(rng.integers(0, 5)))),
                                 'failure': (None if extracted else 'extraction failed: disturbed: x' if found
                                             else 'no view left: planner status exhausted'),
                                 'objects_disturbed': int(rng.integers(0, 2)) if found else None,
                                 'initially_visible': bool(rng.random() < 0.5),
                                 'recoveries': int(rng.integers(0, 2))})
    return recs


def test_bench_summarize_matches_reference_on_synthetic_records():
    recs = _synthetic_records(np.random.default_rng(7))
    rows = summarize(recs)
    assert_rows_match_reference(rows, recs)
    # the seed's order: tabletop before counter, tiers ascending, GridSearch first, AVPLUG last
    order = [(r['scene'], r['tier'], r['policy']) for r in rows]
    assert order[:4] == [('tabletop', 1, p) for p in ('gridsearch', 'random', 'nbv', 'avplug')]
    assert order[-1] == ('counter', 3, 'avplug')


def test_bench_p_values_match_a_reference_computation_on_results_json():
    """The table's paired Wilcoxon p-values, recomputed from the records as results.json stores them."""
    import json

    from scipy.stats import wilcoxon

    recs = json.loads(json.dumps(_synthetic_records(np.random.default_rng(11))))  # what results.json holds
    max_steps = 212
    rows = summarize(recs, max_steps)
    checked = 0
    for row in rows:
        if row['policy'] == 'avplug':
            assert row['p_vs_avplug'] is None
            continue

        def steps_of(policy):
            return {r['index']: (r['steps'] if r['grasp_found'] else max_steps + 1) for r in recs
                    if (r['scene'], r['tier'], r['policy']) == (row['scene'], row['tier'], policy)}
        a, b = steps_of('avplug'), steps_of(row['policy'])
        idx = sorted(set(a) & set(b))
        x, y = np.array([a[i] for i in idx], float), np.array([b[i] for i in idx], float)
        want = 1.0 if np.all(x == y) else wilcoxon(x, y, alternative='less').pvalue
        assert row['p_vs_avplug'] == pytest.approx(want, rel=1e-12)
        checked += 1
    assert checked == 18
    # a policy that always needs more steps than AVPLUG loses clearly
    clear = [{'scene': 'tabletop', 'tier': 1, 'policy': p, 'index': i, 'grasp_found': True, 'success': True,
              'steps': (1 if p == 'avplug' else 5 + i), 'distance_m': 0.0, 'plan_ms': [], 'failure': None}
             for p in ('avplug', 'random') for i in range(30)]
    assert summarize(clear)[0]['p_vs_avplug'] < 1e-6


def test_bench_difficulty_counts_occluded_starts_and_lattice_probes():
    recs = _synthetic_records(np.random.default_rng(2))
    probes = [{'scene': 'tabletop', 'tier': 1, 'graspable_fraction': f} for f in (0.2, 0.4)]
    rows = difficulty(recs, probes)
    t1 = next(r for r in rows if (r['scene'], r['tier']) == ('tabletop', 1))
    starts = {r['index']: r['initially_visible'] for r in recs if (r['scene'], r['tier']) == ('tabletop', 1)}
    assert t1['fully_occluded_fraction'] == pytest.approx(sum(not v for v in starts.values()) / len(starts))
    assert t1['lattice_graspable'] == pytest.approx(0.3) and t1['probed_scenes'] == 2
    assert t1['lattice_graspable_min'] == pytest.approx(0.2) and t1['lattice_graspable_max'] == pytest.approx(0.4)
    text = format_difficulty(rows)
    assert '| Tabletop | 1 |' in text and '30 % (20 %-40 %)' in text


def test_bench_summarize_known_values_and_no_success_group():
    recs = [{'scene': 'tabletop', 'tier': 1, 'policy': 'avplug', 'seed': i, 'grasp_found': True,
             'success': i != 0, 'steps': s, 'distance_m': d, 'plan_ms': [10.0, 30.0],
             'failure': 'extraction failed: disturbed: cfl_0' if i == 0 else None}
            for i, (s, d) in enumerate([(1, 0.5), (2, 1.0), (3, 2.0), (10, 4.0)])]
    recs.append({'scene': 'tabletop', 'tier': 1, 'policy': 'avplug', 'seed': 9, 'grasp_found': False, 'success': False,
                 'steps': 212, 'distance_m': 9.0, 'plan_ms': [50.0], 'failure': 'step limit 212 reached'})
    recs.append({'scene': 'counter', 'tier': 2, 'policy': 'gridsearch', 'seed': 0, 'grasp_found': False,
                 'success': False, 'steps': None, 'distance_m': None, 'plan_ms': [], 'failure': 'crash: RuntimeError: boom'})
    rows = summarize(recs)
    row = rows[0]
    # steps 1, 2, 3, 10 -> median 2.5, P25 1.75, P75 4.75; the rollout without a grasp (212 steps) is excluded
    assert row['steps_median'] == 2.5 and row['steps_iqr'] == pytest.approx(3.0)
    assert row['distance_median_m'] == 1.5 and row['distance_iqr_m'] == pytest.approx(1.625)
    assert row['found_rate'] == pytest.approx(0.8) and row['success_rate'] == pytest.approx(0.6)
    assert row['plan_ms_median'] == 30.0  # over all 9 plan calls, the failed rollout's included
    assert row['failures'] == {'step limit 212 reached': 1, 'extraction failed: disturbed: cfl_0': 1}
    crashed = rows[1]
    assert crashed['steps_median'] is None and crashed['plan_ms_median'] is None
    assert crashed['failures'] == {'crash: RuntimeError: boom': 1}
    table = format_table(rows)
    lines = table.strip().splitlines()
    assert len(lines) == 4
    cells = [c.strip() for c in lines[2].strip('|').split('|')]
    assert cells[:11] == ['Tabletop', '1', 'AVPLUG', '60 % (3/5)', '80 % (4/5)', '2.5', '3.0', '1.50', '1.62', '—',
                          '30.0']
    assert '—' in lines[3]


def test_bench_box_plots_are_written(tmp_path):
    recs = _synthetic_records(np.random.default_rng(3))
    for metric, name in (('steps', 'steps.png'), ('distance_m', 'distance.png')):
        plot_boxes(recs, metric, tmp_path / name)
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 5000


@pytest.mark.parametrize('argv, needle', [
    (['--scene', 'kitchen'], "invalid choice: 'kitchen'"),
    (['--tier', '4'], "invalid choice: '4'"),
    (['--rollouts', '0'], 'argument --rollouts: must be >= 1, got 0'),
    (['--jobs', '-1'], 'argument --jobs: must be >= 0, got -1'),
    (['--rollouts', 'many'], "invalid int value: 'many'"),
    (['--scene-file', '/nonexistent/scene.yaml'], 'is not a readable file'),
    (['--inject-failure', 'x:boom'], '--inject-failure must be'),
    (['--address', 'auto'], '--address needs --backend ray'),
    (['--oracle', 'magic'], "invalid choice: 'magic'"),
    (['--policy', 'teleport'], "invalid choice: 'teleport'"),
    (['--probe-scenes', '-1'], 'argument --probe-scenes: must be >= 0, got -1'),
])
def test_bench_rollouts_bad_arguments_exit_with_one_line(argv, needle, tmp_path):
    proc = subprocess.run([*BENCH, 'rollouts', *argv, '--out', str(tmp_path / 'o')],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert not (tmp_path / 'o' / 'results.json').exists()


def test_bench_gain_off_records_tabulate_beside_the_gain(tmp_path, capsys):
    """scripts/combine_gain_tables.py: the gain-off AVPLUG run becomes 'AVPLUG, gain off', after NBV and before
    AVPLUG, with its paired p-value against AVPLUG with the gain."""
    import json

    recs = [r for r in _synthetic_records(np.random.default_rng(3)) if r['scene'] == 'tabletop' and r['tier'] == 1]
    off = [{**r, 'steps': r['steps'] + 5} for r in recs if r['policy'] == 'avplug']
    for name, rows in (('on', recs), ('off', off)):
        (tmp_path / name).mkdir()
        (tmp_path / name / 'results.json').write_text(json.dumps({'rollouts': rows}))
    combine = load_script('combine_gain_tables')
    assert combine.main(['--gain-on', str(tmp_path / 'on'), '--gain-off', str(tmp_path / 'off'),
                         '--out', str(tmp_path / 't.md')]) == 0
    lines = [ln for ln in (tmp_path / 't.md').read_text().splitlines() if ln.startswith('| Tabletop | 1 |')]
    policies = [ln.split('|')[3].strip() for ln in lines]
    assert policies == ['GridSearch', 'Random', 'NBV', 'AVPLUG, gain off', 'AVPLUG']
    rows = {r['policy']: r for r in summarize(recs + [{**r, 'policy': 'avplug_no_gain'} for r in off])}
    assert rows['avplug_no_gain']['p_vs_avplug'] is not None and rows['avplug']['p_vs_avplug'] is None
    assert combine.main(['--gain-on', str(tmp_path / 'on'), '--gain-off', str(tmp_path / 'off'), '--compact']) == 0
    compact = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith('| A19 bulb | Tabletop | 1 |')]
    on, off = rows['avplug'], rows['avplug_no_gain']
    assert len(compact) == 1 and f"| {on['steps_median']:.1f} / {off['steps_median']:.1f} (" in compact[0]
    assert compact[0].endswith('| 1.000 |')  # the same travel in every pair: no sign that the gain travels more
    # a gain-off run that travels 1 m less in every scene: the gain travels more, with a small p
    gain_on = [r for r in recs if r['policy'] == 'avplug']
    nearer = [{**r, 'policy': 'avplug_no_gain', 'distance_m': r['distance_m'] - 1.0} for r in gain_on]
    combined = gain_on + nearer
    p_more = combine.travel_more_p(combined)[('a19_bulb', 'tabletop', 1)]
    assert p_more is not None and p_more < 0.01
    assert combine.main(['--gain-on', str(tmp_path / 'missing'), '--gain-off', str(tmp_path / 'off')]) == 2
    # the gain-on side from several runs (AVPLUG in one, each baseline in its own): the same table
    for policy in ('avplug', 'gridsearch', 'random', 'nbv'):
        (tmp_path / policy).mkdir()
        (tmp_path / policy / 'results.json').write_text(json.dumps(
            {'rollouts': [r for r in recs if r['policy'] == policy]}))
    capsys.readouterr()
    split = [str(tmp_path / p) for p in ('avplug', 'gridsearch', 'random', 'nbv')]
    assert combine.main(['--gain-on', *split, '--gain-off', str(tmp_path / 'off'), '--out', str(tmp_path / 's.md')]) == 0
    assert (tmp_path / 's.md').read_text() == (tmp_path / 't.md').read_text()
    # a policy held by two of the runs would be counted twice: refused with one line naming both runs
    assert combine.main(['--gain-on', *split, str(tmp_path / 'on'), '--gain-off', str(tmp_path / 'off')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(tmp_path / 'on') in err[0] and 'tier 1' in err[0], err
    # no gain-off run: its columns stay empty
    assert combine.main(['--gain-on', *split, '--compact']) == 0
    (row,) = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith('| A19 bulb | Tabletop | 1 |')]
    assert f"| {on['steps_median']:.1f} / — |" in row, row
    # a gain-on folder with an `avplug-bench solvable` table: the compact table gains "extracted of solvable"
    from sim_bridge.bench.solvable import tabulate

    misses = [r for r in recs if r['policy'] == 'avplug' and not r['success']]
    probes = [{**r, 'solvable': i % 2 == 1} for i, r in enumerate(misses)]  # every other miss unsolvable
    (solv_row,) = tabulate(recs, probes, 'avplug')
    (tmp_path / 'avplug' / 'solvable.json').write_text(json.dumps({'configs': [solv_row],
                                                                   'summary': {'policy': 'avplug'}}))
    assert combine.main(['--gain-on', *split, '--gain-off', str(tmp_path / 'off'), '--compact']) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith('| extracted of solvable: gain |')
    assert solv_row['unsolvable'] > 0
    solvable_rollouts = solv_row['rollouts'] - solv_row['unsolvable']
    (row,) = [ln for ln in lines if ln.startswith('| A19 bulb | Tabletop | 1 |')]
    assert row.endswith(f"({solv_row['extracted']}/{solvable_rollouts}) |"), row
    # an any-aim search beside it (`avplug-bench solvable --aims any`) tries more views: its table is used instead
    (any_row,) = tabulate(recs, [{**p, 'solvable': True} for p in probes], 'avplug')
    (tmp_path / 'avplug' / 'solvable_any_aim.json').write_text(json.dumps({'configs': [any_row],
                                                                           'summary': {'policy': 'avplug'}}))
    assert combine.main(['--gain-on', *split, '--gain-off', str(tmp_path / 'off'), '--compact']) == 0
    (row,) = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith('| A19 bulb | Tabletop | 1 |')]
    assert row.endswith(f"({any_row['extracted']}/{any_row['rollouts']}) |"), row


def test_gridsearch_vs_difficulty_script_ranks_harder_scenes_against_more_steps(tmp_path, capsys):
    """scripts/gridsearch_vs_difficulty.py: per configuration the probes' mean lattice fraction, GridSearch's median
    over found grasps and over all rollouts (no grasp = H + 1), and Spearman's rho between them (a gzip run, a plain
    run; a configuration without probes is listed but not correlated)."""
    import gzip
    import json

    script = load_script('gridsearch_vs_difficulty')
    records, probes = [], []
    # tier t: the lattice fraction falls and GridSearch's steps grow with t; one rollout of tier 3 finds nothing
    for tier, fraction, steps in ((1, 0.6, [2, 3, 4]), (2, 0.3, [10, 12, 14]), (3, 0.1, [40, 50, None])):
        probes.append({'scene': 'tabletop', 'tier': tier, 'graspable_fraction': fraction})
        for i, s in enumerate(steps):
            records.append({'scene': 'tabletop', 'tier': tier, 'policy': 'gridsearch', 'index': i,
                            'grasp_found': s is not None, 'steps': s if s is not None else 212,
                            'initially_visible': False})
    records.append({'scene': 'counter', 'tier': 1, 'policy': 'gridsearch', 'index': 0, 'grasp_found': True,
                    'steps': 7, 'initially_visible': True})  # no probe: in the table, not in rho
    (tmp_path / 'a').mkdir()
    (tmp_path / 'b').mkdir()
    with gzip.open(tmp_path / 'a' / 'results.json.gz', 'wt') as fh:
        json.dump({'rollouts': records[:6], 'probes': probes[:2]}, fh)
    (tmp_path / 'b' / 'results.json').write_text(json.dumps({'rollouts': records[6:], 'probes': probes[2:]}))
    table = {(r['scene'], r['tier']): r for r in script.rows(records, probes, 212)}
    assert table[('tabletop', 3)]['found_median'] == 45.0 and table[('tabletop', 3)]['all_median'] == 50.0
    assert table[('tabletop', 1)]['all_median'] == 3.0 and table[('counter', 1)]['lattice_graspable'] is None
    assert script.main([str(tmp_path / 'a'), str(tmp_path / 'b'), '--out', str(tmp_path / 't.md')]) == 0
    out = capsys.readouterr().out
    assert 'rho = -1.00' in out and 'n = 3' in out and '| Tabletop | 3 | 10 % | 3 | 45.0 | 50.0 |' in out
    assert (tmp_path / 't.md').read_text() == out
    assert script.main([str(tmp_path / 'missing')]) == 2
    assert 'no results.json' in capsys.readouterr().err


def test_gridsearch_lattice_bands_script_counts_the_starts_whose_raster_reaches_a_grasp():
    """scripts/gridsearch_lattice_bands.py: with only the zenith view graspable, GridSearch reaches it within H views
    from the starts whose raster climbs to the top row in time (the rows near the top), never from the lowest rows;
    with H covering the whole lattice, from every start."""
    from avplug_nodes.core.grid_search import GridSearchPlanner
    from avplug_nodes.core.sphere import SCENE_SPHERES

    script = load_script('gridsearch_lattice_bands')
    grid = GridSearchPlanner(SCENE_SPHERES['tabletop'])
    theta = np.array([t for t, _ in grid.grid_angles_deg()])
    zenith_only = theta < 1e-9
    assert zenith_only.sum() == 1
    per_row = len(grid.rows[1])
    reached = script.starts_reaching(grid, zenith_only, 2 * per_row)
    # from anywhere in the second row the raster finishes that row (at most one row of views), then climbs to it
    assert reached[zenith_only] and reached[grid.rows[1]].all()
    assert not reached[grid.rows[-1]].any()  # 17 rows below the top: more than 2 rows of views away
    assert script.starts_reaching(grid, zenith_only, len(theta)).all()
    assert not script.starts_reaching(grid, np.zeros(len(theta), dtype=bool), len(theta)).any()


def test_compare_runs_script_pairs_two_runs_rollout_by_rollout(tmp_path, capsys):
    """scripts/compare_runs.py: a variant two steps faster in every found pair, with one more extraction, gives a
    small 'B fewer' p, a 'B more' p of 1, and the extraction counts; runs on other scenes (seeds) are refused."""
    import json

    from scipy.stats import wilcoxon

    base = [r for r in _synthetic_records(np.random.default_rng(5)) if r['policy'] == 'avplug']
    variant = [{**r, 'steps': max(0, r['steps'] - 2)} for r in base]
    miss = next(i for i, r in enumerate(base) if not r['success'] and (r['scene'], r['tier']) == ('tabletop', 1))
    variant[miss] = {**variant[miss], 'success': True, 'grasp_found': True}
    for name, rows in (('a', base), ('b', variant)):
        (tmp_path / name).mkdir()
        (tmp_path / name / 'results.json').write_text(json.dumps({'rollouts': rows}))
    script = load_script('compare_runs')
    (row,) = [r for r in script.compare(base, variant, 'avplug', 212) if (r['scene'], r['tier']) == ('tabletop', 1)]
    ours = [r for r in base if (r['scene'], r['tier']) == ('tabletop', 1)]
    assert row['pairs'] == len(ours)
    extracted = sum(r['success'] for r in ours)
    assert (row['extracted_a'], row['extracted_b']) == (extracted, extracted + 1)
    assert (row['only_a'], row['only_b']) == (0, 1)
    steps_a = [r['steps'] if r['grasp_found'] else 213 for r in ours]
    steps_b = [r['steps'] if r['grasp_found'] else 213
               for r in [v for v in variant if (v['scene'], v['tier']) == ('tabletop', 1)]]
    assert row['p_b_fewer'] == pytest.approx(wilcoxon(steps_b, steps_a, alternative='less').pvalue)
    assert row['p_b_more'] > 0.5
    assert script.main([str(tmp_path / 'a'), str(tmp_path / 'b'), '--label-b', 'off-axis',
                        '--out', str(tmp_path / 't.md')]) == 0
    out = capsys.readouterr().out
    assert '| steps: A / off-axis |' in out and (tmp_path / 't.md').read_text() == out
    # pooled over the configurations: every found pair with steps to lose is fewer, none more
    (pool,) = script.pooled(base, variant, 'avplug', 212)
    all_b = [r if i != miss else variant[miss] for i, r in enumerate(variant)]
    fewer = sum((b['steps'] if b['grasp_found'] else 213) < (a['steps'] if a['grasp_found'] else 213)
                for a, b in zip(base, all_b))
    assert (pool['pairs'], pool['b_fewer'], pool['b_more']) == (len(base), fewer, 0) and fewer > 10
    assert (pool['extracted_a'], pool['extracted_b']) == (sum(r['success'] for r in base),
                                                          sum(r['success'] for r in base) + 1)
    both = [(a, b) for a, b in zip(base, variant) if a['success'] and b['success']]
    assert pool['mean_steps_a'] - pool['mean_steps_b'] == pytest.approx(
        np.mean([a['steps'] - b['steps'] for a, b in both]))
    assert pool['p_b_fewer'] < 0.01 and 'all configurations' in out
    other = [{**r, 'seed': r['seed'] + 1} for r in base]
    (tmp_path / 'c').mkdir()
    (tmp_path / 'c' / 'results.json').write_text(json.dumps({'rollouts': other}))
    with pytest.raises(SystemExit) as exc:
        script.main([str(tmp_path / 'a'), str(tmp_path / 'c')])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and 'not on the same scenes' in err[0]
