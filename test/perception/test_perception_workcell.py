"""core.workcell: the robot's known fixed surroundings, one definition for the planner and the simulator."""
import numpy as np
import pytest

from avplug_nodes.core.workcell import WORKCELLS, workcell_boxes, workcell_surface_points


def test_workcell_faces_are_sampled_densely_and_only_on_the_boxes():
    pts = workcell_surface_points('counter', 0.005)
    assert not pts.flags.writeable
    cab = next(b for b in workcell_boxes('counter') if b.name == 'cabinet')
    lo = np.asarray(cab.centre_m) - 0.5 * np.asarray(cab.size_m)
    hi = np.asarray(cab.centre_m) + 0.5 * np.asarray(cab.size_m)
    # the cabinet's underside (z = 0.5 m) is covered with points at most 5 mm apart
    under = pts[np.isclose(pts[:, 2], lo[2]) & np.all((pts[:, :2] >= lo[:2]) & (pts[:, :2] <= hi[:2]), axis=1)]
    xs, ys = np.unique(np.round(under[:, 0], 6)), np.unique(np.round(under[:, 1], 6))
    assert np.diff(xs).max() <= 0.005 + 1e-9 and np.diff(ys).max() <= 0.005 + 1e-9
    assert xs.min() == pytest.approx(lo[0]) and xs.max() == pytest.approx(hi[0])
    # every point lies on a face of some box
    on_face = np.zeros(len(pts), dtype=bool)
    for b in workcell_boxes('counter'):
        c, h = np.asarray(b.centre_m), 0.5 * np.asarray(b.size_m)
        d = np.abs(pts - c)
        on_face |= np.all(d <= h + 1e-9, axis=1) & np.any(np.isclose(d, h), axis=1)
    assert on_face.all()
    assert workcell_surface_points('none').shape == (0, 3)


def test_workcell_names_and_the_simulator_uses_the_same_boxes():
    from sim_bridge.scene import static_meshes

    with pytest.raises(ValueError, match='workcell must be one of'):
        workcell_boxes('kitchen')
    assert WORKCELLS['physical_counter'] == WORKCELLS['counter']
    for scene in ('tabletop', 'counter'):
        meshes = static_meshes(scene)
        assert [n for n, _m, _c in meshes] == [b.name for b in workcell_boxes(scene)]
        for (_n, mesh, _c), box in zip(meshes, workcell_boxes(scene)):
            assert np.allclose(mesh.bounds.mean(axis=0), box.centre_m)
            assert np.allclose(np.diff(mesh.bounds, axis=0)[0], box.size_m)


def test_workcell_first_hit_distance_matches_ray_casting_on_the_boxes_meshes():
    """first_hit_distance_m: the distance to the first box face ahead of each ray (inf: none), as open3d's ray
    caster finds it on the simulator's meshes of the same boxes; from inside a box the distance is 0."""
    from sim_bridge.open3d_import import o3d

    from avplug_nodes.core.workcell import first_hit_distance_m
    from sim_bridge.scene import static_meshes

    rng = np.random.default_rng(3)
    for scene, origin in (('tabletop', (0.1, -0.2, 0.45)), ('counter', (0.35, 0.1, 0.4))):
        d = rng.normal(size=(400, 3))
        d[:50] = [[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]] * 10
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        got = first_hit_distance_m(scene, np.asarray(origin), d)
        rc = o3d.t.geometry.RaycastingScene()
        for _n, mesh, _c in static_meshes(scene):
            rc.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                             o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
        rays = np.concatenate([np.broadcast_to(origin, d.shape), d], axis=1).astype(np.float32)
        want = rc.cast_rays(o3d.core.Tensor(rays))['t_hit'].numpy().astype(np.float64)
        assert np.isfinite(got).any() and np.isinf(got).any()
        np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
        np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], atol=1e-5)
    inside = first_hit_distance_m('tabletop', np.array([0.0, 0.0, -0.01]), np.array([[0.0, 0.0, 1.0]]))
    assert inside[0] == 0.0
    assert np.isinf(first_hit_distance_m('none', np.zeros(3), np.array([[0.0, 0.0, -1.0]]))).all()


def test_workcell_samples_grown_by_half_their_diagonal_miss_no_touch_of_the_face():
    """The planner tests the gripper's sweeps against a workcell face's samples, WORKCELL_SPACING_M apart, with the
    sweep grown by WORKCELL_GROW_M (half the grid's diagonal): every sweep that touches the face (sampled 0.5 mm
    apart here) touches a grown sample, while the ungrown samples miss some of those touches (a rim grazing the
    face between them: the failure that a lift under the counter's cabinet showed)."""
    from avplug_nodes.core.sphere import look_at_pose
    from avplug_nodes.core.suction_grasp import (DEFAULT_GRIPPER, WORKCELL_GROW_M, WORKCELL_SPACING_M, PointBlocks)

    def plate(spacing_m: float) -> np.ndarray:  # a 0.3 x 0.3 m face at z = 0.4 m (a cabinet's underside)
        g = np.arange(-0.15, 0.15 + 1e-9, spacing_m)
        u, v = np.meshgrid(g, g)
        return np.stack([u.ravel(), v.ravel(), np.full(u.size, 0.4)], axis=1)

    dense = PointBlocks.build(plate(0.0005))
    coarse = PointBlocks.build(plate(WORKCELL_SPACING_M))
    assert WORKCELL_GROW_M == pytest.approx(WORKCELL_SPACING_M * np.sqrt(0.5))
    rng = np.random.default_rng(7)
    touched = missed_raw = missed_grown = 0
    for _ in range(400):  # tools below the face, lifting up (world +z) towards it, by 0.1-0.3 m
        contact = np.array([*rng.uniform(-0.08, 0.08, 2), rng.uniform(0.02, 0.2)])
        T = look_at_pose(contact - rng.normal(size=3) * 0.3 * np.array([1, 1, 0.3]) - [0, 0, 0.1], contact)
        T[:3, 3] = contact
        up_tool = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        length = float(rng.uniform(0.1, 0.3))
        hit = DEFAULT_GRIPPER.sweep_first_touch(dense, T, up_tool, length) >= 0
        raw = DEFAULT_GRIPPER.sweep_first_touch(coarse, T, up_tool, length) >= 0
        grown = DEFAULT_GRIPPER.sweep_first_touch(coarse, T, up_tool, length, grow_m=WORKCELL_GROW_M) >= 0
        touched += hit
        missed_raw += hit and not raw
        missed_grown += hit and not grown
    assert touched > 50 and missed_raw > 0 and missed_grown == 0


def _first_hit_numpy(name: str, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The slab test written box by box over all rays with numpy (the statement ``workcell.first_hit`` compiles)."""
    from avplug_nodes.core.workcell import workcell_boxes

    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    o = np.broadcast_to(np.asarray(origins, dtype=np.float64), d.shape)
    best, normal, rows = np.full(len(d), np.inf), np.full(d.shape, np.nan), np.arange(len(d))
    with np.errstate(divide='ignore', invalid='ignore'):
        inv = 1.0 / d
        for box in workcell_boxes(name):
            c, h = np.asarray(box.centre_m), 0.5 * np.asarray(box.size_m)
            t1, t2 = (c - h - o) * inv, (c + h - o) * inv
            entry = np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2))
            t_in = entry.max(axis=1)
            t_out = np.where(np.isnan(t1), np.inf, np.maximum(t1, t2)).min(axis=1)
            t = np.where(t_in > 0.0, t_in, 0.0)
            nearer = (t_out >= t_in) & (t_out > 0.0) & (t < best)
            best = np.where(nearer, t, best)
            n = np.zeros_like(d)
            n[rows, entry.argmax(axis=1)] = -np.sign(d[rows, entry.argmax(axis=1)])
            normal = np.where(nearer[:, None], np.where((t_in > 0.0)[:, None], n, -d), normal)
    return best, normal


@pytest.mark.parametrize('name', ['tabletop', 'counter'])
def test_workcell_first_hit_is_the_slab_test(name):
    """``first_hit`` (compiled, ray by ray) answers the numpy slab test exactly: random rays from outside and from
    inside the boxes, rays along the axes (parallel to faces) and rays from points on a face's plane."""
    from avplug_nodes.core.workcell import first_hit, workcell_boxes

    rng = np.random.default_rng(5)
    origins = rng.uniform(-0.8, 0.9, (4000, 3))
    directions = rng.normal(size=(4000, 3))
    directions[:600] = np.eye(3)[rng.integers(0, 3, 600)] * rng.choice([-1.0, 1.0], (600, 1))  # axis-parallel
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    box = workcell_boxes(name)[0]
    origins[:300, 2] = box.centre_m[2] + 0.5 * box.size_m[2]  # on the top face's plane
    t_want, n_want = _first_hit_numpy(name, origins, directions)
    t_got, n_got = first_hit(name, origins, directions)
    assert np.array_equal(t_got, t_want) and np.array_equal(n_got, n_want, equal_nan=True)
    assert 100 < np.isfinite(t_got).sum() < 3900  # both answers occur
    assert np.array_equal(first_hit(name, origins[7], directions)[0], first_hit(name, np.tile(origins[7], (4000, 1)),
                                                                                directions)[0])
