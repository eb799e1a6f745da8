"""Suction grasp planner, step 5 (issue 12): the approach and the lift swept against the workcell and the map.

A red box on the table under a top-down camera: its lift is free in the cloud. Workcell faces (the counter's wall
cabinet above it), occupied voxels the current frame does not show, and unknown voxels next to occupied ones each
block it, and the plan names which. Voxel blocks, the pruning shortcut and the cost stay exact / bounded."""
from __future__ import annotations

import numpy as np
import pytest

from avplug_msgs_py.camera_model import depth_to_world_points
from avplug_nodes.core.occupancy_map import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from avplug_nodes.core.sphere import look_at_pose
from avplug_nodes.core.suction_grasp import (CANDIDATE_CODES, MAP_REJECTIONS, GripperModel, PointBlocks,
                                             SuctionGraspParams, SuctionGraspPlanner)
from sim_bridge.bench.grasp_bench import SyntheticScene

RED = (200, 25, 30)
GREY = (150, 150, 140)
BOUNDS = ((-0.2, -0.2, -0.05), (0.2, 0.2, 0.75))


@pytest.fixture(scope='module')
def frame():
    """A red 80 x 60 x 50 mm box at the origin on the table, camera 0.45 m above it looking down."""
    scene = SyntheticScene()
    scene.add_box((0.4, 0.4, 0.02), (0.0, 0.0, -0.01), GREY)
    scene.add_box((0.08, 0.06, 0.05), (0.0, 0.0, 0.025), RED, is_target=True)
    return scene.render(look_at_pose(np.array([0.01, 0.0, 0.45]), np.array([0.0, 0.0, 0.05])))


def _plan(frame, occupancy=None, **params):
    planner = SuctionGraspPlanner(SuctionGraspParams(**params))
    return planner.plan_with_candidates(frame.depth_m, frame.target_mask_gt, frame.intrinsics, frame.T_world_camera,
                                        np.random.default_rng(0), occupancy=occupancy)


def _frame_map(frame, resolution_m=0.01) -> OccupancyMap:
    occ = OccupancyMap(*BOUNDS, resolution_m=resolution_m)
    occ.insert_scan(depth_to_world_points(frame.depth_m, frame.intrinsics, frame.T_world_camera),
                    frame.T_world_camera[:3, 3])
    return occ


def _free_map(resolution_m=0.01) -> tuple[OccupancyMap, np.ndarray]:
    occ = OccupancyMap(*BOUNDS, resolution_m=resolution_m)
    return occ, np.full(occ.shape, FREE, dtype=np.int8)


def _index(occ, p):
    return tuple(np.floor((np.asarray(p) - occ.origin_m) / occ.resolution_m).astype(int))


def test_grasp_map_free_scene_is_unchanged_and_the_cabinet_blocks_the_lift(frame):
    alone, _ = _plan(frame)
    assert alone.status == 'ok'
    table, _ = _plan(frame, workcell='tabletop')  # the table is under the box: nothing changes
    assert table.status == 'ok' and np.allclose(table.best.contact_world, alone.best.contact_world)
    # the counter's wall cabinet (z >= 0.5 m over x <= 0.1 m): with the camera 0.45 m up, the wrist behind it is
    # already inside the cabinet, so no approach from there is possible
    inside, _ = _plan(frame, workcell='counter')
    assert inside.status == 'no_grasp' and inside.rejections.get('approach_blocked_workcell', 0) > 0
    # from 0.34 m the robot fits under the cabinet, but the gripper's back end rises into it during the lift
    scene = SyntheticScene()
    scene.add_box((0.4, 0.4, 0.02), (0.0, 0.0, -0.01), GREY)
    scene.add_box((0.08, 0.06, 0.05), (0.0, 0.0, 0.025), RED, is_target=True)
    low = scene.render(look_at_pose(np.array([0.01, 0.0, 0.34]), np.array([0.0, 0.0, 0.05])))
    assert _plan(low)[0].status == 'ok'
    counter, cands = _plan(low, workcell='counter')
    assert counter.status == 'no_grasp' and counter.rejections.get('lift_blocked_workcell', 0) > 0
    assert 'approach_blocked_workcell' not in counter.rejections
    assert 'chosen' not in {CANDIDATE_CODES[c] for c in cands.code}
    short, _ = _plan(low, workcell='counter', extraction_m=0.1)  # a shorter lift stays below it
    assert short.status == 'ok'


def test_grasp_map_occupied_voxels_the_frame_does_not_show_block_the_approach(frame):
    occ, states = _free_map()
    states[_index(occ, (0.0, 0.0, 0.30))] = OCCUPIED  # e.g. seen from an earlier view, now hidden: on the path
    occ_map = OccupancyMap.from_states(states, occ.origin_m, occ.resolution_m)
    r, _ = _plan(frame, occ_map)
    # one voxel on the axis blocks the central grasps; one whose tool passes beside it is still found
    alone, _ = _plan(frame)
    assert r.status == 'ok' and r.rejections.get('approach_blocked_occupied', 0) > 0
    assert not np.allclose(r.best.contact_world, alone.best.contact_world)
    slab = states.copy()
    for x in np.arange(-0.09, 0.1, 0.01):
        for y in np.arange(-0.09, 0.1, 0.01):
            slab[_index(occ, (x, y, 0.30))] = OCCUPIED  # a shelf between camera and box
    r2, _ = _plan(frame, OccupancyMap.from_states(slab, occ.origin_m, occ.resolution_m))
    assert r2.status == 'no_grasp' and set(r2.rejections) & set(MAP_REJECTIONS) == {'approach_blocked_occupied'}
    off, _ = _plan(frame, OccupancyMap.from_states(slab, occ.origin_m, occ.resolution_m), check_map=False)
    assert off.status == 'ok'


def test_grasp_map_unknown_voxels_count_by_mode(frame):
    occ, states = _free_map()
    # an occluder's unseen back: one occupied voxel and the unknown ones next to it, across the approach
    states[_index(occ, (0.06, 0.0, 0.25))] = OCCUPIED
    for x in np.arange(-0.05, 0.06, 0.01):
        for y in np.arange(-0.05, 0.06, 0.01):
            states[_index(occ, (x, y, 0.25))] = UNKNOWN
    states[_index(occ, (0.06, 0.0, 0.25))] = OCCUPIED
    shadow = OccupancyMap.from_states(states, occ.origin_m, occ.resolution_m)
    none, _ = _plan(frame, shadow, map_unknown='none')
    near, _ = _plan(frame, shadow, map_unknown='near_occupied')
    everything, _ = _plan(frame, shadow, map_unknown='all')
    assert none.status == 'ok'
    assert everything.rejections.get('approach_blocked_unknown', 0) > 0
    # 'near_occupied' counts only the unknown voxels within reach (1 cm) of the occupied one
    assert near.rejections.get('approach_blocked_unknown', 0) <= everything.rejections['approach_blocked_unknown']
    far, _ = _plan(frame, shadow, map_unknown='near_occupied', map_unknown_reach_m=0.2)
    assert far.rejections.get('approach_blocked_unknown', 0) == everything.rejections['approach_blocked_unknown']


def test_grasp_map_of_the_frame_itself_blocks_only_with_all_unknown(frame):
    """From one view, the space beside the camera outside its frustum (which the wrist and camera body sweep
    through on the approach) and above it (which the lift rises into) is unknown. 'all' rejects every grasp for
    that; the default ('near_occupied') does not, since nothing seen is near it."""
    occ = _frame_map(frame)
    default, _ = _plan(frame, occ)
    assert default.status == 'ok'
    strict, _ = _plan(frame, occ, map_unknown='all')
    assert strict.status == 'no_grasp'
    assert strict.rejections.get('approach_blocked_unknown', 0) + strict.rejections.get('lift_blocked_unknown', 0) > 0


def test_grasp_map_pruned_candidates_are_each_really_blocked(frame):
    """The shortcut (a voxel that stopped a better grasp stops the later ones whose sweep it lies in) never labels
    a free grasp blocked: every map-labelled candidate has a blocking obstacle of its own."""
    occ = _frame_map(frame)
    params = SuctionGraspParams(map_unknown='all')
    planner = SuctionGraspPlanner(params)
    r, cands = planner.plan_with_candidates(frame.depth_m, frame.target_mask_gt, frame.intrinsics,
                                            frame.T_world_camera, np.random.default_rng(0), occupancy=occ)
    codes = np.array([CANDIDATE_CODES[c] for c in cands.code])
    labelled = np.flatnonzero(np.isin(codes, MAP_REJECTIONS))
    assert labelled.size > 20
    T = frame.T_world_camera
    R, t = T[:3, :3], T[:3, 3]
    contacts_cam = (cands.contacts_world[labelled] - t) @ R
    approaches_cam = cands.approaches_world[labelled] @ R
    sweeps = planner._map_sweeps(occ, T, contacts_cam, approaches_cam, cands.contacts_world[labelled])
    assert all(sweeps.first_block(j) is not None for j in range(labelled.size))


def test_grasp_map_voxel_blocks_are_the_voxel_centres_and_sweeps_agree():
    rng = np.random.default_rng(3)
    mask = rng.random((13, 9, 11)) < 0.2
    corner, res = np.array([-0.05, 0.02, 0.0]), 0.01
    blocks = PointBlocks.from_voxels(mask, corner, res)
    centres = corner + (np.argwhere(mask) + 0.5) * res
    shuffled = PointBlocks.from_voxel_indices(rng.permutation(np.argwhere(mask)), corner, res)
    assert np.array_equal(shuffled.points, blocks.points) and np.array_equal(shuffled.starts, blocks.starts)
    assert np.array_equal(shuffled.centres, blocks.centres) and shuffled.radius_m == blocks.radius_m
    assert sorted(map(tuple, np.round(blocks.points, 9))) == sorted(map(tuple, np.round(centres, 9)))
    for b in range(len(blocks.centres)):  # every point lies within the block's radius of its centre
        pts = blocks.points[blocks.starts[b]:blocks.starts[b + 1]]
        assert np.all(np.linalg.norm(pts - blocks.centres[b], axis=1) <= blocks.radius_m + 1e-12)
    g = GripperModel()
    generic = PointBlocks.build(centres)
    for k in range(40):
        T = np.eye(4)
        T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0] * np.array([1, 1, 1])
        if np.linalg.det(T[:3, :3]) < 0:
            T[:3, 0] *= -1
        T[:3, 3] = corner + rng.random(3) * 0.12
        d = rng.normal(size=3)
        for grow in (0.0, -0.006, 0.004):
            a = g.sweep_first_touch(blocks, T, d, 0.05, grow_m=grow) >= 0
            b_ = g.sweep_first_touch(generic, T, d, 0.05, grow_m=grow) >= 0
            assert a == b_


def _with_holes(frame, holes: np.ndarray):
    import dataclasses

    depth = np.where(np.isfinite(frame.depth_m), frame.depth_m, 1.0).astype(np.float32)  # a floor 1 m down
    depth[holes] = np.nan
    return dataclasses.replace(frame, depth_m=depth)


def test_grasp_no_return_points_lie_on_the_rays_of_blobs_only(frame):
    from avplug_nodes.core.suction_grasp import no_return_points

    holes = np.zeros(frame.depth_m.shape, dtype=bool)
    holes[40:200, 40:200] = True  # a blob: a surface too close to return
    holes[300:, 600:610] = True  # a 10 px band, as a projector shadow leaves
    K = frame.intrinsics
    pts = no_return_points(_with_holes(frame, holes).depth_m, K, 0.35, 0.125, 25.0, 2, 0.01)
    assert len(pts) and np.all((pts[:, 2] >= 0.125 - 1e-9) & (pts[:, 2] <= 0.35 + 1e-9))
    u = pts[:, 0] / pts[:, 2] * K.fx + K.cx
    v = pts[:, 1] / pts[:, 2] * K.fy + K.cy
    assert np.all((u > 40 + 25) & (u < 200 - 25) & (v > 40 + 25) & (v < 200 - 25))  # the blob's inside only
    no_holes = _with_holes(frame, np.zeros_like(holes)).depth_m
    assert len(no_return_points(no_holes, K, 0.35, 0.125, 25.0, 2, 0.01)) == 0  # no holes, no points
    assert len(no_return_points(_with_holes(frame, holes).depth_m, K, 0.1, 0.125, 25.0, 2, 0.01)) == 0


def test_grasp_no_return_blobs_whose_rays_leave_the_known_workcell_do_not_count(frame):
    """With the workcell known, a blob whose rays meet none of its faces (the open room past the table's edge, out of
    the sensor's range) is explained without a surface in front of the camera and gives no obstacle points; a blob
    whose rays would meet the table still does (something nearer hides the table there)."""
    from avplug_nodes.core.suction_grasp import no_return_points
    from avplug_nodes.core.workcell import first_hit_distance_m

    K = frame.intrinsics
    T = look_at_pose(np.array([0.0, 0.0, 0.45]), np.array([0.45, 0.0, 0.0]))  # looking past the table's +x edge
    vs, us = np.mgrid[0:K.height, 0:K.width]
    rays = np.stack([(us - K.cx) / K.fx, (vs - K.cy) / K.fy, np.ones(us.shape)], axis=-1).reshape(-1, 3)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    on_table = np.isfinite(first_hit_distance_m('tabletop', T[:3, 3], rays @ T[:3, :3].T)).reshape(us.shape)
    assert on_table.mean() > 0.2 and (~on_table).mean() > 0.2, 'the view must see the table and past its edge'

    def depth_with_holes(holes):
        return np.where(holes, np.nan, 1.0).astype(np.float32)

    def blind_points(holes, **workcell):
        return no_return_points(depth_with_holes(holes), K, 0.35, 0.125, 25.0, 2, 0.01, **workcell)

    assert len(blind_points(~on_table)) > 0  # without the workcell the void's holes are blobs like any other
    assert len(blind_points(~on_table, workcell='tabletop', T_world_camera=T)) == 0  # with it: explained
    ys, xs = np.nonzero(on_table)
    cy, cx = int(np.median(ys)), int(np.median(xs))
    blob = np.zeros(on_table.shape, dtype=bool)
    blob[cy - 60:cy + 60, cx - 60:cx + 60] = True
    blob &= on_table  # a hole where the table should have returned
    pts = blind_points(blob, workcell='tabletop', T_world_camera=T)
    assert len(pts) > 0
    np.testing.assert_array_equal(pts, blind_points(blob))  # ... counts as before
    assert len(blind_points(blob | ~on_table, workcell='tabletop', T_world_camera=T)) > 0


def test_grasp_no_return_physics_explains_a_projector_shadow_but_not_a_surface_too_close(frame):
    """``unexplained_no_return``: left of a foreground step (projector at +x) the shadow band, as wide as the
    step's parallax, is explained; a hole with the background on both sides (a surface too close to return) is not,
    up to its rim; speckle next to returns is edge noise. With the projector on the other side the same band is
    not a shadow."""
    from avplug_nodes.core.suction_grasp import unexplained_no_return

    fx, base = float(frame.intrinsics.fx), 0.075
    depth = np.full((480, 640), 0.8, dtype=np.float32)  # a wall 0.8 m away
    depth[100:300, 300:400] = 0.5  # a box 0.3 m in front of it
    band_px = int(fx * base * (1.0 / 0.5 - 1.0 / 0.8))  # ~32 px
    depth[100:300, 300 - band_px:300] = np.nan  # the box's projector shadow on the wall
    depth[320:380, 100:160] = np.nan  # a surface too close: the wall on both sides
    depth[50, 500] = depth[60, 520] = np.nan  # speckle
    got = unexplained_no_return(depth, fx, base, projector_side=1, edge_px=3.0)
    assert not got[100:300, 300 - band_px:300].any()
    assert got[321:379, 101:159].all() and got.sum() <= 60 * 60  # the hole, its rim included, nothing else
    assert not got[50, 500] and not got[60, 520]
    mirrored = unexplained_no_return(depth, fx, base, projector_side=-1, edge_px=3.0)
    assert mirrored[100:300, 300 - band_px + 4:300 - 4].all()  # a far-side gap is no shadow for a projector at -x
    assert mirrored[321:379, 101:159].all()
    too_wide = depth.copy()
    too_wide[100:300, 300 - 3 * band_px:300] = np.nan  # three times the parallax: more than a shadow
    assert unexplained_no_return(too_wide, fx, base)[100:300, 300 - 3 * band_px:300 - band_px].any()


def test_grasp_no_return_rays_to_known_faces_beyond_range_or_at_grazing_incidence_do_not_count(frame):
    """With the workcell known, a no-return ray whose table face lies beyond the sensor's far limit, or meets it
    at more than the grazing angle, is explained (the sensor loses such a surface), and with the shadow rule one
    whose face lies nearer than the near limit too; the normal of the face met is the table's up."""
    from avplug_nodes.core.suction_grasp import no_return_points
    from avplug_nodes.core.workcell import first_hit

    t, n = first_hit('tabletop', np.array([0.0, 0.0, 0.5]), np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]))
    assert t[0] == pytest.approx(0.5, abs=0.05) and np.allclose(n[0], (0.0, 0.0, 1.0)) and np.isinf(t[1])
    K = frame.intrinsics
    holes = np.full((K.height, K.width), np.nan, dtype=np.float32)  # nothing returns
    down = look_at_pose(np.array([0.0, 0.0, 0.45]), np.array([0.01, 0.0, 0.0]))  # the table 0.45 m below, head-on
    low = look_at_pose(np.array([-0.25, 0.0, 0.08]), np.array([0.25, 0.0, 0.0]))  # ~60-90 deg off the table's normal

    def count(T, **kw):
        return len(no_return_points(holes, K, 0.35, 0.125, 25.0, 4, 0.01, workcell='tabletop', T_world_camera=T,
                                    **kw))

    assert count(down) > 0 and count(down, far_m=1.4, grazing_deg=75.0) == count(down)
    assert count(down, far_m=0.3) == 0  # the table is beyond a 0.3 m range
    assert count(low) > count(low, grazing_deg=75.0) > count(low, grazing_deg=60.0) > 0
    # 'shadow': a known face nearer than the near limit explains its own hole (it is an obstacle of its own)
    close = look_at_pose(np.array([0.0, 0.0, 0.25]), np.array([0.01, 0.0, 0.0]))  # the table 0.25 m below
    assert count(close) > 0 and count(close, explain='shadow') == 0
    assert count(down, explain='shadow') > 0


def test_grasp_a_surface_too_close_to_return_blocks_unless_the_map_knows_it_free(frame):
    """Nothing returns around the box (a surface nearer than the sensor's near limit hides it all): with the
    sensor's near limit set the planner does not send the tool through that blind space; a thin band does not
    count; space the map knows free does not block either."""
    mask = frame.target_mask_gt
    vs, us = np.nonzero(mask)
    holes = np.ones(mask.shape, dtype=bool)
    holes[vs.min() - 30:vs.max() + 31, us.min() - 30:us.max() + 31] = False
    blind = _with_holes(frame, holes)
    assert _plan(blind)[0].status == 'ok'  # off by default: holes are no obstacles
    r, cands = _plan(blind, sensor_near_m=0.35)
    assert r.status == 'no_grasp' and r.rejections.get('approach_blocked_no_return', 0) > 0, r.rejections
    # the view looks at the table only: with the workcell known these holes are where the table should have
    # returned, so they block just the same (the rule's switch changes nothing here)
    for needs in (True, False):
        r_wc, _ = _plan(blind, sensor_near_m=0.35, workcell='tabletop', no_return_needs_workcell=needs)
        assert r_wc.rejections.get('approach_blocked_no_return', 0) > 0, r_wc.rejections
    assert 'approach_blocked_no_return' in {CANDIDATE_CODES[c] for c in cands.code}
    band = np.zeros(mask.shape, dtype=bool)
    band[vs.min():vs.max() + 1, us.min() - 12:us.min() - 2] = True  # a shadow-like band beside the box
    assert _plan(_with_holes(frame, band), sensor_near_m=0.35)[0].status == 'ok'
    occ, states = _free_map()
    free = OccupancyMap.from_states(states, occ.origin_m, occ.resolution_m)
    assert _plan(blind, free, sensor_near_m=0.35)[0].status == 'ok'


def test_grasp_a_map_coarser_than_the_clear_limit_does_not_clear_blind_space(frame):
    """A free voxel only says some ray crossed its cube: a 3 cm map (the seed's resolution when the target is seen)
    does not clear the rays of a no-return blob, a 1 cm map does, and the limit is the user's to set."""
    mask = frame.target_mask_gt
    vs, us = np.nonzero(mask)
    holes = np.ones(mask.shape, dtype=bool)
    holes[vs.min() - 30:vs.max() + 31, us.min() - 30:us.max() + 31] = False
    blind = _with_holes(frame, holes)
    fine, fine_states = _free_map(0.01)
    coarse, coarse_states = _free_map(0.03)
    fine_free = OccupancyMap.from_states(fine_states, fine.origin_m, fine.resolution_m)
    coarse_free = OccupancyMap.from_states(coarse_states, coarse.origin_m, coarse.resolution_m)
    assert _plan(blind, fine_free, sensor_near_m=0.35)[0].status == 'ok'
    r, _ = _plan(blind, coarse_free, sensor_near_m=0.35)
    assert r.status == 'no_grasp' and r.rejections.get('approach_blocked_no_return', 0) > 0, r.rejections
    assert _plan(blind, coarse_free, sensor_near_m=0.35, no_return_map_clear_res_m=0.03)[0].status == 'ok'


def _slab_with_hole(resolution_m=0.03) -> OccupancyMap:
    """A 3 cm slab of occupied voxels 0.185 m below the camera with a one-voxel hole over the box (mapped from an
    earlier view: the current frame, which sees the box through it, holds none of its voxels)."""
    occ, states = _free_map(resolution_m)
    k = _index(occ, (0.0, 0.0, 0.265))[2]
    hole = _index(occ, (-0.005, -0.005, 0.265))
    states[:, :, k] = OCCUPIED
    states[hole] = FREE
    return OccupancyMap.from_states(states, occ.origin_m, occ.resolution_m)


def test_grasp_occupied_voxels_in_the_blind_zone_block_without_the_half_voxel_shrink(frame):
    """The near-limit rule alone (``map_exact_where_unseen`` off): the gripper shrunk by half a voxel (and the 5 mm
    margin) passes through the slab's hole, but nearer than the sensor's near limit nothing in the frame checks
    that space, so there a voxel blocks once its centre lies in the gripper shrunk by the margin alone (the camera
    body's 50 mm half width then reaches the hole's rim). The same slab beyond the near limit keeps the coarser
    test."""
    slab = _slab_with_hole()
    seen, _ = _plan(frame, slab, map_exact_where_unseen=False)
    assert seen.status == 'ok', seen.rejections
    assert np.linalg.norm(seen.best.contact_world[:2] - (-0.005, -0.005)) < 0.02  # through the hole
    near, cands = _plan(frame, slab, sensor_near_m=0.35, map_exact_where_unseen=False)
    assert near.status == 'no_grasp' and near.rejections.get('approach_blocked_occupied', 0) > 0, near.rejections
    assert 'approach_blocked_no_return' not in near.rejections  # the frame has no holes: the voxels stopped it
    assert _plan(frame, sensor_near_m=0.35)[0].status == 'ok'
    assert 'chosen' not in {CANDIDATE_CODES[c] for c in cands.code}
    # the slab lies farther than 0.14 m + half a voxel diagonal
    beyond, _ = _plan(frame, slab, sensor_near_m=0.14, map_exact_where_unseen=False)
    assert beyond.status == 'ok' and np.allclose(beyond.best.contact_world, seen.best.contact_world)


def test_grasp_occupied_voxels_the_frame_does_not_hold_block_without_the_half_voxel_shrink(frame):
    """``map_exact_where_unseen`` (default): the slab's voxels hold no point of the current frame, so the
    half-voxel allowance (which trusts the cloud to check the voxel's surface exactly) does not apply there, without
    a near limit too: they are tested as cubes (the gripper grown by half a voxel edge less the margin). A map of
    the frame itself (every occupied voxel holds its points) plans as before; one voxel that holds a cloud point
    keeps the half-voxel test while the others lose it."""
    from avplug_nodes.core.suction_grasp import _map_obstacle_blocks

    slab = _slab_with_hole()
    r, _ = _plan(frame, slab, map_see_through=False)  # the frame sees through the slab: not asked here
    assert r.status == 'no_grasp' and r.rejections.get('approach_blocked_occupied', 0) > 0, r.rejections
    assert _plan(frame, slab, map_exact_where_unseen=False)[0].status == 'ok'
    own = _frame_map(frame, 0.03)
    a, _ = _plan(frame, own)
    b, _ = _plan(frame, own, map_exact_where_unseen=False)
    assert a.status == b.status == 'ok' and np.allclose(a.best.contact_world, b.best.contact_world)
    assert a.rejections == b.rejections
    # the classification itself: a cloud point in one slab voxel keeps that voxel in the half-voxel set
    p = SuctionGraspParams()
    contact = np.array([[0.0, 0.0, 0.05]])
    camera = np.array([0.01, 0.0, 0.45])
    inside = np.array([[0.05, 0.03, 0.265]])
    seen_c, _, _, res, blind_c = _map_obstacle_blocks(slab, GripperModel(), contact, camera, p, np.zeros((0, 3)),
                                                      None, inside)[:5]
    voxel = slab.origin_m + (np.floor((inside[0] - slab.origin_m) / res) + 0.5) * res
    assert len(seen_c.points) == 1 and np.allclose(seen_c.points[0], voxel)
    assert len(blind_c.points) > 10 and not np.any(np.all(np.isclose(blind_c.points, voxel), axis=1))
    all_c, _, _, _, none_c = _map_obstacle_blocks(slab, GripperModel(), contact, camera, p, np.zeros((0, 3)))[:5]
    assert len(none_c.points) == 0 and len(all_c.points) == len(blind_c.points) + 1


def _without_returns_off_target(frame):
    """The frame with no return wherever it sees anything but the target (a dropout everywhere else)."""
    import dataclasses

    depth = frame.depth_m.copy()
    depth[~frame.target_mask_gt] = np.nan
    return dataclasses.replace(frame, depth_m=depth)


def test_grasp_occupied_voxels_the_frame_sees_through_count_as_checked():
    """``map_see_through`` (default): the slab lies only in the map (an earlier view's stale voxels); every ray of
    the current frame through its voxels returns from the table or the box beyond them (the table fills the image
    here), so the frame has checked them and the grasp through the hole plans as without the slab. Where the frame
    has no return (the table's pixels dropped) nothing checks the slab's voxels, and they block as unseen cubes
    again."""
    scene = SyntheticScene()
    scene.add_box((1.2, 1.2, 0.02), (0.0, 0.0, -0.01), GREY)
    scene.add_box((0.08, 0.06, 0.05), (0.0, 0.0, 0.025), RED, is_target=True)
    frame = scene.render(look_at_pose(np.array([0.01, 0.0, 0.45]), np.array([0.0, 0.0, 0.05])))
    assert np.isfinite(frame.depth_m).all()
    slab = _slab_with_hole()
    free = _plan(frame, _free_map(0.03)[0])[0]
    r, _ = _plan(frame, slab)
    assert r.status == 'ok', r.rejections
    assert np.allclose(r.best.contact_world, _plan(frame, slab, map_exact_where_unseen=False)[0].best.contact_world)
    assert free.status == 'ok'
    holes = _without_returns_off_target(frame)
    assert _plan(holes, _free_map(0.03)[0])[0].status == 'ok'  # the holes alone stop nothing without a near limit
    h, _ = _plan(holes, slab)
    assert h.status == 'no_grasp' and h.rejections.get('approach_blocked_occupied', 0) > 0, h.rejections


def test_grasp_cubes_seen_through_need_every_ray_to_return_beyond_them():
    """``cubes_seen_through``: a cube in front of a wall is seen through; one at the wall (within the tolerance
    plus three sigma of the noise), one over a dropout, one partly outside the image or behind the camera is not."""
    from avplug_nodes.core.suction_grasp import cubes_seen_through
    from avplug_nodes.core.types import CameraIntrinsics

    K = CameraIntrinsics(640, 480, 570.0, 570.0, 319.5, 239.5)
    wall = np.full((480, 640), 1.0, dtype=np.float32)
    T = np.eye(4)
    lo = np.array([[-0.015, -0.015, 0.50],   # in front of the wall
                   [-0.015, -0.015, 0.965],  # far side 5 mm before the wall: inside tolerance + 3 sigma
                   [0.40, -0.015, 0.50],     # partly outside the image
                   [-0.015, -0.015, -0.01],  # around the camera
                   [0.10, 0.10, 0.40]])      # in front of the wall, off axis
    assert cubes_seen_through(lo, 0.03, wall, K, T).tolist() == [True, True, False, False, True]
    assert cubes_seen_through(lo, 0.03, wall, K, T, noise_base_m=0.002).tolist() == [True, False, False, False,
                                                                                      True]
    dropout = wall.copy()
    dropout[238:241, 318:321] = np.nan  # a few pixels on the optical axis, behind the first two cubes
    assert cubes_seen_through(lo, 0.03, dropout, K, T, stride_px=1).tolist() == [False, False, False, False, True]
    # moving the camera moves the cubes with it
    T2 = np.eye(4)
    T2[:3, 3] = (0.2, 0.0, 0.1)
    assert cubes_seen_through(lo + T2[:3, 3], 0.03, wall, K, T2).tolist() == [True, True, False, False, True]


def test_grasp_a_voxel_the_frame_sees_through_in_part_keeps_only_its_hidden_cells():
    """``map_see_through_cell_m`` (1 cm): a 3 cm slab voxel behind which a few pixels returned nothing is split into
    27 cells; those whose rays all returned beyond them count as checked, the few behind the dropout stay, as cells,
    and the voxel itself is in neither voxel set. With whole voxels only (0) the voxel stays unseen as a whole."""
    from functools import partial

    from avplug_nodes.core.suction_grasp import _map_obstacle_blocks, cubes_seen_through

    scene = SyntheticScene()
    scene.add_box((1.2, 1.2, 0.02), (0.0, 0.0, -0.01), GREY)
    scene.add_box((0.08, 0.06, 0.05), (0.0, 0.0, 0.025), RED, is_target=True)
    frame = scene.render(look_at_pose(np.array([0.01, 0.0, 0.45]), np.array([0.0, 0.0, 0.05])))
    slab = _slab_with_hole()
    res = slab.resolution_m
    voxel_lo = slab.origin_m + np.array(_index(slab, (0.0, -0.06, 0.27))) * res
    centre_cam = np.linalg.inv(frame.T_world_camera) @ np.r_[voxel_lo + 0.5 * res, 1.0]
    u = int(round(frame.intrinsics.fx * centre_cam[0] / centre_cam[2] + frame.intrinsics.cx))
    v = int(round(frame.intrinsics.fy * centre_cam[1] / centre_cam[2] + frame.intrinsics.cy))
    depth = frame.depth_m.copy()
    depth[v - 3:v + 4, u - 3:u + 4] = np.nan  # a dropout behind the voxel's middle
    see = partial(cubes_seen_through, depth_m=depth, intrinsics=frame.intrinsics,
                  T_world_camera=frame.T_world_camera)
    contact, camera = np.array([[0.0, 0.0, 0.05]]), frame.T_world_camera[:3, 3]
    cloud = depth_to_world_points(depth, frame.intrinsics, frame.T_world_camera)

    def classify(**params):
        return _map_obstacle_blocks(slab, GripperModel(), contact, camera, SuctionGraspParams(**params),
                                    np.zeros((0, 3)), None, cloud, see)

    checked, _, _, _, blind, _, cells, _ = classify()
    in_voxel = np.all((cells.points >= voxel_lo) & (cells.points <= voxel_lo + res), axis=1)
    assert 0 < in_voxel.sum() < 27
    voxel_centre = voxel_lo + 0.5 * res
    for blocks in (checked, blind):
        assert not np.any(np.all(np.isclose(blocks.points, voxel_centre), axis=1))
    _, _, _, _, blind_whole, _, cells_whole, _ = classify(map_see_through_cell_m=0.0)
    assert len(cells_whole.points) == 0
    assert np.any(np.all(np.isclose(blind_whole.points, voxel_centre), axis=1))


def test_grasp_a_voxel_holding_points_but_reaching_out_of_the_image_is_not_trusted_in_the_approach(frame):
    """``map_checked_in_view`` (an option, off by default): the map of the frame itself at 3 cm has table voxels that
    hold points of the frame but reach past the image's edge (the table's rim lies just outside it); the cloud checks
    only their part in view, so the approach no longer trusts them with the half-voxel shrink (they are split into
    cells, the cells in view that hold points checked), while the lift, which rises mostly out of view, still does.
    Off: both trust them."""
    from functools import partial

    from avplug_nodes.core.suction_grasp import _map_obstacle_blocks, cubes_seen_through

    occ = _frame_map(frame, 0.03)
    cloud = depth_to_world_points(frame.depth_m, frame.intrinsics, frame.T_world_camera)
    see = partial(cubes_seen_through, depth_m=frame.depth_m, intrinsics=frame.intrinsics,
                  T_world_camera=frame.T_world_camera)
    res = occ.resolution_m
    occupied = np.argwhere(occ.to_states() == OCCUPIED)
    held = np.isin(np.ravel_multi_index(occupied.T, occ.shape),
                   np.ravel_multi_index(np.floor((cloud - occ.origin_m) / res).astype(int).T, occ.shape))
    in_view = see(occ.origin_m + occupied * res, res, with_in_view=True)[1]
    straddling = occ.origin_m + (occupied[held & ~in_view] + 0.5) * res
    assert len(straddling) > 0
    contact, camera = np.array([[0.0, 0.0, 0.05]]), frame.T_world_camera[:3, 3]

    def classify(**params):
        return _map_obstacle_blocks(occ, GripperModel(), contact, camera, SuctionGraspParams(**params),
                                    np.zeros((0, 3)), None, cloud, see)

    def holds(blocks, points):
        return np.array([np.any(np.all(np.isclose(blocks.points, q), axis=1)) for q in points])

    checked, checked_lift = classify(map_checked_in_view=True)[:2]
    assert not holds(checked, straddling).any() and holds(checked_lift, straddling).all()
    off, off_lift = classify()[:2]
    assert holds(off, straddling).all() and holds(off_lift, straddling).all()
    # the plan on the map of its own frame still finds the same grasp
    a, _ = _plan(frame, occ, map_checked_in_view=True)
    b, _ = _plan(frame, occ)
    assert a.status == b.status == 'ok' and np.allclose(a.best.contact_world, b.best.contact_world)
