"""Grasp execution on hand-built scenes: a success, a collision, a toppled neighbour, no seal; the tool is the
planner's gripper model, exact-mesh approach sweeps, the roll and the approach start from the planning camera."""
import numpy as np
import pybullet as pb
import pytest
import trimesh

from avplug_nodes.core.sphere import look_at_pose
from avplug_nodes.core.suction_grasp import DEFAULT_GRIPPER, SuctionGraspParams, grasp_pose_matrix
from avplug_nodes.core.types import SuctionGrasp
from sim_bridge.grasp_execution import (DEFAULT_STANDOFF_M, GraspExecutionParams, approach_standoff_m, execute_grasp,
                                        surface_points, tool_pose)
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


def _write_arch_stl(folder, name='arch'):
    """A U: two pillars (y = +-75 mm, 20 mm thick, 180 mm tall) on a base bar (20 mm high): non-convex, its convex
    hull closes the opening that a horizontal approach along x passes through (and the lift leaves by)."""
    parts = [trimesh.creation.box(extents=(0.02, 0.02, 0.18), transform=trimesh.transformations.translation_matrix(
        (0.0, y, 0.09))) for y in (-0.075, 0.075)]
    parts.append(trimesh.creation.box(extents=(0.02, 0.17, 0.02),
                                      transform=trimesh.transformations.translation_matrix((0.0, 0.0, 0.01))))
    path = folder / f'{name}.stl'
    trimesh.util.concatenate(parts).export(str(path))
    return path


def _side_camera(w, distance_m=0.35):
    """A camera looking along the side grasp's approach (-x) from ``distance_m`` behind the contact."""
    g = _side_grasp(w)
    return look_at_pose(g.contact_world - g.approach_world * distance_m, g.contact_world)


def test_sim_grasp_tool_is_the_planners_gripper_model():
    assert GraspExecutionParams().gripper == SuctionGraspParams().gripper == DEFAULT_GRIPPER
    shapes = DEFAULT_GRIPPER.shapes()
    # cup, shaft, camera body, flange: back to back from the lip, 255 mm in all
    assert shapes.shape == (4, 5) and shapes[0, 0] == 0.0 and shapes[-1, 1] == pytest.approx(DEFAULT_GRIPPER.length_m)
    assert np.allclose(shapes[1:, 0], shapes[:-1, 1])


def test_sim_grasp_approach_through_a_non_convex_gap_is_free(tmp_path):
    """The approach passes through the U's opening: the exact mesh is clear (its convex hull would not be)."""
    _write_arch_stl(tmp_path)
    w = _world(tmp_path, [
        {'builtin': 'a19_bulb', 'target': True, 'pose': [0.0, 0.0, 0.0]},
        {'mesh': 'arch.stl', 'name': 'arch', 'pose': [0.12, 0.0, 0.0], 'mass_kg': 0.3},
    ])
    try:
        g = _side_grasp(w)
        T_cam = _side_camera(w)
        r = execute_grasp(w.scene, g, GraspExecutionParams(), T_cam)
        assert r.success, r.reason
        # the pybullet convex hull of the U does overlap the approach line: only the exact mesh test lets it pass
        c = w.scene.client
        hull_hit = pb.rayTest((g.contact_world + [0.3, 0.0, 0.0]).tolist(), (g.contact_world + [0.05, 0, 0]).tolist(),
                              physicsClientId=c)
        assert hull_hit[0][0] == next(o.body_id for o in w.scene.objects if o.name == 'arch')
    finally:
        w.close()


def test_sim_grasp_camera_body_sets_the_roll(tmp_path):
    """A pillar 40 mm beside the approach line is hit by the 100 mm wide camera body only when the camera's x axis
    (the body's long side) points at it: the sim takes the tool's roll from the planning camera, as the planner."""
    write_box_stl(tmp_path, 'post', (0.02, 0.02, 0.30))
    w = _world(tmp_path, [
        {'builtin': 'a19_bulb', 'target': True, 'pose': [0.0, 0.0, 0.0]},
        {'mesh': 'post.stl', 'name': 'post', 'pose': [0.17, 0.045, 0.0], 'mass_kg': 2.0},
    ])
    try:
        g = _side_grasp(w)
        T_cam = _side_camera(w)  # no-roll rule: camera x is horizontal (world +-y), along the post's offset
        r = execute_grasp(w.scene, g, GraspExecutionParams(), T_cam)
        assert not r.success and 'post' in r.reason and 'approach' in r.reason
        # the same camera rolled by 90 deg about its optical axis: the body's long side is vertical, the post is clear
        roll = np.eye(4)
        roll[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
        r = execute_grasp(w.scene, g, GraspExecutionParams(), T_cam @ roll)
        assert r.success, r.reason
    finally:
        w.close()


def test_sim_grasp_approach_starts_where_the_tool_is_at_the_view_like_the_planner(tmp_path):
    w = _world(tmp_path, [{'builtin': 'a19_bulb', 'target': True, 'pose': [0.0, 0.0, 0.0]}])
    try:
        g = _side_grasp(w)
        T_contact = tool_pose(g, _side_camera(w, 0.42))
        # the tool starts where it is at the view: its lip cup + shaft ahead of the camera
        lip_ahead = GraspExecutionParams().gripper.lip_ahead_of_camera_m
        assert lip_ahead == pytest.approx(0.125)
        assert approach_standoff_m(T_contact, GraspExecutionParams(), _side_camera(w, 0.42)) == \
            pytest.approx(0.42 - lip_ahead)
        assert approach_standoff_m(T_contact, GraspExecutionParams(), _side_camera(w, 0.1)) == 0.0
        assert approach_standoff_m(T_contact, GraspExecutionParams()) == DEFAULT_STANDOFF_M
        assert approach_standoff_m(T_contact, GraspExecutionParams(standoff_m=0.1), _side_camera(w)) == 0.1
        r = execute_grasp(w.scene, g, GraspExecutionParams(), _side_camera(w, 0.42))
        assert r.success, r.reason
        assert np.linalg.norm(r.trajectory[0][:3, 3] - g.contact_world) == pytest.approx(0.42 - lip_ahead)
        # the planner's tool frame: the same axes
        assert np.allclose(T_contact, grasp_pose_matrix(g, _side_camera(w, 0.42)))
    finally:
        w.close()


def test_sim_grasp_surface_points_cover_the_mesh():
    box = trimesh.creation.box(extents=(0.1, 0.05, 0.02))
    pts = surface_points(box, 0.002)
    assert surface_points(box, 0.002) is pts  # cached
    half = np.array([0.05, 0.025, 0.01])
    # every point is on the surface (on a face of the box), and no point of the surface is far from one
    assert np.allclose(np.max(np.abs(pts) / half, axis=1), 1.0)
    rng = np.random.default_rng(1)
    probe = rng.uniform(-1.0, 1.0, (2000, 3)) * half
    axis = rng.integers(0, 3, 2000)
    probe[np.arange(2000), axis] = np.sign(rng.uniform(-1.0, 1.0, 2000)) * half[axis]
    d = np.min(np.linalg.norm(probe[:, None, :] - pts[None, :, :], axis=2), axis=1)
    assert d.max() < 0.002


def test_sim_grasp_surface_points_have_no_duplicates_and_equal_np_unique():
    from sim_bridge.grasp_execution import _unique_rows

    cyl = trimesh.creation.cylinder(radius=0.03, height=0.2, sections=24)  # long thin side triangles
    pts = surface_points(cyl, 0.003)
    assert len(np.unique(pts, axis=0)) == len(pts)  # every shared edge's grid points once
    rng = np.random.default_rng(2)
    rows = np.round(rng.uniform(-0.01, 0.01, (5000, 3)), 3)  # many repeats, ties in x and y
    rows[:7] = -0.0  # -0.0 and 0.0 are one point
    assert np.array_equal(_unique_rows(rows), np.unique(rows, axis=0))


def test_sim_grasp_disturbance_is_measured_against_a_no_tool_control(tmp_path):
    """An unsettled neighbour (sliding on its own, far from the tool) moves > 1 cm in the control too: it is reported
    as drifting and not counted against the grasp; the control leaves the scene exactly as it was."""
    from sim_bridge.grasp_execution import control_run

    w = _world(tmp_path, [
        {'builtin': 'a19_bulb', 'target': True, 'name': 'target', 'pose': [0.0, 0.0, 0.0]},
        {'builtin': 'spray_bottle', 'name': 'bottle', 'pose': [-0.12, 0.12, 0.0]},
    ])
    try:
        scene = w.scene
        bottle = scene.object('bottle')
        pb.resetBaseVelocity(bottle.body_id, [0.0, -0.8, 0.0], [0.0, 0.0, 0.0], physicsClientId=scene.client)
        state_before = (pb.getBasePositionAndOrientation(bottle.body_id, physicsClientId=scene.client),
                        pb.getBaseVelocity(bottle.body_id, physicsClientId=scene.client))
        control = control_run(scene, GraspExecutionParams())
        assert np.linalg.norm(control[-1]['bottle'][:3, 3] - control[0]['bottle'][:3, 3]) > 0.01  # it slides
        state_after = (pb.getBasePositionAndOrientation(bottle.body_id, physicsClientId=scene.client),
                       pb.getBaseVelocity(bottle.body_id, physicsClientId=scene.client))
        assert np.allclose(np.concatenate([np.ravel(x) for x in state_before[0] + state_before[1]]),
                           np.concatenate([np.ravel(x) for x in state_after[0] + state_after[1]]))  # restored
        p = w.object_poses()['target'][:3, 3]
        top = p + np.array([0.0, 0.0, w.target_mesh.bounds[1, 2]])
        r = w.execute_grasp(SuctionGrasp(top, np.array([0.0, 0.0, -1.0]), quality=0.9))
        assert r.success, r.reason
        assert r.disturbed == [] and r.drifting == ['bottle']
        assert r.displacements['bottle']['moved_m'] < 0.01  # beyond the control: next to nothing
    finally:
        w.close()


def test_sim_world_restore_after_an_executed_grasp_gives_back_the_settled_scene(tmp_path):
    """The benchmark runs every policy from one settled scene (``SimWorld.checkpoint`` / ``restore``): after a grasp
    lifted the target, a restore puts every pose, the body count, the view and the frame clock back, and the same
    grasp then gives the same outcome again."""
    w = _world(tmp_path, [
        {'builtin': 'a19_bulb', 'target': True, 'name': 'target', 'pose': [0.0, 0.0, 0.0]},
        {'builtin': 'spiral_bulb', 'name': 'cfl', 'pose': [0.12, 0.1, 0.0]},
    ])
    try:
        c = w.scene.client
        poses0, bodies0, view0 = w.object_poses(), pb.getNumBodies(physicsClientId=c), w.current_view
        cp = w.checkpoint()
        stamp0 = w.render().stamp_ns  # the first frame after the checkpoint
        p = poses0['target'][:3, 3]
        grasp = SuctionGrasp(p + np.array([0.0, 0.0, w.target_mesh.bounds[1, 2]]), np.array([0.0, 0.0, -1.0]), 0.9)
        first = w.execute_grasp(grasp)
        assert first.success and w.object_poses()['target'][2, 3] > 0.25
        w.restore(cp)
        assert pb.getNumBodies(physicsClientId=c) == bodies0  # the tool is gone
        for name, T in w.object_poses().items():
            assert np.allclose(T, poses0[name], atol=1e-9), name
        assert w.current_view == view0 and w.render().stamp_ns == stamp0
        again = w.execute_grasp(grasp)
        assert (again.success, again.reason) == (first.success, first.reason)
        assert again.target_lift_m == pytest.approx(first.target_lift_m, abs=1e-9)
    finally:
        w.close()


def test_sim_grasp_bounding_ball_cull_never_drops_a_near_object():
    """_beyond_segment (the execution's cull before posing an object's surface samples) says 'beyond' only when
    every sample is farther than the margin from the segment: checked against the samples themselves, for random
    poses and segments around a box."""
    from sim_bridge.grasp_execution import _beyond_segment, _segment_distance, surface_points

    class _Obj:
        mesh = trimesh.creation.box((0.06, 0.04, 0.12))

    rng = np.random.default_rng(3)
    spacing_m = 0.005
    local = surface_points(_Obj.mesh, spacing_m)
    verdicts = []
    for _ in range(300):
        T = np.eye(4)
        T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        T[:3, 3] = rng.uniform(-0.1, 0.1, 3)
        a, b = rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.2, 0.2, 3)
        margin_m = float(rng.uniform(0.0, 0.1))
        beyond = _beyond_segment(_Obj, T, spacing_m, a, b, margin_m)
        nearest_m = _segment_distance(local @ T[:3, :3].T + T[:3, 3], a, b).min()
        if beyond:
            assert nearest_m > margin_m
        verdicts.append(beyond)
    assert 0 < sum(verdicts) < len(verdicts)  # both verdicts occur, so the check above is exercised
