"""The ray-casting camera: intrinsics, exact depth of known geometry, NaN outside near/far, ground-truth mask."""
import numpy as np
import pytest
import trimesh

from sim_bridge.open3d_import import o3d
from avplug_nodes.core.sphere import View, look_at_pose
from sim_bridge.camera import DEFAULT_INTRINSICS, RaycastCamera
from sim_bridge.scene import SceneConfig
from sim_bridge.world import SimWorld
from sim_fixtures import write_box_stl, write_scene_file


def test_sim_open3d_import_skips_the_plotly_viewer_and_keeps_ray_casting():
    """sim_bridge.open3d_import: in a fresh process, open3d imports without dash / plotly (its web viewer, ~0.6 s of
    every simulator process's start-up), its ray caster works, and the skipped viewer raises naming the module."""
    import subprocess
    import sys

    code = ('import sys\n'
            'from sim_bridge.open3d_import import o3d\n'
            'assert "dash" not in sys.modules and "plotly" not in sys.modules, sorted(sys.modules)\n'
            'scene = o3d.t.geometry.RaycastingScene()\n'
            'box = o3d.t.geometry.TriangleMesh.from_legacy(o3d.geometry.TriangleMesh.create_box())\n'
            'scene.add_triangles(box)\n'
            'rays = o3d.core.Tensor([[0.5, 0.5, 5.0, 0.0, 0.0, -1.0]], dtype=o3d.core.Dtype.Float32)\n'
            'print(float(scene.cast_rays(rays)["t_hit"].numpy()[0]))\n'
            'try:\n'
            '    o3d.visualization.draw_plotly([])\n'
            'except RuntimeError as exc:\n'
            '    print(exc)\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    hit, message = proc.stdout.strip().splitlines()[-2:]
    assert float(hit) == pytest.approx(4.0)
    assert 'sim_bridge.open3d_import' in message


def test_sim_intrinsics_are_documented_primesense_like():
    k = DEFAULT_INTRINSICS
    assert (k.width, k.height, k.fx, k.fy, k.cx, k.cy) == (640, 480, 525.0, 525.0, 319.5, 239.5)


def test_sim_depth_of_plane_and_box_exact_to_1mm(tmp_path):
    write_box_stl(tmp_path, 'block', (0.08, 0.06, 0.05))
    path = write_scene_file(tmp_path, [
        {'mesh': 'block.stl', 'pose': [0.0, 0.0, 0.0]},
        {'builtin': 'a19_bulb', 'target': True, 'pose': [0.15, 0.15, 0.0]},
    ])
    w = SimWorld(SceneConfig(scene_file=path))
    try:
        T = look_at_pose([0.0, 0.0, 0.6], [0.0, 0.0, 0.0])  # straight down from 0.6 m
        f = w.render(View.from_pose(T))
        d = f.depth_m
        assert d.dtype == np.float32 and d.shape == (480, 640)
        # the block top (z = 0.05) covers the image centre, the table plane (z = 0) the ring around it
        assert abs(d[240, 320] - 0.55) < 1e-3
        block_px = 0.5 * 0.05 * 525 / 0.55  # a 50 mm box half-width in pixels, at least
        assert np.all(np.abs(d[235:245, 315:325] - 0.55) < 1e-3)
        table = d[240, 320 + int(block_px * 1.2 + 15):320 + int(block_px * 1.2 + 60)]
        assert np.all(np.abs(table - 0.6) < 1e-3)
        # beyond the 0.6 m table: no return -> NaN
        assert np.isnan(d[0, 0]) and np.isnan(f.rgb[0, 0].astype(float)).sum() == 0 and f.rgb[0, 0].sum() == 0
        # an oblique view of the plane: depth z matches the analytic ray-plane intersection
        v = View.from_arrays(w.sphere.position(50, 30), (0.05, -0.05, 0.0))
        f2 = w.render(v)
        rays = DEFAULT_INTRINSICS.pixel_rays().reshape(-1, 3).astype(np.float64)
        Tw = v.pose()
        dirs = rays @ Tw[:3, :3].T
        with np.errstate(divide='ignore', invalid='ignore'):
            z_plane = -Tw[2, 3] / dirs[:, 2]  # the ray parameter with z = 1 in the camera is the depth
        body = f2.depth_m.reshape(-1)
        idx = np.flatnonzero(np.isfinite(body))
        pts = Tw[:3, 3] + dirs[idx] * body[idx, None]
        on_table = (np.abs(pts[:, 2]) < 1e-5) & (np.abs(pts[:, 0]) < 0.28) & (np.abs(pts[:, 1]) < 0.28)
        assert on_table.sum() > 10000
        assert np.max(np.abs(body[idx][on_table] - z_plane[idx][on_table])) < 1e-3
    finally:
        w.close()


def test_sim_near_far_limits_give_nan():
    cam = RaycastCamera(near_m=0.3, far_m=0.5)
    plane = trimesh.creation.box(extents=(5.0, 5.0, 0.01), transform=trimesh.transformations.translation_matrix(
        (0.0, 0.0, -0.005)))
    cam.set_meshes([plane], [(100, 100, 100)], None)
    T = look_at_pose([0.0, 0.0, 0.4], [0.0, 0.0, 0.0])
    assert np.allclose(cam.render(T).depth_m[200:280, 280:360], 0.4, atol=1e-5)
    assert np.isnan(cam.render(look_at_pose([0.0, 0.0, 0.6], [0.0, 0.0, 0.0])).depth_m).all()  # beyond far
    assert np.isnan(cam.render(look_at_pose([0.0, 0.0, 0.2], [0.0, 0.0, 0.0])).depth_m).all()  # nearer than near
    with pytest.raises(ValueError):
        RaycastCamera(near_m=1.0, far_m=0.5)


def test_sim_mask_equals_target_pixels():
    w = SimWorld(SceneConfig('tabletop', 1, 2))
    try:
        T_obj = w.object_poses()[w.target_name]
        tgt = T_obj[:3, 3]
        # look at the target from above and from the side
        for theta, phi in ((0.0, 0.0), (60.0, 20.0)):
            v = View.from_arrays(w.sphere.position(theta, phi), (tgt[0], tgt[1], 0.0))
            f = w.render(v)
            mask = f.target_mask_gt
            assert mask.dtype == bool and mask.shape == (480, 640)
            pts = f.intrinsics.deproject(f.depth_m).reshape(-1, 3)
            pts_w = pts @ f.T_world_camera[:3, :3].T + f.T_world_camera[:3, 3]
            mesh_w = w.target_mesh.apply_transform(T_obj)
            rc = o3d.t.geometry.RaycastingScene()
            rc.add_triangles(o3d.core.Tensor(mesh_w.vertices.astype(np.float32)),
                             o3d.core.Tensor(mesh_w.faces.astype(np.uint32)))
            valid = np.isfinite(pts_w).all(axis=1)
            dist = np.full(len(pts_w), np.inf)
            dist[valid] = rc.compute_distance(o3d.core.Tensor(pts_w[valid].astype(np.float32))).numpy()
            on_target = dist < 5e-4
            m = mask.reshape(-1)
            if theta == 0.0:
                assert m.sum() > 500  # the target is visible from straight above (nothing is taller above it)
            # every mask pixel sees the target surface; every visible target-surface pixel is in the mask (except
            # where another object touches the target within 0.5 mm)
            assert np.all(on_target[m])
            assert np.count_nonzero(on_target & ~m) <= 0.01 * max(m.sum(), 1)
            assert not np.any(m & ~valid)
    finally:
        w.close()


def test_sim_noise_off_by_default_and_seeded_when_on():
    v = None
    ws = [SimWorld(SceneConfig('tabletop', 1, 1)), SimWorld(SceneConfig('tabletop', 1, 1, depth_noise_std_m=0.002)),
          SimWorld(SceneConfig('tabletop', 1, 1, depth_noise_std_m=0.002))]
    try:
        v = View.from_arrays(ws[0].sphere.position(30, 0))
        clean, noisy_a, noisy_b = (w.render(v).depth_m for w in ws)
        ok = np.isfinite(clean)
        diff = (noisy_a - clean)[ok]
        assert 0.0002 < np.std(diff) < 0.002
        assert noisy_a.tobytes() == noisy_b.tobytes()
    finally:
        for w in ws:
            w.close()
