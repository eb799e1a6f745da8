"""A Fetch-like 7-DOF arm (plus the torso lift) with forward kinematics and camera-pose IK, pure numpy.

Kinematics are the public Fetch URDF numbers of ``/work/shared/FACTS.md`` (fetch_description/robots/fetch.urdf): every
joint origin is a pure translation (all rpy = 0) from its parent, axes z / y / x as listed, limits as listed, and the
fixed ``gripper_axis`` puts ``gripper_link`` 0.16645 m beyond ``wrist_roll_link``. Straight-arm reach from
``shoulder_lift_link`` to ``gripper_link`` is 0.97845 m.

Frames (all 4x4 float64, metres):
* ``world``: origin at the worksurface centre, z up, worksurface at z = 0.
* ``base_link``: ``base_pose_world`` = T_world_base. Default (``DEFAULT_BASE_POSE_WORLD``): base_link on the floor
  0.75 m below the worksurface, at x = +0.55 m, y = 0, yawed by 180 deg so the robot stands on the +x side of the
  worksurface facing -x (the seed's views have azimuth phi in [-90, 90] deg, i.e. they lie on the robot's side).
* ``wrist_camera_optical_frame``: rigidly mounted on ``gripper_link`` (``camera_mount`` = T_gripper_camera). Default
  (``DEFAULT_CAMERA_MOUNT``): origin at the gripper_link origin (the tool flange centre, on the approach axis, no
  offset), optical +z = gripper +x (the suction approach axis), optical +x = gripper -y, optical +y = gripper -z.
  So with the gripper level and its z up, the image "down" is world down, as the no-roll rule of
  ``avplug_nodes.core.sphere`` wants.

IK (``FetchArm.solve_camera_pose``): Levenberg-Marquardt (damped least squares with an adaptive damping per restart)
on the full 6-DOF camera pose, over all 8 joints (torso included), joint limits enforced by projection after every
step, with a joint pushed against its limit frozen for that step (an active set) so the others take up the motion
(continuous joints wrapped to [-pi, pi]); several deterministic restarts (``seed_joints`` first, then fixed
configurations, then a fixed-seed generator's) run together as one numpy batch, which stops early once no restart
improves. Among the solutions the one closest to ``seed_joints`` is returned (continuous joint motion). An
answer is ``ok`` only when the pose is reached within ``position_tol_m`` (1e-4 m) and ``orientation_tol_deg``
(0.01 deg); otherwise the pose is refused with a reason (the arm never "teleports"). No collision checking: the
simulator tests the camera's body at a move (``SimWorld.check_view``) and the tool at a grasp, never the links;
``scripts/arm_link_clearance.py`` measures what that leaves out (README: none of the IK's accepted lattice poses puts
the arm's skeleton into a scene).

Reachability of the seed's view spheres with the default base pose and camera mount (camera looking at the worksurface
centre, no roll; grid theta every 5 deg in [theta_min, theta_max] x phi every 10 deg in [phi_min, phi_max]; from
``reachability(SCENE_SPHERES[name])``; ``test/arm/test_arm_kinematics.py`` prints the same table on a coarser grid):

    tabletop          75.4 % of 342 views. All of theta <= 20 deg; unreachable: the phi = +-90 deg rim for
                      theta >= 25 deg and +-80 deg for theta >= 45 deg (the far sides of the worksurface, beyond the
                      arm's reach), and low views near phi = 0 for theta >= 60 deg (the camera sits right above
                      the base looking away from the robot, so the wrist would have to be behind the shoulder: the
                      arm cannot fold back that far).
    counter           48.9 % of 133 views (theta 55..85 deg: the same two unreachable regions dominate).
    physical_counter  97.1 % of 70 views (theta 45..75, phi -45..45): all but theta 75, phi -5..5 deg.

Grid (tabletop, rows theta 0..85 deg, columns phi -90..90 deg, '#' reachable):

    0 ###################     45 ..###############..
    5 ###################     50 ..###############..
   10 ###################     55 ..###############..
   15 ###################     60 ..#######.#######..
   20 ###################     65 ...#####...#####...
   25 .#################.     70 ...#####...#####...
   30 .#################.     75 ...####.....####...
   35 .#################.     80 ....###.....###....
   40 .#################.     85 .....#.......#.....

Moving the base further out (x = 0.65 ... 0.85 m) trades the top views for the low ones and lowers the total
(tabletop 61 % / 55 % / 44 % at 0.65 / 0.75 / 0.85 m on a 10 x 15 deg grid); a camera offset along the approach axis
(a longer tool) lowers it too. The floating-tool mode (the seed's simulation) has no such limits.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

# --- the FACTS chain -----------------------------------------------------------------------------------------------
JOINT_NAMES: tuple[str, ...] = (
    'torso_lift_joint', 'shoulder_pan_joint', 'shoulder_lift_joint', 'upperarm_roll_joint',
    'elbow_flex_joint', 'forearm_roll_joint', 'wrist_flex_joint', 'wrist_roll_joint',
)
LINK_NAMES: tuple[str, ...] = (
    'torso_lift_link', 'shoulder_pan_link', 'shoulder_lift_link', 'upperarm_roll_link',
    'elbow_flex_link', 'forearm_roll_link', 'wrist_flex_link', 'wrist_roll_link',
)
# origin xyz of each joint in its parent link (m), all rpy = 0
JOINT_ORIGINS_M = np.array([
    [-0.086875, 0.0, 0.37743],
    [0.119525, 0.0, 0.34858],
    [0.117, 0.0, 0.060],
    [0.219, 0.0, 0.0],
    [0.133, 0.0, 0.0],
    [0.197, 0.0, 0.0],
    [0.1245, 0.0, 0.0],
    [0.1385, 0.0, 0.0],
])
JOINT_AXES = np.array([2, 2, 1, 0, 1, 0, 1, 0])  # index of the axis: 0 = x, 1 = y, 2 = z
JOINT_PRISMATIC = np.array([True, False, False, False, False, False, False, False])
JOINT_CONTINUOUS = np.array([False, False, False, True, False, True, False, True])
# limits (m for the torso, rad otherwise); continuous joints get +-pi (wrapped, any angle is reachable)
JOINT_LOWER = np.array([0.0, -1.6056, -1.221, -np.pi, -2.251, -np.pi, -2.16, -np.pi])
JOINT_UPPER = np.array([0.38615, 1.6056, 1.518, np.pi, 2.251, np.pi, 2.16, np.pi])
JOINT_VELOCITY_LIMITS = np.array([0.1, 1.256, 1.454, 1.571, 1.521, 1.571, 2.268, 2.268])  # m/s, rad/s
JOINT_EFFORT_LIMITS = np.array([450.0, 33.82, 131.76, 76.94, 66.18, 29.35, 25.7, 7.36])  # N, Nm
GRIPPER_OFFSET_M = np.array([0.16645, 0.0, 0.0])  # gripper_axis: wrist_roll_link -> gripper_link
STRAIGHT_REACH_M = float(JOINT_ORIGINS_M[3:, 0].sum() + GRIPPER_OFFSET_M[0])  # shoulder_lift -> gripper, 0.97845

WORKSURFACE_HEIGHT_M = 0.75  # worksurface above the floor (= base_link)


def _yaw_pose(x_m: float, y_m: float, z_m: float, yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [x_m, y_m, z_m]
    return T


DEFAULT_BASE_POSE_WORLD = _yaw_pose(0.55, 0.0, -WORKSURFACE_HEIGHT_M, np.pi)
DEFAULT_CAMERA_MOUNT = np.array([  # T_gripper_camera: columns are the optical x, y, z axes in gripper_link
    [0.0, 0.0, 1.0, 0.0],
    [-1.0, 0.0, 0.0, 0.0],
    [0.0, -1.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
])
# deterministic restart configurations (torso, pan, lift, uroll, elbow, froll, wflex, wroll): arm raised / level /
# lowered, elbow up and down; the rest come from a fixed-seed generator
_HAND_SEEDS = np.array([
    [0.30, 0.0, -0.6, 0.0, 1.2, 0.0, 1.0, 0.0],
    [0.20, 0.0, -0.3, 0.0, 0.8, 0.0, 1.2, 0.0],
    [0.38, 0.0, -1.0, 0.0, 1.8, 0.0, 0.8, 0.0],
    [0.10, 0.0, 0.2, 0.0, 0.3, 0.0, 0.3, 0.0],
    [0.30, 0.0, -0.6, np.pi / 2, -1.2, 0.0, 1.0, np.pi / 2],
    [0.30, 0.8, -0.5, 0.0, 1.0, 0.0, 1.0, 0.0],
    [0.30, -0.8, -0.5, 0.0, 1.0, 0.0, 1.0, 0.0],
    [0.38, 1.3, -0.2, 0.0, 0.8, 0.0, 1.0, 0.0],
    [0.38, -1.3, -0.2, 0.0, 0.8, 0.0, 1.0, 0.0],
    [0.38, 0.0, -1.2, 0.0, 2.0, 0.0, 1.5, 0.0],
])


@dataclass
class IKResult:
    """Answer of ``FetchArm.solve_camera_pose``.

    ok: the camera pose is reached within tolerance; joint_positions: 8 values in ``JOINT_NAMES`` order (torso in m,
    the rest in rad, inside the limits) — the best attempt even when refused, for diagnostics; reason: '' when ok,
    else why the pose was refused; position_error_m / orientation_error_deg: residual of the returned joints.
    """

    ok: bool
    joint_positions: np.ndarray
    reason: str = ''
    position_error_m: float = float('inf')
    orientation_error_deg: float = float('inf')
    iterations: int = 0
    info: dict = field(default_factory=dict)


def _axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """Batched 3x3 rotations about a principal axis (N angles in rad) -> N x 3 x 3."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two N x 3 float64 arrays: ``np.cross``'s own arithmetic (a1 b2 - a2 b1, ...), so
    the same bits, without its axis handling, which cost the IK more than the products (7 calls per iteration)."""
    out = np.empty_like(a)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Batched SO(3) log map: ... x 3 x 3 rotations -> ... x 3 rotation vectors (rad), accurate up to pi.

    Via the quaternion (Shepperd's branch choice: the largest of w, x, y, z), then 2 atan2(|v|, w).
    """
    R = np.asarray(R, dtype=np.float64)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    diag = np.stack([tr, R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]], axis=-1)
    k = np.argmax(diag, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    # branch w largest
    sw = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2.0
    qw = np.stack([0.25 * sw, (R[..., 2, 1] - R[..., 1, 2]) / sw, (R[..., 0, 2] - R[..., 2, 0]) / sw,
                   (R[..., 1, 0] - R[..., 0, 1]) / sw], axis=-1)
    sx = np.sqrt(np.maximum(1.0 + R[..., 0, 0] - R[..., 1, 1] - R[..., 2, 2], 1e-300)) * 2.0
    qx = np.stack([(R[..., 2, 1] - R[..., 1, 2]) / sx, 0.25 * sx, (R[..., 0, 1] + R[..., 1, 0]) / sx,
                   (R[..., 0, 2] + R[..., 2, 0]) / sx], axis=-1)
    sy = np.sqrt(np.maximum(1.0 + R[..., 1, 1] - R[..., 0, 0] - R[..., 2, 2], 1e-300)) * 2.0
    qy = np.stack([(R[..., 0, 2] - R[..., 2, 0]) / sy, (R[..., 0, 1] + R[..., 1, 0]) / sy, 0.25 * sy,
                   (R[..., 1, 2] + R[..., 2, 1]) / sy], axis=-1)
    sz = np.sqrt(np.maximum(1.0 + R[..., 2, 2] - R[..., 0, 0] - R[..., 1, 1], 1e-300)) * 2.0
    qz = np.stack([(R[..., 1, 0] - R[..., 0, 1]) / sz, (R[..., 0, 2] + R[..., 2, 0]) / sz,
                   (R[..., 1, 2] + R[..., 2, 1]) / sz, 0.25 * sz], axis=-1)
    for branch, qb in enumerate((qw, qx, qy, qz)):
        sel = k == branch
        q[sel] = qb[sel]
    q *= np.where(q[..., :1] < 0.0, -1.0, 1.0)  # w >= 0: angle in [0, pi]
    v = q[..., 1:]
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(n, q[..., :1])
    # small angles: rotvec ~ 2 v (the ratio angle / n -> 2)
    scale = np.where(n > 1e-12, angle / np.maximum(n, 1e-300), 2.0)
    return v * scale


class FetchArm:
    """Kinematics of the Fetch arm with a wrist camera; see the module docstring for frames and defaults.

    base_pose_world: T_world_base (4x4); camera_mount: T_gripper_camera (4x4, optical frame on gripper_link).
    """

    joint_names: tuple[str, ...] = JOINT_NAMES
    lower: np.ndarray = JOINT_LOWER
    upper: np.ndarray = JOINT_UPPER
    velocity_limits: np.ndarray = JOINT_VELOCITY_LIMITS

    def __init__(self, base_pose_world: Optional[np.ndarray] = None, camera_mount: Optional[np.ndarray] = None,
                 position_tol_m: float = 1e-4, orientation_tol_deg: float = 0.01, num_restarts: int = 16,
                 max_iterations: int = 150, orientation_weight_m: float = 0.3, stall_iterations: int = 25):
        self.base_pose_world = np.array(DEFAULT_BASE_POSE_WORLD if base_pose_world is None else base_pose_world,
                                        dtype=np.float64)
        self.camera_mount = np.array(DEFAULT_CAMERA_MOUNT if camera_mount is None else camera_mount,
                                     dtype=np.float64)
        self.position_tol_m = float(position_tol_m)
        self.orientation_tol_deg = float(orientation_tol_deg)
        self.num_restarts = int(num_restarts)
        self.max_iterations = int(max_iterations)
        self.stall_iterations = int(stall_iterations)  # 0 = never stop early
        # metres per radian: how much an orientation error weighs against a position error in the LM residual
        self.orientation_weight_m = float(orientation_weight_m)
        self.home_joints = _HAND_SEEDS[0].copy()
        rng = np.random.default_rng(20240601)  # fixed: the restarts are deterministic
        n_random = max(0, self.num_restarts - len(_HAND_SEEDS))
        random_seeds = rng.uniform(self.lower, self.upper, size=(n_random, len(JOINT_NAMES)))
        self._restart_seeds = np.concatenate([_HAND_SEEDS, random_seeds])[:max(self.num_restarts, 1)]

    # --- forward kinematics --------------------------------------------------------------------------------------
    def _joint_frames(self, q: np.ndarray) -> np.ndarray:
        """Batched FK: N x 8 joints -> N x 10 x 4 x 4 world frames (8 joint links, gripper_link, camera)."""
        n = q.shape[0]
        frames = np.empty((n, 10, 4, 4))
        T = np.broadcast_to(self.base_pose_world, (n, 4, 4)).copy()
        for j in range(8):
            # T = T @ [I, origin] @ motion(q_j): translate in the parent, then move about/along the joint axis
            T[:, :3, 3] += T[:, :3, :3] @ JOINT_ORIGINS_M[j]
            if JOINT_PRISMATIC[j]:
                T[:, :3, 3] += T[:, :3, JOINT_AXES[j]] * q[:, j:j + 1]
            else:
                T[:, :3, :3] = T[:, :3, :3] @ _axis_rotation(int(JOINT_AXES[j]), q[:, j])
            frames[:, j] = T
        T = T.copy()
        T[:, :3, 3] += T[:, :3, :3] @ GRIPPER_OFFSET_M
        frames[:, 8] = T
        frames[:, 9] = T @ self.camera_mount
        return frames

    def forward_kinematics(self, joint_positions) -> dict[str, np.ndarray]:
        """All link frames in world (4x4 each): base_link, the 8 joint child links, gripper_link and the camera."""
        q = np.asarray(joint_positions, dtype=np.float64).reshape(1, 8)
        frames = self._joint_frames(q)[0]
        out = {'base_link': self.base_pose_world.copy()}
        for name, T in zip(LINK_NAMES + ('gripper_link', 'wrist_camera_optical_frame'), frames):
            out[name] = T
        return out

    def camera_pose(self, joint_positions) -> np.ndarray:
        """T_world_camera (4x4) of the wrist camera optical frame for 8 joint positions."""
        return self._joint_frames(np.asarray(joint_positions, dtype=np.float64).reshape(1, 8))[0, 9]

    def _jacobian(self, frames: np.ndarray) -> np.ndarray:
        """N x 6 x 8 geometric Jacobian of the camera frame (linear rows first, world frame)."""
        n = frames.shape[0]
        p_end = frames[:, 9, :3, 3]
        J = np.zeros((n, 6, 8))
        for j in range(8):
            axis = frames[:, j, :3, JOINT_AXES[j]]
            if JOINT_PRISMATIC[j]:
                J[:, :3, j] = axis
            else:
                J[:, :3, j] = _cross3(axis, p_end - frames[:, j, :3, 3])
                J[:, 3:, j] = axis
        return J

    def _errors(self, frames: np.ndarray, T_target: np.ndarray) -> np.ndarray:
        """N x 6 residual (target - current): position (m) and rotation vector in world (rad)."""
        T = frames[:, 9]
        e = np.empty((T.shape[0], 6))
        e[:, :3] = T_target[:3, 3] - T[:, :3, 3]
        e[:, 3:] = rotation_log(T_target[:3, :3] @ np.transpose(T[:, :3, :3], (0, 2, 1)))
        return e

    def _project(self, q: np.ndarray) -> np.ndarray:
        q = q.copy()
        q[:, JOINT_CONTINUOUS] = (q[:, JOINT_CONTINUOUS] + np.pi) % (2.0 * np.pi) - np.pi
        return np.clip(q, self.lower, self.upper)

    @staticmethod
    def _dls_step(J: np.ndarray, ew: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """Damped least squares: dq = J^T (J J^T + lam^2 I)^-1 e, batched (N x 6 x 8, N x 6, N) -> N x 8."""
        Jt = np.transpose(J, (0, 2, 1))
        A = J @ Jt + (lam ** 2)[:, None, None] * np.eye(6)
        return np.einsum('nij,nj->ni', Jt, np.linalg.solve(A, ew[..., None])[..., 0])

    # --- inverse kinematics --------------------------------------------------------------------------------------
    def solve_camera_pose(self, T_world_camera: np.ndarray, seed_joints=None) -> IKResult:
        """Joints placing the camera optical frame at ``T_world_camera`` (4x4, world), or a refusal with a reason.

        seed_joints (8, optional): the current joints; it is tried first and, among the solutions found, the one
        closest to it (joint-space distance) is returned, so consecutive poses give continuous joint motion.
        """
        T_target = np.asarray(T_world_camera, dtype=np.float64)
        if T_target.shape != (4, 4) or not np.all(np.isfinite(T_target)):
            return IKResult(False, self.home_joints.copy(), 'invalid target pose (need a finite 4x4 matrix)')
        R = T_target[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            return IKResult(False, self.home_joints.copy(), 'invalid target pose (rotation is not orthonormal)')

        # quick refusal: the gripper_link origin must lie within the straight-arm reach of the shoulder_lift joint
        # for some torso height (the camera mount is rigid, so the gripper target is known)
        T_gripper = T_target @ np.linalg.inv(self.camera_mount)
        p_base = np.linalg.solve(self.base_pose_world, np.append(T_gripper[:3, 3], 1.0))[:3]
        shoulder_xy = JOINT_ORIGINS_M[0, :2] + JOINT_ORIGINS_M[1, :2]  # pan axis in base xy
        z_lo = JOINT_ORIGINS_M[:3, 2].sum() + self.lower[0]
        z_hi = z_lo + (self.upper[0] - self.lower[0])
        dz = 0.0 if z_lo <= p_base[2] <= z_hi else min(abs(p_base[2] - z_lo), abs(p_base[2] - z_hi))
        # the shoulder_lift joint sits 0.117 m off the pan axis, so the reach about the pan axis is at most this
        reach = STRAIGHT_REACH_M + float(np.linalg.norm(JOINT_ORIGINS_M[2, :2]))
        dist = float(np.hypot(np.linalg.norm(p_base[:2] - shoulder_xy), dz))
        if dist > reach + 1e-6:
            return IKResult(False, self.home_joints.copy(),
                            f'unreachable: gripper target is {dist:.3f} m from the shoulder, arm reach is '
                            f'{reach:.3f} m', info={'reach_m': reach, 'distance_m': dist})

        seeds = self._restart_seeds
        if seed_joints is not None:
            s = np.asarray(seed_joints, dtype=np.float64).reshape(1, 8)
            seeds = np.concatenate([self._project(s), seeds])
        q = self._project(seeds)
        n = q.shape[0]
        w = np.array([1.0, 1.0, 1.0] + [self.orientation_weight_m] * 3)
        lam = np.full(n, 1e-2)
        frames = self._joint_frames(q)
        err = self._errors(frames, T_target)
        cost = np.sum((err * w) ** 2, axis=1)
        tol_rot = np.radians(self.orientation_tol_deg)
        best_prev = float(cost.min())
        it = 0
        for it in range(1, self.max_iterations + 1):
            J = self._jacobian(frames) * w[None, :, None]
            ew = err * w
            dq = self._dls_step(J, ew, lam)
            # active set: a joint sitting on a limit that the step pushes further out is frozen and the step is
            # solved again without it, so the other joints take up the motion instead of stalling at the clamp
            blocked = ((q <= self.lower + 1e-9) & (dq < 0.0)) | ((q >= self.upper - 1e-9) & (dq > 0.0))
            blocked &= ~JOINT_CONTINUOUS
            if np.any(blocked):
                dq = self._dls_step(J * ~blocked[:, None, :], ew, lam)
            # cap the step: the linearisation is only good for small joint motions
            step = np.max(np.abs(dq), axis=1, keepdims=True)
            dq *= np.minimum(1.0, 0.4 / np.maximum(step, 1e-12))
            q_new = self._project(q + dq)
            frames_new = self._joint_frames(q_new)
            err_new = self._errors(frames_new, T_target)
            cost_new = np.sum((err_new * w) ** 2, axis=1)
            better = cost_new < cost
            q[better], frames[better], err[better], cost[better] = (q_new[better], frames_new[better],
                                                                    err_new[better], cost_new[better])
            lam = np.where(better, np.maximum(lam * 0.5, 1e-5), np.minimum(lam * 4.0, 1e2))
            pos_err = np.linalg.norm(err[:, :3], axis=1)
            rot_err = np.linalg.norm(err[:, 3:], axis=1)
            if np.any((pos_err < self.position_tol_m * 0.01) & (rot_err < tol_rot * 0.01)):
                break
            # give up early on a pose no restart is converging to (unreachable ones would use every iteration):
            # every 25 iterations the best cost must have dropped by 1 %, unless some restart already meets tolerance
            if self.stall_iterations and it % self.stall_iterations == 0:
                best = float(cost.min())
                if not np.any((pos_err <= self.position_tol_m) & (rot_err <= tol_rot)) and best > 0.99 * best_prev:
                    break
                best_prev = best
        pos_err = np.linalg.norm(err[:, :3], axis=1)
        rot_err = np.linalg.norm(err[:, 3:], axis=1)
        ok = (pos_err <= self.position_tol_m) & (rot_err <= tol_rot)
        ref = q[0] if seed_joints is not None else self.home_joints
        if np.any(ok):
            dist_q = np.linalg.norm(q - ref, axis=1) + np.where(ok, 0.0, np.inf)
            i = int(np.argmin(dist_q))
            return IKResult(True, q[i].copy(), '', float(pos_err[i]), float(np.degrees(rot_err[i])), it,
                            info={'restarts': n, 'solutions': int(ok.sum())})
        i = int(np.argmin(cost))
        return IKResult(False, q[i].copy(),
                        f'no IK solution within joint limits: best of {n} restarts misses by '
                        f'{pos_err[i] * 1000:.1f} mm / {np.degrees(rot_err[i]):.2f} deg',
                        float(pos_err[i]), float(np.degrees(rot_err[i])), it, info={'restarts': n})

    def solve_view(self, view, seed_joints=None) -> IKResult:
        """IK for an ``avplug_nodes.core.sphere.View`` (its no-roll pose)."""
        return self.solve_camera_pose(view.pose(), seed_joints)

    def within_limits(self, joint_positions, tol: float = 1e-9) -> bool:
        q = np.asarray(joint_positions, dtype=np.float64)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))


def reachability(sphere, arm: Optional[FetchArm] = None, theta_step_deg: float = 5.0,
                 phi_step_deg: float = 10.0) -> dict:
    """Fraction of a ViewSphere's (theta, phi) grid of views (looking at the worksurface centre) the arm reaches.

    Returns {'reachable_fraction', 'num_views', 'reachable' (bool grid [itheta, iphi]), 'theta_deg', 'phi_deg'}.
    """
    from avplug_nodes.core.sphere import View

    arm = arm or FetchArm()
    thetas = np.arange(sphere.theta_min_deg, sphere.theta_max_deg + 1e-9, theta_step_deg)
    phis = np.arange(sphere.phi_min_deg, sphere.phi_max_deg + 1e-9, phi_step_deg)
    ok = np.zeros((len(thetas), len(phis)), dtype=bool)
    for a, th in enumerate(thetas):
        seed = None
        for b, ph in enumerate(phis):
            res = arm.solve_view(View.from_arrays(sphere.position(th, ph)), seed_joints=seed)
            ok[a, b] = res.ok
            seed = res.joint_positions if res.ok else seed
    return {'reachable_fraction': float(ok.mean()), 'num_views': int(ok.size), 'reachable': ok,
            'theta_deg': thetas, 'phi_deg': phis}
