"""sensor_msgs/CameraInfo <-> :class:`avplug_msgs_py.camera_model.CameraIntrinsics` (pinhole, pixels).

Only the pinhole part is used: ``K`` (fx, fy, cx, cy; zero skew) and ``width`` / ``height``. Distortion
coefficients, ``R``, ``P``, binning and ROI are not applied on decode (AVPLUG's images are rectified / undistorted,
as the simulator's are); on encode ``D`` is five zeros (``plumb_bob``), ``R`` identity and ``P = [K | 0]``.
The frame is ``msg.header.frame_id`` (the camera optical frame).
"""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from avplug_msgs_py.camera_model import CameraIntrinsics
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.stamps import StampLike, to_stamp


def camera_info_to_intrinsics(msg: CameraInfo) -> CameraIntrinsics:
    """CameraInfo -> CameraIntrinsics. MessageDecodeError unless width, height > 0, K finite with fx, fy > 0,
    zero skew and last row [0, 0, 1]."""
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        raise MessageDecodeError(f'CameraInfo.width/height: expected > 0, got width={width} height={height}')
    k = np.asarray(msg.k, dtype=np.float64).reshape(-1)
    if k.size != 9:
        raise MessageDecodeError(f'CameraInfo.k: expected 9 values, got {k.size}')
    if not np.isfinite(k).all():
        raise MessageDecodeError(f'CameraInfo.k: expected finite values, got {k.tolist()}')
    fx, skew, cx, k10, fy, cy, k20, k21, k22 = k.tolist()
    if fx <= 0 or fy <= 0:
        raise MessageDecodeError(f'CameraInfo.k: expected fx > 0 and fy > 0 (k[0], k[4]), got fx={fx} fy={fy}')
    if skew != 0.0:
        raise MessageDecodeError(f'CameraInfo.k: expected zero skew (k[1] = 0), got {skew}')
    if (k10, k20, k21, k22) != (0.0, 0.0, 0.0, 1.0):
        raise MessageDecodeError(f'CameraInfo.k: expected k[3], k[6], k[7], k[8] = 0, 0, 0, 1, got '
                                 f'{k10}, {k20}, {k21}, {k22}')
    return CameraIntrinsics(width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy)


def intrinsics_to_camera_info(intr: CameraIntrinsics, frame_id: str, stamp: StampLike) -> CameraInfo:
    """CameraIntrinsics -> CameraInfo (K, P = [K | 0], R identity, plumb_bob with zero distortion)."""
    msg = CameraInfo()
    msg.header = Header(frame_id=frame_id, stamp=to_stamp(stamp))
    msg.width, msg.height = int(intr.width), int(intr.height)
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    K = intr.K
    msg.k = K.reshape(-1).astype(np.float64)
    msg.r = np.eye(3).reshape(-1)
    msg.p = np.hstack([K, np.zeros((3, 1))]).reshape(-1)
    return msg


def depth_image_to_points(depth_msg: Image, info_msg: CameraInfo) -> np.ndarray:
    """Depth Image (32FC1 m or 16UC1 mm) + its CameraInfo -> organized (H, W, 3) float32 points in the camera
    optical frame (NaN where there is no return). MessageDecodeError if the image size differs from the info's."""
    from avplug_msgs_py.image import image_to_depth_m  # local: keeps camera_info importable on its own

    intr = camera_info_to_intrinsics(info_msg)
    depth = image_to_depth_m(depth_msg)
    if depth.shape != (intr.height, intr.width):
        raise MessageDecodeError(f'Image.height/width: expected {intr.height}x{intr.width} (from CameraInfo), got '
                                 f'{depth.shape[0]}x{depth.shape[1]}')
    return intr.deproject(depth)
