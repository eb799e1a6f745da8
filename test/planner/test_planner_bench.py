"""`avplug-bench plan` runs end to end and ends with its JSON line; bad arguments exit non-zero with a reason."""
from __future__ import annotations

import json

from sim_bridge.bench import cli


def test_planner_bench_synthetic_last_line_is_the_json_summary(capsys):
    rc = cli.main(['plan', '--synthetic', '--seeds', '1', '--repeats', '1'])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 0
    summary = json.loads(out[-1])
    assert summary['resolution_m'] == 0.01 and summary['source'] == 'synthetic'
    assert summary['plan_ms_median'] > 0 and summary['plans'] == 4  # 2 maps x (observed, hidden) x 1 repeat
    assert set(summary['stages_ms']) == {'slice', 'candidates', 'outward_rays', 'gain', 'target_views',
                                         'graspability', 'rank', 'total'}
    assert summary['target'] == 'a19_bulb'
    assert any(line.startswith('per-stage medians') for line in out)
    assert summary['first_plan_ms_median'] > 0 and 'baseline_plan_ms_median' not in summary


def test_planner_bench_planner_param_times_the_defaults_beside_it(capsys):
    rc = cli.main(['plan', '--synthetic', '--seeds', '1', '--repeats', '2', '--planner-param',
                   'graspability_gain=true'])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and summary['planner_params'] == {'graspability_gain': True}
    assert summary['baseline_plan_ms_median'] > 0 and summary['baseline_first_plan_ms_median'] > 0


def test_planner_bench_rejects_bad_arguments(capsys):
    assert cli.main(['plan', '--repeats', '0']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '--repeats' in err[0]
    assert cli.main(['plan', '--planner-param', 'bogus=1']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'bogus' in err[0]
    assert cli.main(['plan', '--synthetic', '--target', 'mug']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '--target' in err[0]
