"""Suction grasp planner core: box face vs edge, cylinders, overhang on the exit, empty mask, NaN depth."""
from __future__ import annotations

import numpy as np
import pytest

from avplug_msgs_py.sensor_spec import NGUYEN_AXIAL_BASE_M, NGUYEN_AXIAL_QUAD_M_PER_M2, NGUYEN_AXIAL_Z0_M
from avplug_nodes.core.sphere import look_at_pose
from avplug_nodes.core.suction_grasp import (CANDIDATE_CODES, SuctionGraspParams, SuctionGraspPlanner,
                                             grasp_pose_matrix)
from avplug_nodes.core.types import RGBDFrame
from sim_bridge.bench.grasp_bench import SyntheticScene, tabletop_scene

RED = (200, 25, 30)
# the structured-light sensor's axial noise model (Nguyen et al. 2012), as the planner is told it
SENSOR_NOISE = dict(depth_noise_base_m=NGUYEN_AXIAL_BASE_M, depth_noise_quad_m_per_m2=NGUYEN_AXIAL_QUAD_M_PER_M2,
                    depth_noise_z0_m=NGUYEN_AXIAL_Z0_M)
GREY = (150, 150, 140)


def _table(scene: SyntheticScene) -> SyntheticScene:
    scene.add_box((0.4, 0.4, 0.02), (0.0, 0.0, -0.01), GREY)
    return scene


def _plan(frame: RGBDFrame, params: SuctionGraspParams = SuctionGraspParams(), seed: int = 0):
    planner = SuctionGraspPlanner(params)
    return planner.plan_with_candidates(frame.depth_m, frame.target_mask_gt, frame.intrinsics,
                                        frame.T_world_camera, np.random.default_rng(seed))


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _rotation_with_z(z) -> np.ndarray:
    z = np.asarray(z, float) / np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _passed(cands) -> np.ndarray:
    """(M,) bool: the candidates that passed every test (the chosen one and those it outranked)."""
    return np.isin(cands.code, [CANDIDATE_CODES.index(k) for k in ('chosen', 'outranked')])


def _box_seen_from(camera_m) -> RGBDFrame:
    """A red 80 x 60 x 50 mm box on the table, seen from ``camera_m`` looking at the centre of its top face."""
    scene = _table(SyntheticScene())
    scene.add_box((0.08, 0.06, 0.05), (0.0, 0.0, 0.025), RED, is_target=True)
    return scene.render(look_at_pose(np.array(camera_m, dtype=float), np.array([0.0, 0.0, 0.05])))


@pytest.fixture(scope='module')
def box_frame() -> RGBDFrame:
    """The box seen from 10 deg off vertical: top face and the +x side visible."""
    return _box_seen_from([0.07, 0.0, 0.45])


def test_perception_grasp_box_picks_the_flat_face_over_the_edge(box_frame):
    result, cands = _plan(box_frame)
    assert result.status == 'ok' and result.success
    assert result.num_candidates == 1000 and result.quality_threshold == 0.75
    g = result.best
    assert g.collision_free and g.quality >= 0.95
    assert abs(g.contact_world[2] - 0.05) < 1.5e-3  # on the top face
    assert abs(g.contact_world[0]) < 0.04 - 0.007 and abs(g.contact_world[1]) < 0.03 - 0.007  # the cup fits inside
    assert _angle_deg(g.approach_world, [0.0, 0.0, -1.0]) < 2.0  # straight into the top face
    assert abs(np.linalg.norm(g.approach_world) - 1.0) < 1e-9
    # candidates within the cup's radius of the top/side edge (x = 40 mm) are never accepted
    near_edge = (np.abs(cands.contacts_world[:, 0] - 0.04) < 0.007) & (cands.contacts_world[:, 2] > 0.045)
    assert near_edge.sum() > 10
    codes = {CANDIDATE_CODES[c] for c in cands.code[near_edge]}
    assert not codes & {'chosen', 'outranked', 'collision'}
    # the side face (normal +x, 80 deg from the optical axis) is rejected by the normal test
    side = cands.contacts_world[:, 2] < 0.045
    assert side.sum() > 10
    assert {CANDIDATE_CODES[c] for c in cands.code[side]} <= {'normal_angle', 'no_normal', 'ring_off_target'}
    assert sum(result.rejections.values()) == result.num_candidates - 1


def test_perception_grasp_ring_planarity_rejects_rings_across_the_edge(box_frame):
    """With a 1 mm normal baseline the pixel normals next to the edge pass psi; the ring then crosses onto the
    side face and planarity rejects it."""
    result, cands = _plan(box_frame, SuctionGraspParams(normal_radius_m=0.001))
    assert result.status == 'ok' and abs(result.best.contact_world[0]) < 0.033
    near_edge = (np.abs(cands.contacts_world[:, 0] - 0.04) < 0.006) & (cands.contacts_world[:, 2] > 0.045)
    ringed = near_edge & np.isfinite(cands.quality)
    assert ringed.sum() > 5
    assert np.all(cands.quality[ringed] < 0.75)
    assert {CANDIDATE_CODES[c] for c in cands.code[ringed]} <= {'low_quality', 'approach_angle'}
    top = (np.abs(cands.contacts_world[:, 0]) < 0.025) & (np.abs(cands.contacts_world[:, 1]) < 0.015)
    assert np.all(cands.quality[top & np.isfinite(cands.quality)] > 0.95)  # the same metric on the flat face


def test_perception_grasp_box_edge_on_has_no_grasp():
    """The same box turned 45 deg about x: a ridge faces the camera, both faces are 45 deg off the optical axis."""
    scene = _table(SyntheticScene())
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    scene.add_box((0.08, 0.06, 0.06), (0.0, 0.0, 0.05), RED, is_target=True, rotation=rot_x)
    frame = scene.render(look_at_pose(np.array([0.0, 0.0, 0.45]), np.array([0.0, 0.0, 0.05])))
    result, _ = _plan(frame)
    assert result.status == 'no_grasp'
    assert result.rejections.get('normal_angle', 0) > 0.5 * result.num_candidates


def test_perception_grasp_cylinder_side_seen_edge_on_is_rejected():
    """A 38 mm flashlight barrel lying along x: graspable on its top line from above, not when the view looks 40
    deg along its axis (every surface normal is >= 40 deg off the optical axis)."""
    scene = _table(SyntheticScene())
    rot_y = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    scene.add_cylinder(0.019, 0.2, (0.0, 0.0, 0.019), RED, is_target=True, rotation=rot_y)
    above = scene.render(look_at_pose(np.array([0.0, 0.0, 0.45]), np.array([0.0, 0.0, 0.019])))
    ok, _ = _plan(above)
    assert ok.status == 'ok' and abs(ok.best.contact_world[1]) < 0.006  # near the top line
    position = 0.43 * np.array([np.sin(np.radians(40)), 0.0, np.cos(np.radians(40))])
    edge_on = scene.render(look_at_pose(position, np.array([0.0, 0.0, 0.019])))
    result, cands = _plan(edge_on)
    assert result.status == 'no_grasp'
    assert max(result.rejections, key=result.rejections.get) == 'normal_angle'
    assert not {CANDIDATE_CODES[c] for c in cands.code} & {'chosen', 'outranked', 'collision'}


def test_perception_grasp_thin_tube_is_narrower_than_the_cup():
    """A 12 mm tube (spiral-bulb size) seen from above: every ring leaves the mask."""
    scene = _table(SyntheticScene())
    rot_y = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    scene.add_cylinder(0.006, 0.12, (0.0, 0.0, 0.006), RED, is_target=True, rotation=rot_y)
    frame = scene.render(look_at_pose(np.array([0.0, 0.0, 0.45]), np.array([0.0, 0.0, 0.006])))
    result, _ = _plan(frame)
    assert result.status == 'no_grasp'
    assert result.rejections.get('ring_off_target', 0) > 0


def _overhang_scene(with_plate: bool) -> RGBDFrame:
    """A red 60 mm plate-like box whose face looks at a camera 45 deg off vertical, under a shelf (z 140-150 mm)
    that leaves the line of sight free but covers the space straight above the target."""
    cam = np.array([0.30, 0.0, 0.35])
    centre = np.array([0.0, 0.0, 0.06])
    scene = _table(SyntheticScene())
    scene.add_box((0.06, 0.06, 0.02), centre, RED, is_target=True, rotation=_rotation_with_z(cam - centre))
    if with_plate:
        scene.add_box((0.2, 0.2, 0.01), (-0.05, 0.0, 0.145), (60, 60, 180))
    return scene.render(look_at_pose(cam, centre))


def test_perception_grasp_exit_blocked_by_overhang_is_rejected():
    free, _ = _plan(_overhang_scene(with_plate=False))
    assert free.status == 'ok' and free.best.collision_free
    blocked, cands = _plan(_overhang_scene(with_plate=True))
    assert blocked.status == 'no_grasp'
    assert blocked.rejections.get('collision', 0) > 0
    assert blocked.best is not None and not blocked.best.collision_free
    assert blocked.best.quality >= 0.75  # a good grasp by planarity, lost only to the exit
    # with the extraction switched off the same grasps are fine: the approach itself is free
    no_exit, _ = _plan(_overhang_scene(with_plate=True), SuctionGraspParams(extraction_m=0.0))
    assert no_exit.status == 'ok'


def test_perception_grasp_approach_blocked_by_clutter_is_rejected():
    """A 14 mm bar 40 mm above the middle of a 50 x 50 mm top face, camera straight above: the cup fits beside
    the bar's shadow, but the 25 mm tool shaft cannot pass the bar."""
    def frame(with_bar: bool) -> RGBDFrame:
        scene = _table(SyntheticScene())
        scene.add_box((0.05, 0.05, 0.05), (0.0, 0.0, 0.025), RED, is_target=True)
        if with_bar:
            scene.add_box((0.014, 0.3, 0.01), (0.0, 0.0, 0.095), (60, 60, 180))
        return scene.render(look_at_pose(np.array([0.0, 0.0, 0.45]), np.array([0.0, 0.0, 0.05])))

    free, _ = _plan(frame(False))
    assert free.status == 'ok'
    for params in (SuctionGraspParams(), SuctionGraspParams(extraction_m=0.0)):  # the approach alone collides
        blocked, _ = _plan(frame(True), params)
        assert blocked.status == 'no_grasp'
        assert blocked.rejections.get('collision', 0) > 0 and not blocked.best.collision_free
        assert blocked.best.quality >= 0.75


def test_perception_grasp_keeps_its_clearance_from_obstacles_but_not_from_the_target():
    """An 18 mm square red post top (the cup's 15 mm ring fits only near its centre), camera straight above, and a
    10 mm grey post rising 50 mm higher beside it, its near face 14.5 mm from the target's centre: the 25 mm shaft
    of the central grasp passes it about 2 mm away. Exact (no clearance), that grasp is taken; with the default
    clearance every grasp whose gripper, widened by it, would touch a post point is rejected as a collision. Without
    the grey post the clearance changes nothing: the target's own surface is not an obstacle it is kept from. Every
    pixel is an obstacle point here (stride 1), so "touch" is exact."""
    from avplug_nodes.core.suction_grasp import DEFAULT_GRIPPER, GripperModel

    def frame(with_post: bool) -> RGBDFrame:
        scene = _table(SyntheticScene())
        scene.add_box((0.018, 0.018, 0.05), (0.0, 0.0, 0.025), RED, is_target=True)
        if with_post:
            scene.add_box((0.01, 0.01, 0.10), (0.0, 0.0145 + 0.005, 0.05), GREY)
        return scene.render(look_at_pose(np.array([0.0, 0.0, 0.45]), np.array([0.0, 0.0, 0.05])))

    clearance = SuctionGraspParams().obstacle_clearance_m
    assert clearance == pytest.approx(0.003)
    g = DEFAULT_GRIPPER
    widened = GripperModel(cup_diameter_m=g.cup_diameter_m + 2 * clearance,
                           shaft_diameter_m=g.shaft_diameter_m + 2 * clearance,
                           camera_body_x_m=g.camera_body_x_m + 2 * clearance,
                           camera_body_y_m=g.camera_body_y_m + 2 * clearance,
                           flange_diameter_m=g.flange_diameter_m + 2 * clearance)
    near = frame(True)
    post_mask = np.isfinite(near.depth_m) & ~near.target_mask_gt & (near.depth_m < 0.39)  # the post's top face
    assert post_mask.sum() > 50
    v, u = np.nonzero(post_mask)
    z = near.depth_m[v, u]
    k = near.intrinsics
    post_cam = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], axis=1)
    post_world = post_cam @ near.T_world_camera[:3, :3].T + near.T_world_camera[:3, 3]

    def touches(model: GripperModel, grasp) -> bool:
        T = grasp_pose_matrix(grasp, near.T_world_camera)
        q = (post_world - T[:3, 3]) @ T[:3, :3]
        standoff = float((T[:3, 3] - near.T_world_camera[:3, 3]) @ T[:3, 2])
        return bool(model.sweep_hits(q, (0.0, 0.0, -1.0), standoff).any())

    exact, _ = _plan(near, SuctionGraspParams(obstacle_clearance_m=0.0, collision_stride_px=1))
    assert exact.status == 'ok' and exact.best.collision_free
    assert not touches(g, exact.best) and touches(widened, exact.best)  # free, but by less than the clearance
    kept, _ = _plan(near, SuctionGraspParams(collision_stride_px=1))
    assert kept.rejections.get('collision', 0) > exact.rejections.get('collision', 0)
    assert kept.status == 'no_grasp' or not touches(widened, kept.best)
    alone_exact, _ = _plan(frame(False), SuctionGraspParams(obstacle_clearance_m=0.0))
    alone, _ = _plan(frame(False))
    assert alone.status == alone_exact.status == 'ok'
    assert np.allclose(alone.best.contact_world, alone_exact.best.contact_world)


def test_perception_grasp_empty_mask_is_not_visible(box_frame):
    planner = SuctionGraspPlanner()
    empty = np.zeros_like(box_frame.target_mask_gt)
    r = planner.plan(box_frame.depth_m, empty, box_frame.intrinsics, box_frame.T_world_camera)
    assert r.status == 'not_visible' and r.best is None and r.num_candidates == 0 and not r.success
    all_nan = np.full_like(box_frame.depth_m, np.nan)
    r = planner.plan(all_nan, box_frame.target_mask_gt, box_frame.intrinsics, box_frame.T_world_camera)
    assert r.status == 'not_visible'


def test_perception_grasp_nan_depth_is_skipped(box_frame):
    rng = np.random.default_rng(5)
    depth = box_frame.depth_m.copy()
    holes = rng.random(depth.shape) < 0.05
    depth[holes] = np.nan
    frame = RGBDFrame(box_frame.rgb, depth, box_frame.intrinsics, box_frame.T_world_camera,
                      target_mask_gt=box_frame.target_mask_gt)
    result, cands = _plan(frame)
    assert result.status == 'ok' and np.isfinite(result.best.contact_world).all()
    assert np.isfinite(cands.contacts_world).all()


def test_perception_grasp_is_deterministic_and_seed_dependent(box_frame):
    a, ca = _plan(box_frame, seed=3)
    b, cb = _plan(box_frame, seed=3)
    c, cc = _plan(box_frame, seed=4)
    assert np.array_equal(a.best.contact_world, b.best.contact_world) and a.rejections == b.rejections
    assert np.array_equal(ca.contacts_world, cb.contacts_world)
    assert not np.array_equal(ca.contacts_world, cc.contacts_world)  # another sample of the mask
    assert c.status == 'ok'
    d = SuctionGraspPlanner().plan(box_frame.depth_m, box_frame.target_mask_gt, box_frame.intrinsics,
                                   box_frame.T_world_camera)  # rng=None: the documented default_rng(0)
    e, _ = _plan(box_frame, seed=0)
    assert np.array_equal(d.best.contact_world, e.best.contact_world)


def test_perception_grasp_quality_threshold_and_is_graspable(box_frame):
    planner = SuctionGraspPlanner()
    assert planner.is_graspable(box_frame)
    assert not planner.is_graspable(box_frame, mask=np.zeros_like(box_frame.target_mask_gt))
    strict = SuctionGraspPlanner(SuctionGraspParams(quality_threshold=1.01))
    assert not strict.is_graspable(box_frame)
    frame = RGBDFrame(box_frame.rgb, box_frame.depth_m, box_frame.intrinsics, box_frame.T_world_camera)
    with pytest.raises(ValueError):
        planner.is_graspable(frame)


def test_perception_grasp_bulb_on_tabletop_and_pose_matrix():
    T = look_at_pose(np.array([0.12, -0.05, 0.45]), np.array([0.0, 0.0, 0.03]))
    frame = tabletop_scene().render(T)
    result, _ = _plan(frame)
    assert result.status == 'ok'
    g = result.best
    # the contact is on the bulb's sphere, the approach points into it (towards the sphere's centre)
    assert abs(np.linalg.norm(g.contact_world - [0.0, 0.0, 0.03]) - 0.03) < 1.5e-3
    assert _angle_deg(g.approach_world, np.array([0.0, 0.0, 0.03]) - g.contact_world) < 5.0
    assert _angle_deg(g.approach_world, T[:3, 2]) <= 15.0
    P = grasp_pose_matrix(g, T)
    assert np.allclose(P[:3, 2], g.approach_world) and np.allclose(P[:3, 3], g.contact_world)
    assert np.allclose(P[:3, :3].T @ P[:3, :3], np.eye(3), atol=1e-9) and np.linalg.det(P[:3, :3]) > 0


def test_perception_grasp_bad_input(box_frame):
    planner = SuctionGraspPlanner()
    with pytest.raises(ValueError):
        planner.plan(box_frame.depth_m[:, :-1], box_frame.target_mask_gt, box_frame.intrinsics, np.eye(4))
    with pytest.raises(ValueError):
        SuctionGraspPlanner(SuctionGraspParams(cup_diameter_m=0.0))


def test_perception_grasp_gripper_model_is_one_dataclass_and_sweeps_exactly():
    from avplug_nodes.core.suction_grasp import DEFAULT_GRIPPER, GripperModel

    p = SuctionGraspParams()
    assert p.gripper == DEFAULT_GRIPPER and np.array_equal(p.gripper_shapes(), DEFAULT_GRIPPER.shapes())
    assert SuctionGraspParams(flange_diameter_m=0.05).gripper == GripperModel(flange_diameter_m=0.05)
    g = DEFAULT_GRIPPER
    # tool frame: lip at the origin, parts behind it (z < 0); the approach sweep is the tool moving back along -z
    pts = np.array([[0.0, 0.0, 0.01],                         # in front of the lip: never inside
                    [0.0, 0.0, -0.01],                        # inside the cup
                    [0.012, 0.0, -0.01],                      # beside the cup (r 7.5 mm), inside the shaft's radius
                    [0.045, 0.0, -0.14],                      # inside the camera body (half x 50 mm)
                    [0.0, 0.045, -0.14],                      # beside it (half y 15 mm)
                    [0.0, 0.028, -0.27],                      # 15 mm behind the flange's end, inside its radius
                    [0.0, 0.0, -0.40]])                       # 145 mm behind the flange's end
    assert g.sweep_hits(pts, (0.0, 0.0, -1.0), 0.0).tolist() == [False, True, False, True, False, False, False]
    # an approach from 30 mm behind: the flange passed through the point just behind it, nothing else changes
    assert g.sweep_hits(pts, (0.0, 0.0, -1.0), 0.03).tolist() == [False, True, False, True, False, True, False]
    assert g.sweep_hits(pts[-1:], (0.0, 0.0, -1.0), 0.15).tolist() == [True]


def test_perception_grasp_blocked_sweep_equals_every_point_tested():
    """The block-culled world-frame test (PointBlocks + sweep_touches) answers exactly what testing every point in
    the tool frame answers, for random tools, directions, lengths and exclusion balls."""
    from avplug_nodes.core.suction_grasp import DEFAULT_GRIPPER, PointBlocks

    rng = np.random.default_rng(4)
    g = DEFAULT_GRIPPER
    agree, touched = 0, 0
    for trial in range(300):
        pts = rng.uniform(-0.25, 0.25, (rng.integers(1, 400), 3))
        blocks = PointBlocks.build(pts, block_m=float(rng.choice([0.01, 0.02, 0.05])))
        assert sorted(map(tuple, blocks.points)) == sorted(map(tuple, pts))
        T = look_at_pose(rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.05, 0.05, 3))
        w = rng.normal(size=3)
        w /= np.linalg.norm(w)
        length = float(rng.uniform(0.0, 0.4))
        centre, radius = (rng.uniform(-0.1, 0.1, 3), float(rng.uniform(0.0, 0.1))) if trial % 2 else (None, 0.0)
        keep = np.ones(len(pts), bool) if centre is None else np.linalg.norm(pts - centre, axis=1) > radius
        q = (pts[keep] - T[:3, 3]) @ T[:3, :3]
        want = bool(g.sweep_hits(q, w, length).any()) if len(q) else False
        got = g.sweep_touches(blocks, T, w, length, exclude_centre=centre, exclude_radius_m=radius)
        agree += got == want
        touched += want
    assert agree == 300 and 30 < touched < 270  # both answers occur


@pytest.mark.parametrize('spread_m', [0.25, 80.0])  # a compact cloud (counting sort) and a far outlier (merge sort)
def test_perception_grasp_point_blocks_layout(spread_m):
    """``PointBlocks.build`` lays points out as its docstring says, on both of its sort paths: grouped by the cell
    of a ``block_m`` grid, cells in row-major order, points in their given order within a cell, each block's centre
    its cell's centre and the radius the farthest point's distance from its centre (the numpy statement below)."""
    from avplug_nodes.core.suction_grasp import PointBlocks

    rng = np.random.default_rng(11)
    for trial in range(20):
        pts = rng.uniform(-0.25, 0.25, (int(rng.integers(1, 3000)), 3))
        pts[0] = rng.uniform(-spread_m, spread_m, 3)
        block_m = float(rng.choice([0.01, 0.02, 0.04]))
        blocks = PointBlocks.build(pts, block_m)
        cell = np.floor(pts / block_m).astype(np.int64)
        order = np.lexsort(cell.T[::-1])  # row-major cells; lexsort is stable: given order within a cell
        assert np.array_equal(blocks.points, pts[order]), trial
        first = np.flatnonzero(np.r_[True, np.any(np.diff(cell[order], axis=0) != 0, axis=1)])
        assert np.array_equal(blocks.starts, np.r_[first, len(pts)]), trial
        assert np.array_equal(blocks.centres, (cell[order][first] + 0.5) * block_m), trial
        centre_of_point = np.repeat(blocks.centres, np.diff(blocks.starts), axis=0)
        assert blocks.radius_m == np.linalg.norm(blocks.points - centre_of_point, axis=1).max(), trial
    empty = PointBlocks.build(np.zeros((0, 3)))
    assert empty.points.shape == (0, 3) and empty.starts.tolist() == [0] and empty.radius_m == 0.0
    # points the keys cannot hold are refused with the reason, not blocked wrongly
    with pytest.raises(ValueError, match='not finite'):
        PointBlocks.build(np.array([[0.0, 0.0, np.nan]]))
    with pytest.raises(ValueError, match='too many cells'):
        PointBlocks.build(np.array([[0.0, 0.0, 0.0], [1e8, 1e8, 1e8]]), 0.001)



def test_perception_grasp_approaches_touch_equals_one_sweep_per_contact():
    """``approaches_touch`` (K approaches in one kernel call, the view planner's tool test) answers, approach by
    approach, what ``sweep_first_touch`` answers for the tool at the contact moving back along its axis, with the
    same exclusion ball about each contact and the same shrink."""
    from avplug_nodes.core.suction_grasp import DEFAULT_GRIPPER, PointBlocks

    rng = np.random.default_rng(7)
    g = DEFAULT_GRIPPER
    touched = total = 0
    for trial in range(40):
        blocks = PointBlocks.build(rng.uniform(-0.25, 0.25, (rng.integers(1, 300), 3)), block_m=0.03)
        k = int(rng.integers(1, 12))
        contacts = rng.uniform(-0.1, 0.1, (k, 3))
        Rs = np.stack([look_at_pose(c - 0.3 * rng.normal(size=3), c)[:3, :3] for c in contacts])
        lengths = rng.uniform(-0.05, 0.4, k)  # a negative length tests the tool at the contact only
        radius, grow = float(rng.uniform(0.0, 0.03)), float(rng.choice([0.0, -0.01, 0.005]))
        got = g.approaches_touch(blocks, contacts, Rs, lengths, radius, grow)
        for j in range(k):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = Rs[j], contacts[j]
            want = g.sweep_first_touch(blocks, T, (0.0, 0.0, -1.0), max(lengths[j], 0.0), contacts[j], radius,
                                       grow) >= 0
            assert got[j] == want, (trial, j)
            touched += want
            total += 1
    assert 0.1 * total < touched < 0.9 * total  # both answers occur
    assert g.approaches_touch(blocks, np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0)).shape == (0,)

def _noisy(frame: RGBDFrame, sigma_m: float, seed: int = 1) -> RGBDFrame:
    """The frame with white axial depth noise (a structured-light sensor's per-pixel noise, ~1.2-1.5 mm at
    0.4-0.7 m: Nguyen et al. 2012; sim_bridge.sensing models it)."""
    rng = np.random.default_rng(seed)
    depth = (frame.depth_m + rng.normal(0.0, sigma_m, frame.depth_m.shape)).astype(np.float32)
    return RGBDFrame(frame.rgb, depth, frame.intrinsics, frame.T_world_camera, frame.stamp_ns,
                     frame.target_mask_gt)


def test_perception_grasp_depth_smoothing_reads_a_noisy_face_as_flat(box_frame):
    """1.3 mm of white depth noise is more than the 1 mm ring residual of q = 0.75: unsmoothed, the planner reads
    the noise as curvature (noisy normals fail psi, rings fail planarity). ``depth_smoothing_px`` averages the target's
    depth over a box of valid target pixels first: the top face is flat again, and the approach is straight into it."""
    noisy = _noisy(box_frame, 0.0013)
    raw, raw_cands = _plan(noisy)
    smoothed, cands = _plan(noisy, SuctionGraspParams(depth_smoothing_px=2))
    assert smoothed.status == 'ok' and smoothed.best.quality >= 0.9
    g = smoothed.best
    assert abs(g.contact_world[2] - 0.05) < 1.5e-3 and _angle_deg(g.approach_world, [0.0, 0.0, -1.0]) < 3.0
    assert _passed(cands).sum() > 5 * max(_passed(raw_cands).sum(), 1)
    assert raw.status != 'ok' or raw.best.quality < smoothed.best.quality
    # exact depth: smoothing over the face changes nothing that matters (a flat face stays flat)
    exact, _ = _plan(box_frame, SuctionGraspParams(depth_smoothing_px=2))
    assert exact.status == 'ok' and exact.best.quality >= 0.95


def test_perception_grasp_depth_smoothing_never_mixes_in_background_or_holes(box_frame):
    """The box mean runs over valid target pixels only: the face's depth at its border is not pulled toward the
    table behind it, and a hole stays a hole."""
    from avplug_nodes.core.suction_grasp import _smoothed_depth

    depth = box_frame.depth_m.copy()
    mask = box_frame.target_mask_gt.copy()
    depth[240, 320] = np.nan  # a dropout inside the face
    valid = mask & np.isfinite(depth)
    out = _smoothed_depth(depth, valid, 3)
    assert np.isnan(out[240, 320])
    np.testing.assert_array_equal(out[~valid & np.isfinite(depth)], depth[~valid & np.isfinite(depth)])
    # every smoothed target depth lies within the range of the target's own depths (no table depth mixed in)
    assert out[valid].max() <= depth[valid].max() + 1e-6 and out[valid].min() >= depth[valid].min() - 1e-6
    with pytest.raises(ValueError, match='depth_smoothing_px'):
        SuctionGraspParams(depth_smoothing_px=-1)


def test_perception_grasp_discounts_the_sensors_axial_noise_from_the_ring_residual(box_frame):
    """White axial noise of the sensor model's size (sigma(0.4 m) = 1.2 mm, Nguyen et al. 2012) makes a flat face's
    ring residual ~1.1 mm, below q = 0.75 by itself. Told its sensor's noise (``depth_noise_*``), the planner finds
    the face again and approaches straight into it. On exact depth the
    discount only raises q, and no ring that was far from planar (q <= 0.5: across the box's edges) passes with it."""
    from avplug_msgs_py.sensor_spec import axial_noise_sigma_m
    from sim_bridge.sensing import SensingParams

    assert axial_noise_sigma_m(0.5) == pytest.approx(0.0012 + 0.0019 * 0.01)
    sim = SensingParams()  # the simulator's noise model and the planner's discount read the same constants
    assert (sim.axial_base_m, sim.axial_quad_m_per_m2, sim.axial_z0_m) == (
        NGUYEN_AXIAL_BASE_M, NGUYEN_AXIAL_QUAD_M_PER_M2, NGUYEN_AXIAL_Z0_M)
    discount = dict(SENSOR_NOISE, normal_noise_allowance_sigmas=0.0)  # the discount alone, not the allowance
    noisy = _noisy(box_frame, float(axial_noise_sigma_m(0.42)))
    raw, raw_cands = _plan(noisy)
    told, cands = _plan(noisy, SuctionGraspParams(**discount))
    assert told.status == 'ok' and told.best.quality >= 0.75
    assert _angle_deg(told.best.approach_world, [0.0, 0.0, -1.0]) < 5.0
    assert _passed(cands).sum() > 3 * max(_passed(raw_cands).sum(), 1)  # measured: 250 against 57 of 1,000
    exact, exact_cands = _plan(box_frame)
    exact_told, told_cands = _plan(box_frame, SuctionGraspParams(**discount))  # same candidates: same normals
    q0, q1 = exact_cands.quality, told_cands.quality
    both = np.isfinite(q0) & np.isfinite(q1)
    assert both.sum() > 100 and np.all(q1[both] >= q0[both] - 1e-12)
    far_from_planar = both & (q0 <= 0.5)
    assert far_from_planar.sum() > 10 and np.all(q1[far_from_planar] < 0.75)
    assert exact.status == exact_told.status == 'ok'


def test_perception_grasp_smoothed_depth_discounts_only_the_noise_the_mean_leaves(box_frame):
    """With ``depth_smoothing_px`` the ring points are means of about (2 h + 1)^2 noisy pixels, so the noise left in
    the ring's residual is sigma^2 / n, not the raw sensor's sigma^2 (1.4 mm^2 at 0.4 m, more than q = 0.75's whole
    1 mm^2 budget). On exact depth the discount may then lift a ring's q by a hair only: a ring across the box's
    edge (q 0.3-0.7 without the discount) stays where it was instead of reading as flat."""
    discount = dict(SENSOR_NOISE, normal_noise_allowance_sigmas=0.0)  # the discount alone, not the allowance
    _, plain = _plan(box_frame, SuctionGraspParams(depth_smoothing_px=2))
    _, told = _plan(box_frame, SuctionGraspParams(depth_smoothing_px=2, **discount))
    q0, q1 = plain.quality, told.quality
    both = np.isfinite(q0) & np.isfinite(q1)  # same normals and rings: the discount only changes q
    curved = both & (q0 >= 0.3) & (q0 <= 0.7)
    assert curved.sum() > 5
    assert np.all(q1[both] >= q0[both] - 1e-12)
    # measured: the raw sigma^2 lifted them by 0.06-0.15, 9 of 17 to >= 0.75
    assert np.all(q1[curved] - q0[curved] < 0.02)
    assert np.all(q1[curved] < 0.75)


def test_perception_grasp_noise_allowance_widens_only_the_pixel_normals_prefilter(box_frame):
    """With 1.3 mm of axial noise the 4 mm central-difference normals tilt by ~13 deg per image axis, so a psi test
    on them turns away half of a face that looks straight at the camera (measured: 462 of 1,000 as ``normal_angle``).
    ``normal_noise_allowance_sigmas`` widens that prefilter by the normal's own noise; the ring's fitted axis still
    has to lie within psi, so a face seen from 20 deg off its normal passes no more than a few rings and no ring
    whose axis is off psi. Without a noise model the option changes nothing."""
    from avplug_msgs_py.sensor_spec import axial_noise_sigma_m

    noisy = _noisy(box_frame, float(axial_noise_sigma_m(0.42)))
    plain, plain_cands = _plan(noisy, SuctionGraspParams(normal_noise_allowance_sigmas=0.0, **SENSOR_NOISE))
    wide, wide_cands = _plan(noisy, SuctionGraspParams(**SENSOR_NOISE))  # the default: 2.5 sigma
    assert SuctionGraspParams().normal_noise_allowance_sigmas == 2.5
    assert plain.status == wide.status == 'ok'
    assert _passed(wide_cands).sum() > 1.8 * _passed(plain_cands).sum()  # measured: 561 against 250
    assert (wide_cands.code == CANDIDATE_CODES.index('normal_angle')).sum() < 50
    assert _angle_deg(wide.best.approach_world, [0.0, 0.0, -1.0]) < 6.0  # straight into the top face
    optical_axis = box_frame.T_world_camera[:3, 2]
    for cands in (plain_cands, wide_cands):
        ok = _passed(cands)
        cos = cands.approaches_world[ok] @ optical_axis
        assert np.all(np.degrees(np.arccos(np.clip(cos, -1, 1))) <= 15.0 + 1e-9)
    # the face 20 deg off the optical axis: the ring's axis still decides
    oblique = _box_seen_from([0.145, 0.0, 0.45])
    _, oblique_cands = _plan(_noisy(oblique, float(axial_noise_sigma_m(0.42))),
                             SuctionGraspParams(**SENSOR_NOISE))
    assert _passed(oblique_cands).sum() <= 10  # measured: 6, against 561 head-on
    assert (oblique_cands.code == CANDIDATE_CODES.index('approach_angle')).sum() > 400
    # no noise model: the same plan, candidate for candidate
    base = _plan(noisy, SuctionGraspParams(normal_noise_allowance_sigmas=0.0))[1]
    other = _plan(noisy)[1]
    np.testing.assert_array_equal(base.code, other.code)
    np.testing.assert_array_equal(base.quality, other.quality)


def test_perception_grasp_rank_sight_prefers_the_approach_along_the_line_of_sight():
    """Among equal-quality grasps on one flat face, ``rank_sight_bin_deg`` picks a contact whose line of sight from
    the camera lies along its approach (one bin of the best that passed), where the tool's path is what the camera
    saw; off (the default), the contact nearest the visible target's centroid, here 12 deg off its line of sight."""
    scene = _table(SyntheticScene())
    scene.add_box((0.3, 0.3, 0.05), (0.0, 0.0, 0.025), RED, is_target=True)
    camera_m = np.array([0.1, 0.0, 0.45])  # above x = 0.1 of the top face, looking at its centre
    frame = scene.render(look_at_pose(camera_m, np.array([0.0, 0.0, 0.05])))

    def sight_deg(contact, approach) -> float:
        return _angle_deg(np.asarray(contact) - camera_m, approach)

    off, _ = _plan(frame)
    on, cands = _plan(frame, SuctionGraspParams(rank_sight_bin_deg=2.0))
    assert off.status == on.status == 'ok' and on.best.quality == pytest.approx(off.best.quality, abs=1e-3)
    assert sight_deg(off.best.contact_world, off.best.approach_world) > 8.0
    passed = [sight_deg(c, a) for c, a in zip(cands.contacts_world[_passed(cands)],
                                              cands.approaches_world[_passed(cands)])]
    assert sight_deg(on.best.contact_world, on.best.approach_world) < min(passed) + 2.0 < 4.0
