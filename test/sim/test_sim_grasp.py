"""Grasp execution on hand-built scenes: a success, a collision, a toppled neighbour, no seal."""
import numpy as np
import pytest

from avplug_nodes.core.types import SuctionGrasp
from sim_bridge.scene import SceneConfig
from sim_bridge.world import SimWorld
from sim_fixtures import write_box_stl, write_scene_file

GLASS_CENTRE_Z_M = 0.080
GLASS_RADIUS_M = 0.030


def _world(tmp_path, objects_):
    return SimWorld(SceneConfig(scene_file=write_scene_file(tmp_path, objects_)))


def _side_grasp(w):
    """Horizontal approach from +x onto the glass bulb's equator."""
    p = w.object_poses()[w.target_name][:3, 3]
    contact = p + np.array([GLASS_RADIUS_M - 1e-4, 0.0, GLASS_CENTRE_Z_M])
    return SuctionGrasp(contact, np.array([-1.0, 0.0, 0.0]), quality=0.9)


def test_sim_grasp_succeeds_and_reports_displacements(tmp_path):
    w = _world(tmp_path, [
        {'builtin': 'a19_bulb', 'target': True, 'name': 'target', 'pose': [0.0, 0.0, 0.0]},
        {'builtin': 'spiral_bulb', 'name': 'cfl', 'pose': [0.12, 0.1, 0.0]},
        {'builtin': 'flashlight', 'name': 'torch', 'pose': [-0.12, -0.1, 0.0]},
    ])
    try:
        p = w.object_poses()['target'][:3, 3]
        top = p + np.array([0.0, 0.0, w.target_mesh.bounds[1, 2]])
        r = w.execute_grasp(SuctionGrasp(top, np.array([0.0, 0.0, -1.0]), quality=0.9))
        assert r.success, r.reason
        assert r.target_lift_m == pytest.approx(0.30, abs=0.03)
        assert set(r.displacements) == {'cfl', 'torch'} and r.disturbed == []
        assert all(d['moved_m'] < 1e-3 and d['tilt_deg'] < 1.0 for d in r.displacements.values())
        assert len(r.trajectory) == 3 and r.trajectory[-1][2, 3] - r.trajectory[1][2, 3] == pytest.approx(0.3)
        assert w.object_poses()['target'][2, 3] > 0.25  # the target stays up, nothing is restored
    finally:
        w.close()


def test_sim_grasp_side_approach_succeeds_in_free_space(tmp_path):
    w = _world(tmp_path, [{'builtin': 'a19_bulb', 'target': True, 'pose': [0.0, 0.0, 0.0]}])
    try:
        r = w.execute_grasp(_side_grasp(w))
        assert r.success, r.reason
    finally:
        w.close()


def test_sim_grasp_collides_with_an_object_in_the_approach(tmp_path):
    w = _world(tmp_path, [
        {'builtin': 'a19_bulb', 'target': True, 'pose': [0.0, 0.0, 0.0]},
        {'builtin': 'fire_extinguisher', 'name': 'ext', 'pose': [0.08, 0.0, 0.0]},
    ])
    try:
        before = w.object_poses()
        r = w.execute_grasp(_side_grasp(w))
        assert not r.success
        assert r.reason.startswith('collision') and 'ext' in r.reason
        assert r.target_lift_m == 0.0
        # a kinematic check: nothing was pushed
        assert np.allclose(w.object_poses()['ext'], before['ext'])
        assert r.disturbed == []
    finally:
        w.close()


def test_sim_grasp_topples_a_neighbour(tmp_path):
    write_box_stl(tmp_path, 'pillar', (0.04, 0.04, 0.11))
    write_box_stl(tmp_path, 'plank', (0.26, 0.04, 0.01))
    w = _world(tmp_path, [
        {'builtin': 'a19_bulb', 'target': True, 'pose': [0.0, 0.0, 0.0]},
        {'mesh': 'pillar.stl', 'name': 'pillar', 'pose': [0.0, 0.14, 0.0], 'mass_kg': 0.5},
        # a plank bridging the bulb's top and the pillar
        {'mesh': 'plank.stl', 'name': 'plank', 'pose': [0.0, 0.07, 0.1125, 0.0, 0.0, 90.0], 'mass_kg': 0.05},
    ])
    try:
        plank_z = w.object_poses()['plank'][2, 3]
        assert plank_z > 0.10  # it settled on its two supports
        r = w.execute_grasp(_side_grasp(w))
        assert not r.success
        assert 'plank' in r.disturbed and r.reason.startswith('disturbed')
        assert r.displacements['plank']['tilt_deg'] > 10.0 or r.displacements['plank']['moved_m'] > 0.01
        assert r.target_lift_m > 0.25  # the target itself came up
    finally:
        w.close()


def test_sim_grasp_without_seal_fails(tmp_path):
    w = _world(tmp_path, [{'builtin': 'a19_bulb', 'target': True, 'pose': [0.0, 0.0, 0.0]}])
    try:
        p = w.object_poses()[w.target_name][:3, 3]
        # aim 60 deg off the surface normal at the equator
        a = np.array([-np.cos(np.radians(60)), np.sin(np.radians(60)), 0.0])
        contact = p + np.array([GLASS_RADIUS_M - 1e-4, 0.0, GLASS_CENTRE_Z_M])
        r = w.execute_grasp(SuctionGrasp(contact, a, quality=0.9))
        assert not r.success and r.reason.startswith('no seal')
        # a contact point in mid-air
        r = w.execute_grasp(SuctionGrasp(p + np.array([0.1, 0.1, 0.05]), np.array([0.0, 0.0, -1.0]), 0.9))
        assert not r.success and 'no seal' in r.reason
    finally:
        w.close()
