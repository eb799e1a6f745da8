"""Pinhole camera model, pure numpy (no ROS imports).

Frames: the camera frame is the ROS *optical* frame (``wrist_camera_optical_frame``): +z along the optical axis
(forward, out of the lens), +x to the image right, +y to the image bottom. Pixel (u, v) = (column, row), the centre of
pixel (0, 0) is at (0, 0). Depth is the z coordinate in metres (not the ray length); NaN means "no return".
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a depth/colour image (pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix (float64)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def horizontal_fov_deg(self) -> float:
        return float(np.degrees(2.0 * np.arctan2(self.width / 2.0, self.fx)))

    @property
    def vertical_fov_deg(self) -> float:
        return float(np.degrees(2.0 * np.arctan2(self.height / 2.0, self.fy)))

    def ray_slopes(self) -> tuple[np.ndarray, np.ndarray]:
        """(W,) x / z of each pixel column's ray and (H,) y / z of each row's, float32."""
        return ((np.arange(self.width, dtype=np.float32) - np.float32(self.cx)) / np.float32(self.fx),
                (np.arange(self.height, dtype=np.float32) - np.float32(self.cy)) / np.float32(self.fy))

    def pixel_rays(self) -> np.ndarray:
        """H x W x 3 float32 camera-frame directions with z = 1 for every pixel centre."""
        u, v = self.ray_slopes()
        rays = np.empty((self.height, self.width, 3), dtype=np.float32)
        rays[..., 0] = u[None, :]
        rays[..., 1] = v[:, None]
        rays[..., 2] = 1.0
        return rays

    def deproject(self, depth_m: np.ndarray) -> np.ndarray:
        """Depth image (H x W, metres, NaN = no return) -> organized H x W x 3 float32 camera-frame points.

        Pixels without a return stay NaN in all three coordinates.
        """
        depth = np.asarray(depth_m, dtype=np.float32)
        if depth.shape != (self.height, self.width):
            raise ValueError(f'depth image is {depth.shape}, intrinsics are {self.height}x{self.width}')
        return self.pixel_rays() * depth[..., None]

    def project(self, points_camera: np.ndarray) -> np.ndarray:
        """N x 3 camera-frame points -> N x 2 float64 pixel coordinates (u, v). Points behind the camera give NaN."""
        p = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
        with np.errstate(divide='ignore', invalid='ignore'):
            z = np.where(p[:, 2] > 0, p[:, 2], np.nan)
            return np.stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy], axis=1)


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Apply the 4x4 homogeneous transform T_a_b (frame b expressed in a) to ... x 3 points in b; same dtype out."""
    pts = np.asarray(points_b)
    R = T_a_b[:3, :3].astype(pts.dtype if pts.dtype.kind == 'f' else np.float64)
    t = T_a_b[:3, 3].astype(R.dtype)
    return pts @ R.T + t


def depth_to_world_points(depth_m: np.ndarray, intrinsics: CameraIntrinsics, T_world_camera: np.ndarray) -> np.ndarray:
    """Depth image -> N x 3 float32 world points of the valid (finite, > 0) pixels only, in row-major pixel order.

    The same points as ``deproject`` then masking, but only the valid pixels are deprojected (an episode's frame is
    often half background beyond the range or NaN)."""
    depth = np.asarray(depth_m, dtype=np.float32)
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f'depth image is {depth.shape}, intrinsics are {intrinsics.height}x{intrinsics.width}')
    with np.errstate(invalid='ignore'):
        flat = np.flatnonzero(np.isfinite(depth) & (depth > 0))
    rows, cols = np.divmod(flat, intrinsics.width)  # cheaper than np.nonzero of the 2-D mask
    d = depth.reshape(-1)[flat]
    u, v = intrinsics.ray_slopes()
    pts = np.empty((d.size, 3), dtype=np.float32)
    pts[:, 0] = u[cols] * d  # float32 products, as deproject's rays * depth
    pts[:, 1] = v[rows] * d
    pts[:, 2] = d
    return transform_points(T_world_camera, pts).astype(np.float32)
