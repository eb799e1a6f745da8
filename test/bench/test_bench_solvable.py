"""`avplug-bench solvable` (sim_bridge/bench/solvable.py): a run's misses probed on the GridSearch lattice."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.bench import solvable
from sim_bridge.bench.rollouts import aim_through, probe_lattice, rollout_seed

from bench_scripts import load_script


def _record(index: int, success: bool, policy: str = 'avplug', tier: int = 1, scene: str = 'tabletop') -> dict:
    return {'scene': scene, 'tier': tier, 'target': 'mug', 'policy': policy, 'index': index,
            'seed': rollout_seed(0, scene, tier, index), 'success': success, 'grasp_found': success,
            'failure': None if success else 'step limit'}


def test_tabulate_removes_only_unsolvable_misses_from_the_denominator():
    records = [_record(i, i not in (1, 2, 3)) for i in range(10)] + [_record(0, False, policy='gridsearch')]
    probes = [{'scene': 'tabletop', 'tier': 1, 'target': 'mug', 'index': 1, 'solvable': False},
              {'scene': 'tabletop', 'tier': 1, 'target': 'mug', 'index': 2, 'solvable': True},
              {'scene': 'tabletop', 'tier': 1, 'target': 'mug', 'index': 3, 'failure': 'scene did not settle'}]
    (row,) = solvable.tabulate(records, probes, 'avplug')
    assert (row['rollouts'], row['extracted'], row['misses'], row['probed'], row['unsolvable']) == (10, 7, 3, 2, 1)
    assert row['unsolvable_indices'] == [1]
    assert row['not_probed'] == [{'index': 3, 'reason': 'scene did not settle'}]
    assert row['extracted_of_solvable'] == pytest.approx(7 / 9)  # a miss the probe could not judge stays counted
    table = solvable.format_solvable([row])
    assert '| Mug | Tabletop | 1 | 70 % (7/10) | 3 | 2 | 1 (#1) | 90 % (9/10) | 78 % (7/9) |' in table


def test_miss_probes_take_only_the_policys_misses_with_the_runs_settings():
    records = [_record(0, True), _record(1, False), _record(2, False, policy='nbv')]
    summary = {'oracle': 'planarity', 'sensing': 'realistic', 'detector': 'hsv', 'grasp_params': {'check_map': False}}
    (probe,) = solvable.miss_probes(records, summary, 'avplug', stride=3)
    assert probe['index'] == 1 and probe['seed'] == records[1]['seed'] and probe['stop_at_first']
    assert (probe['oracle'], probe['sensing'], probe['detector'], probe['stride']) == ('planarity', 'realistic',
                                                                                       'hsv', 3)
    assert probe['grasp_params'] == {'check_map': False} and probe['arm'] == 'floating' and probe['draws'] == 1
    (probe,) = solvable.miss_probes(records, summary, 'avplug', stride=3, draws=3)
    assert probe['draws'] == 3


def test_a_probe_with_draws_judges_each_pose_on_that_many_fresh_frames(monkeypatch):
    """``draws``: each pose the camera can take is judged on that many frames, the same pose with fresh noise."""
    import contextlib

    from sim_bridge.bench import rollouts

    real, frames = rollouts.judged_world, []

    @contextlib.contextmanager
    def never_graspable(probe):
        with real(probe) as (world, _judge):
            yield world, lambda frame: frames.append(frame) or False

    monkeypatch.setattr(rollouts, 'judged_world', never_graspable)
    out = probe_lattice({'probe': 'lattice', 'stop_at_first': True, 'stride': 90, 'draws': 2, 'scene': 'tabletop',
                         'tier': 1, 'target': 'mug', 'seed': rollout_seed(0, 'tabletop', 1, 0), 'index': 0,
                         'oracle': 'planarity', 'sensing': 'realistic', 'detector': 'hsv'})
    judged_poses = 2 * out['views'] - out['poses_refused']
    assert out['solvable'] is False and judged_poses > 0 and len(frames) == 2 * judged_poses
    first, second = frames[0], frames[1]
    assert np.array_equal(first.T_world_camera, second.T_world_camera)
    assert not np.array_equal(first.depth_m, second.depth_m, equal_nan=True)


def test_an_early_stopping_probe_agrees_with_the_full_probe():
    """Stopping at the first graspable view stops right there, and finds a view only where the full probe finds one
    (it may find none where the only graspable views are out of the camera's reach)."""
    base = {'probe': 'lattice', 'scene': 'tabletop', 'tier': 1, 'target': 'mug',
            'seed': rollout_seed(0, 'tabletop', 1, 0), 'index': 0, 'oracle': 'dexnet3', 'sensing': 'ideal', 'detector': 'ground_truth', 'stride': 40}
    full = probe_lattice(base)
    early = probe_lattice({**base, 'stop_at_first': True})
    assert full['views'] == early['views'] > 0
    assert full['graspable'] > 0 and early['solvable']  # this scene: the mug in view from some lattice views
    assert early['views_probed'] == early['first_graspable_view'] + 1 <= early['views']
    assert 0 <= early['poses_refused'] < 2 * early['views_probed']


def _cli(*argv: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'sim_bridge.bench.cli', 'solvable', *argv], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def test_solvable_cli_probes_a_runs_misses_and_writes_its_table(tmp_path):
    run = tmp_path / 'run'
    run.mkdir()
    records = [_record(0, True), _record(1, False)]
    (run / 'results.json').write_text(json.dumps({'rollouts': records, 'summary': {'oracle': 'dexnet3'}}))
    proc = _cli(str(run), '--stride', '60', '--jobs', '0', cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads((run / 'solvable.json').read_text())
    (probe,) = out['probes']
    assert probe['index'] == 1 and isinstance(probe['solvable'], bool)
    (row,) = out['configs']
    assert row['probed'] == 1 and row['unsolvable'] == (0 if probe['solvable'] else 1)
    assert '| Mug | Tabletop | 1 | 50 % (1/2) | 1 | 1 |' in (run / 'solvable.md').read_text()
    assert json.loads(proc.stdout.strip().splitlines()[-1])['misses'] == 1


@pytest.mark.parametrize('argv, needle', [
    (['{run}', '--stride', '0'], 'argument --stride: must be >= 1, got 0'),
    (['{missing}'], 'no results.json'),
    (['{run}', '--policy', 'nbv'], 'holds no nbv rollouts'),
    (['{file_run}'], 'scene-file run'),
    (['{run}', '--draws', '0'], 'argument --draws: must be >= 1, got 0'),
    (['{run}', '--draws', '2'], "needs a lattice probe of a realistic-sensing run"),
])
def test_solvable_cli_bad_arguments_exit_2_with_one_line(tmp_path, argv, needle):
    run, file_run = tmp_path / 'run', tmp_path / 'file_run'
    for d, extra in ((run, {}), (file_run, {'scene_file': 'my.yaml'})):
        d.mkdir()
        (d / 'results.json').write_text(json.dumps({'rollouts': [_record(0, False)], 'summary': extra}))
    argv = [a.format(run=run, missing=tmp_path / 'missing', file_run=file_run) for a in argv]
    proc = _cli(*argv, cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and needle in lines[0], proc.stderr
    assert not (run / 'solvable.json').exists()


def test_a_scene_no_lattice_view_solves_is_probed_to_the_end():
    """The mug on counter tier 3, rollout #4 (seed 0): it stands with no sealable face toward the slice of V under the
    cabinet (all 259 lattice views probed once, none graspable); every 10th view here, none graspable either."""
    early = probe_lattice({'probe': 'lattice', 'stop_at_first': True, 'stride': 10, 'scene': 'counter', 'tier': 3,
                           'target': 'mug', 'seed': rollout_seed(0, 'counter', 3, 4), 'index': 4, 'oracle': 'dexnet3',
                           'sensing': 'ideal', 'detector': 'ground_truth'})
    assert early['solvable'] is False and early['first_graspable_view'] is None
    assert early['views_probed'] == early['views'] == 26
    assert early['poses_refused'] == 0  # both aims taken from every position: each pose was judged


def test_aim_through_puts_the_point_on_the_optical_axis_with_the_look_at_on_the_worksurface():
    import numpy as np

    from avplug_nodes.core.sphere import SCENE_SPHERES

    sphere = SCENE_SPHERES['counter']
    camera = sphere.position(np.array([70.0]), np.array([30.0]))[0]
    point = np.array([0.08, -0.05, 0.05])
    c = aim_through(camera, point, sphere)
    assert c[2] == 0.0 and bool(sphere.on_worksurface(c))
    axis, to_point = c - camera, point - camera
    assert np.linalg.norm(np.cross(axis / np.linalg.norm(axis), to_point / np.linalg.norm(to_point))) < 1e-9
    # a camera level with the point (the line never meets the plane ahead): the point below it
    low = np.array([0.6, 0.0, 0.05])
    assert np.allclose(aim_through(low, point, sphere), [0.08, -0.05, 0.0])


def test_solvable_stopped_mid_probe_writes_what_it_probed_and_exits_0(tmp_path):
    """SIGTERM while a worker probes (it has a child process: the pool is running): exit 0, solvable.json and .md
    written, marked interrupted, the unfinished probe left out."""
    import os
    import signal
    import time

    from ros_helpers import console_script, default_signals

    run = tmp_path / 'run'
    run.mkdir()
    records = [_record(4, False, tier=3, scene='counter'), _record(14, False, tier=3, scene='counter')]
    (run / 'results.json').write_text(json.dumps({'rollouts': records, 'summary': {'oracle': 'dexnet3'}}))
    proc = subprocess.Popen([console_script('avplug-bench'), 'solvable', str(run), '--jobs', '1'], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_signals)
    children = Path(f'/proc/{proc.pid}/task/{proc.pid}/children')
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and proc.poll() is None and not children.read_text().split():
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-4000:]
    out = json.loads((run / 'solvable.json').read_text())
    assert out['summary']['interrupted'] == 'SIGTERM' and out['summary']['misses'] == 2
    assert len(out['probes']) < 2 and all(p.get('solvable') is not None for p in out['probes'])
    assert 'Interrupted by SIGTERM.' in (run / 'solvable.md').read_text()
    assert not list(run.glob('.*.tmp'))


def test_target_rest_poses_script_lists_unsolvable_scenes_beside_solvable_ones(tmp_path, capsys):
    """scripts/target_rest_poses.py: one line per unsolvable scene of solvable.json and per contrast scene of the same
    configuration, each the scene the benchmark built (the target's settled pose), and a summary that counts them;
    a configuration without an unsolvable scene is left out; the cabinet test follows the counter's workcell."""
    script = load_script('target_rest_poses')
    assert script.under_cabinet(np.array([-0.15, 0.1, 0.04]), 'counter')  # the cabinet spans x <= 0.1 m
    assert not script.under_cabinet(np.array([0.15, 0.1, 0.04]), 'counter')
    assert not script.under_cabinet(np.array([-0.15, 0.1, 0.04]), 'tabletop')
    configs = [{'target': 'mug', 'scene': 'counter', 'tier': 1, 'rollouts': 3, 'unsolvable_indices': [1]},
               {'target': 'mug', 'scene': 'tabletop', 'tier': 1, 'rollouts': 3, 'unsolvable_indices': []}]
    (tmp_path / 'solvable.json').write_text(json.dumps({'probes': [], 'configs': configs}))
    (tmp_path / 'results.json').write_text(json.dumps({'rollouts': [], 'summary': {'seed': 0}}))
    assert script.main([str(tmp_path), '--contrast', '1']) == 0
    lines = [json.loads(ln) for ln in capsys.readouterr().out.strip().splitlines()]
    rows, summary = lines[:-1], lines[-1]
    assert [(r['scene'], r['index'], r['unsolvable']) for r in rows] == [('counter', 1, True), ('counter', 0, False)]
    from sim_bridge.world import SceneConfig, SimWorld

    world = SimWorld(SceneConfig('counter', 1, rollout_seed(0, 'counter', 1, 1), target='mug'))
    try:
        T = world.scene.object_pose(world.scene.target)
    finally:
        world.close()
    assert rows[0]['position_m'] == np.round(T[:3, 3], 3).tolist()
    assert rows[0]['under_cabinet'] == script.under_cabinet(T[:3, 3], 'counter')
    assert summary['unsolvable']['scenes'] == 1 and summary['solvable_contrast']['scenes'] == 1
    assert summary['unsolvable']['under_cabinet'] == int(rows[0]['under_cabinet'])


def test_target_rest_poses_script_needs_a_solvable_json(tmp_path, capsys):
    script = load_script('target_rest_poses')
    with pytest.raises(SystemExit) as exc:
        script.main([str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'solvable.json does not exist' in err[0]


def test_unsolvable_reasons_names_the_blocker_kind():
    script = load_script('unsolvable_reasons')
    assert script.blocker('approach touches flashlight_1') == 'approach: flashlight'
    assert script.blocker('lift touches cabinet') == 'lift: cabinet'
    assert script.blocker('lift touches spiral_bulb_12') == 'lift: spiral_bulb'
    assert script.blocker('invalid grasp: zero approach') == 'invalid grasp: zero approach'


def test_unsolvable_reasons_funnel_agrees_with_the_oracle_at_each_pose():
    """At every probed pose the funnel's stage is the oracle's verdict: 'free' exactly where the oracle finds a grasp
    (every available grasp explained), 'target_hidden' where no contact is visible, and otherwise the first test
    that leaves no grasp; blocked grasps are counted once each."""
    from avplug_nodes.core.grid_search import GridSearchPlanner
    from sim_bridge.grasp_oracle import MAX_PATH_CHECKS, SimGraspOracle
    from sim_bridge.world import SceneConfig, SimWorld

    script = load_script('unsolvable_reasons')
    world = SimWorld(SceneConfig('counter', 1, rollout_seed(0, 'counter', 1, 0), target='mug'))
    try:
        oracle = SimGraspOracle(world, 'dexnet3')
        stages = set()
        for v in GridSearchPlanner(world.sphere).grid_views()[::13]:
            frame = world.render(v)
            plan = oracle.plan(frame)
            stage, blockers = script.pose_funnel(oracle, frame, MAX_PATH_CHECKS)
            stages.add(stage)
            assert (stage == 'free') == (plan.status == 'ok')
            assert (stage == 'target_hidden') == (plan.status == 'not_visible')
            if stage == 'all_blocked':
                assert sum(blockers.values()) == min(MAX_PATH_CHECKS, plan.rejections['collision'])
                assert all(k.split(': ')[0] in ('approach', 'lift') for k in blockers)
            else:
                assert not blockers
        assert 'free' in stages and len(stages) >= 3  # this scene: the mug graspable from some views, not all
    finally:
        world.close()


def test_unsolvable_reasons_script_explains_each_unsolvable_probe(tmp_path, capsys):
    """One line per probe solvable.json calls unsolvable (the others skipped), then the sums; the poses walked are the
    probe's (both aims of every stride-th position)."""
    script = load_script('unsolvable_reasons')
    probe = {'probe': 'lattice', 'stop_at_first': True, 'stride': 26, 'scene': 'counter', 'tier': 3, 'target': 'mug',
             'seed': rollout_seed(0, 'counter', 3, 4), 'index': 4, 'oracle': 'dexnet3', 'sensing': 'ideal',
             'detector': 'ground_truth', 'arm': 'floating', 'solvable': False}
    other = {**probe, 'index': 5, 'solvable': True}
    (tmp_path / 'solvable.json').write_text(json.dumps({'probes': [probe, other], 'configs': []}))
    assert script.main([str(tmp_path), '--checks', '2']) == 0
    lines = [json.loads(ln) for ln in capsys.readouterr().out.strip().splitlines()]
    (row,), summary = lines[:-1], lines[-1]
    assert (row['scene'], row['tier'], row['index']) == ('counter', 3, 4)
    assert row['poses'] + row['poses_refused'] == 2 * 10  # 259 positions, every 26th: 10, each with two aims
    assert sum(row['stages'].values()) == row['poses'] and row['stages']['free'] == 0
    assert summary['scenes'] == 1 and summary['stages'] == row['stages'] and summary['blockers'] == row['blockers']


@pytest.mark.parametrize('payload, needle', [(None, 'solvable.json does not exist'),
                                             ({'probes': [{'solvable': False, 'oracle': 'planarity'}]},
                                              'not judged by the dexnet3 oracle')])
def test_unsolvable_reasons_script_refuses_what_it_cannot_explain(tmp_path, capsys, payload, needle):
    script = load_script('unsolvable_reasons')
    if payload is not None:
        (tmp_path / 'solvable.json').write_text(json.dumps(payload))
    with pytest.raises(SystemExit) as exc:
        script.main([str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_oracle_wrench_sensitivity_script_varies_kappa_alone(capsys):
    """scripts/oracle_wrench_sensitivity.py: our kappa gives the oracle's own robust set; lowering kappa only removes
    grasps (the seal and the perturbation samples are the same), and the tangent-torque limit is pi r kappa."""
    from avplug_nodes.core.stable_poses import collision_com
    from sim_bridge.bench.rollouts import rollout_seed
    from sim_bridge.dexnet_oracle import OracleParams, current_quality, oracle_grasps
    from sim_bridge.world import SceneConfig, SimWorld

    script = load_script('oracle_wrench_sensitivity')
    ours = OracleParams().elastic_limit_n
    assert script.main(['--targets', 'mug', '--kappa', f'{ours!r},3,0.3']) == 0
    rows = [json.loads(ln) for ln in capsys.readouterr().out.strip().splitlines()]
    assert [r['kappa_n_per_rad'] for r in rows] == [ours, 3.0, 0.3]
    assert len({r['sealing_fraction'] for r in rows}) == 1
    robust = [r['robust_of_sealing'] for r in rows]
    assert robust == sorted(robust, reverse=True) and robust[0] > robust[-1]
    assert rows[1]['tangent_torque_limit_n_m'] == pytest.approx(np.pi * 0.0075 * 3.0)
    world = SimWorld(SceneConfig('tabletop', 1, rollout_seed(0, 'tabletop', 1, 0), target='mug'))
    try:
        t = world.scene.target
        grasps = oracle_grasps(t.mesh, t.mass_kg, collision_com(t.mesh))
        q, _, _ = current_quality(grasps, world.scene.object_pose(t))
    finally:
        world.close()
    assert robust[0] == pytest.approx(float(np.mean(q[grasps.seal_ok] >= 0.75)))


@pytest.mark.parametrize('argv, needle', [(['--kappa', '1,-2'], 'positive number'),
                                          (['--kappa', 'x'], 'comma-separated numbers'),
                                          (['--targets', 'teapot'], 'unknown target(s) teapot')])
def test_oracle_wrench_sensitivity_script_bad_arguments_exit_2_with_one_line(capsys, argv, needle):
    script = load_script('oracle_wrench_sensitivity')
    with pytest.raises(SystemExit) as exc:
        script.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


# --- the any-aim search (sim_bridge/bench/aim_search.py) ------------------------------------------------------------

def test_look_at_grid_spans_the_worksurface_with_its_centre_and_edges():
    from sim_bridge.bench.aim_search import look_at_grid

    grid = look_at_grid(0.2, 0.05)
    assert grid.shape == (81, 3) and np.all(grid[:, 2] == 0.0)
    assert any(np.allclose(p, 0.0) for p in grid)
    assert grid[:, 0].min() == -0.2 and grid[:, 1].max() == 0.2
    assert np.allclose(np.diff(np.unique(grid[:, 0])), 0.05)
    assert len(look_at_grid(0.2, 0.07)) == 49  # 0.4 m in 6 steps of 0.067 m: never wider than asked


def test_offering_views_need_the_axis_within_psi_and_the_contact_in_the_image_cone():
    from sim_bridge.bench.aim_search import offering_views

    contact, approach = np.array([0.0, 0.0, 0.05]), np.array([0.0, 1.0, 0.0])  # a vertical face, approached along +y
    positions = np.array([[0.0, -0.5, 0.05],   # axis along the approach, the contact on it
                          [0.0, -0.5, 0.05],   # axis 20 degrees off the approach
                          [0.3, -0.5, 0.05],   # axis along the approach, the contact 31 degrees off it
                          [0.1, -0.5, 0.05]])  # the same, 11 degrees off: off-centre in the image, still inside
    tilt = np.radians(20.0)
    axes = np.array([[0.0, 1.0, 0.0], [0.0, np.cos(tilt), -np.sin(tilt)], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    assert offering_views(positions, axes, contact, approach, 15.0, 25.0).tolist() == [0, 3]
    assert offering_views(positions, axes, contact, approach, 25.0, 35.0).tolist() == [0, 1, 2, 3]


def test_candidate_views_hold_the_lattice_probes_two_poses_at_every_position():
    from avplug_nodes.core.grid_search import GridSearchPlanner
    from avplug_nodes.core.sphere import SCENE_SPHERES
    from sim_bridge.bench.aim_search import AimSearchParams, candidate_views

    sphere = SCENE_SPHERES['counter']
    lattice = np.array([v.p for v in GridSearchPlanner(sphere).grid_views()])
    centre = np.array([-0.05, 0.1, 0.04])
    P, C = candidate_views(sphere, lattice, centre, AimSearchParams(num_positions=50))
    per_position = 81 + 1
    assert P.shape == C.shape == ((len(lattice) + 50) * per_position, 3)
    assert np.all(C[:, 2] == 0.0) and np.all(np.abs(C[:, :2]) <= 0.2 + 1e-12)
    i = 7  # a lattice position: its rows look at the worksurface centre and through the target, among others
    rows = slice(i * per_position, (i + 1) * per_position)
    assert np.allclose(P[rows], lattice[i])
    assert any(np.allclose(c, 0.0) for c in C[rows])
    assert np.allclose(C[rows][-1], aim_through(lattice[i], centre, sphere))
    assert np.all(sphere.contains(P[len(lattice) * per_position:]))


def test_the_any_aim_search_solves_a_scene_the_lattice_probe_calls_unsolvable():
    """The mug on counter tier 2, rollout #60 (seed 0): no lattice position solves it looking at the worksurface
    centre or through the mug (docs/bench_targets_100_seed0/mug_gain_on/solvable.json), but NBV extracted it from a
    view aimed elsewhere. The search finds a view whose frame the run's own judge accepts, aimed at neither."""
    from sim_bridge.bench.aim_search import probe_any_aim

    probe = {'probe': 'any_aim', 'stop_at_first': True, 'scene': 'counter', 'tier': 2, 'target': 'mug',
             'seed': rollout_seed(0, 'counter', 2, 60), 'index': 60, 'oracle': 'dexnet3', 'sensing': 'ideal',
             'detector': 'ground_truth'}
    out = probe_any_aim(probe)
    assert out['solvable'] is True, out
    assert 0 < out['grasps_path_free'] <= out['grasps_offered'] <= out['grasps'] and 1 <= out['renders'] <= 400
    view = out['first_graspable_view']
    assert not np.allclose(view['look_at'], 0.0)
    p, c = np.array(view['position']), np.array(view['look_at'])
    from sim_bridge.world import SceneConfig, SimWorld

    world = SimWorld(SceneConfig('counter', 2, probe['seed'], target='mug'))
    try:
        centre = world.target_centre_m()
    finally:
        world.close()
    axis, to_centre = (c - p) / np.linalg.norm(c - p), (centre - p) / np.linalg.norm(centre - p)
    assert np.degrees(np.arccos(np.clip(axis @ to_centre, -1.0, 1.0))) > 5.0  # not aimed through the mug


def test_solvable_cli_refuses_any_aims_on_a_planarity_run(tmp_path):
    run = tmp_path / 'run'
    run.mkdir()
    (run / 'results.json').write_text(json.dumps({'rollouts': [_record(0, False)], 'summary': {'oracle': 'planarity'}}))
    proc = _cli(str(run), '--aims', 'any', '--jobs', '0', cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and 'needs a run judged by the dexnet3 oracle' in lines[0]
    assert not list(run.glob('solvable*'))
