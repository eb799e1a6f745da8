"""geometry_msgs/Pose(Stamped) <-> 4x4 float64 homogeneous transforms.

A PoseStamped in frame ``a`` describing frame ``b`` is ``T_a_b`` (columns 0..2: b's axes in a, column 3: b's origin
in a, metres). AVPLUG's camera pose is ``T_world_camera`` (header.frame_id ``world``, the camera optical frame).
Quaternions are (x, y, z, w); on encode ``w >= 0`` (a canonical sign), on decode a quaternion whose norm is within
``QUAT_NORM_TOL`` of 1 is normalised, anything else is an error.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from std_msgs.msg import Header

from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.stamps import StampLike, to_stamp

QUAT_NORM_TOL = 1e-3  # |‖q‖ - 1| tolerated (float32 round trips and hand-typed quaternions) before normalising
ROTATION_TOL = 1e-5  # max |RᵀR - I| and |det R - 1| accepted on encode


def quaternion_to_rotation(q_xyzw: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> 3x3 rotation matrix (float64)."""
    x, y, z, w = (float(v) for v in q_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix -> unit quaternion (x, y, z, w) with w >= 0 (Shepperd's method, stable for all angles)."""
    m = np.asarray(R, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def pose_to_matrix(pose: Pose, field: str = 'Pose') -> np.ndarray:
    """geometry_msgs/Pose -> 4x4 float64 T. MessageDecodeError for non-finite values or a quaternion whose norm is
    not within QUAT_NORM_TOL of 1 (a zero quaternion included)."""
    p = np.array([pose.position.x, pose.position.y, pose.position.z], dtype=np.float64)
    q = np.array([pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w], dtype=np.float64)
    if not np.isfinite(p).all():
        raise MessageDecodeError(f'{field}.position: expected finite x, y, z, got {p.tolist()}')
    if not np.isfinite(q).all():
        raise MessageDecodeError(f'{field}.orientation: expected finite x, y, z, w, got {q.tolist()}')
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise MessageDecodeError(f'{field}.orientation: expected a unit quaternion (|norm - 1| <= {QUAT_NORM_TOL}), '
                                 f'got norm {norm:.6g} for (x, y, z, w) = {q.tolist()}')
    T = np.eye(4)
    T[:3, :3] = quaternion_to_rotation(q / norm)
    T[:3, 3] = p
    return T


def _check_rigid(T: np.ndarray) -> np.ndarray:
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4):
        raise ValueError(f'matrix_to_pose: expected a 4x4 matrix, got shape {M.shape}')
    if not np.isfinite(M).all():
        raise ValueError('matrix_to_pose: the matrix has non-finite entries')
    if not np.array_equal(M[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f'matrix_to_pose: expected last row [0, 0, 0, 1], got {M[3].tolist()}')
    R = M[:3, :3]
    ortho_err = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if ortho_err > ROTATION_TOL or abs(det - 1.0) > ROTATION_TOL:
        raise ValueError(f'matrix_to_pose: not a proper rotation (max |RtR - I| = {ortho_err:.3g}, det = {det:.6g})')
    return M


def matrix_to_pose(T: np.ndarray) -> Pose:
    """4x4 rigid transform -> geometry_msgs/Pose. ValueError unless T is finite with a proper rotation
    (orthonormal within ROTATION_TOL, det +1) and last row [0, 0, 0, 1]."""
    M = _check_rigid(T)
    x, y, z, w = rotation_to_quaternion(M[:3, :3]).tolist()
    return Pose(position=Point(x=float(M[0, 3]), y=float(M[1, 3]), z=float(M[2, 3])),
                orientation=Quaternion(x=x, y=y, z=z, w=w))


def pose_stamped_to_matrix(msg: PoseStamped, expected_frame: Optional[str] = None) -> np.ndarray:
    """PoseStamped -> 4x4 float64 T_{header.frame_id}_{pose}. With ``expected_frame``, a different
    ``header.frame_id`` is a MessageDecodeError. Use ``stamps.stamp_to_ns(msg.header.stamp)`` for the stamp."""
    if expected_frame is not None and msg.header.frame_id != expected_frame:
        raise MessageDecodeError(f'PoseStamped.header.frame_id: expected {expected_frame!r}, '
                                 f'got {msg.header.frame_id!r}')
    return pose_to_matrix(msg.pose, field='PoseStamped.pose')


def matrix_to_pose_stamped(T: np.ndarray, frame_id: str, stamp: StampLike) -> PoseStamped:
    """4x4 rigid transform (in ``frame_id``) -> PoseStamped. ``stamp``: Time or int nanoseconds."""
    return PoseStamped(header=Header(frame_id=frame_id, stamp=to_stamp(stamp)), pose=matrix_to_pose(T))
