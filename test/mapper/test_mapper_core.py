"""OccupancyMap (dense numba backend): exact voxels on analytic scenes, slices, ray casts, reset, wire form."""
from __future__ import annotations

import numpy as np
import pytest

from avplug_nodes.core.occupancy_map import OccupancyMap, logit
from mapper_scenes import cast_scene, expected_log_odds, states_from_log_odds, target_lattice

RES = 0.02
BOUNDS_MIN = (-0.11, -0.11, -0.03)
BOUNDS_MAX = (0.11, 0.11, 0.25)
# faces at voxel centres (multiples of RES) so every endpoint's voxel is unambiguous
BOX = (np.array([-0.04, -0.04, 0.0]), np.array([0.04, 0.04, 0.08]))
ORIGIN_1 = np.array([0.0123, -0.0071, 0.4537])  # above; generic so no ray grazes a voxel edge
ORIGIN_2 = np.array([0.2519, -0.1833, 0.2113])  # oblique, outside the grid in x and y


def small_map(**kw) -> OccupancyMap:
    return OccupancyMap(bounds_min_m=BOUNDS_MIN, bounds_max_m=BOUNDS_MAX, resolution_m=RES, **kw)


def scan(origin, n=61, half=0.16, boxes=(BOX,)):
    return cast_scene(origin, target_lattice(half, n), list(boxes)).astype(np.float32), origin


def test_grid_geometry_puts_z0_mid_layer():
    m = OccupancyMap()
    assert m.shape == (61, 61, 64)
    assert m.voxel_count == 61 * 61 * 64
    np.testing.assert_allclose(m.origin_m, [-0.305, -0.305, -0.035])
    sl = m.support_plane_slice()
    assert abs(sl.z_m) < 1e-12 and sl.states.shape == (61, 61)
    # a point just below z = 0 and one just above land in the same layer
    assert m.states(np.array([[0.0, 0.0, -0.004], [0.0, 0.0, 0.004]])).tolist() == [-1, -1]
    assert m.memory_bytes >= m.voxel_count * 4


@pytest.mark.parametrize('views', [1, 2])
def test_box_on_plane_exact_voxels(views):
    scans = [scan(ORIGIN_1), scan(ORIGIN_2)][:views]
    m = small_map()
    for pts, o in scans:
        m.insert_scan(pts, o)
    expected_lo = expected_log_odds(np.array(m.shape), m.origin_m, RES, [(p.astype(np.float64), o) for p, o in scans])
    expected = states_from_log_odds(expected_lo)
    got = m.to_states()
    assert (got == expected).all(), f'{int((got != expected).sum())} voxels differ'
    np.testing.assert_allclose(m.log_odds(), expected_lo.astype(np.float32), rtol=1e-5, equal_nan=True)
    # hand-checked facts of the scene
    st = m.states(np.array([[0.0, 0.0, 0.08],     # box top centre: occupied
                            [0.0, 0.0, 0.04],     # box interior: never observed
                            [0.0, 0.0, 0.2],      # between camera and box top: free
                            [0.0, 0.0, 0.0]]))    # plane under the box: hidden
    assert st.tolist() == [1, -1, 0, -1]
    counts = m.counts()
    assert counts['occupied'] > 0 and counts['free'] > 0 and counts['unknown'] > 0
    if views == 2:
        # the oblique view sees the +x face of the box: occupied now, unknown after view 1 alone
        assert m.states(np.array([[0.04, 0.0, 0.04]])).tolist() == [1]


def test_second_view_reveals_and_updates_probabilistically():
    m = small_map()
    p1, o1 = scan(ORIGIN_1)
    m.insert_scan(p1, o1)
    lo1 = m.log_odds()
    k_top = np.floor((np.array([0.0, 0.0, 0.08]) - m.origin_m) / RES).astype(int)
    assert lo1[tuple(k_top)] == pytest.approx(logit(0.7), rel=1e-6)
    m.insert_scan(p1, o1)  # the same scan again: hits accumulate, clamped at logit(0.97)
    for _ in range(10):
        m.insert_scan(p1, o1)
    lo = m.log_odds()
    assert lo[tuple(k_top)] == pytest.approx(logit(0.97), rel=1e-6)
    free_k = np.floor((np.array([0.0, 0.0, 0.2]) - m.origin_m) / RES).astype(int)
    assert lo[tuple(free_k)] == pytest.approx(logit(0.12), rel=1e-6)


def test_occupied_wins_and_one_update_per_voxel_per_scan():
    m = small_map()
    o = np.array([0.0, 0.0, 0.2])
    # 50 returns in the same voxel plus a farther one whose ray passes through that voxel
    pts = np.vstack([np.tile([[0.0, 0.0, 0.1]], (50, 1)), [[0.0, 0.0, 0.0]]]).astype(np.float32)
    m.insert_scan(pts, o)
    lo = m.log_odds()
    k = np.floor((np.array([0.0, 0.0, 0.1]) - m.origin_m) / RES).astype(int)
    assert lo[tuple(k)] == pytest.approx(logit(0.7), rel=1e-6)  # one hit, no miss from the farther ray
    k_mid = np.floor((np.array([0.0, 0.0, 0.15]) - m.origin_m) / RES).astype(int)
    assert lo[tuple(k_mid)] == pytest.approx(logit(0.4), rel=1e-6)  # one miss, though 51 rays cross it


def test_nan_inf_dropped_empty_noop_and_max_range():
    m = small_map(max_range_m=0.15)
    m.insert_scan(np.zeros((0, 3), np.float32), [0, 0, 0.2])
    m.insert_scan(np.array([[np.nan, 0, 0], [np.inf, 1, 1]], np.float32), [0, 0, 0.2])
    assert m.counts()['unknown'] == m.voxel_count
    # an endpoint 0.2 m away with max range 0.15 m: free carved to 0.15 m only, nothing occupied
    m.insert_scan(np.array([[0.0, 0.0, 0.0]], np.float32), [0, 0, 0.2])
    st = m.states(np.array([[0, 0, 0.19], [0, 0, 0.08], [0, 0, 0.02], [0, 0, 0.0]]))
    assert st.tolist() == [0, 0, -1, -1]
    assert m.counts()['occupied'] == 0


def test_points_outside_bounds_clip_rays():
    m = small_map()
    # origin far outside, endpoint outside on the other side: only the crossing is carved
    o = np.array([-0.5, 0.0, 0.1])
    m.insert_scan(np.array([[0.5, 0.0, 0.1]], np.float32), o)
    xs = np.linspace(-0.1, 0.1, 11)
    st = m.states(np.stack([xs, np.zeros(11), np.full(11, 0.1)], axis=1))
    assert (st == 0).all()
    assert m.counts()['occupied'] == 0
    assert m.counts()['free'] == m.shape[0]
    assert m.states(np.array([[0.5, 0.0, 0.1], [np.nan, 0, 0]])).tolist() == [-1, -1]


def test_slice_is_a_slice_object_under_overhang_stays_unknown():
    roof = (np.array([-0.06, -0.06, 0.08]), np.array([0.06, 0.06, 0.10]))
    hidden = (np.array([-0.02, -0.02, 0.0]), np.array([0.02, 0.02, 0.02]))
    m = small_map()
    pts, o = scan(np.array([0.0011, 0.0023, 0.6]), n=81, boxes=(roof, hidden))
    m.insert_scan(pts, o)
    sl = m.support_plane_slice()
    assert sl.states.shape == (m.shape[1], m.shape[0])
    xs = sl.origin_xy[0] + (np.arange(sl.states.shape[1]) + 0.5) * sl.resolution_m
    ys = sl.origin_xy[1] + (np.arange(sl.states.shape[0]) + 0.5) * sl.resolution_m
    under = (np.abs(xs)[None, :] < 0.05) & (np.abs(ys)[:, None] < 0.05)
    assert (sl.states[under] == -1).all(), 'cells under the roof must stay unknown (a slice, not a projection)'
    assert m.states(np.array([[0.0, 0.0, 0.09]])).tolist() == [1]  # the roof above them is occupied
    open_cells = (np.abs(xs)[None, :] > 0.09) & (np.abs(ys)[:, None] > 0.09)
    assert (sl.states[open_cells] == 1).all()
    # the seed's observation: only occupied and unknown cells on the support plane
    assert set(np.unique(sl.states).tolist()) <= {-1, 1}
    # the slice is exactly the z = 0 layer of the 3-D grid
    k0 = int(np.floor((0.0 - m.origin_m[2]) / RES))
    assert (sl.states == m.to_states()[:, :, k0].T).all()


def test_raycast_hits_what_it_should():
    m = small_map()
    pts, o = scan(ORIGIN_1)
    m.insert_scan(pts, o)
    origins = np.array([[0.0, 0.0, 0.2],    # straight down onto the box top (voxel layer z = 0.08: face 0.07)
                        [0.0, 0.0, 0.2],    # straight up: leaves the grid, no hit
                        [0.0, 0.0, 0.2],    # down but too short
                        [0.3, 0.0, 0.08],   # from outside the grid along -x into the box's side
                        [0.0, 0.0, 0.04]])  # inside the unobserved box interior, going down
    dirs = np.array([[0, 0, -1], [0, 0, 1], [0, 0, -1], [-1, 0, 0], [0, 0, -1]], dtype=float)
    r = m.raycast(origins, dirs, np.array([1.0, 1.0, 0.1, 1.0, 1.0]))
    assert r.hit.tolist() == [True, False, False, True, False]
    assert r.hit_distance_m[0] == pytest.approx(0.2 - 0.09, abs=1e-9)
    np.testing.assert_allclose(r.hit_point[0], [0.0, 0.0, 0.09], atol=1e-9)
    k_top = np.floor((np.array([0.0, 0.0, 0.08]) - m.origin_m) / RES).astype(int)
    assert r.hit_voxel[0].tolist() == k_top.tolist()
    assert np.isinf(r.hit_distance_m[1]) and np.isnan(r.hit_point[1]).all() and r.hit_voxel[1].tolist() == [-1] * 3
    assert r.unknown_count[0] == 0 and r.unknown_count[2] == 0
    # from x = 0.3 along the box-top layer (z = 0.08, seen from above): the first occupied voxel is the box edge
    # voxel x in [0.03, 0.05), entered at x = 0.05
    assert r.hit_distance_m[3] == pytest.approx(0.3 - 0.05, abs=1e-9)
    assert r.unknown_count[4] > 0 and r.first_unknown_distance_m[4] == 0.0
    # stop_at_unknown stops at the first unknown voxel
    r2 = m.raycast(origins[4:], dirs[4:], 1.0, stop_at_unknown=True)
    assert r2.unknown_count.tolist() == [1] and not r2.hit[0]
    # scalar max length, broadcast origin, and a zero direction (no hit)
    r3 = m.raycast(np.array([0.0, 0.0, 0.2]), np.array([[0, 0, -1.0], [0, 0, 0]]), 1.0)
    assert r3.hit.tolist() == [True, False]


def test_raycast_many_rays_consistent_with_states():
    rng = np.random.default_rng(3)
    m = small_map()
    for o in (ORIGIN_1, ORIGIN_2):
        pts, _ = scan(o)
        m.insert_scan(pts, o)
    n = 2000
    origins = rng.uniform(-0.1, 0.1, size=(n, 3)) + [0, 0, 0.12]
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    r = m.raycast(origins, dirs, 0.5)
    # every reported hit voxel is occupied and its entry point lies on that voxel's boundary box
    assert (m.to_states()[tuple(r.hit_voxel[r.hit].T)] == 1).all()
    lo = m.origin_m + r.hit_voxel[r.hit] * RES
    p = r.hit_point[r.hit]
    assert ((p >= lo - 1e-9) & (p <= lo + RES + 1e-9)).all()
    # dense sampling before the hit finds no occupied voxel (the DDA skips nothing)
    for i in np.flatnonzero(r.hit)[:200]:
        if r.hit_distance_m[i] == 0.0:  # the origin itself is in an occupied voxel
            assert m.states(origins[i:i + 1]).tolist() == [1]
            continue
        ts = np.linspace(0.0, r.hit_distance_m[i] - 1e-6, 400)
        assert (m.states(origins[i] + ts[:, None] * dirs[i]) != 1).all()


def test_reset_clears():
    m = small_map()
    pts, o = scan(ORIGIN_1)
    m.insert_scan(pts, o)
    assert m.counts()['occupied'] > 0
    m.reset()
    assert (m.to_states() == -1).all() and np.isnan(m.log_odds()).all()
    assert not m.raycast(np.array([[0.0, 0.0, 0.2]]), np.array([[0, 0, -1.0]]), 1.0).hit[0]


def test_from_states_round_trip():
    m = small_map()
    pts, o = scan(ORIGIN_1)
    m.insert_scan(pts, o)
    m2 = OccupancyMap.from_states(m.to_states(), m.origin_m, m.resolution_m)
    assert (m2.to_states() == m.to_states()).all()
    assert m2.shape == m.shape and m2.resolution_m == m.resolution_m
    np.testing.assert_allclose(m2.bounds_min_m, m.bounds_min_m)
    np.testing.assert_allclose(m2.bounds_max_m, m.bounds_max_m)
    assert (m2.support_plane_slice().states == m.support_plane_slice().states).all()
    r1 = m.raycast(np.array([[0.0, 0.0, 0.2]]), np.array([[0, 0, -1.0]]), 1.0)
    r2 = m2.raycast(np.array([[0.0, 0.0, 0.2]]), np.array([[0, 0, -1.0]]), 1.0)
    assert r1.hit_distance_m[0] == r2.hit_distance_m[0]
    with pytest.raises(ValueError):
        OccupancyMap.from_states(np.zeros((2, 2)), [0, 0, 0], 0.01)


@pytest.mark.parametrize('kwargs', [dict(resolution_m=0.0), dict(bounds_min_m=(0, 0, 0), bounds_max_m=(0, 1, 1)),
                                    dict(prob_hit=0.4), dict(clamp_min=0.99), dict(max_range_m=float('inf'))])
def test_bad_parameters_raise(kwargs):
    with pytest.raises(ValueError):
        OccupancyMap(**kwargs)


def test_parallel_and_serial_kernels_agree():
    from avplug_nodes.core import occupancy_map as om

    rng = np.random.default_rng(5)
    m = small_map()
    for o in (ORIGIN_1, ORIGIN_2):
        pts, _ = scan(o, n=201)
        m.insert_scan(pts, o)
    n = om.PARALLEL_MIN_RAYS + 1000
    origins = rng.uniform(-0.15, 0.15, size=(n, 3)) + [0, 0, 0.12]
    dirs = rng.normal(size=(n, 3))
    whole = m.raycast(origins, dirs, 0.4)  # one parallel batch
    half = n // 2
    parts = [m.raycast(origins[s], dirs[s], 0.4) for s in (slice(0, half), slice(half, n))]  # serial batches
    for field in ('hit', 'hit_distance_m', 'hit_voxel', 'unknown_count', 'first_unknown_distance_m'):
        joined = np.concatenate([getattr(p, field) for p in parts])
        np.testing.assert_array_equal(getattr(whole, field), joined)
    # insertion: a scan with more unique endpoints than the threshold (parallel carving) equals the serial result
    fine = dict(bounds_min_m=(-0.15, -0.15, -0.01), bounds_max_m=(0.15, 0.15, 0.1), resolution_m=0.002)
    big = OccupancyMap(**fine)
    pts = cast_scene(ORIGIN_1, target_lattice(0.2, 400), [BOX]).astype(np.float32)
    n_unique = len(om._dedupe_endpoints(pts, (ORIGIN_1 - big.origin_m) / big.resolution_m, 1 / big.resolution_m,
                                        big.origin_m, 1e4, np.zeros(big.shape, np.uint8)))
    assert n_unique > om.PARALLEL_MIN_RAYS
    big.insert_scan(pts, ORIGIN_1)
    old = om.PARALLEL_MIN_RAYS
    try:
        om.PARALLEL_MIN_RAYS = 10 ** 9
        ref = OccupancyMap(**fine)
        ref.insert_scan(pts, ORIGIN_1)
    finally:
        om.PARALLEL_MIN_RAYS = old
    assert (big.to_states() == ref.to_states()).all()
