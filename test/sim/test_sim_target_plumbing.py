"""Known targets beyond the bulb, wired through (issue 14 item 1): ``SceneConfig(target=...)`` and the tiers, the
scene file's top-level ``target:`` key, the benchmark's ``--target`` and the ``target`` of every record and table
row, the robot side's packaged models (equal to the simulator's meshes), and the planner getting the scene's target
mesh in the bench (a user mesh too)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from avplug_nodes import target_models
from avplug_nodes.core.sphere import View
from avplug_nodes.core.target_footprints import compute_footprints
from sim_bridge import objects
from sim_bridge.bench import report_table, rollouts
from sim_bridge.grasp_oracle import SimGraspOracle
from sim_bridge.scene import TARGETS_PLACED_FIRST, SceneConfig, tier_requests
from sim_bridge.scene_file import SceneFileError, load_scene_file
from sim_bridge.seeding import STREAM_INITIAL_VIEW, derived_rng
from sim_bridge.world import SimWorld

BENCH = [sys.executable, '-m', 'sim_bridge.bench.cli']  # avplug-bench of the venv running the tests


# --- names and validation ---------------------------------------------------------------------------------------

def test_sim_target_lists_agree_on_both_sides():
    """The robot side (no sim_bridge import) and the benchmark list the simulator's target kinds, in its order."""
    assert target_models.PACKAGED_TARGETS == objects.TARGET_KINDS
    assert rollouts.TARGETS == objects.TARGET_KINDS and rollouts.DEFAULT_TARGET == objects.TARGET_OBJECT
    assert report_table.TARGET_ORDER == objects.TARGET_KINDS and set(report_table.TARGET_LABEL) == set(
        objects.TARGET_KINDS)
    assert target_models.DEFAULT_TARGET == objects.TARGET_OBJECT == SceneConfig().target


def test_sim_unknown_target_is_refused_naming_the_allowed_ones():
    allowed = 'a19_bulb, mug, cracker_box, mustard_bottle'
    for make in (lambda: SceneConfig(target='teapot'), lambda: tier_requests(1, 'teapot'),
                 lambda: target_models.model_path('teapot')):
        with pytest.raises(ValueError, match=f"target must be one of {allowed}, got 'teapot'"):
            make()
    # a distractor is no known target either
    with pytest.raises(ValueError, match='target must be one of'):
        SceneConfig(target='flashlight')


@pytest.mark.parametrize('target', objects.TARGET_KINDS)
def test_sim_tier_requests_place_the_configured_target(target):
    reqs = tier_requests(2, target)
    targets = [r for r in reqs if r.is_target]
    assert len(targets) == 1 and targets[0].kind == target and targets[0].name == 'target'
    assert targets[0].rest_mode() == 'stable'  # the drop model, the planner's footprint prior
    # the distractors are the tier's, in the same order whatever the target
    assert [r.name for r in reqs if not r.is_target] == [r.name for r in tier_requests(2) if not r.is_target]
    # the seed's bulb is placed last, as it always was; the larger targets first (largest-first placement)
    assert (reqs[0] if target in TARGETS_PLACED_FIRST else reqs[-1]) is targets[0]
    assert (target in TARGETS_PLACED_FIRST) == (target != 'a19_bulb')


# --- built scenes -----------------------------------------------------------------------------------------------

@pytest.mark.parametrize('scene', ('tabletop', 'counter'))
@pytest.mark.parametrize('target', objects.TARGET_KINDS)
def test_sim_each_target_builds_a_tier1_scene_at_rest_visible_and_graspable(target, scene):
    """Tier 1 with each target: the target is placed and settled, resting on the worksurface; the ground-truth mask
    shows it from views on V looking at it, and the Dex-Net 3.0 oracle finds a grasp from some of them; the bench's
    start view (rejection-sampled with that oracle) exists."""
    seed = rollouts.rollout_seed(0, scene, 1, 0)
    with SimWorld(SceneConfig(scene, 1, seed, target=target)) as w:
        assert w.scene.settled and w.scene.target.kind == target
        assert w.target_name not in w.scene.moving_objects()
        spec = objects.OBJECT_SPECS[target]
        assert w.scene.target.color_rgb == spec.color_rgb and w.scene.target.mass_kg == spec.mass_kg
        T = w.object_poses()[w.target_name]
        posed = w.target_mesh.vertices @ T[:3, :3].T + T[:3, 3]
        assert abs(posed[:, 2].min()) < 0.002  # resting on the worksurface (pybullet's 0.2 mm margin)
        c = np.array([*np.clip(T[:2, 3], -0.19, 0.19), 0.0])
        s = w.sphere
        views = [View.from_arrays(s.position(th, ph), tuple(c))
                 for th in np.linspace(s.theta_min_deg, s.theta_max_deg, 4)
                 for ph in np.linspace(s.phi_min_deg, s.phi_max_deg, 7)]
        views = [v for v in views if not w.check_view(v)]
        oracle = SimGraspOracle(w, 'dexnet3')
        frames = [w.render(v) for v in views]
        pixels = [int(f.target_mask_gt.sum()) for f in frames]
        assert sum(p > 500 for p in pixels) >= len(views) // 2, pixels
        assert any(oracle.is_graspable(f) for f in frames)
        start = w.sample_initial_view(oracle.is_graspable, derived_rng(seed, STREAM_INITIAL_VIEW))
        assert not oracle.is_graspable(w.render(start))


def test_sim_scene_with_a_new_target_is_reproducible():
    cfg = SceneConfig('counter', 3, 5, target='cracker_box')
    with SimWorld(cfg) as a, SimWorld(cfg) as b:
        pa, pb_ = a.object_poses(), b.object_poses()
        assert pa.keys() == pb_.keys() and all(np.array_equal(pa[k], pb_[k]) for k in pa)


# --- the robot side's packaged models ---------------------------------------------------------------------------

@pytest.mark.parametrize('target', objects.TARGET_KINDS)
def test_sim_packaged_target_model_equals_the_simulator_mesh(target):
    """avplug_nodes/models/<target>.stl (what the view planner node plans with) is the simulator's mesh within
    0.1 mm (STL holds float32 triangles), and gives the planner the same footprint prior."""
    loaded = target_models.load_target_model(target)
    mesh = objects.object_mesh(target)
    assert len(loaded.faces) == len(mesh.faces)
    np.testing.assert_allclose(np.asarray(loaded.triangles), np.asarray(mesh.triangles), atol=1e-4)
    assert loaded.volume == pytest.approx(mesh.volume, rel=1e-4)
    a, b = compute_footprints(loaded, 8), compute_footprints(mesh, 8)
    assert len(a) == len(b)
    np.testing.assert_allclose([f.weight for f in a], [f.weight for f in b], atol=1e-6)
    for f, g in zip(a, b):  # the same polygons (their first vertex may differ): vertex sets within 0.1 mm
        d = np.linalg.norm(f.polygon_xy_m[:, None, :] - g.polygon_xy_m[None, :, :], axis=-1)
        assert d.min(axis=0).max() < 1e-4 and d.min(axis=1).max() < 1e-4


def test_sim_packaged_target_models_are_what_the_export_script_writes():
    """``scripts/export_target_models.py --check``: every packaged model is byte for byte what the script writes."""
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.run([sys.executable, str(root / 'scripts' / 'export_target_models.py'), '--check'],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count('up to date') == len(objects.TARGET_KINDS)


# --- scene files --------------------------------------------------------------------------------------------------

def _scene_file(tmp_path, doc: dict) -> str:
    path = tmp_path / 'scene.yaml'
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def test_sim_scene_file_top_level_target(tmp_path):
    objs = [{'builtin': 'spray_bottle'}, {'builtin': 'flashlight', 'count': 2}]
    kind, reqs = load_scene_file(_scene_file(tmp_path, {'scene': 'counter', 'target': 'mustard_bottle',
                                                        'objects': objs}))
    assert kind == 'counter' and [r.kind for r in reqs if r.is_target] == ['mustard_bottle']
    assert reqs[0].is_target and reqs[0].name == 'target'  # placed like the tiers' (larger) targets: first
    _, reqs = load_scene_file(_scene_file(tmp_path, {'target': 'a19_bulb', 'objects': objs}))
    assert reqs[-1].is_target and reqs[-1].kind == 'a19_bulb'  # the bulb last
    with pytest.raises(SceneFileError, match='target must be one of a19_bulb, mug, cracker_box, mustard_bottle'):
        load_scene_file(_scene_file(tmp_path, {'target': 'teapot', 'objects': objs}))
    with pytest.raises(SceneFileError, match='not both'):
        load_scene_file(_scene_file(tmp_path, {'target': 'mug', 'objects': objs + [{'builtin': 'a19_bulb',
                                                                                    'target': True}]}))


def test_sim_bench_planner_gets_a_user_target_mesh_as_its_model(tmp_path):
    """A scene file whose target is a user mesh: the in-process IO hands that mesh (as the scene normalised it) to
    AVPLUG, not the bulb."""
    from sim_bridge.inprocess import InProcessEpisodeIO

    widget = trimesh.creation.box(extents=(0.07, 0.05, 0.12))  # centred on the origin: the loader rests it on z = 0
    widget.export(str(tmp_path / 'widget.stl'))
    path = _scene_file(tmp_path, {'scene': 'tabletop', 'objects': [
        {'builtin': 'spray_bottle'}, {'mesh': 'widget.stl', 'target': True, 'color': [200, 30, 30]}]})
    with SimWorld(SceneConfig(scene_file=path, seed=2)) as w:
        assert w.scene.target.kind == 'widget'
        io = InProcessEpisodeIO(w, 'avplug', SimGraspOracle(w, 'dexnet3'), np.random.default_rng(0))
        model = io.target_model
        np.testing.assert_allclose(np.sort(model.extents), [0.05, 0.07, 0.12], atol=1e-9)
        assert abs(model.bounds[0, 2]) < 1e-12
        expected = compute_footprints(model, io.view_planner.params.num_rotations,
                                      io.view_planner.params.max_stable_poses,
                                      io.view_planner.params.min_pose_probability)
        got = io.view_planner.footprints
        assert len(got) == len(expected)
        for f, g in zip(got, expected):
            np.testing.assert_allclose(f.polygon_xy_m, g.polygon_xy_m, atol=1e-12)
            assert f.weight == pytest.approx(g.weight)
        bulb = compute_footprints(objects.target_mesh(), io.view_planner.params.num_rotations,
                                  io.view_planner.params.max_stable_poses, io.view_planner.params.min_pose_probability)
        assert len(bulb) != len(got) or any(abs(f.weight - g.weight) > 1e-6 for f, g in zip(got, bulb))


def test_sim_bench_planner_judges_the_target_with_the_grasp_planners_sensor_settings():
    """AVPLUG's graspability gain tests the seen surface with the robot-side grasp planner's own settings: with the
    realistic sensor its noise model too (robot_side.robot_grasp_params), so a ring the grasp planner accepts is not
    turned away by the planner's estimate of it."""
    from avplug_msgs_py.sensor_spec import NOISY_SENSOR_GRASP_PARAMS
    from sim_bridge.inprocess import InProcessEpisodeIO
    from sim_bridge.robot_side import robot_grasp_params

    with SimWorld(SceneConfig('tabletop', 1, 3, target='mug', sensing='realistic')) as w:
        params = robot_grasp_params('tabletop', 'realistic', {'quality_threshold': 0.8})
        io = InProcessEpisodeIO(w, 'avplug', SimGraspOracle(w, 'planarity', planarity=params),
                                np.random.default_rng(0), detector='hsv')
        got = io.view_planner.grasp_params
        assert got == params and got.quality_threshold == 0.8
        assert {k: getattr(got, k) for k in NOISY_SENSOR_GRASP_PARAMS} == NOISY_SENSOR_GRASP_PARAMS


# --- the benchmark ------------------------------------------------------------------------------------------------

def _bench(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([*BENCH, 'rollouts', *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize('args, reason', [
    (['--target', 'teapot'], "argument --target: invalid choice: 'teapot'"),
    (['--target', 'mug', '--scene-file', '{scene_file}'], '--target picks the built-in tiers'),
])
def test_bench_bad_target_exits_2_with_one_line(tmp_path, args, reason):
    path = _scene_file(tmp_path, {'objects': [{'builtin': 'a19_bulb', 'target': True}]})
    proc = _bench(*[a.format(scene_file=path) for a in args], '--out', str(tmp_path / 'out'), timeout=120)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith('avplug-bench rollouts: error: ') and reason in lines[0], lines
    assert not (tmp_path / 'out' / 'results.json').exists()


def test_bench_target_all_builds_one_configuration_per_target():
    args = rollouts.argparse.Namespace(scene='tabletop', tier='1', policy='avplug', rollouts=2, seed=0,
                                       scene_file=None, max_steps=5, oracle='dexnet3', detector='ground_truth',
                                       no_execute=False, sensing='ideal', arm='floating', inject_failure=None,
                                       planner_param=[], episode_param=[], grasp_param=[], target='all',
                                       probe_scenes=1)
    cfgs = rollouts.build_configs(args)
    assert [c['target'] for c in cfgs] == [t for t in objects.TARGET_KINDS for _ in range(2)]
    # the same scene seeds for every target; one task per (target, scene): never two targets in one group
    assert {c['seed'] for c in cfgs if c['index'] == 0} == {rollouts.rollout_seed(0, 'tabletop', 1, 0)}
    groups = rollouts.group_tasks(cfgs)
    assert len(groups) == 8 and all(len({c['target'] for c in g['group']}) == 1 for g in groups)
    assert [p['target'] for p in rollouts.build_probes(args)] == list(objects.TARGET_KINDS)
    args.target = None
    assert {c['target'] for c in rollouts.build_configs(args)} == {'a19_bulb'}


def test_bench_target_mug_rollout_records_its_target(tmp_path):
    """``--target mug``: one AVPLUG rollout on tabletop tier 1 (the Dex-Net 3.0 oracle, its grasps precomputed on
    the mug) runs to its end (a grasp or the 6-step bound: plumbing, not performance); results.json and table.md
    say mug."""
    out = tmp_path / 'mug'
    proc = _bench('--target', 'mug', '--scene', 'tabletop', '--tier', '1', '--policy', 'avplug', '--rollouts', '1',
                  '--seed', '0', '--probe-scenes', '0', '--jobs', '0', '--max-steps', '6', '--out', str(out))
    assert proc.returncode == 0, proc.stderr[-4000:]
    data = json.loads((out / 'results.json').read_text())
    (rec,) = data['rollouts']
    assert rec['target'] == 'mug' and rec['oracle'] == 'dexnet3' and rec['scene_settled']
    assert rec['seed'] == rollouts.rollout_seed(0, 'tabletop', 1, 0)
    assert not str(rec['failure'] or '').startswith('crash'), rec.get('traceback')
    assert rec['initial_view'] is not None and rec['steps'] is not None
    assert data['summary']['targets'] == ['mug'] and data['summary']['configs'][0]['target'] == 'mug'
    table = (out / 'table.md').read_text()
    assert '| Target | Scene | Tier | Policy |' in table and '| Mug | Tabletop | 1 | AVPLUG |' in table


def test_bench_table_keeps_the_bulb_layout_and_adds_a_target_column_otherwise():
    rec = {'scene': 'tabletop', 'tier': 1, 'policy': 'avplug', 'index': 0, 'grasp_found': True, 'success': True,
           'steps': 1, 'distance_m': 0.2, 'plan_ms': [3.0], 'failure': None, 'initially_visible': True}
    old = dict(rec)  # a record from before targets existed: the bulb's
    bulb = report_table.format_table(report_table.summarize([old, {**rec, 'target': 'a19_bulb'}]))
    assert bulb.startswith('| Scene | Tier | Policy |') and 'Target |' not in bulb.splitlines()[0]
    rows = report_table.summarize([{**rec, 'target': t} for t in ('mustard_bottle', 'a19_bulb')]
                                  + [{**rec, 'target': 'mug', 'policy': 'gridsearch', 'steps': 4}])
    assert [(r['target'], r['policy']) for r in rows] == [('a19_bulb', 'avplug'), ('mug', 'gridsearch'),
                                                          ('mustard_bottle', 'avplug')]
    assert rows[1]['p_vs_avplug'] is None  # no AVPLUG rollout of the mug: nothing paired across targets
    text = report_table.format_table(rows).splitlines()
    assert text[0].startswith('| Target | Scene |') and text[2].startswith('| A19 bulb | Tabletop | 1 | AVPLUG |')
    assert text[3].startswith('| Mug | Tabletop | 1 | GridSearch |')
    hard = report_table.difficulty([{**rec, 'target': 'mug'}, old])
    assert [h['target'] for h in hard] == ['a19_bulb', 'mug']
    assert report_table.format_difficulty(hard).startswith('| Target | Scene |')


# --- the nodes' target parameters ----------------------------------------------------------------------------------

@pytest.mark.integration
def test_nodes_take_the_target_parameter(node_processes):
    """view_planner ``target`` (a packaged model) and sim_bridge ``target`` (the tier's target): a bad name, or a
    packaged target and a mesh path together, exit 2 with one line; a good one is what the node says it runs."""
    allowed = 'a19_bulb, mug, cracker_box, mustard_bottle'
    cases = [(['-p', 'target:=teapot'], f"view_planner: parameter target: expected one of {allowed}, got 'teapot'"),
             (['-p', 'target:=mug', '-p', 'target_mesh_path:=/tmp/x.stl'],
              "view_planner: parameter target_mesh_path: give either target ('mug', a packaged model) or "
              'target_mesh_path, not both')]
    for i, (ros_args, line) in enumerate(cases):
        proc = node_processes.start('view_planner', ros_args=ros_args, name=f'view_planner_bad{i}')
        proc.proc.wait(timeout=120)
        assert proc.proc.returncode == 2
        assert [ln for ln in proc.log_text().splitlines() if ln.strip()] == [line]
    bad_sim = node_processes.start('sim_bridge', ros_args=['-p', 'target:=flashlight'], name='sim_bridge_bad')
    bad_sim.proc.wait(timeout=120)
    assert bad_sim.proc.returncode == 2
    assert f"sim_bridge: parameter target: expected one of {allowed}, got 'flashlight'" in bad_sim.log_text()
    planner = node_processes.start('view_planner', ros_args=['-p', 'policy:=avplug', '-p', 'target:=cracker_box'])
    sim = node_processes.start('sim_bridge', ros_args=['-p', 'target:=mug', '-p', 'initial_view:=30,0,0,0',
                                                       '-p', 'idle_rate_hz:=0.0'])
    assert sim.wait_for_log('target=mug', 120.0), sim.log_text()[-2000:]
    assert planner.wait_for_log('view_planner ready: policy=avplug target=cracker_box', 180.0), \
        planner.log_text()[-2000:]
