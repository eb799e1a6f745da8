"""`avplug-bench rollouts` end to end on the real simulator and cores (small, cheap configurations).

One module-scoped pair of runs (``--jobs 1`` and ``--jobs 2``, same seed) feeds the reproducibility, table and crash
tests; rollout index 2 of each run hard-exits its worker through the documented ``--inject-failure`` test hook.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sim_bridge.bench.report_table import summarize
from sim_bridge.inprocess import RolloutConfig, run_rollout_safe

from test_bench_table import assert_rows_match_reference

BENCH = [sys.executable, '-m', 'sim_bridge.bench.cli']  # avplug-bench of whichever venv runs the tests
TIMING_KEYS = {'plan_ms', 'plan_ms_median', 'setup_s', 'wall_s'}  # wall-clock: the only fields allowed to differ
# the difficulty probe only where a test reads it: the jobs=1 run, every 90th lattice view (7 of 630)
PROBE_STRIDE = 90
ARGS = ['--scene', 'tabletop', '--tier', '1', '--policy', 'avplug', '--rollouts', '3', '--seed', '11',
        '--max-steps', '4', '--inject-failure', '2:exit', '--probe-scenes', '0']


def _run_bench(out: Path, *extra: str) -> dict:
    proc = subprocess.run([*BENCH, 'rollouts', *ARGS, *extra, '--out', str(out)],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    data = json.loads((out / 'results.json').read_text())
    return {'stdout': proc.stdout, 'last': last, 'data': data, 'out': out}


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp('rollouts')
    return {1: _run_bench(base / 'jobs1', '--jobs', '1', '--probe-scenes', '1', '--probe-stride', str(PROBE_STRIDE)),
            2: _run_bench(base / 'jobs2', '--jobs', '2')}


def _strip_timing(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in TIMING_KEYS and k != 'traceback'}


def test_bench_rollouts_reproducible_across_jobs(runs):
    a, b = runs[1]['data']['rollouts'], runs[2]['data']['rollouts']
    assert len(a) == len(b) == 3
    assert [_strip_timing(r) for r in a] == [_strip_timing(r) for r in b]
    finished = [r for r in a if not str(r['failure'] or '').startswith('crash')]
    assert len(finished) == 2
    for r in finished:
        assert isinstance(r['steps'], int) and 0 <= r['steps'] <= 4
        assert r['distance_m'] >= 0.0 and r['initial_view'] is not None
        assert len(r['plan_ms']) >= r['steps']  # one plan per move at least (recovery re-plans add more)
        assert r['grasp_found'] == (r['failure'] is None or r['failure'].startswith('extraction failed'))
        assert r['success'] == (r['failure'] is None)
        assert (r['oracle'], r['sensing'], r['arm'], r['policy']) == ('dexnet3', 'ideal', 'floating', 'avplug')
    # each rollout of a configuration gets its own scene
    assert len({r['seed'] for r in a}) == 3


def test_bench_rollouts_table_equals_reference_on_results_json(runs):
    for run in runs.values():
        records = run['data']['rollouts']
        rows = summarize(records)
        assert_rows_match_reference(rows, records)
        assert run['data']['summary']['configs'] == json.loads(json.dumps(rows))
        table = (run['out'] / 'table.md').read_text()
        row = rows[0]
        line = next(ln for ln in table.splitlines() if ln.startswith('| Tabletop | 1 | AVPLUG'))
        cells = [c.strip() for c in line.strip('|').split('|')]
        fmt = (lambda v, d: '—' if v is None else f'{v:.{d}f}')
        assert cells[3] == f"{100.0 * row['success_rate']:.0f} % ({row['successes']}/{row['rollouts']})"
        assert cells[5:9] == [fmt(row['steps_median'], 1), fmt(row['steps_iqr'], 1),
                              fmt(row['distance_median_m'], 2), fmt(row['distance_iqr_m'], 2)]
        assert line in run['stdout']  # the table is printed too
        for png in ('steps.png', 'distance.png'):
            assert (run['out'] / png).read_bytes()[:4] == b'\x89PNG'
    # the difficulty table of the probed run: occluded starts, and the lattice probe of its one scene
    probed = (runs[1]['out'] / 'table.md').read_text()
    line = next(ln for ln in probed.splitlines() if ln.startswith('| Tabletop | 1 |') and 'AVPLUG' not in ln)
    assert line.rstrip().endswith('| 1 |') and '%' in line
    probe = runs[1]['data']['probes'][0]
    assert probe['stride'] == PROBE_STRIDE and probe['views'] == len(range(0, 630, PROBE_STRIDE))  # tabletop: 630 views


def test_bench_rollouts_dying_worker_is_recorded_not_lost(runs):
    for run in runs.values():
        crashed = run['data']['rollouts'][2]
        assert crashed['index'] == 2 and crashed['success'] is False
        assert crashed['failure'] == 'crash: worker process died (exit code 86)'
        assert run['last']['rollouts'] == 3


def test_bench_rollout_exception_is_recorded_with_type_and_message():
    rec = run_rollout_safe(RolloutConfig('tabletop', 1, 'gridsearch', seed=5, index=7, inject_failure='raise'))
    assert rec['success'] is False and rec['index'] == 7 and rec['seed'] == 5
    assert rec['failure'] == 'crash: InjectedFailure: injected failure in rollout 7 (test hook)'
    assert any('InjectedFailure' in line for line in rec['traceback'])
    bad = run_rollout_safe({'scene': 'tabletop', 'tier': 1, 'policy': 'avplug', 'seed': 1, 'bogus': 3})
    assert bad['failure'].startswith("crash: ValueError: unknown RolloutConfig fields: ['bogus']")


def test_bench_rollouts_ray_backend_matches_local(runs, tmp_path):
    """--backend ray on a local Ray instance (ray is in the test requirements): the same records as local jobs."""
    ray_run = _run_bench(tmp_path / 'ray', '--backend', 'ray')
    local = runs[1]['data']['rollouts']
    got = ray_run['data']['rollouts']
    assert [_strip_timing(r) for r in got[:2]] == [_strip_timing(r) for r in local[:2]]
    assert got[2]['success'] is False and got[2]['failure'].startswith('crash: ')  # the dead Ray worker


def test_bench_rollouts_ray_backend_without_ray_is_a_one_line_error(tmp_path):
    """Where ray is not installed (a stand-in package that fails to import shadows it), one line and exit 2."""
    shadow = tmp_path / 'no_ray'
    (shadow / 'ray').mkdir(parents=True)
    (shadow / 'ray' / '__init__.py').write_text("raise ImportError('ray is not installed here')\n")
    env = dict(os.environ, PYTHONPATH=f'{shadow}{os.pathsep}{os.environ.get("PYTHONPATH", "")}')
    proc = subprocess.run([*BENCH, 'rollouts', '--backend', 'ray', '--out', str(tmp_path / 'o')],
                          capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "needs the optional 'ray' package" in lines[0]
    assert not (tmp_path / 'o').exists()


def test_bench_a_policy_record_does_not_depend_on_the_others_in_its_scene_group():
    """``run_rollouts`` runs the policies of one scene from one checkpoint: AVPLUG's record after GridSearch ran in
    the same (restored) scene equals its record alone."""
    from sim_bridge.inprocess import run_rollouts

    def cfg(policy):
        return RolloutConfig('tabletop', 1, policy, seed=3, index=0, max_steps=6)

    grouped = run_rollouts([cfg('gridsearch'), cfg('avplug')])
    alone = run_rollouts([cfg('avplug')])
    assert grouped[1]['policy'] == 'avplug' and grouped[0]['policy'] == 'gridsearch'
    assert _strip_timing(grouped[1]) == _strip_timing(alone[0])


def test_bench_stopped_mid_rollout_writes_what_it_finished_and_exits_0(tmp_path):
    """Ctrl-C in the middle of a rollout (``--inject-failure 1:sigint``, in-process: the stop lands in the rollout's
    own code): the benchmark exits 0 and results.json / table.md hold the rollout it finished, marked interrupted."""
    from ros_helpers import console_script, default_signals

    out = tmp_path / 'stopped'
    proc = subprocess.run([console_script('avplug-bench'), 'rollouts', *ARGS[:-4], '--inject-failure', '1:sigint',
                           '--probe-scenes', '0', '--jobs', '0', '--out', str(out)],
                          capture_output=True, text=True, timeout=600, preexec_fn=default_signals)
    assert proc.returncode == 0, proc.stderr[-4000:]
    data = json.loads((out / 'results.json').read_text())
    assert data['summary']['interrupted'] == 'SIGINT'
    assert [r['index'] for r in data['rollouts']] == [0]
    assert not str(data['rollouts'][0]['failure'] or '').startswith('crash')
    assert 'Interrupted by SIGINT after 1 of 3 rollouts.' in (out / 'table.md').read_text()
    assert not list(out.glob('.*.tmp'))


def test_rerun_rollouts_script_reproduces_a_runs_records_and_compares_them(tmp_path, capsys):
    """scripts/rerun_rollouts.py: the rollouts whose failure starts with the prefix are re-run with the run's own
    settings (here H = 0: a step limit at once), the others compared field by field (timings aside); a deterministic
    rollout comes back the same, and the per-configuration line counts extraction before and after."""
    from bench_scripts import load_script
    from sim_bridge.bench.rollouts import rollout_seed

    script = load_script('rerun_rollouts')
    base = {'scene': 'tabletop', 'tier': 1, 'policy': 'gridsearch', 'target': 'a19_bulb'}
    records = [run_rollout_safe({**base, 'seed': rollout_seed(0, 'tabletop', 1, i), 'index': i, 'max_steps': 0})
               for i in range(2)]
    assert all(r['failure'].startswith('step limit 0') for r in records)
    records[1]['failure'] = 'no view left: edited'  # so that only record 0 matches the prefix below
    (tmp_path / 'results.json').write_text(json.dumps({'rollouts': records, 'summary': {'max_steps': 0}}))
    assert script.main([str(tmp_path), '--policy', 'gridsearch', '--failure-prefix', 'step limit',
                        '--check-unaffected', '1']) == 0
    lines = [json.loads(ln) for ln in capsys.readouterr().out.strip().splitlines()]
    rerun, unaffected, config, total = lines
    assert rerun['affected'] and rerun['before'] == rerun['after']
    assert not unaffected['affected'] and unaffected['differing_fields'] == ['failure']  # the edited field only
    assert (config['rollouts'], config['rerun'], config['extracted_before'], config['extracted_after']) == (2, 1, 0, 0)
    assert (total['rerun'], total['now_extracted'], total['unaffected_checked'], total['unaffected_unchanged']) == \
        (1, 0, 1, 0)
    assert script.rollout_config({**records[0], 'max_steps': 5}, {'max_steps': 0, 'sensing': 'ideal'})['max_steps'] \
        == 5  # the record's own value first, then the run's


def test_rerun_rollouts_script_needs_a_results_folder(tmp_path, capsys):
    from bench_scripts import load_script

    with pytest.raises(SystemExit) as exc:
        load_script('rerun_rollouts').main([str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'no results.json' in err[0]
