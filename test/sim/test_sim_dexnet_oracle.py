"""Dex-Net 3.0 grasp oracle (sim_bridge.dexnet_oracle): seal and wrench models on analytic shapes, robust quality,
visibility / alignment matching against rendered depth, and the memory + disk cache."""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import trimesh

from avplug_msgs_py.camera_model import CameraIntrinsics
from sim_bridge.open3d_import import o3d
from avplug_nodes.core.mesh_cache import CACHE_ENV_VAR, DEFAULT_CACHE_ROOT
from avplug_nodes.core.sphere import look_at_pose
from avplug_nodes.core.suction_grasp import DEFAULT_GRIPPER
from sim_bridge import dexnet_oracle as dx
from sim_bridge import objects as objlib

PARAMS = dx.OracleParams()
DOWN = np.array([0.0, 0.0, -1.0])
INTR = CameraIntrinsics(width=160, height=120, fx=131.25, fy=131.25, cx=79.5, cy=59.5)


def _pose(R=np.eye(3), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _rot_y(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def render_depth(meshes_world: list, T_world_camera: np.ndarray, intr: CameraIntrinsics = INTR) -> np.ndarray:
    """H x W float32 depth (optical-frame z, NaN = no return) of world-frame meshes, by ray casting every pixel."""
    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes_world:
        scene.add_triangles(o3d.core.Tensor(m.vertices.astype(np.float32)), o3d.core.Tensor(m.faces.astype(np.uint32)))
    dirs = intr.pixel_rays().reshape(-1, 3).astype(np.float64) @ T_world_camera[:3, :3].T  # camera z = 1
    rays = np.concatenate([np.broadcast_to(T_world_camera[:3, 3], dirs.shape), dirs], axis=1).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)['t_hit'].numpy()  # in units of |dir|: t = camera z
    return np.where(np.isfinite(t), t, np.nan).reshape(intr.height, intr.width).astype(np.float32)


# ------------------------------------------------------------------------------------------------ contacts

def test_contacts_are_area_uniform_on_the_surface_with_inward_approaches():
    extents = np.array([0.2, 0.1, 0.05])
    box = trimesh.creation.box(extents=extents)
    pts, app = dx.sample_contacts(box, 12000, np.random.default_rng(3))
    half = extents / 2
    on_face = np.isclose(np.abs(pts), half, rtol=0.0, atol=1e-12)
    assert np.all(on_face.sum(axis=1) >= 1)  # every point on a face
    axis = np.argmax(on_face, axis=1)
    sign = np.sign(pts[np.arange(len(pts)), axis])
    expected = np.zeros_like(app)
    expected[np.arange(len(pts)), axis] = -sign  # inward normal of the face the point lies on
    assert np.allclose(app, expected, atol=1e-9)
    areas = np.array([extents[1] * extents[2], extents[0] * extents[2], extents[0] * extents[1]])
    frac = np.bincount(axis, minlength=3) / len(pts)
    assert np.allclose(frac, areas / areas.sum(), atol=0.015)
    same, _ = dx.sample_contacts(box, 12000, np.random.default_rng(3))
    assert np.array_equal(same, pts)


# ------------------------------------------------------------------------------------------------ seal

def test_flat_face_centre_seals_with_high_quality():
    box = trimesh.creation.box(extents=(0.1, 0.08, 0.06))
    seal = dx.seal_test(box, [[0.0, 0.0, 0.03]], [DOWN], PARAMS)
    assert seal.ok[0] and seal.reason(0) == 'ok' and seal.max_strain[0] < 1e-6
    g = dx.evaluate_grasps(box, 0.3, [0, 0, 0], [[0.0, 0.0, 0.03]], [DOWN], PARAMS, np.random.default_rng(0))
    assert g.seal_ok[0] and g.quality[0] >= 0.95


def test_box_edge_and_corner_break_the_seal():
    box = trimesh.creation.box(extents=(0.1, 0.08, 0.06))
    diag = np.array([-1.0, 0.0, -1.0]) / math.sqrt(2.0)
    contacts = [[0.05, 0.0, 0.03],     # on the top edge, approach straight down: half the ring misses
                [0.05, 0.0, 0.03],     # on the edge at 45 deg: the ring folds over the edge (springs stretch)
                [0.05, 0.04, 0.03],    # corner
                [0.046, 0.0, 0.03],    # on the top face, 4 mm from the edge: the 7.5 mm ring overhangs it
                [0.04, 0.0, 0.03]]     # 10 mm from the edge: the ring fits on the face
    approaches = [DOWN, diag, DOWN, DOWN, DOWN]
    seal = dx.seal_test(box, contacts, approaches, PARAMS)
    assert [seal.reason(i) for i in range(5)] == ['gap', 'strain', 'gap', 'gap', 'ok']
    assert seal.max_strain[1] > PARAMS.spring_strain_limit
    g = dx.evaluate_grasps(box, 0.3, [0, 0, 0], contacts, approaches, PARAMS, np.random.default_rng(0))
    assert np.all(g.quality[:4] == 0.0) and g.quality[4] >= 0.95


def test_small_sphere_fails_and_large_sphere_seals():
    small = trimesh.creation.icosphere(subdivisions=3, radius=0.005)
    large = trimesh.creation.icosphere(subdivisions=4, radius=0.03)  # the A19 bulb's glass
    s_small = dx.seal_test(small, [[0.0, 0.0, 0.005]], [DOWN], PARAMS)
    s_large = dx.seal_test(large, [[0.0, 0.0, 0.03]], [DOWN], PARAMS)
    assert not s_small.ok[0] and s_small.reason(0) == 'gap'
    assert s_large.ok[0]
    g = dx.evaluate_grasps(small, 0.01, [0, 0, 0], [[0.0, 0.0, 0.005]], [DOWN], PARAMS, np.random.default_rng(0))
    assert g.quality[0] == 0.0


def test_sharply_curved_cylinder_strains_the_springs():
    thin = trimesh.creation.cylinder(radius=0.008, height=0.1, sections=128)
    wide = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=128)
    side = np.array([-1.0, 0.0, 0.0])
    s_thin = dx.seal_test(thin, [[0.008, 0.0, 0.0]], [side], PARAMS)
    s_wide = dx.seal_test(wide, [[0.03, 0.0, 0.0]], [side], PARAMS)
    assert s_thin.reason(0) == 'strain' and s_wide.ok[0]


def test_hole_inside_the_ring_and_an_obstacle_in_the_cup_break_the_seal():
    washer = trimesh.creation.annulus(r_min=0.002, r_max=0.03, height=0.004, sections=64)  # top at z = 0.002
    s = dx.seal_test(washer, [[0.0035, 0.0, 0.002]], [DOWN], PARAMS)  # the 4 mm hole lies inside the 15 mm ring
    assert s.reason(0) == 'hole'
    plate = trimesh.creation.box(extents=(0.1, 0.1, 0.01))  # top at z = 0.005
    post = trimesh.creation.box(extents=(0.002, 0.002, 0.03))
    post.apply_translation([0.004, 0.0, 0.02])  # 4 mm from the contact, 20 mm above the face
    s = dx.seal_test(trimesh.util.concatenate([plate, post]), [[0.0, 0.0, 0.005]], [DOWN], PARAMS)
    assert s.reason(0) == 'cone_collision'
    s = dx.seal_test(plate, [[0.0, 0.0, 0.005]], [DOWN], PARAMS)
    assert s.ok[0]


def test_contact_hidden_behind_the_object_itself_is_blocked():
    box = trimesh.creation.box(extents=(0.1, 0.08, 0.06))
    s = dx.seal_test(box, [[0.0, 0.0, -0.03]], [DOWN], PARAMS)  # bottom face, approached from above through the box
    assert s.reason(0) == 'blocked'


# ------------------------------------------------------------------------------------------------ wrench

def test_wrench_constraints_vacuum_and_friction_limits():
    V, mu = PARAMS.vacuum_force_n, PARAMS.friction_coef
    c, a, com = np.zeros(3), DOWN, np.array([0.0, 0.0, -0.02])  # top grasp, centre of mass under the cup
    pull = lambda m: m * PARAMS.gravity_mps2 * DOWN  # noqa: E731
    assert dx.wrench_resisted(c, a, com, pull(0.9 * V / 9.81), mu, mu, PARAMS)
    assert not dx.wrench_resisted(c, a, com, pull(1.1 * V / 9.81), mu, mu, PARAMS)  # f_z < -V
    # side grasp, centre of mass at the contact (no lever): gravity is all tangential (along the contact x axis here),
    # sqrt(3) m g <= mu V
    side, com_side = np.array([-1.0, 0.0, 0.0]), np.zeros(3)
    assert np.allclose(dx.tangent_frame(side)[0], DOWN)
    m_max = mu * V / (math.sqrt(3.0) * PARAMS.gravity_mps2)
    assert dx.wrench_resisted(c, side, com_side, pull(0.95 * m_max), mu, mu, PARAMS)
    assert not dx.wrench_resisted(c, side, com_side, pull(1.05 * m_max), mu, mu, PARAMS)
    assert not dx.wrench_resisted(c, side, com_side, pull(0.95 * m_max), 0.9 * mu, mu, PARAMS)
    # elastic limit on the tangent torques: sqrt(2) m g d <= pi r kappa
    d_max = math.pi * PARAMS.cup_radius_m * PARAMS.elastic_limit_n / (math.sqrt(2.0) * 2.0 * PARAMS.gravity_mps2)
    for d, ok in ((0.95 * d_max, True), (1.05 * d_max, False)):
        assert bool(dx.wrench_resisted(c, a, com + [d, 0.0, 0.0], pull(2.0), mu, mu, PARAMS)) is ok


def test_heavy_bar_loses_wrench_resistance_with_the_lever_arm():
    bar = trimesh.creation.box(extents=(0.4, 0.04, 0.04))  # 2 kg, top face at z = 0.02
    offsets = np.array([0.0, 0.015, 0.03, 0.045, 0.1, 0.18])
    contacts = np.stack([offsets, np.zeros(6), np.full(6, 0.02)], axis=1)
    g = dx.evaluate_grasps(bar, 2.0, [0, 0, 0], contacts, np.tile(DOWN, (6, 1)), PARAMS, np.random.default_rng(7))
    assert np.all(g.seal_ok)
    q = g.quality
    assert q[0] >= 0.95 and q[1] >= 0.95
    assert q[-1] <= 0.05 and q[-2] <= 0.05 and q[3] <= 0.2
    assert np.all(np.diff(q) <= 0.05)  # non-increasing with the lever arm (up to sampling noise)


def test_quality_follows_the_gravity_direction():
    bar = trimesh.creation.box(extents=(0.4, 0.04, 0.04))
    g = dx.evaluate_grasps(bar, 2.0, [0, 0, 0], [[0.1, 0.0, 0.02]], [DOWN], PARAMS, np.random.default_rng(7))
    assert g.quality[0] <= 0.05  # lying flat: 2 kg at 10 cm twists the cup
    # bar hanging from the cup along +x (gravity along the bar in the object frame): only a short lever remains
    q_hanging = dx.robust_quality(g, [1.0, 0.0, 0.0], PARAMS)
    assert q_hanging[0] >= 0.75
    assert np.array_equal(dx.robust_quality(g, dx.REST_GRAVITY_OBJ, PARAMS), g.quality)


# ------------------------------------------------------------------------------------------------ precomputation

def test_precomputation_is_deterministic_and_consistent():
    mesh = objlib.make_a19_bulb()
    params = dx.OracleParams(num_contacts=300, num_perturbations=40)
    a = dx.precompute_grasps(mesh, 0.03, mesh.center_mass, params, seed=5)
    b = dx.precompute_grasps(mesh, 0.03, mesh.center_mass, params, seed=5)
    c = dx.precompute_grasps(mesh, 0.03, mesh.center_mass, params, seed=6)
    for name in dx.OracleGrasps.ARRAY_FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(a.contacts_obj, c.contacts_obj)
    assert a.contacts_obj.shape == (300, 3) and a.sample_contacts.shape == (300, 40, 3)
    assert np.allclose(np.linalg.norm(a.approaches_obj, axis=1), 1.0)
    assert np.all((a.quality >= 0) & (a.quality <= 1)) and np.all(a.quality[~a.seal_ok] == 0)
    assert 0.5 < a.seal_ok.mean() < 1.0  # the glass and the base seal, the screw thread and the base's rim do not
    assert not a.quality.flags.writeable  # cached arrays are frozen


def test_params_are_validated_and_must_match_the_precomputation():
    with pytest.raises(ValueError):
        dx.OracleParams(num_contacts=0)
    with pytest.raises(ValueError):
        dx.OracleParams(vacuum_force_n=-1.0)
    # the oracle's cup is the simulated tool's cup
    assert PARAMS.cup_diameter_m == DEFAULT_GRIPPER.cup_diameter_m
    assert PARAMS.cup_height_m == DEFAULT_GRIPPER.cup_length_m
    box = trimesh.creation.box(extents=(0.1, 0.08, 0.06))
    g = dx.evaluate_grasps(box, 0.3, [0, 0, 0], [[0.0, 0.0, 0.03]], [DOWN], PARAMS, np.random.default_rng(0))
    with pytest.raises(ValueError):
        dx.robust_quality(g, DOWN, dx.OracleParams(vacuum_force_n=100.0))
    evaluation_only = dataclasses.replace(PARAMS, quality_threshold=0.9, max_approach_angle_deg=5.0)
    assert np.array_equal(dx.robust_quality(g, DOWN, evaluation_only), g.quality)


def test_precomputation_time_on_a_10k_triangle_mesh():
    mesh = objlib.make_a19_bulb().subdivide()  # 15,360 triangles
    assert len(mesh.faces) >= 10000
    params = dx.OracleParams(num_contacts=2000)
    t0 = time.perf_counter()
    g = dx.precompute_grasps(mesh, 0.03, mesh.center_mass, params, seed=0)
    elapsed = time.perf_counter() - t0
    assert len(g) == 2000 and g.seal_ok.any()
    assert elapsed < 20.0, f'precomputation took {elapsed:.1f} s'


# ------------------------------------------------------------------------------------------------ matching

@pytest.fixture(scope='module')
def box_scene():
    """A 0.3 kg box resting on the table (top face at z = 0.06) and five grasps: three on the top face (x = -0.03,
    0, 0.03), one on the +x side face, one on the bottom face."""
    box = trimesh.creation.box(extents=(0.1, 0.08, 0.06))
    contacts = [[-0.03, 0.0, 0.03], [0.0, 0.0, 0.03], [0.03, 0.0, 0.03], [0.05, 0.0, 0.0], [0.0, 0.0, -0.03]]
    approaches = [DOWN, DOWN, DOWN, [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    grasps = dx.evaluate_grasps(box, 0.3, [0, 0, 0], contacts, approaches, PARAMS, np.random.default_rng(0))
    T_wo = _pose(t=(0.0, 0.0, 0.03))
    return box, grasps, T_wo


def test_occluded_contact_is_not_available(box_scene):
    box, grasps, T_wo = box_scene
    assert np.all(grasps.robust_mask(PARAMS.quality_threshold))
    box_w = box.copy().apply_transform(T_wo)
    T_wc = look_at_pose([0.0, 0.0, 0.6], [0.0, 0.0, 0.0])
    free = dx.match_grasps(grasps, T_wo, T_wc, render_depth([box_w], T_wc), INTR, PARAMS)
    assert free.visible.tolist() == [True, True, True, False, False]
    assert free.aligned.tolist() == [True, True, True, False, False]
    assert free.available.tolist() == [True, True, True, False, False]
    plate = trimesh.creation.box(extents=(0.06, 0.1, 0.005))
    plate.apply_translation([-0.04, 0.0, 0.3])  # floats over the top face's -x half
    hidden = dx.match_grasps(grasps, T_wo, T_wc, render_depth([box_w, plate], T_wc), INTR, PARAMS)
    assert hidden.visible.tolist() == [False, True, True, False, False]
    assert hidden.available.tolist() == [False, True, True, False, False]
    assert set(hidden.order.tolist()) == {1, 2} and hidden.graspable
    # world-frame outputs of the selected grasps, best first
    assert np.allclose(hidden.contacts_world, grasps.contacts_obj[hidden.order] + [0.0, 0.0, 0.03])
    assert np.allclose(hidden.approaches_world, np.tile(DOWN, (2, 1)))
    assert np.all(np.diff(hidden.qualities) <= 0)
    sg = hidden.suction_grasps()
    assert len(sg) == 2 and np.allclose(sg[0].contact_world, hidden.contacts_world[0])
    # nothing rendered (e.g. the target outside the view): nothing available
    empty = dx.match_grasps(grasps, T_wo, T_wc, np.full((INTR.height, INTR.width), np.nan, np.float32), INTR, PARAMS)
    assert not empty.graspable and not empty.visible.any()


def test_approach_beyond_psi_of_the_optical_axis_is_not_available(box_scene):
    box, grasps, T_wo = box_scene
    box_w = box.copy().apply_transform(T_wo)
    top = np.array([0.0, 0.0, 0.06])
    results = {}
    for tilt_deg in (10.0, 20.0):
        t = math.radians(tilt_deg)
        T_wc = look_at_pose(top + 0.5 * np.array([0.0, -math.sin(t), math.cos(t)]), top)
        m = dx.match_grasps(grasps, T_wo, T_wc, render_depth([box_w], T_wc), INTR, PARAMS)
        assert m.visible[1]  # the top centre is in view either way
        assert m.approach_angle_deg[1] == pytest.approx(tilt_deg, abs=1e-6)
        results[tilt_deg] = m
    assert results[10.0].aligned[1] and results[10.0].available[1]
    assert not results[20.0].aligned[1] and not results[20.0].available[:3].any()


def test_quality_is_recomputed_when_the_pose_changes_gravity():
    bar = trimesh.creation.box(extents=(0.4, 0.04, 0.04))
    g = dx.evaluate_grasps(bar, 2.0, [0, 0, 0], [[0.0, 0.0, 0.02], [0.1, 0.0, 0.02]], [DOWN, DOWN], PARAMS,
                           np.random.default_rng(7))
    q, grav, requalified = dx.current_quality(g, _pose(_rot_z(45.0), (0.1, 0.2, 0.02)), PARAMS)  # yaw only
    assert not requalified and np.array_equal(q, g.quality) and np.allclose(grav, DOWN)
    T_hanging = _pose(_rot_y(90.0))  # object x axis points down: gravity along +x in the object frame
    q, grav, requalified = dx.current_quality(g, T_hanging, PARAMS)
    assert requalified and np.allclose(grav, [1.0, 0.0, 0.0])
    assert np.array_equal(q, dx.robust_quality(g, [1.0, 0.0, 0.0], PARAMS))
    assert g.quality[1] <= 0.05 and q[1] >= 0.75


# ------------------------------------------------------------------------------------------------ cache

CACHE_PARAMS = dx.OracleParams(num_contacts=150, num_perturbations=16)


def _assert_same(a: dx.OracleGrasps, b: dx.OracleGrasps):
    for name in dx.OracleGrasps.ARRAY_FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.mass_kg == b.mass_kg and a.key == b.key


def test_disk_cache_round_trip(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    mesh = objlib.make_a19_bulb()
    cache = dx.OracleCache()
    first = cache.get(mesh, 0.03, mesh.center_mass, CACHE_PARAMS, seed=1)
    assert cache.stats == {'memory': 0, 'disk': 0, 'computed': 1, 'rejected': 0}
    path = cache.path(first.key)
    assert path.parent == tmp_path / 'oracle' and path.is_file()
    assert not list(path.parent.glob('*.tmp'))  # the atomic write left no temporary file
    assert cache.get(mesh, 0.03, mesh.center_mass, CACHE_PARAMS, seed=1) is first
    assert cache.stats['memory'] == 1
    assert dx.oracle_grasps(mesh, 0.03, mesh.center_mass, CACHE_PARAMS, seed=1, cache=cache) is first
    fresh = dx.OracleCache()  # a new process: memory empty, the file is there
    loaded = fresh.get(mesh, 0.03, mesh.center_mass, CACHE_PARAMS, seed=1)
    assert fresh.stats == {'memory': 0, 'disk': 1, 'computed': 0, 'rejected': 0}
    _assert_same(first, loaded)
    recomputed = dx.precompute_grasps(mesh, 0.03, mesh.center_mass, CACHE_PARAMS, seed=1)
    _assert_same(first, dataclasses.replace(recomputed, key=first.key))  # the cache holds what a fresh run computes


def test_corrupt_or_foreign_cache_file_is_recomputed(tmp_path):
    mesh = objlib.make_a19_bulb()
    cache = dx.OracleCache(tmp_path)
    good = cache.get(mesh, 0.03, mesh.center_mass, CACHE_PARAMS, seed=2)
    path = cache.path(good.key)
    path.write_bytes(b'PK\x03\x04 this is not an npz archive')
    c2 = dx.OracleCache(tmp_path)
    again = c2.get(mesh, 0.03, mesh.center_mass, CACHE_PARAMS, seed=2)
    assert c2.stats == {'memory': 0, 'disk': 0, 'computed': 1, 'rejected': 1}
    _assert_same(good, again)
    c3 = dx.OracleCache(tmp_path)  # the rewritten file is valid again
    _assert_same(good, c3.get(mesh, 0.03, mesh.center_mass, CACHE_PARAMS, seed=2))
    assert c3.stats['disk'] == 1
    # a well-formed file of another precomputation under this key's name is not trusted either
    other = dx.OracleCache(tmp_path).get(mesh, 0.03, mesh.center_mass, CACHE_PARAMS, seed=3)
    path.write_bytes(cache.path(other.key).read_bytes())
    c4 = dx.OracleCache(tmp_path)
    _assert_same(good, c4.get(mesh, 0.03, mesh.center_mass, CACHE_PARAMS, seed=2))
    assert c4.stats['rejected'] == 1 and c4.stats['computed'] == 1
    # a truncated archive
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    c5 = dx.OracleCache(tmp_path)
    _assert_same(good, c5.get(mesh, 0.03, mesh.center_mass, CACHE_PARAMS, seed=2))
    assert c5.stats['rejected'] == 1


def test_cache_key_covers_what_the_precomputation_depends_on():
    mesh = objlib.make_a19_bulb()
    com = mesh.center_mass
    base = dx.cache_key(mesh, 0.03, com, CACHE_PARAMS, 0)
    moved = mesh.copy()
    moved.apply_translation([0.001, 0.0, 0.0])
    variants = [dx.cache_key(moved, 0.03, com, CACHE_PARAMS, 0), dx.cache_key(mesh, 0.04, com, CACHE_PARAMS, 0),
                dx.cache_key(mesh, 0.03, com + 0.001, CACHE_PARAMS, 0), dx.cache_key(mesh, 0.03, com, CACHE_PARAMS, 1),
                dx.cache_key(mesh, 0.03, com, dx.OracleParams(num_contacts=150, num_perturbations=16,
                                                              vacuum_force_n=200.0), 0)]
    assert len(set(variants + [base])) == len(variants) + 1
    evaluation_only = dx.OracleParams(num_contacts=150, num_perturbations=16, quality_threshold=0.8,
                                      max_approach_angle_deg=10.0, visibility_tolerance_m=0.002, raycast_threads=0)
    assert dx.cache_key(mesh, 0.03, com, evaluation_only, 0) == base


def test_default_cache_directory_from_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    assert dx.OracleCache().directory == tmp_path / 'oracle'
    monkeypatch.delenv(CACHE_ENV_VAR)
    assert dx.OracleCache().directory == (DEFAULT_CACHE_ROOT / 'oracle').expanduser()
