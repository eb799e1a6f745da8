"""Target pose registration on the worksurface (stable poses x yaws, planar ICP): partial synthetic clouds ray cast
from one camera (open3d, the simulator's ray caster) of the sim's target meshes in poses drawn from their drop-model
distribution; accuracy, robustness (1 mm noise, 30 % of the surface missing), symmetric and hidden-handle ambiguity,
several cameras, no cameras, input checks, speed."""
from __future__ import annotations


import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from sim_bridge.open3d_import import o3d
from avplug_nodes.core.target_registration import (RegistrationParams, TargetRegistrar, TargetRegistration,
                                                   register_target, registrar_for)
from sim_bridge import objects
from sim_bridge.scene import resting_poses

POS_TOL_M = 0.005
ROT_TOL_DEG = 5.0


@pytest.fixture(scope='module')
def models():
    """kind -> (mesh, resting transforms, probabilities, registrar), built once for the module."""
    out = {}
    for kind in ('mug', 'cracker_box', 'a19_bulb'):
        mesh = objects.object_mesh(kind)
        rp = resting_poses(mesh)
        out[kind] = (mesh, np.array(rp.transforms), np.array(rp.probabilities), TargetRegistrar(mesh))
    return out


def plane_pose(T_plane_object: np.ndarray, yaw_rad: float, x_m: float, y_m: float) -> np.ndarray:
    """T_world_object = Trans(x, y, 0) . Rz(yaw) . T_plane_object."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = (x_m, y_m)
    return T @ T_plane_object


def camera_at(target_m: np.ndarray, azimuth_rad: float, elevation_rad: float, range_m: float) -> np.ndarray:
    """World position of a camera ``range_m`` from ``target_m`` at the given azimuth and elevation."""
    ce = np.cos(elevation_rad)
    return target_m + range_m * np.array([ce * np.cos(azimuth_rad), ce * np.sin(azimuth_rad), np.sin(elevation_rad)])


def ray_cast_cloud(mesh_world: trimesh.Trimesh, cam_m: np.ndarray, look_at_m: np.ndarray, width: int = 320,
                   height: int = 240, f_px: float = 262.5) -> np.ndarray:
    """First hits (N x 3, world) of one pinhole camera's pixel rays on the mesh: what a depth camera sees of it
    (a QVGA Primesense-like camera: the 525 px focal length halved)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh_world.vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.asarray(mesh_world.faces, dtype=np.uint32)))
    fwd = look_at_m - cam_m
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    u, v = np.meshgrid(np.arange(width) + 0.5 - width / 2, np.arange(height) + 0.5 - height / 2)
    dirs = (u.reshape(-1, 1) * right + v.reshape(-1, 1) * down) / f_px + fwd
    rays = np.concatenate([np.broadcast_to(cam_m, dirs.shape), dirs], axis=1).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))['t_hit'].numpy()
    hit = np.isfinite(t)
    return cam_m + dirs[hit] * t[hit, None]


def rotation_error_deg(A: np.ndarray, B: np.ndarray) -> float:
    R = A[:3, :3].T @ B[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def surface_gap_m(mesh: trimesh.Trimesh, T_true: np.ndarray, T_est: np.ndarray) -> float:
    """95th percentile of the distances of the mesh surface posed by T_est from the surface posed by T_true: 0 for
    the true pose and for any pose equivalent to it under the object's symmetries."""
    dense = trimesh.sample.sample_surface(mesh, 60000, seed=0)[0]
    probe = trimesh.sample.sample_surface(mesh, 3000, seed=1)[0]
    tree = cKDTree(dense @ T_true[:3, :3].T + T_true[:3, 3])
    return float(np.percentile(tree.query(probe @ T_est[:3, :3].T + T_est[:3, 3])[0], 95))


def synthetic_view(mesh, transforms, probs, rng, handle_in_view: bool = True, noise_m: float = 0.0):
    """A target pose drawn from the stable-pose distribution (yaw uniform, x, y in +-0.1 m) and one camera at
    0.45-0.6 m, 30-60 deg up; with handle_in_view the camera's azimuth is within 40 deg of the object's +x axis
    (the mug's handle side). Returns (T_world_object, points, camera position)."""
    k = rng.choice(len(probs), p=probs)
    T = plane_pose(transforms[k], rng.uniform(-np.pi, np.pi), *rng.uniform(-0.1, 0.1, 2))
    world = mesh.copy().apply_transform(T)
    centre = world.bounds.mean(axis=0)
    az = (np.arctan2(T[1, 0], T[0, 0]) + rng.uniform(-0.7, 0.7)) if handle_in_view else rng.uniform(-np.pi, np.pi)
    cam = camera_at(centre, az, np.radians(rng.uniform(30.0, 60.0)), rng.uniform(0.45, 0.6))
    pts = ray_cast_cloud(world, cam, centre)
    if noise_m > 0:
        pts = pts + rng.normal(0.0, noise_m, pts.shape)
    return T, pts, cam


def assert_close_pose(res: TargetRegistration, T_true: np.ndarray) -> None:
    err_m = np.linalg.norm(res.T_world_object[:3, 3] - T_true[:3, 3])
    err_deg = rotation_error_deg(res.T_world_object, T_true)
    assert err_m < POS_TOL_M and err_deg < ROT_TOL_DEG, (err_m, err_deg)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_planner_registration_recovers_the_mug_pose_with_its_handle_in_view(models, seed):
    mesh, Tk, pk, reg = models['mug']
    rng = np.random.default_rng(seed)
    for _ in range(3):
        T_true, pts, cam = synthetic_view(mesh, Tk, pk, rng)
        res = reg.register(pts, Tk, pk, cam)
        assert_close_pose(res, T_true)
        assert not res.ambiguous and not res.surface_ambiguous and res.num_equal_fits == 1
        assert res.rmse_m < 5e-4 and res.inlier_fraction > 0.99
        # the result is consistent: T = Trans(xy) Rz(yaw) T_plane_object[pose_index]
        best = res.candidates[0]
        np.testing.assert_allclose(plane_pose(Tk[res.pose_index], res.yaw_rad, *best.xy_m), res.T_world_object,
                                   atol=1e-9)
        assert [c.score_m for c in res.candidates] == sorted(c.score_m for c in res.candidates)


@pytest.mark.parametrize('seed', [3, 4])
def test_planner_registration_is_robust_to_noise_and_a_missing_third(models, seed):
    """1 mm Gaussian noise on every coordinate and a contiguous 30 % of the visible surface cut out (the points
    nearest a random point on the side away from the handle: an occluder in front of the body)."""
    mesh, Tk, pk, reg = models['mug']
    rng = np.random.default_rng(seed)
    for _ in range(3):
        T_true, pts, cam = synthetic_view(mesh, Tk, pk, rng, noise_m=0.001)
        local = (pts - T_true[:3, 3]) @ T_true[:3, :3]
        centre = pts[rng.choice(np.flatnonzero(local[:, 0] < 0.0))]
        _, cut = cKDTree(pts).query(centre, k=int(0.3 * len(pts)))
        kept = np.delete(pts, cut, axis=0)
        res = reg.register(kept, Tk, pk, cam)
        assert_close_pose(res, T_true)
        assert 0.0008 < res.rmse_m < 0.0015  # the noise, not the fit
        assert res.inlier_fraction > 0.95


def test_planner_registration_of_the_box_is_right_up_to_its_symmetries(models):
    """The cracker box is a cuboid: its 180-deg symmetries fit equally (ambiguous), but they put the surface in
    the same place (not surface-ambiguous) and the corners land within 5 mm of the true ones."""
    mesh, Tk, pk, reg = models['cracker_box']
    corners = trimesh.bounds.corners(mesh.bounds)
    rng = np.random.default_rng(5)
    for _ in range(4):
        T_true, pts, cam = synthetic_view(mesh, Tk, pk, rng, handle_in_view=False, noise_m=0.001)
        res = reg.register(pts, Tk, pk, cam)
        c_true = corners @ T_true[:3, :3].T + T_true[:3, 3]
        c_est = corners @ res.T_world_object[:3, :3].T + res.T_world_object[:3, 3]
        assert cKDTree(c_est).query(c_true)[0].max() < POS_TOL_M
        assert res.ambiguous and not res.surface_ambiguous and res.num_equal_fits >= 2


def test_planner_registration_of_the_symmetric_bulb_reports_its_ambiguity(models):
    """The A19 bulb is a body of revolution: lying on its side its roll about its own axis is unobservable, so
    several stable poses fit equally: the result says so (ambiguous) instead of claiming one of them, and every
    equally good answer puts the surface where the bulb is."""
    mesh, Tk, pk, reg = models['a19_bulb']
    rng = np.random.default_rng(6)
    for _ in range(3):
        T_true, pts, cam = synthetic_view(mesh, Tk, pk, rng, handle_in_view=False, noise_m=0.001)
        res = reg.register(pts, Tk, pk, cam)
        assert res.ambiguous and res.num_equal_fits >= 2
        assert not res.surface_ambiguous
        margin = res.score_m * 1.1 + 1e-4
        for cand in res.candidates:
            if cand.score_m <= margin:
                assert surface_gap_m(mesh, T_true, cand.T_world_object) < 0.003


def test_planner_registration_of_a_mug_with_its_handle_hidden_is_surface_ambiguous(models):
    """Seen from the side opposite its handle, a standing mug's yaw is unobservable: the body is placed right (the
    axis within 5 mm) but the result reports that the hidden surface (the handle) is uncertain."""
    mesh, Tk, pk, reg = models['mug']
    upright = int(np.argmax(Tk[:, 2, 2]))
    rng = np.random.default_rng(7)
    for _ in range(3):
        T_true = plane_pose(Tk[upright], rng.uniform(-np.pi, np.pi), *rng.uniform(-0.1, 0.1, 2))
        world = mesh.copy().apply_transform(T_true)
        centre = world.bounds.mean(axis=0)
        cam = camera_at(centre, np.arctan2(T_true[1, 0], T_true[0, 0]) + np.pi, np.radians(20.0), 0.5)
        pts = ray_cast_cloud(world, cam, centre) + rng.normal(0.0, 0.001, (1, 3))
        res = reg.register(pts, Tk, pk, cam)
        assert res.ambiguous and res.surface_ambiguous
        axis_true = T_true[:2, 3]  # the upright mug's object origin is on its axis
        assert all(np.linalg.norm(c.T_world_object[:2, 3] - axis_true) < POS_TOL_M
                   for c in res.candidates if c.pose_index == upright)


def test_planner_registration_merges_several_cameras(models):
    """Two depth frames from different cameras: the points carry their own camera positions (N x 3)."""
    mesh, Tk, pk, reg = models['mug']
    rng = np.random.default_rng(8)
    T_true = plane_pose(Tk[int(np.argmax(pk))], 0.7, 0.05, -0.04)
    world = mesh.copy().apply_transform(T_true)
    centre = world.bounds.mean(axis=0)
    clouds, cams = [], []
    for az in (0.7 + 0.5, 0.7 + np.pi):  # one sees the handle, one the far side
        cam = camera_at(centre, az, np.radians(45.0), 0.5)
        pts = ray_cast_cloud(world, cam, centre) + rng.normal(0.0, 0.001, (1, 3))
        clouds.append(pts)
        cams.append(np.broadcast_to(cam, pts.shape))
    res = reg.register(np.concatenate(clouds), Tk, pk, np.concatenate(cams))
    assert_close_pose(res, T_true)
    assert not res.surface_ambiguous


def test_planner_registration_without_camera_positions(models):
    """Without cameras (no view-dependent matching, no initial offset, no free-space term) a box still registers."""
    mesh, Tk, pk, reg = models['cracker_box']
    corners = trimesh.bounds.corners(mesh.bounds)
    rng = np.random.default_rng(9)
    for _ in range(3):
        T_true, pts, _ = synthetic_view(mesh, Tk, pk, rng, handle_in_view=False, noise_m=0.001)
        res = reg.register(pts, Tk, pk, None)
        c_true = corners @ T_true[:3, :3].T + T_true[:3, 3]
        c_est = corners @ res.T_world_object[:3, :3].T + res.T_world_object[:3, 3]
        assert cKDTree(c_est).query(c_true)[0].max() < POS_TOL_M
        assert all(c.free_space_fraction == 0.0 for c in res.candidates)


def test_planner_registration_free_space_penalizes_a_model_in_front_of_the_points(models):
    """Shifting the true pose 2 cm towards the camera puts model surface where the camera saw through."""
    mesh, Tk, pk, reg = models['mug']
    T_true, pts, cam = synthetic_view(mesh, Tk, pk, np.random.default_rng(10))
    views = reg._range_images(pts, np.broadcast_to(cam, pts.shape))
    shifted = T_true.copy()
    toward = cam - T_true[:3, 3]
    shifted[:2, 3] += 0.02 * toward[:2] / np.linalg.norm(toward[:2])
    assert reg._free_space(T_true, views) < 0.02
    assert reg._free_space(shifted, views) > 0.2


def test_planner_registration_is_deterministic_and_cached(models):
    mesh, Tk, pk, _ = models['mug']
    T_true, pts, cam = synthetic_view(mesh, Tk, pk, np.random.default_rng(11))
    a = register_target(pts, mesh, Tk, pk, cam)
    b = register_target(pts, mesh, Tk, pk, cam)
    np.testing.assert_array_equal(a.T_world_object, b.T_world_object)
    assert a.score_m == b.score_m and a.pose_index == b.pose_index
    assert registrar_for(mesh) is registrar_for(mesh.copy())  # keyed by geometry
    assert registrar_for(mesh, RegistrationParams(num_yaws=8)) is not registrar_for(mesh)
    assert_close_pose(a, T_true)


def test_planner_registration_rejects_bad_inputs(models):
    mesh, Tk, pk, reg = models['mug']
    pts = np.random.default_rng(0).uniform(-0.05, 0.05, (50, 3))
    with pytest.raises(ValueError, match='>= 10'):
        reg.register(pts[:5], Tk, pk)
    with pytest.raises(ValueError, match='>= 10'):
        reg.register(np.full((50, 3), np.nan), Tk, pk)
    with pytest.raises(ValueError, match='probabilities'):
        reg.register(pts, Tk, pk[:-1])
    with pytest.raises(ValueError, match='camera_positions'):
        reg.register(pts, Tk, pk, np.zeros((3, 3)))
    with pytest.raises(ValueError, match='stable poses'):
        reg.register(pts, np.zeros((0, 4, 4)), np.zeros(0))
    with pytest.raises(ValueError):
        TargetRegistrar(mesh, RegistrationParams(num_yaws=0))


def test_planner_registration_of_2000_points_over_5_poses_and_12_yaws_recovers_the_pose(models):
    """The brief's workload: ~2,000 points, 5 stable poses x 12 yaws, registered again and again with the per-pose-set
    model cached. Its time is a benchmark's business, not a unit test's (a loaded machine made a bound here flaky):
    ``avplug-bench plan --planner-param graspability_gain=true`` times it inside the graspability stage
    (``first_plan_ms_median``: the registration's cache cold, as an episode's one plan per frame pays it)."""
    mesh, Tk, pk, reg = models['mug']
    top5 = np.argsort(-pk)[:5]
    rng = np.random.default_rng(12)
    for _ in range(3):
        T_true, pts, cam = synthetic_view(mesh, Tk[top5], pk[top5] / pk[top5].sum(), rng, noise_m=0.001)
        pts = pts[np.linspace(0, len(pts) - 1, min(2000, len(pts))).astype(int)]
        first = reg.register(pts, Tk[top5], pk[top5], cam)  # the per-pose-set model is cached after this call
        again = reg.register(pts, Tk[top5], pk[top5], cam)
        assert_close_pose(first, T_true)
        assert_close_pose(again, T_true)
