"""Scenes: determinism, tier composition, placement, objects at rest, scene files."""
import numpy as np
import pybullet as pb
import pytest

from avplug_nodes.core.sphere import View
from sim_bridge.scene import TIER_COMPOSITION, SceneConfig
from sim_bridge.scene_file import SceneFileError, load_scene_file
from sim_bridge.world import SimWorld
from sim_fixtures import write_box_stl, write_scene_file


def _view(world, theta, phi, c=(0.0, 0.0, 0.0)):
    return View.from_arrays(world.sphere.position(theta, phi), c)


def test_sim_same_seed_gives_identical_depth_bytes_and_poses():
    a = SimWorld(SceneConfig('tabletop', 2, 11))
    b = SimWorld(SceneConfig('tabletop', 2, 11))
    c = SimWorld(SceneConfig('tabletop', 2, 12))
    try:
        v = _view(a, 40, 15)
        fa, fb, fc = a.render(v), b.render(v), c.render(v)
        assert fa.depth_m.tobytes() == fb.depth_m.tobytes()
        assert fa.rgb.tobytes() == fb.rgb.tobytes()
        pa, pb_, pc = a.object_poses(), b.object_poses(), c.object_poses()
        assert all(np.array_equal(pa[k], pb_[k]) for k in pa)
        assert fa.depth_m.tobytes() != fc.depth_m.tobytes()
        assert not all(np.array_equal(pa[k], pc[k]) for k in pa)
        # a rebuild of the same config is bit-identical too
        a.reset()
        assert a.render(v).depth_m.tobytes() == fb.depth_m.tobytes()
    finally:
        for w in (a, b, c):
            w.close()


@pytest.mark.parametrize('tier', [1, 2, 3])
def test_sim_tier_composition(tier):
    w = SimWorld(SceneConfig('tabletop', tier, 3))
    try:
        kinds = [o.kind for o in w.scene.objects if not o.is_target]
        expected = TIER_COMPOSITION[tier]
        assert {k: kinds.count(k) for k in set(kinds)} == expected
        assert len(w.object_names) == sum(expected.values()) + 1  # N = 10 with the target
        assert w.scene.target.kind == 'a19_bulb' and w.target_name in w.object_names
    finally:
        w.close()
    assert TIER_COMPOSITION[2]['fire_extinguisher'] == TIER_COMPOSITION[1]['flashlight']
    assert 'flashlight' not in TIER_COMPOSITION[2]


@pytest.mark.parametrize('scene,tier,seed', [('tabletop', 1, 0), ('counter', 3, 5), ('tabletop', 3, 9)])
def test_sim_objects_placed_upright_without_overlap_and_at_rest(scene, tier, seed):
    w = SimWorld(SceneConfig(scene, tier, seed))
    try:
        s = w.scene
        poses = w.object_poses()
        for name, T in poses.items():
            assert np.all(np.abs(T[:2, 3]) <= 0.2 + 1e-3), name  # centres on the worksurface
            assert abs(T[2, 3]) < 2e-3, name  # resting on z = 0
            assert T[2, 2] > np.cos(np.radians(1.0)), name  # upright (stable pose)
        # no interpenetration: no pair of objects closer than -1 mm
        for i, a in enumerate(s.objects):
            for b in s.objects[i + 1:]:
                pts = pb.getClosestPoints(a.body_id, b.body_id, 0.0, physicsClientId=s.client)
                assert all(p[8] > -1e-3 for p in pts), (a.name, b.name)
        # at rest: one more simulated second moves nothing by more than 1 mm / 1 deg
        s.step(240)
        after = w.object_poses()
        for name in poses:
            assert np.linalg.norm(after[name][:3, 3] - poses[name][:3, 3]) < 1e-3, name
            assert after[name][2, 2] > np.cos(np.radians(1.0)), name
    finally:
        w.close()


def test_sim_config_rejects_bad_values():
    for kwargs in ({'scene': 'kitchen'}, {'tier': 4}, {'arm_mode': 'magic'}, {'depth_noise_std_m': -1.0}):
        with pytest.raises(ValueError):
            SceneConfig(**kwargs)


def test_sim_scene_file_user_meshes_counts_scale_colour(tmp_path):
    write_box_stl(tmp_path, 'crate', (40.0, 30.0, 50.0))  # millimetres
    path = write_scene_file(tmp_path, [
        {'mesh': 'crate.stl', 'scale': 0.001, 'count': 3, 'color': [10, 200, 10], 'mass_kg': 0.3},
        {'builtin': 'spiral_bulb', 'count': 2},
        {'builtin': 'a19_bulb', 'target': True, 'name': 'bulb', 'pose': [0.05, -0.05, 0.0]},
    ], scene='counter')
    kind, reqs = load_scene_file(path)
    assert kind == 'counter' and len(reqs) == 6
    w = SimWorld(SceneConfig('tabletop', 1, 4, scene_file=path))
    try:
        assert w.scene.scene_kind == 'counter' and w.sphere.name == 'counter'
        crates = [o for o in w.scene.objects if o.kind == 'crate']
        assert len(crates) == 3 and all(o.color_rgb == (10, 200, 10) for o in crates)
        assert np.allclose(sorted(crates[0].mesh.extents), [0.03, 0.04, 0.05])
        assert w.target_name == 'bulb'
        assert np.allclose(w.object_poses()['bulb'][:2, 3], [0.05, -0.05], atol=2e-3)
    finally:
        w.close()


@pytest.mark.parametrize('objects_', [
    [{'builtin': 'flashlight'}],  # no target
    [{'builtin': 'a19_bulb', 'target': True, 'count': 2}],
    [{'builtin': 'nope', 'target': True}],
    [{'mesh': 'missing.stl', 'target': True}],
    [{'builtin': 'a19_bulb', 'target': True, 'colour': [1, 2, 3]}],
])
def test_sim_scene_file_errors_name_the_problem(tmp_path, objects_):
    path = write_scene_file(tmp_path, objects_)
    with pytest.raises(SceneFileError, match='scene.yaml'):
        load_scene_file(path)
