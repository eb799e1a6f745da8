"""The simulated wrist RGB-D camera: open3d ``RaycastingScene`` ray casting, one ray per pixel centre.

Intrinsics (``DEFAULT_INTRINSICS``, Primesense Carmine-like, FACTS.md): 640 x 480, fx = fy = 525 px, cx = 319.5 px,
cy = 239.5 px (the optical axis through the image centre), i.e. 62.7 deg x 49.1 deg field of view. Frames: the ROS
optical frame (+z optical axis = suction approach, +x image right, +y image down); the pose of a view follows the
no-roll up-vector rule of ``avplug_nodes.core.sphere`` (image down = world -z projected on the image plane).

Depth: the z coordinate in the optical frame (metres, float32), NaN where the ray hits nothing or the hit is nearer
than ``near_m`` (0.15 m) or farther than ``far_m`` (3.0 m). Pixel rays are cast with direction (u', v', 1) in the
camera frame so open3d's hit parameter *is* the depth, exactly. Optional noise (off by default):
``depth_noise_std_m`` is the standard deviation at 1 m of Gaussian noise that grows with depth squared (the
structured-light model), drawn from a ``numpy.random.Generator``.

Colour: per-object RGB times a Lambertian term with a head light at the camera (ambient 0.35 + diffuse 0.65 * |cos|
of the angle between the ray and the surface normal); black where depth is NaN. Ground truth: ``target_mask`` is
True exactly where the first hit is a triangle of the target mesh (and the depth is valid).

Sensing model (``sensing``, default None = ideal): a ``sim_bridge.sensing.SensingModel`` in ``'realistic'`` mode
replaces the depth and colour above by a structured-light sensor's (noise, disparity quantization, projector shadows,
grazing-angle and range dropouts, a per-scene directional light, colour noise; see ``sensing``); it needs the
``rng`` of ``render``. With None or ``'ideal'`` the output is exactly the above.

The renderer is built once per scene state (``set_meshes``) and caches the camera-frame pixel rays; rendering a view
is then one ``cast_rays`` call plus a few vectorized numpy passes.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numba
import numpy as np
import trimesh

from avplug_msgs_py.camera_model import CameraIntrinsics
from sim_bridge.open3d_import import o3d
from sim_bridge.sensing import SensingModel

DEFAULT_INTRINSICS = CameraIntrinsics(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5)
NEAR_M = 0.15
FAR_M = 3.0
AMBIENT = 0.35
DIFFUSE = 0.65


@dataclass
class RenderOutput:
    """One rendered view: rgb H x W x 3 uint8, depth_m H x W float32 (NaN = no return), target_mask H x W bool,
    body_index H x W int32 (index into the meshes given to ``set_meshes``, -1 = nothing)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    target_mask: np.ndarray
    body_index: np.ndarray


class RaycastCamera:
    """Ray-casting RGB-D renderer over a fixed set of world-frame meshes."""

    def __init__(self, intrinsics: CameraIntrinsics = DEFAULT_INTRINSICS, near_m: float = NEAR_M,
                 far_m: float = FAR_M, depth_noise_std_m: float = 0.0, sensing: Optional[SensingModel] = None):
        if not 0.0 <= near_m < far_m:
            raise ValueError(f'need 0 <= near_m < far_m, got {near_m}, {far_m}')
        if sensing is not None and sensing.realistic and depth_noise_std_m > 0.0:
            raise ValueError('realistic sensing has its own depth noise: depth_noise_std_m must be 0')
        self.sensing = sensing
        self.intrinsics = intrinsics
        self.near_m = float(near_m)
        self.far_m = float(far_m)
        self.depth_noise_std_m = float(depth_noise_std_m)
        rays = intrinsics.pixel_rays().reshape(-1, 3)  # camera frame, z = 1
        self._rays_cam = rays.astype(np.float32)
        self._inv_ray_norm = (1.0 / np.linalg.norm(rays, axis=1)).astype(np.float32)
        self._scene: Optional[o3d.t.geometry.RaycastingScene] = None
        self._colors = np.zeros((1, 3), np.float32)
        self._is_target = np.zeros(1, bool)
        self._geom_to_index = np.zeros(0, np.int32)
        self._ray_buffer = np.empty((rays.shape[0], 6), np.float32)

    def set_meshes(self, meshes_world: Sequence[trimesh.Trimesh], colors_rgb: Sequence[Sequence[int]],
                   target_index: Optional[int]) -> None:
        """(Re)build the ray-casting scene from world-frame meshes, their RGB colours (0-255) and the target's index."""
        scene = o3d.t.geometry.RaycastingScene()
        geom_to_index = []
        for i, mesh in enumerate(meshes_world):
            gid = scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, dtype=np.float32)),
                                      o3d.core.Tensor(np.ascontiguousarray(mesh.faces, dtype=np.uint32)))
            geom_to_index.append((gid, i))
        n = len(meshes_world)
        lut = np.full(max((g for g, _ in geom_to_index), default=-1) + 2, -1, np.int32)
        for g, i in geom_to_index:
            lut[g] = i
        self._geom_to_index = lut  # open3d's INVALID_ID wraps to the last entry via the clip below
        # row n = "nothing hit": black, not target
        self._colors = np.zeros((n + 1, 3), np.float32)
        self._colors[:n] = np.asarray(colors_rgb, np.float32).reshape(n, 3)
        self._is_target = np.zeros(n + 1, bool)
        if target_index is not None:
            self._is_target[target_index] = True
        self._scene = scene
        self._n = n

    def render(self, T_world_camera: np.ndarray, rng: Optional[np.random.Generator] = None) -> RenderOutput:
        """Render the view of the optical-frame pose T_world_camera (4x4, world). ``rng`` feeds the noise model (the
        Gaussian depth noise, or realistic sensing)."""
        if self._scene is None:
            raise RuntimeError('RaycastCamera.render called before set_meshes')
        T = np.asarray(T_world_camera, dtype=np.float64)
        buf = self._ray_buffer
        _fill_rays(buf, self._rays_cam, T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32))
        ans = self._scene.cast_rays(o3d.core.Tensor.from_numpy(buf))
        t_hit = ans['t_hit'].numpy()
        gid = ans['geometry_ids'].numpy()
        normals = ans['primitive_normals'].numpy()

        h, w = self.intrinsics.height, self.intrinsics.width
        if self.sensing is not None and self.sensing.realistic:
            if rng is None:
                raise ValueError('realistic sensing is on: render needs a numpy.random.Generator')
            rgb, depth, mask, index = self.sensing.apply(self._scene, T, self.intrinsics, buf, t_hit, gid, normals,
                                                         self._inv_ray_norm, self._geom_to_index, self._colors,
                                                         self._is_target, self.near_m, self.far_m, rng)
            return RenderOutput(rgb=rgb.reshape(h, w, 3), depth_m=depth.reshape(h, w),
                                target_mask=mask.reshape(h, w), body_index=index.reshape(h, w))
        depth, rgb, mask, index = _shade(t_hit, gid, normals, buf, self._inv_ray_norm, self._geom_to_index,
                                         self._colors, self._is_target, np.float32(self.near_m),
                                         np.float32(self.far_m), np.float32(AMBIENT), np.float32(DIFFUSE))
        if self.depth_noise_std_m > 0.0:
            if rng is None:
                raise ValueError('depth noise is on: render needs a numpy.random.Generator')
            noise = rng.standard_normal(depth.shape, dtype=np.float32)
            depth = depth + noise * np.float32(self.depth_noise_std_m) * depth * depth
        return RenderOutput(rgb=rgb.reshape(h, w, 3), depth_m=depth.reshape(h, w), target_mask=mask.reshape(h, w),
                            body_index=index.reshape(h, w))


@numba.njit(cache=True, nogil=True)
def _fill_rays(buf, rays_cam, R, origin):
    """buf[:, :3] = camera origin, buf[:, 3:] = R @ ray (world-frame directions whose camera z is 1)."""
    for i in range(rays_cam.shape[0]):
        x, y, z = rays_cam[i, 0], rays_cam[i, 1], rays_cam[i, 2]
        for j in range(3):
            buf[i, j] = origin[j]
            buf[i, 3 + j] = R[j, 0] * x + R[j, 1] * y + R[j, 2] * z


@numba.njit(cache=True, nogil=True)
def _shade(t_hit, gid, normals, rays, inv_ray_norm, lut, colors, is_target, near_m, far_m, ambient, diffuse):
    """One pass over the pixels: depth (NaN outside [near, far] or no hit), Lambert-shaded colour, target mask and
    body index (-1 = nothing). A per-pixel loop, compiled: fusing the five outputs beats a dozen numpy passes."""
    n = t_hit.shape[0]
    depth = np.empty(n, np.float32)
    rgb = np.zeros((n, 3), np.uint8)
    mask = np.zeros(n, np.bool_)
    index = np.full(n, -1, np.int32)
    last = lut.shape[0] - 1
    for i in range(n):
        t = t_hit[i]
        if not (t >= near_m and t <= far_m):
            depth[i] = np.nan
            continue
        g = gid[i]
        k = lut[g] if g < last else -1
        if k < 0:
            depth[i] = np.nan
            continue
        depth[i] = t
        index[i] = k
        mask[i] = is_target[k]
        c = abs(normals[i, 0] * rays[i, 3] + normals[i, 1] * rays[i, 4] + normals[i, 2] * rays[i, 5])
        s = ambient + diffuse * c * inv_ray_norm[i]
        for j in range(3):
            v = colors[k, j] * s
            rgb[i, j] = np.uint8(min(v, 255.0))
    return depth, rgb, mask, index
