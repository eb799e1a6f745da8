"""Planarity-based suction grasp planner (Dex-Net 3.0 style, seed §3.2 and §4 "Physical Experiments"), ROS-free.

Given one depth image, the target mask, the intrinsics and the camera pose, ``SuctionGraspPlanner.plan`` returns the
best 5-DOF suction grasp (contact point + approach axis, world frame), its quality q in [0, 1] and why the other
candidates were rejected. Steps (every step vectorized over all candidates; only the mask's bounding box is used):

1. **Candidates**: ``num_candidates`` pixels drawn without replacement (from the ``numpy.random.Generator``) among the
   mask's pixels with a valid depth (finite, > 0; NaN = no return is skipped).
2. **Surface normal** from depth at each candidate: cross product of the central differences of the deprojected points
   ``normal_radius_m`` away (converted to pixels at the candidate's depth) along the image rows and columns; all four
   neighbours must be target pixels with valid depth (else ``no_normal``). The normal, flipped to point away from the
   camera, must lie within ``max_normal_angle_deg`` (psi = 15 deg) of the optical axis (+z), else ``normal_angle``
   (with a noisy sensor, within psi plus ``normal_noise_allowance_sigmas`` = 2.5 sigma of the normal's own angular
   noise, ~13 deg per image axis at 1.3 mm: the test then only prefilters, and the ring's axis in step 3 decides).
3. **Ring planarity**: ``ring_points`` points on a circle of the cup's diameter (``cup_diameter_m``, 15 mm as in
   Dex-Net 3.0's dataset) in the tangent plane at the contact are projected into the image; the surface points under
   them (depth at the nearest pixel) form the ring the cup seals on. Every ring pixel must be a target pixel with valid
   depth and inside the image (else ``ring_off_target``). A plane is fitted to the ring (least squares, smallest
   eigenvector of the covariance); its normal, oriented away from the camera, is the **approach axis** (direction of
   tool motion into the surface) and must also lie within psi of the optical axis (else ``approach_angle``: camera
   and tool are aligned, so the tool cannot tilt further).
   **Quality**: e = RMS perpendicular distance of the ring's surface points from the fitted plane (metres);
   ``q = clip(1 - e / planarity_scale_m, 0, 1)``. With the default scale of 4 mm, q >= 0.75 <=> e <= 1 mm and
   q >= 0.8 <=> e <= 0.8 mm; a flat face gives q ~ 1, a ring across a box edge q ~ 0. With a noisy sensor
   (``depth_noise_base_m`` / ``depth_noise_quad_m_per_m2`` > 0: its axial sigma_z(z), ``sensor_spec``) e^2 first loses
   the (R - 3) / R sigma_z^2 that R noisy ring points leave in a least-squares plane's mean squared residual: what
   remains is the surface's own deviation (with ``depth_smoothing_px`` each ring point's sigma_z^2 / n, n the pixels
   its smoothed depth averages). Below ``quality_threshold`` (0.75 sim / 0.8 physical) -> ``low_quality``.
4. **Collision** (candidates that pass 1-3, in order of decreasing quality, until the first collision-free one):
   the gripper model is swept (a) along the approach axis from the camera standoff (the tool tip starts
   ``approach_standoff_m`` before the contact; default: at the camera's depth of the contact) to the contact, and
   (b) from the contact straight up (world +z) by ``extraction_m`` = 0.3 m (the seed's upward extraction). It is
   tested against the observed point cloud (the whole depth image at ``collision_stride_px``) minus the contact patch
   (points closer than ``contact_patch_radius_m`` to the contact). During extraction the target's own points are
   ignored, since the target leaves with the cup. Swept-volume tests are exact and analytic: for every point the
   parameter interval over which it lies inside each shape is intersected with the sweep ([0, length]). Against
   every point but the target's own, each part's radius and half sizes are widened by ``obstacle_clearance_m``
   (3 mm; the ends stay): the cloud is tested at every ``collision_stride_px``-th pixel, and an exact sweep that
   passes along a seen occluder slips between its samples (measured: the camera body's corners brushing spray
   bottles and bulbs 0.3-1.6 mm from a seen point; docs/MEASUREMENTS.md, issue 12). Checked and colliding ->
   ``collision``; feasible but never checked because a better one was free -> ``outranked``.
   Ranking: quality (rounded to 1e-3), then (``rank_sight_bin_deg`` > 0) the angle between the approach and the line
   of sight to the contact in bins of that width, then distance to the centroid of the visible target points
   (Dex-Net 3.0's planarity-centroid baseline: among planar patches, prefer central ones).

Gripper model (``GripperModel``, the one definition ``sim_bridge.grasp_execution`` also builds its tool from; tool frame: origin at the contact, +z = approach axis, +x = the camera's +x made perpendicular to it;
"s" = distance behind the contact, along -z). The camera sits on the tool with its optical axis on the tool axis:
  * suction cup: cylinder, diameter ``cup_diameter_m`` (15 mm), s in [0, ``cup_length_m`` = 25 mm]
  * tool shaft: cylinder, diameter ``shaft_diameter_m`` (25 mm), next ``shaft_length_m`` (100 mm)
  * camera body: box ``camera_body_x_m`` x ``camera_body_y_m`` (100 mm x 30 mm, image x / y), next
    ``camera_body_depth_m`` (30 mm) along the axis (a RealSense-D435-sized wrist camera)
  * wrist flange: cylinder, diameter ``flange_diameter_m`` (63 mm, the Fetch tool-flange boss), next
    ``flange_length_m`` (100 mm)
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

import numba
import numpy as np

from avplug_msgs_py.camera_model import CameraIntrinsics
from avplug_msgs_py.sensor_spec import PRIMESENSE_BASELINE_M, PRIMESENSE_PROJECTOR_SIDE, axial_noise_sigma_m
from avplug_nodes.core.occupancy_map import FREE, OCCUPIED, UNKNOWN, cell_keys
from avplug_nodes.core.params import check_fields, param
from avplug_nodes.core.types import GraspPlanResult, RGBDFrame, SuctionGrasp

WORLD_UP = np.array([0.0, 0.0, 1.0])
# the known workcell's faces are sampled on a grid this fine (m); the sweep tested against the samples is grown by
# half the grid's diagonal, so no part of the gripper can slip between the samples of a face it touches (measured: a
# flange rim grazing the counter's cabinet between 5 mm samples during a lift)
WORKCELL_SPACING_M = 0.005
WORKCELL_GROW_M = WORKCELL_SPACING_M * np.sqrt(0.5)

# rejection reasons, in the order the pipeline applies them (GraspPlanResult.rejections keys)
MAP_REJECTIONS = ('approach_blocked_workcell', 'approach_blocked_occupied', 'approach_blocked_unknown',
                  'approach_blocked_no_return', 'lift_blocked_workcell', 'lift_blocked_occupied',
                  'lift_blocked_unknown', 'lift_blocked_no_return')  # step 5, in this order
# the widest a noise allowance takes the pixel normal's test (deg): the ring is laid in the tangent plane of that
# normal, so a normal this far from a surface that faces the camera stretches the ring's footprint on it by up to
# 1 / cos(45 deg) = 1.4x along one axis
NORMAL_PREFILTER_CAP_DEG = 45.0
REJECTION_REASONS = ('no_normal', 'normal_angle', 'ring_off_target', 'approach_angle', 'low_quality', 'collision',
                     *MAP_REJECTIONS, 'outranked')
_NO_RETURN_REJECTIONS = ('approach_blocked_no_return', 'lift_blocked_no_return')

# per-candidate status codes of GraspCandidates.code: index into CANDIDATE_CODES (on the wire: the reasons added
# later come last, so the codes of older bags keep their meaning)
CANDIDATE_CODES = (('chosen',) + tuple(r for r in REJECTION_REASONS if r not in _NO_RETURN_REJECTIONS)
                   + _NO_RETURN_REJECTIONS)


@dataclass(frozen=True)
class GripperModel:
    """The suction gripper's collision geometry (metres): the ONE definition the planner's swept-volume checks and
    the simulator's tool (``sim_bridge.grasp_execution``) both use.

    Tool frame: origin at the cup's lip (the contact), +z = approach axis (tool motion into the surface), +x = the
    camera's +x made perpendicular to the approach (``grasp_pose_matrix``); s = distance behind the lip, along -z. Coaxial
    parts, from the lip back: cup (cylinder), shaft (cylinder), camera body (box, x by y, centred on the axis: the
    camera's optical axis is the tool axis) and wrist flange (cylinder).
    """

    cup_diameter_m: float = 0.015  # Dex-Net 3.0's cup
    cup_length_m: float = 0.025
    shaft_diameter_m: float = 0.025
    shaft_length_m: float = 0.10
    camera_body_x_m: float = 0.10  # a RealSense-D435-sized wrist camera, long side along image x
    camera_body_y_m: float = 0.03
    camera_body_depth_m: float = 0.03
    flange_diameter_m: float = 0.063  # the Fetch tool-flange boss
    flange_length_m: float = 0.10

    def shapes(self) -> np.ndarray:
        """(K, 5) float64 rows (s0_m, s1_m, kind, a_m, b_m), s0 < s1 behind the lip: kind 0 = cylinder of radius a,
        1 = box of half sizes a (tool x) by b (tool y)."""
        s = 0.0
        rows = []
        for length, kind, a, b in ((self.cup_length_m, 0, self.cup_diameter_m / 2, 0.0),
                                   (self.shaft_length_m, 0, self.shaft_diameter_m / 2, 0.0),
                                   (self.camera_body_depth_m, 1, self.camera_body_x_m / 2, self.camera_body_y_m / 2),
                                   (self.flange_length_m, 0, self.flange_diameter_m / 2, 0.0)):
            if length > 0:
                rows.append((s, s + length, kind, a, b))
            s += length
        return np.array(rows, dtype=np.float64).reshape(-1, 5)

    @property
    def length_m(self) -> float:
        return self.cup_length_m + self.shaft_length_m + self.camera_body_depth_m + self.flange_length_m

    @property
    def lip_ahead_of_camera_m(self) -> float:
        """How far the lip is ahead of the camera (the camera body's front face) along the tool axis: at a view pose
        the tool's lip is this far in front of the camera, which is where an approach from the view starts."""
        return self.cup_length_m + self.shaft_length_m

    @property
    def radius_m(self) -> float:
        """Radius of a cylinder about the tool axis that contains every part."""
        return float(max(self.cup_diameter_m / 2, self.shaft_diameter_m / 2, self.flange_diameter_m / 2,
                         np.hypot(self.camera_body_x_m / 2, self.camera_body_y_m / 2)))

    def sweep_hits(self, points_tool: np.ndarray, direction_tool: np.ndarray, length_m: float) -> np.ndarray:
        """(N,) bool: point i (tool frame, metres) lies inside the gripper at some position of its straight motion
        by t * ``direction_tool`` (tool-frame vector, normally unit; metres per unit t), t in [0, ``length_m``],
        starting from the tool frame's pose. Exact and analytic (the planner's own kernel, ``_interval_hit``).
        The approach from ``s`` behind the contact to the contact is the same volume as the tool posed at the
        contact moving back: ``direction_tool = (0, 0, -1)``, ``length_m = s``."""
        q = np.ascontiguousarray(np.asarray(points_tool, dtype=np.float64).reshape(-1, 3))
        w = np.asarray(direction_tool, dtype=np.float64).reshape(3)
        return _points_in_sweep(q, float(w[0]), float(w[1]), float(w[2]), float(length_m), self.shapes())


    def sweep_touches(self, blocks: 'PointBlocks', T_world_tool: np.ndarray, direction_tool, length_m: float,
                      exclude_centre: Optional[np.ndarray] = None, exclude_radius_m: float = 0.0) -> bool:
        """Whether any world point of ``blocks`` is touched by the gripper posed at ``T_world_tool`` (4x4) moving by
        t * ``direction_tool`` (tool frame), t in [0, ``length_m``]: ``sweep_hits`` fused with the change of frame,
        stopping at the first touch. A block whose bounding ball cannot reach the sweep is skipped whole: its centre
        is tested against the sweep of the gripper inflated by the ball's radius (which contains the sweep grown by
        that radius), so the answer is exact. Points within ``exclude_radius_m`` of ``exclude_centre`` (e.g. the
        patch the cup seals on) are ignored."""
        return self.sweep_first_touch(blocks, T_world_tool, direction_tool, length_m, exclude_centre,
                                      exclude_radius_m) >= 0

    def sweep_first_touch(self, blocks: 'PointBlocks', T_world_tool: np.ndarray, direction_tool, length_m: float,
                          exclude_centre: Optional[np.ndarray] = None, exclude_radius_m: float = 0.0,
                          grow_m: float = 0.0, keep_halfspace: Optional[tuple[np.ndarray, float]] = None) -> int:
        """``sweep_touches`` answering the index (into ``blocks.points``) of the first point touched, -1 if none.

        grow_m: the gripper grown (> 0: every part's radius, half sizes and both ends, a superset of the gripper's
        grow_m-neighbourhood) or shrunk (< 0: radii and half sizes, the lip and the back end) by this much; keep_halfspace: (n, d): only points p with n . p >= d count."""
        T = np.asarray(T_world_tool, dtype=np.float64)
        w = np.asarray(direction_tool, dtype=np.float64).reshape(3)
        shapes = _grown_shapes(self, grow_m)
        inflated = _block_culling_shapes(shapes, blocks)
        # contiguous float64 like every other argument: a strided view (a pose's column) is another numba signature
        centre = (np.zeros(3) if exclude_centre is None
                  else np.ascontiguousarray(exclude_centre, dtype=np.float64).reshape(3))
        r2 = float(exclude_radius_m) ** 2 if exclude_centre is not None else -1.0
        if keep_halfspace is None:
            keep_n, keep_d = np.zeros(3), -1.0
        else:
            keep_n, keep_d = np.asarray(keep_halfspace[0], dtype=np.float64).reshape(3), float(keep_halfspace[1])
        return int(_any_block_point_in_sweep(blocks.points, blocks.starts, blocks.centres,
                                             np.ascontiguousarray(T[:3, 3]), np.ascontiguousarray(T[:3, :3]),
                                             float(w[0]), float(w[1]), float(w[2]), float(length_m),
                                             np.ascontiguousarray(shapes), np.ascontiguousarray(inflated), centre,
                                             r2, np.ascontiguousarray(keep_n), keep_d))

    def approaches_touch(self, blocks: 'PointBlocks', contacts_world: np.ndarray, Rs_world: np.ndarray,
                         lengths_m: np.ndarray, exclude_radius_m: float = 0.0, grow_m: float = 0.0) -> np.ndarray:
        """(K,) bool: ``sweep_touches`` of K approaches at once: the gripper at contact k (world, metres; tool axes
        ``Rs_world[k]``, columns x, y, z) moved back along its axis by ``lengths_m[k]`` (the approach swept from
        that far behind the contact to it) touches a point of ``blocks`` farther than ``exclude_radius_m`` from the
        contact; ``grow_m`` as in ``sweep_first_touch``. One kernel call for all K (the view planner's graspability
        gain tests a view's contacts together)."""
        c = np.ascontiguousarray(np.asarray(contacts_world, dtype=np.float64).reshape(-1, 3))
        if len(c) == 0 or len(blocks.points) == 0:
            return np.zeros(len(c), dtype=bool)
        shapes = _grown_shapes(self, grow_m)
        inflated = _block_culling_shapes(shapes, blocks)
        return _approaches_touch(blocks.points, blocks.starts, blocks.centres, c,
                                 np.ascontiguousarray(np.asarray(Rs_world, dtype=np.float64).reshape(-1, 3, 3)),
                                 np.ascontiguousarray(np.asarray(lengths_m, dtype=np.float64).reshape(-1)),
                                 np.ascontiguousarray(shapes), np.ascontiguousarray(inflated),
                                 float(exclude_radius_m) ** 2)


def _block_culling_shapes(shapes: np.ndarray, blocks: 'PointBlocks') -> np.ndarray:
    """``shapes`` inflated by the blocks' bounding-ball radius (both ends, radii, half sizes): a block whose centre
    misses this sweep has no point in the sweep of ``shapes``."""
    r = float(blocks.radius_m)
    inflated = shapes.copy()
    inflated[:, 0] -= r
    inflated[:, 1] += r
    inflated[:, 3] += r
    inflated[:, 4] += r
    return inflated


@numba.njit(cache=True)
def _block_points(pts: np.ndarray, block_m: float) -> tuple:
    """``PointBlocks.build``'s work on (N >= 1, 3) float64 points: (points sorted by cell, (B + 1,) starts, (B, 3)
    cell centres, radius). Cells are keyed row-major from the lowest cell; a counting sort (stable, O(N + cells))
    orders the points unless the cells' bounding grid is much larger than N, where a stable merge sort does (the
    same order either way)."""
    n = pts.shape[0]
    lo = np.full(3, np.iinfo(np.int64).max, dtype=np.int64)
    hi = np.full(3, np.iinfo(np.int64).min, dtype=np.int64)
    for i in range(n):
        for a in range(3):
            if not np.abs(pts[i, a]) < 1e9:  # NaN too: cell indices would overflow the keys
                raise ValueError('PointBlocks.build: a point is not finite (or beyond 1e9 m)')
            c = np.int64(np.floor(pts[i, a] / block_m))
            lo[a] = min(lo[a], c)
            hi[a] = max(hi[a], c)
    d1 = hi[1] - lo[1] + 1
    d2 = hi[2] - lo[2] + 1
    if (hi[0] - lo[0] + 1.0) * d1 * d2 >= 2.0 ** 62:
        raise ValueError('PointBlocks.build: the points span too many cells for one integer key per cell')
    n_keys = (hi[0] - lo[0] + 1) * d1 * d2
    key = np.empty(n, dtype=np.int64)
    radius = 0.0
    for i in range(n):
        c0 = np.floor(pts[i, 0] / block_m)
        c1 = np.floor(pts[i, 1] / block_m)
        c2 = np.floor(pts[i, 2] / block_m)
        key[i] = ((np.int64(c0) - lo[0]) * d1 + (np.int64(c1) - lo[1])) * d2 + (np.int64(c2) - lo[2])
        e0 = pts[i, 0] - (c0 + 0.5) * block_m
        e1 = pts[i, 1] - (c1 + 0.5) * block_m
        e2 = pts[i, 2] - (c2 + 0.5) * block_m
        radius = max(radius, np.sqrt(e0 * e0 + e1 * e1 + e2 * e2))
    if n_keys <= 4 * n + 1_000_000:  # counting sort: each point's slot from the counts of the cells before its own
        pos = np.zeros(n_keys + 1, dtype=np.int64)
        for i in range(n):
            pos[key[i] + 1] += 1
        for k in range(n_keys):
            pos[k + 1] += pos[k]
        order = np.empty(n, dtype=np.int64)
        for i in range(n):
            order[pos[key[i]]] = i
            pos[key[i]] += 1
    else:
        order = np.argsort(key, kind='mergesort')
    n_blocks = 1
    for j in range(1, n):
        if key[order[j]] != key[order[j - 1]]:
            n_blocks += 1
    sorted_pts = np.empty((n, 3))
    starts = np.empty(n_blocks + 1, dtype=np.int64)
    used = np.empty(n_blocks, dtype=np.int64)
    b = -1
    for j in range(n):
        i = order[j]
        if j == 0 or key[i] != key[order[j - 1]]:
            b += 1
            starts[b] = j
            used[b] = key[i]
        sorted_pts[j, 0] = pts[i, 0]
        sorted_pts[j, 1] = pts[i, 1]
        sorted_pts[j, 2] = pts[i, 2]
    starts[n_blocks] = n
    centres = np.empty((n_blocks, 3))
    for b in range(n_blocks):
        k = used[b]
        centres[b, 0] = (k // (d1 * d2) + lo[0] + 0.5) * block_m
        centres[b, 1] = ((k // d2) % d1 + lo[1] + 0.5) * block_m
        centres[b, 2] = (k % d2 + lo[2] + 0.5) * block_m
    return sorted_pts, starts, centres, radius


def tool_axes(approaches: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """(M, 3, 3) tool axes (columns x, y, z) of M approaches (any frame): z = the unit approach, x = ``x_ref`` (the
    camera's +x in that frame) made perpendicular to it, y = z x x."""
    zt = approaches / np.linalg.norm(approaches, axis=1, keepdims=True)
    xt = np.asarray(x_ref, dtype=np.float64)[None, :] - (zt @ np.asarray(x_ref, dtype=np.float64))[:, None] * zt
    xt /= np.linalg.norm(xt, axis=1, keepdims=True)
    return np.ascontiguousarray(np.stack([xt, np.cross(zt, xt), zt], axis=2))


@dataclass(frozen=True)
class PointBlocks:
    """A point set grouped into spatial blocks for sweep tests (world or object frame, metres): ``points`` (N, 3)
    sorted by block, block b holding ``points[starts[b]:starts[b + 1]]`` within ``radius_m`` of ``centres[b]``."""

    points: np.ndarray
    starts: np.ndarray
    centres: np.ndarray
    radius_m: float

    @staticmethod
    def build(points: np.ndarray, block_m: float = 0.02) -> 'PointBlocks':
        """Blocks = the cells of a ``block_m`` grid; centre = the cell's centre, radius = the farthest point's
        distance from its cell centre (at most ``block_m`` * sqrt(3) / 2). Points keep their given order within a
        block; blocks come in the row-major order of their cell (``_block_points``: one compiled pass and a
        counting sort, since a realistic frame's no-return rays give ~10^6 points per plan)."""
        pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        if len(pts) == 0:
            return PointBlocks(pts.copy(), np.zeros(1, np.int64), np.zeros((0, 3)), 0.0)
        sorted_pts, starts, centres, radius = _block_points(pts, float(block_m))
        return PointBlocks(sorted_pts, starts, centres, float(radius))

    @staticmethod
    def from_voxel_indices(idx: np.ndarray, corner_m: np.ndarray, resolution_m: float, block_voxels: int = 2
                           ) -> 'PointBlocks':
        """``from_voxels`` of the grid whose True voxels are the (N, 3) non-negative integer indices ``idx`` (any
        order, no repeats), from a sort of the N indices: the map's occupied and unknown voxels near a grasp are a
        few thousand of a million, so a pass over the grid per obstacle set cost more than the sort."""
        b = int(block_voxels)
        idx = np.asarray(idx, dtype=np.int64).reshape(-1, 3)
        if len(idx) == 0:
            return PointBlocks(np.zeros((0, 3)), np.zeros(1, np.int64), np.zeros((0, 3)), 0.0)
        blk, sub = idx // b, idx % b
        nb = blk.max(axis=0) + 1
        block_key = (blk[:, 0] * nb[1] + blk[:, 1]) * nb[2] + blk[:, 2]
        order = np.argsort(block_key * b ** 3 + (sub[:, 0] * b + sub[:, 1]) * b + sub[:, 2], kind='stable')
        sorted_block = block_key[order]
        first = np.flatnonzero(np.r_[True, sorted_block[1:] != sorted_block[:-1]])
        corner = np.asarray(corner_m, dtype=np.float64).reshape(3)
        points = np.ascontiguousarray(corner + (idx[order] + 0.5) * resolution_m)
        centres = np.ascontiguousarray(corner + (blk[order[first]] + 0.5) * (b * resolution_m))
        starts = np.concatenate([first, [len(idx)]]).astype(np.int64)
        radius = float(np.sqrt(3.0) * 0.5 * (b - 1) * resolution_m)  # voxel centres are a voxel in from the block
        return PointBlocks(points, starts, centres, radius)

    @staticmethod
    def from_voxels(mask: np.ndarray, corner_m: np.ndarray, resolution_m: float, block_voxels: int = 2
                    ) -> 'PointBlocks':
        """The centres of the True voxels of a boolean [ix, iy, iz] grid whose voxel (0, 0, 0) has its outer
        corner at ``corner_m``, blocked by ``block_voxels``^3 voxel cells: blocks in the row-major order of their
        block index, voxels within a block row-major too."""
        return PointBlocks.from_voxel_indices(np.argwhere(np.asarray(mask, dtype=bool)), corner_m, resolution_m,
                                              block_voxels)

    def transformed(self, T: np.ndarray) -> 'PointBlocks':
        """The same blocks moved by the rigid 4x4 ``T`` (radii unchanged)."""
        R, t = np.asarray(T, dtype=np.float64)[:3, :3], np.asarray(T, dtype=np.float64)[:3, 3]
        return PointBlocks(np.ascontiguousarray(self.points @ R.T + t), self.starts,
                           np.ascontiguousarray(self.centres @ R.T + t), self.radius_m)


DEFAULT_GRIPPER = GripperModel()


@dataclass(frozen=True)
class SuctionGraspParams:
    """Thresholds (metres, degrees) of the planner and dimensions of the gripper model (see the module docstring).

    The gripper fields are flat (one ROS parameter each) with their defaults from ``GripperModel``; ``gripper``
    gives them back as the ``GripperModel`` the simulator also uses."""

    cup_diameter_m: float = param(DEFAULT_GRIPPER.cup_diameter_m, "suction cup diameter (m; Dex-Net 3.0's 15 mm)",
                                  low=0.0, low_open=True)
    max_normal_angle_deg: float = param(15.0, 'psi: largest angle of the pixel normal and of the approach axis from '
                                              'the optical axis (deg, seed §3.2)', low=0.0, high=90.0)
    quality_threshold: float = param(0.75, 'q a grasp must reach: 0.75 in simulation, 0.8 on the robot (seed §4); '
                                           'above 1 nothing passes', low=0.0)
    num_candidates: int = param(1000, 'target pixels sampled as candidate contacts', low=1)
    ring_points: int = param(32, 'points on the cup ring for the planarity fit', low=3)
    planarity_scale_m: float = param(0.004, 'q = 1 - rms / scale (m)', low=0.0, low_open=True)
    normal_radius_m: float = param(0.004, 'half-baseline of the central differences of the normals (m)', low=0.0,
                                   low_open=True)
    depth_noise_base_m: float = param(0.0, "the depth sensor's axial noise at depth_noise_z0_m (m; sigma(z) = base "
                                           "+ quad * (z - z0)^2, Nguyen et al. 2012: 1.2 mm for a Kinect-class "
                                           "sensor): the ring's plane-fit residual is the surface's own deviation "
                                           "plus this noise, which q discounts; 0 = exact depth", low=0.0)
    depth_noise_quad_m_per_m2: float = param(0.0, "the quadratic term of that axial noise (m/m^2; Nguyen et al. "
                                                  "2012: 1.9 mm/m^2)", low=0.0)
    depth_noise_z0_m: float = param(0.4, 'the depth where that noise is smallest (m; Nguyen et al. 2012: 0.4 m)',
                                    low=0.0)
    normal_noise_allowance_sigmas: float = param(2.5, "with a noisy sensor (depth_noise_base_m, ...): the pixel "
                                                      "normal's test widens psi by this many sigma of that "
                                                      "normal's angular noise (the central differences' axial "
                                                      "noise over their baseline, per candidate; at most "
                                                      f"{NORMAL_PREFILTER_CAP_DEG:g} deg); the ring's fitted "
                                                      "axis, ~5x less noisy, still has to lie within psi. "
                                                      "Measured with the simulated structured-light sensor: "
                                                      "fewer steps and more extractions than 0 "
                                                      "(docs/MEASUREMENTS.md). 0 = the pixel normal within psi; "
                                                      "exact depth (no noise model) is never widened", low=0.0)
    depth_smoothing_px: int = param(0, "half-width of the box mean the target's depth is smoothed with before the "
                                       'normals and the ring fit (px; over valid target pixels only); 0 = off (exact '
                                       'depth). With the simulated structured-light sensor 2 passed more grasps '
                                       'but extracted fewer (more approach collisions; docs/MEASUREMENTS.md), so '
                                       'the realistic settings leave it off', low=0, high=10)
    rank_sight_bin_deg: float = param(0.0, "ranking of equal-quality candidates (q to 1e-3): first by the angle "
                                            "between the approach and the camera's line of sight to the contact, in "
                                            "bins of this width, smallest first, then by the distance to the target's"
                                            " centroid (deg; 0 = off: the centroid alone). The tool at the view is on"
                                            " the optical axis: an approach off the line of sight starts that far "
                                            "beside it, its swept path partly outside what the camera saw. Measured "
                                            "with 2 on the mug, realistic sensing: 550 of 600 extracted against 554 "
                                            "(the grasp nearest the line of sight sits nearer the neighbours; "
                                            "docs/MEASUREMENTS.md), so it stays off", low=0.0)
    # collision
    check_collisions: bool = param(True, 'sweep the gripper along the approach and the lift against the cloud')
    extraction_m: float = param(0.3, 'upward extraction after the grasp (m, seed Fig. 3.2 E)', low=0.0)
    approach_standoff_m: Optional[float] = param(None, 'approach length behind the contact (m); not set: from the '
                                                       'camera', low=0.0, none_value=-1.0)
    contact_patch_radius_m: float = param(0.012, 'cloud points this close to the contact are the contact patch (m)',
                                          low=0.0)
    collision_stride_px: int = param(2, 'every n-th pixel of the depth image is an obstacle point', low=1)
    obstacle_clearance_m: float = param(0.003, "the gripper's radii and half sizes are widened by this much "
                                               "against the cloud's obstacle points (not the target's own "
                                               "surface): the cloud is tested every collision_stride_px pixels, so "
                                               "a sweep that passes along a seen surface can slip between its "
                                               "samples (m)", low=0.0)
    check_map: bool = param(True, 'also sweep the approach and the lift against the occupancy map when the plan is '
                                  'given one: occupied voxels and unknown ones are obstacles')
    map_unknown: str = param('near_occupied', "which unknown voxels are obstacles: 'all', 'near_occupied' (within "
                                              "map_unknown_reach_m of an occupied one: the unseen side of what was "
                                              "seen) or 'none'", choices=('all', 'near_occupied', 'none'))
    map_unknown_reach_m: float = param(0.01, "'near_occupied': how far from an occupied voxel an unknown one still "
                                             "counts (m)", low=0.0)
    map_margin_m: float = param(0.005, 'a map voxel blocks when its centre lies inside the gripper shrunk by this '
                                       'much plus half a voxel edge (m): a voxel only says that its cube holds a '
                                       'surface somewhere, so one the sweep grazes does not block', low=0.0)
    map_exact_where_unseen: bool = param(True, "an occupied voxel that holds no point of the current cloud (seen "
                                               "by an earlier view only: outside this field of view, hidden, a "
                                               "dropout) blocks the approach once its centre lies in the gripper "
                                               "grown by half a voxel edge less map_margin_m (the lift: shrunk by "
                                               "map_margin_m): the half-voxel allowance is safe only where the "
                                               "current cloud checks the surface exactly. Off: only "
                                               "voxels nearer than sensor_near_m are tested apart, with the "
                                               "gripper shrunk by map_margin_m")
    map_see_through: bool = param(True, "map_exact_where_unseen: an occupied voxel that holds no point of the "
                                        "current cloud but that every ray of this frame through it (every "
                                        "collision_stride_px-th pixel) passes, returning beyond it, counts as "
                                        "checked by the current cloud: this frame sees through it, so nothing there "
                                        "faces the camera (a stale voxel: depth noise or a silhouette's flying "
                                        "pixels in an earlier view, or a corner another view clipped)")
    map_see_through_cell_m: float = param(0.01, "map_see_through: a voxel this frame sees through only in part is "
                                                 "split into cells of at most this edge; the cells it sees through "
                                                 "count as checked, the others block as unseen cubes of their own "
                                                 "edge (m); 0 = whole voxels only", low=0.0)
    map_checked_in_view: bool = param(False, "map_see_through, in the approach: an occupied voxel that holds "
                                             "points of the current cloud counts as checked by it only when it "
                                             "lies wholly in the image; one that reaches out of it is split into "
                                             "its cells as a voxel seen through in part is, a cell in view that "
                                             "holds a point counting as checked (the camera body's corners met "
                                             "surfaces outside the image in voxels this frame's points made "
                                             "trusted). Off by default: measured, it saved one ideal-mode "
                                             "collision and lost one realistic extraction (docs/MEASUREMENTS.md)")
    map_see_through_tol_m: float = param(0.002, "map_see_through: a ray passes a voxel when its return lies this "
                                                "much plus 3 sigma of the axial noise (depth_noise_base_m, ...) "
                                                "beyond the voxel's far side along it (m)", low=0.0)
    sensor_near_m: float = param(0.0, "the depth sensor's near limit (m; Fetch's Primesense Carmine 1.09: 0.35): a "
                                      "surface closer than this returns nothing, so the rays of large no-return "
                                      "regions are obstacles from the tool's lip out to this depth; 0 = off",
                                 low=0.0)
    no_return_blob_px: float = param(25.0, "sensor_near_m: only no-return pixels farther than this from every return "
                                           "count (projector shadows and grazing-angle dropouts are bands along a "
                                           "return's edge; a surface too close leaves a blob; px)", low=0.0)
    no_return_explain: str = param('distance', "sensor_near_m: which no-return pixels may hide a near surface: "
                                               "'distance' (farther than no_return_blob_px from every return) or "
                                               "'shadow' (those that neither a projector shadow nor an edge band "
                                               "explains: see unexplained_no_return)", choices=('distance', 'shadow'))
    sensor_baseline_m: float = param(PRIMESENSE_BASELINE_M, "no_return_explain 'shadow': the projector-camera "
                                                            "baseline (m; PrimeSense: ~7.5 cm)", low=0.0,
                                     low_open=True)
    sensor_projector_side: int = param(PRIMESENSE_PROJECTOR_SIDE, "no_return_explain 'shadow': +1 = the projector "
                                                                  "is at the depth camera's +x (image right), so "
                                                                  "shadows fall left of foreground edges; -1 = left",
                                       choices=(-1, 1))
    no_return_edge_px: float = param(3.0, "no_return_explain 'shadow': no-return pixels this close to a return are "
                                          "edge noise and grazing-angle rims, not hidden surfaces (px)", low=0.0)
    sensor_far_m: float = param(0.0, "sensor_near_m with a known workcell: a no-return ray whose known face lies "
                                     "beyond this range does not count (m; Carmine 1.09: 1.4); 0 = no far limit",
                                low=0.0)
    sensor_grazing_deg: float = param(90.0, "sensor_near_m with a known workcell: a no-return ray that meets its "
                                            "known face at more than this angle from the face's normal does not "
                                            "count (the sensor loses grazing surfaces; deg); 90 = off",
                                      low=0.0, high=90.0)
    no_return_step_m: float = param(0.01, 'sensor_near_m: depth step of the obstacle points along those rays (m)',
                                    low=0.0, low_open=True)
    no_return_map_clear_res_m: float = param(0.01, "sensor_near_m with a map: the coarsest map whose free voxels "
                                                   "clear those rays (m): a free voxel only says that some ray "
                                                   "crossed its cube, and rays 1-3 cm beside a near surface that "
                                                   "returned nothing free the 3 cm voxels it stands in", low=0.0)
    no_return_needs_workcell: bool = param(True, "sensor_near_m with a known workcell: only the rays of no-return "
                                                 "blobs that would meet one of its faces count (the others point "
                                                 "where nothing known is in range to return); false: every blob "
                                                 "ray counts")
    workcell: str = param('none', "the robot's known fixed surroundings (core.workcell): their faces are obstacles "
                                  "of the approach and the lift", choices=('none', 'tabletop', 'counter',
                                                                           'physical_counter'))
    # gripper model (defaults: GripperModel)
    cup_length_m: float = param(DEFAULT_GRIPPER.cup_length_m, 'suction cup length (m)', low=0.0)
    shaft_diameter_m: float = param(DEFAULT_GRIPPER.shaft_diameter_m, 'tool shaft diameter (m)', low=0.0)
    shaft_length_m: float = param(DEFAULT_GRIPPER.shaft_length_m, 'tool shaft length (m)', low=0.0)
    camera_body_x_m: float = param(DEFAULT_GRIPPER.camera_body_x_m, 'camera body width along image x (m)', low=0.0)
    camera_body_y_m: float = param(DEFAULT_GRIPPER.camera_body_y_m, 'camera body height along image y (m)', low=0.0)
    camera_body_depth_m: float = param(DEFAULT_GRIPPER.camera_body_depth_m, 'camera body depth along the axis (m)',
                                       low=0.0)
    flange_diameter_m: float = param(DEFAULT_GRIPPER.flange_diameter_m, 'wrist flange diameter (m; Fetch boss)',
                                     low=0.0)
    flange_length_m: float = param(DEFAULT_GRIPPER.flange_length_m, 'wrist flange length (m)', low=0.0)

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def has_noise_model(self) -> bool:
        """Whether the depth sensor has a noise model (``depth_noise_*``): the tests then discount its noise."""
        return self.depth_noise_base_m > 0.0 or self.depth_noise_quad_m_per_m2 > 0.0

    @property
    def gripper(self) -> GripperModel:
        """The gripper fields as a ``GripperModel``."""
        return GripperModel(**{f.name: getattr(self, f.name) for f in dataclasses.fields(GripperModel)})

    def gripper_shapes(self) -> np.ndarray:
        """``GripperModel.shapes`` of ``gripper``."""
        return self.gripper.shapes()

    @property
    def gripper_length_m(self) -> float:
        return self.gripper.length_m

    @property
    def gripper_radius_m(self) -> float:
        """Radius of a cylinder that contains every shape of the gripper model."""
        return self.gripper.radius_m


@dataclass
class GraspCandidates:
    """Every sampled candidate of one plan (for markers and reports), world frame.

    contacts_world (M, 3), approaches_world (M, 3; NaN where no normal), quality (M,; NaN where no ring),
    code (M,) int8 index into ``CANDIDATE_CODES`` ('chosen' or the rejection reason).
    """

    contacts_world: np.ndarray
    approaches_world: np.ndarray
    quality: np.ndarray
    code: np.ndarray


# ------------------------------------------------------------------------------------------------ swept volumes
@numba.njit(cache=True)
def _interval_hit(q0: float, q1: float, q2: float, w0: float, w1: float, w2: float, length: float,
                  shapes: np.ndarray) -> bool:
    """True iff the point at tool coordinates q - t*w lies in any shape for some t in [0, length]."""
    eps = 1e-12
    for k in range(shapes.shape[0]):
        lo = 0.0
        hi = length
        s0 = shapes[k, 0]
        s1 = shapes[k, 1]
        # axial: s(t) = -(q2 - t*w2) must lie in [s0, s1]
        if abs(w2) < eps:
            if -q2 < s0 or -q2 > s1:
                continue
        else:
            ta = (s0 + q2) / w2
            tb = (s1 + q2) / w2
            if ta > tb:
                ta, tb = tb, ta
            lo = max(lo, ta)
            hi = min(hi, tb)
            if lo > hi:
                continue
        if shapes[k, 2] == 0.0:
            # cylinder: |q_xy - t w_xy|^2 <= r^2
            r = shapes[k, 3]
            A = w0 * w0 + w1 * w1
            B = q0 * w0 + q1 * w1
            C = q0 * q0 + q1 * q1 - r * r
            if A < eps:
                if C > 0.0:
                    continue
            else:
                disc = B * B - A * C
                if disc < 0.0:
                    continue
                sq = np.sqrt(disc)
                lo = max(lo, (B - sq) / A)
                hi = min(hi, (B + sq) / A)
        else:
            # box: |q_x - t w_x| <= a and |q_y - t w_y| <= b
            for qq, ww, half in ((q0, w0, shapes[k, 3]), (q1, w1, shapes[k, 4])):
                if abs(ww) < eps:
                    if abs(qq) > half:
                        lo = 1.0
                        hi = 0.0
                else:
                    ta = (qq - half) / ww
                    tb = (qq + half) / ww
                    if ta > tb:
                        ta, tb = tb, ta
                    lo = max(lo, ta)
                    hi = min(hi, tb)
        if lo <= hi:
            return True
    return False


@numba.njit(cache=True)
def _points_in_sweep(points: np.ndarray, w0: float, w1: float, w2: float, length: float,
                     shapes: np.ndarray) -> np.ndarray:
    """(N,) bool ``_interval_hit`` of every (N, 3) tool-frame point."""
    out = np.zeros(points.shape[0], dtype=np.bool_)
    for i in range(points.shape[0]):
        out[i] = _interval_hit(points[i, 0], points[i, 1], points[i, 2], w0, w1, w2, length, shapes)
    return out


@numba.njit(cache=True, inline='always')
def _into_tool(p: np.ndarray, origin: np.ndarray, R: np.ndarray) -> tuple[float, float, float]:
    """World point ``p`` in the tool frame at (origin, R: columns = tool axes)."""
    d0 = p[0] - origin[0]
    d1 = p[1] - origin[1]
    d2 = p[2] - origin[2]
    return (R[0, 0] * d0 + R[1, 0] * d1 + R[2, 0] * d2, R[0, 1] * d0 + R[1, 1] * d1 + R[2, 1] * d2,
            R[0, 2] * d0 + R[1, 2] * d1 + R[2, 2] * d2)


@numba.njit(cache=True)
def _any_block_point_in_sweep(points: np.ndarray, starts: np.ndarray, centres: np.ndarray, origin: np.ndarray,
                              R: np.ndarray, w0: float, w1: float, w2: float, length: float, shapes: np.ndarray,
                              inflated: np.ndarray, exclude: np.ndarray, exclude_r2: float, keep_n: np.ndarray,
                              keep_d: float) -> int:
    """Index (into ``points``) of the first world point (blocked, ``PointBlocks``) in the sweep of ``_interval_hit``
    for the tool at (origin, R: columns = tool axes), -1 if none. Skipped: points inside the exclusion ball and
    points p with keep_n . p < keep_d (a half-space; keep_n = 0, keep_d = -1 keeps all); blocks whose centre misses
    the ``inflated`` sweep."""
    for b in range(centres.shape[0]):
        q0, q1, q2 = _into_tool(centres[b], origin, R)
        if not _interval_hit(q0, q1, q2, w0, w1, w2, length, inflated):
            continue
        for i in range(starts[b], starts[b + 1]):
            e0 = points[i, 0] - exclude[0]
            e1 = points[i, 1] - exclude[1]
            e2 = points[i, 2] - exclude[2]
            if e0 * e0 + e1 * e1 + e2 * e2 <= exclude_r2:
                continue
            if keep_n[0] * points[i, 0] + keep_n[1] * points[i, 1] + keep_n[2] * points[i, 2] < keep_d:
                continue
            q0, q1, q2 = _into_tool(points[i], origin, R)
            if _interval_hit(q0, q1, q2, w0, w1, w2, length, shapes):
                return i
    return -1


@numba.njit(cache=True)
def _approaches_touch(points: np.ndarray, starts: np.ndarray, centres: np.ndarray, contacts: np.ndarray,
                      Rs: np.ndarray, lengths: np.ndarray, shapes: np.ndarray, inflated: np.ndarray,
                      exclude_r2: float) -> np.ndarray:
    """(K,) bool ``_any_block_point_in_sweep`` of the approach of each contact k: the tool at contacts[k] with axes
    Rs[k] moved back along its axis (w = (0, 0, -1)) by lengths[k], points within the exclusion ball skipped."""
    out = np.zeros(contacts.shape[0], dtype=np.bool_)
    keep_n = np.zeros(3)
    for k in range(contacts.shape[0]):
        out[k] = _any_block_point_in_sweep(points, starts, centres, contacts[k], Rs[k], 0.0, 0.0, -1.0,
                                           max(lengths[k], 0.0), shapes, inflated, contacts[k], exclude_r2,
                                           keep_n, -1.0) >= 0
    return out


@numba.njit(cache=True)
def _point_in_sweeps(point: np.ndarray, contacts: np.ndarray, Rs: np.ndarray, dirs: np.ndarray, lengths: np.ndarray,
                     shapes: np.ndarray, exclude_r2: float) -> np.ndarray:
    """(M,) bool: the world ``point`` lies in the sweep of grasp m (tool at contacts[m] with axes Rs[m], moving by
    t * dirs[m] in tool coordinates, t in [0, lengths[m]]) and outside its exclusion ball about the contact."""
    out = np.zeros(contacts.shape[0], dtype=np.bool_)
    for m in range(contacts.shape[0]):
        d0 = point[0] - contacts[m, 0]
        d1 = point[1] - contacts[m, 1]
        d2 = point[2] - contacts[m, 2]
        if d0 * d0 + d1 * d1 + d2 * d2 <= exclude_r2:
            continue
        q0, q1, q2 = _into_tool(point, contacts[m], Rs[m])
        out[m] = _interval_hit(q0, q1, q2, dirs[m, 0], dirs[m, 1], dirs[m, 2], lengths[m], shapes)
    return out


@numba.njit(cache=True)
def _point_hits(d0: float, d1: float, d2: float, is_target: bool, R: np.ndarray, approach_len: float,
                we0: float, we1: float, we2: float, extract_len: float, pr2: float, shapes: np.ndarray,
                obstacle_shapes: np.ndarray) -> bool:
    """One point (offset d from the contact, camera frame) against both sweeps (see ``_sweep_first_hit``): a
    target point against the gripper's ``shapes``, any other against ``obstacle_shapes`` (widened by the clearance)."""
    if d0 * d0 + d1 * d1 + d2 * d2 < pr2:
        return False  # the contact patch
    q0 = R[0, 0] * d0 + R[1, 0] * d1 + R[2, 0] * d2
    q1 = R[0, 1] * d0 + R[1, 1] * d1 + R[2, 1] * d2
    q2 = R[0, 2] * d0 + R[1, 2] * d1 + R[2, 2] * d2
    # approach: the tool sits tau * approach before the contact, i.e. the point is at q + tau * e_z
    if is_target:
        return _interval_hit(q0, q1, q2, 0.0, 0.0, -1.0, approach_len, shapes)  # the target leaves with the cup
    return (_interval_hit(q0, q1, q2, 0.0, 0.0, -1.0, approach_len, obstacle_shapes)
            or _interval_hit(q0, q1, q2, we0, we1, we2, extract_len, obstacle_shapes))


@numba.njit(cache=True)
def _sweep_first_hit(depth: np.ndarray, is_target: np.ndarray, xs: np.ndarray, ys: np.ndarray, stride: int,
                     contact: np.ndarray, R: np.ndarray, approach_len: float, up: np.ndarray, extract_len: float,
                     patch_r: float, shapes: np.ndarray, obstacle_shapes: np.ndarray) -> int:
    """Flat pixel index of the first observed point the gripper hits, -1 if none, for the sweep along -approach
    from ``approach_len`` to the contact and the lift by ``extract_len`` along ``up`` (target points are ignored
    during the lift: the target leaves with the cup).

    Everything is in the camera frame: points are deprojected on the fly from ``depth`` (H x W metres, NaN = no
    return; every ``stride``-th pixel; x = xs[u] * z, y = ys[v] * z), R's columns are the tool axes, ``contact`` the
    tool origin, ``up`` the world's up direction. Points within ``patch_r`` of the contact are skipped. Target
    points are tested against ``shapes``, the others against ``obstacle_shapes`` (``_point_hits``)."""
    we0 = R[0, 0] * up[0] + R[1, 0] * up[1] + R[2, 0] * up[2]  # the lift in tool coordinates
    we1 = R[0, 1] * up[0] + R[1, 1] * up[1] + R[2, 1] * up[2]
    we2 = R[0, 2] * up[0] + R[1, 2] * up[1] + R[2, 2] * up[2]
    pr2 = patch_r * patch_r
    for v in range(0, depth.shape[0], stride):
        for u in range(0, depth.shape[1], stride):
            z = depth[v, u]
            if not (z > 0.0) or not np.isfinite(z):
                continue
            if _point_hits(xs[u] * z - contact[0], ys[v] * z - contact[1], z - contact[2], is_target[v, u], R,
                           approach_len, we0, we1, we2, extract_len, pr2, shapes, obstacle_shapes):
                return v * depth.shape[1] + u
    return -1


@numba.njit(cache=True)
def _points_hit(points: np.ndarray, is_target: np.ndarray, contact: np.ndarray, R: np.ndarray,
                approach_len: float, up: np.ndarray, extract_len: float, patch_r: float, shapes: np.ndarray,
                obstacle_shapes: np.ndarray) -> bool:
    """``_sweep_first_hit`` over a short (K, 3) list of camera-frame points (earlier hits, tried first)."""
    we0 = R[0, 0] * up[0] + R[1, 0] * up[1] + R[2, 0] * up[2]
    we1 = R[0, 1] * up[0] + R[1, 1] * up[1] + R[2, 1] * up[2]
    we2 = R[0, 2] * up[0] + R[1, 2] * up[1] + R[2, 2] * up[2]
    for i in range(points.shape[0]):
        if _point_hits(points[i, 0] - contact[0], points[i, 1] - contact[1], points[i, 2] - contact[2],
                       is_target[i], R, approach_len, we0, we1, we2, extract_len, patch_r * patch_r, shapes,
                       obstacle_shapes):
            return True
    return False


@numba.njit(cache=True)
def _first_free(depth: np.ndarray, is_target: np.ndarray, xs: np.ndarray, ys: np.ndarray, stride: int,
                contacts: np.ndarray, Rs: np.ndarray, standoffs: np.ndarray, up: np.ndarray, extract_len: float,
                patch_r: float, shapes: np.ndarray, obstacle_shapes: np.ndarray) -> int:
    """Index of the first collision-free grasp of (M, 3) contacts / (M, 3, 3) tool axes / (M,) standoffs, checked
    in the given order (every earlier one collides), or -1. Obstacle points that stopped earlier grasps are tried
    first for each next one (neighbouring candidates usually hit the same obstacle)."""
    cache = np.empty((64, 3))
    cache_t = np.zeros(64, dtype=np.bool_)
    n_cache = 0
    w = depth.shape[1]
    for m in range(contacts.shape[0]):
        c = contacts[m]
        R = Rs[m]
        if n_cache > 0 and _points_hit(cache[:n_cache], cache_t[:n_cache], c, R, standoffs[m], up, extract_len,
                                       patch_r, shapes, obstacle_shapes):
            continue
        hit = _sweep_first_hit(depth, is_target, xs, ys, stride, c, R, standoffs[m], up, extract_len, patch_r,
                               shapes, obstacle_shapes)
        if hit < 0:
            return m
        v = hit // w
        u = hit - v * w
        z = depth[v, u]
        slot = n_cache if n_cache < 64 else m % 64
        cache[slot, 0] = xs[u] * z
        cache[slot, 1] = ys[v] * z
        cache[slot, 2] = z
        cache_t[slot] = is_target[v, u]
        if n_cache < 64:
            n_cache += 1
    return -1


# ------------------------------------------------------------------------------------------------ map checks
def _grown_shapes(gripper: GripperModel, grow_m: float, ends: bool = True) -> np.ndarray:
    """``gripper.shapes()`` grown by ``grow_m`` > 0 (every part's radius, half sizes and, with ``ends``, both ends: a
    superset of the gripper's grow_m-neighbourhood; without, widened only, as ``obstacle_clearance_m`` keeps it) or
    shrunk by -``grow_m`` (radii, half sizes, the lip and the back end pulled in: inside the gripper)."""
    shapes = gripper.shapes()
    g = float(grow_m)
    if g > 0.0:
        if ends:
            shapes[:, 0] -= g
            shapes[:, 1] += g
        shapes[:, 3] += g
        shapes[:, 4] += np.where(shapes[:, 2] == 1, g, 0.0)  # b is unused by cylinders
    elif g < 0.0:
        shapes[:, 3] = np.maximum(shapes[:, 3] + g, 0.0)
        shapes[:, 4] = np.where(shapes[:, 2] == 1, np.maximum(shapes[:, 4] + g, 0.0), 0.0)
        shapes[0, 0] -= g
        shapes[-1, 1] += g
        shapes = shapes[shapes[:, 1] > shapes[:, 0]]
    return np.ascontiguousarray(shapes)


def _dilate(mask: np.ndarray, k: int) -> np.ndarray:
    """Boolean dilation by a (2k+1)^3 cube, separable (numpy only)."""
    out = mask
    for axis in range(3):
        grown = out.copy()
        n = out.shape[axis]
        for step in range(1, min(k, n - 1) + 1):
            lo = [slice(None)] * 3
            hi = [slice(None)] * 3
            lo[axis], hi[axis] = slice(0, n - step), slice(step, n)
            grown[tuple(lo)] |= out[tuple(hi)]
            grown[tuple(hi)] |= out[tuple(lo)]
        out = grown
    return out


@numba.njit(cache=True)
def _projector_shadow_runs(depth, fb_px_m, slack, slack_px, shadow):
    """Marks in ``shadow`` (H x W bool, all False on entry) every run of no-return pixels of a row whose right-hand
    return is nearer than its left-hand one by a depth step whose parallax fb (1/z_right - 1/z_left) px, times
    1 + ``slack`` plus ``slack_px``, is at least the run's length (``unexplained_no_return``). One pass per row."""
    h, w = depth.shape
    for v in range(h):
        u = 0
        while u < w:
            z = depth[v, u]
            if z > 0.0 and z < np.inf:  # a return (nan fails both tests)
                u += 1
                continue
            start = u
            while u < w and not (depth[v, u] > 0.0 and depth[v, u] < np.inf):
                u += 1
            if start == 0 or u == w:  # the run touches the image border: no return on one side to judge by
                continue
            z_left, z_right = depth[v, start - 1], depth[v, u]
            if z_right < z_left and u - start <= fb_px_m * (1.0 / z_right - 1.0 / z_left) * (1.0 + slack) + slack_px:
                for k in range(start, u):
                    shadow[v, k] = True


def unexplained_no_return(depth_m: np.ndarray, fx_px: float, baseline_m: float = PRIMESENSE_BASELINE_M,
                          projector_side: int = PRIMESENSE_PROJECTOR_SIDE,
                          edge_px: float = 3.0, shadow_slack: float = 0.25, shadow_slack_px: float = 2.0) -> np.ndarray:
    """(H, W) bool: the pixels without a return that a structured-light sensor's physics does not explain, i.e.
    where a surface nearer than the near limit may be.

    A pixel without a return is explained
    * as a **projector shadow** when, along its image row, the nearest return on the projector's side
      (``projector_side`` = +1: +x, image right) is nearer than the nearest return on the other side, and the gap
      between the two is no wider than the parallax of that depth step, ``fx b (1/z_near - 1/z_far)`` px (times
      ``1 + shadow_slack``, plus ``shadow_slack_px``): the projector, ``baseline_m`` to that side, cannot light the
      background just beside a foreground edge (Khoshelham and Elberink 2012, sec. 2; the band is on the far side);
    * as **edge noise or a grazing-angle rim** when it lies within ``edge_px`` of a return, unless it also lies
      within ``edge_px`` + 1 of an unexplained pixel (the silhouette of the hidden surface reaches the returns).
    A surface too close to return anything leaves a hole whose two row ends are the background on both sides (and
    its own shadow, merged into it): that depth step explains no gap, so the hole stays unexplained. depth_m:
    metres along the optical axis, 0 / nan / inf = no return; fx_px: the depth camera's focal length (px)."""
    import cv2

    depth = np.asarray(depth_m, dtype=np.float32)
    if projector_side < 0:  # mirror, so that the projector's side is +u below
        depth = depth[:, ::-1]
    depth = np.ascontiguousarray(depth)
    with np.errstate(invalid='ignore'):
        missing = ~(np.isfinite(depth) & (depth > 0.0))
    shadow = np.zeros(depth.shape, dtype=np.bool_)
    _projector_shadow_runs(depth, float(fx_px) * float(baseline_m), float(shadow_slack), float(shadow_slack_px),
                           shadow)
    edge = cv2.distanceTransform(missing.astype(np.uint8), cv2.DIST_L2, 5) <= edge_px
    core = missing & ~shadow & ~edge
    # the rim of such a hole is the near surface's silhouette: it counts up to the returns (a tool grazing it
    # touched a standing object's top in realistic rollouts)
    rim = cv2.distanceTransform((~core).astype(np.uint8), cv2.DIST_L2, 5) <= edge_px + 1.0
    unexplained = core | (missing & ~shadow & rim)
    return unexplained[:, ::-1] if projector_side < 0 else unexplained


def no_return_points(depth_m: np.ndarray, intrinsics: CameraIntrinsics, near_m: float, start_m: float,
                     blob_px: float, stride_px: int, step_m: float, workcell: str = 'none',
                     T_world_camera: Optional[np.ndarray] = None, explain: str = 'distance',
                     baseline_m: float = PRIMESENSE_BASELINE_M, projector_side: int = PRIMESENSE_PROJECTOR_SIDE,
                     edge_px: float = 3.0,
                     far_m: float = np.inf, grazing_deg: float = 90.0) -> np.ndarray:
    """(N, 3) camera-frame obstacle points (metres, optical frame) where the depth sensor may be blind: along the
    ray of every ``stride_px``-th pixel without a return that may hide a near surface, at depths ``start_m``,
    ``start_m + step_m``, ... up to ``near_m``. Which pixels: ``explain`` = 'distance', those farther than
    ``blob_px`` from every pixel with a return; 'shadow', those ``unexplained_no_return`` (``baseline_m``,
    ``projector_side``, ``edge_px``) leaves: neither a projector shadow nor edge noise.

    A structured-light sensor returns nothing for a surface nearer than its near limit (the Carmine 1.09: 0.35 m),
    so a standing object whose top comes that close to the wrist camera is a hole in the image, and neither the
    cloud nor the map (no ray carves it) holds it: the tool ran into such flashlight tops in realistic-sensing
    rollouts. Projector shadows and grazing-angle dropouts also return nothing, but as bands along the edge of a
    surface that did return; a surface too close leaves a blob, whose inside is far from any return.

    With a known ``workcell`` (and the camera pose ``T_world_camera``), a blob's ray that meets none of its faces
    does not count: nothing the robot knows of lies that way to return light (past the table's edge, the open room
    beyond the sensor's range), so the hole is explained without a surface in front of the camera. Such holes were
    most of the image from a low view of the tabletop (78-100 % of the blob rays of one realistic rollout), and,
    taken for obstacles, they refused the few candidates that passed the planarity tests near the image centre. A
    ray that would meet a known face should have returned, so something nearer may hide it: it still counts, unless
    the face lies beyond ``far_m`` or the ray meets it more than ``grazing_deg`` off its normal (the sensor loses
    such a surface anyway), or, with ``explain`` = 'shadow', the face lies nearer than ``near_m`` (the known face is
    what the ray met, an obstacle of its own)."""
    import cv2

    depth = np.asarray(depth_m, dtype=np.float32)
    with np.errstate(invalid='ignore'):
        missing = ~(np.isfinite(depth) & (depth > 0.0))
    if not missing.any() or near_m <= start_m:
        return np.zeros((0, 3))
    if explain == 'shadow':
        blind = unexplained_no_return(depth, float(intrinsics.fx), baseline_m, projector_side,
                                      edge_px)[::stride_px, ::stride_px]
    else:  # the distance (px) of each pixel without a return to the nearest one with a return (0 on returns)
        blind = cv2.distanceTransform(missing.astype(np.uint8), cv2.DIST_L2, 5)[::stride_px, ::stride_px] > blob_px
    vs, us = np.nonzero(blind)
    if vs.size == 0:
        return np.zeros((0, 3))
    x = (us * stride_px - intrinsics.cx) / intrinsics.fx
    y = (vs * stride_px - intrinsics.cy) / intrinsics.fy
    if workcell != 'none' and T_world_camera is not None:
        from avplug_nodes.core.workcell import first_hit

        T = np.asarray(T_world_camera, dtype=np.float64)
        rays = np.stack([x, y, np.ones_like(x)], axis=1)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        rays_world = rays @ T[:3, :3].T
        hit_m, normal = first_hit(workcell, T[:3, 3], rays_world)
        # a known face should have returned, unless it lies outside the sensor's range (nearer than near_m: the
        # known face itself is what the ray met, and it is an obstacle of its own) or at a grazing angle to the ray
        # (where the sensor loses it anyway)
        with np.errstate(invalid='ignore'):
            incidence_cos = np.abs(np.einsum('ij,ij->i', rays_world, normal))
            expected = ((hit_m <= far_m) & (incidence_cos >= np.cos(np.radians(grazing_deg)) - 1e-12)
                        & ((hit_m >= near_m) | (explain != 'shadow')))
        x, y = x[expected], y[expected]
    z = np.arange(start_m, near_m + 0.5 * step_m, step_m)
    return np.stack([np.multiply.outer(x, z), np.multiply.outer(y, z),
                     np.broadcast_to(z, (x.size, z.size))], axis=-1).reshape(-1, 3)


@numba.njit(cache=True)
def _cubes_seen_through(lo_world, edge_m, depth, fx, fy, cx, cy, R_wc, t_wc, stride, tol_m, noise_base_m,
                        noise_quad_m_per_m2, noise_z0_m, out, in_view, test_rays):
    """``out[i]``: every ``stride``-th pixel ray that meets the axis-aligned cube of edge ``edge_m`` at
    ``lo_world[i]`` (its low corner, world, metres) returns beyond the cube's far side by ``tol_m`` + 3 sigma(z),
    at least one ray meets it, and the cube projects wholly into the image, in front of the camera
    (``cubes_seen_through``); ``in_view[i]``: the cube projects wholly into the image, in front of the camera
    (``test_rays`` False: only that). Slab test per ray; the ray's parameter is the camera's z (its direction has
    z = 1)."""
    h, w = depth.shape
    for i in range(lo_world.shape[0]):
        out[i] = False
        in_view[i] = False
        umin, umax, vmin, vmax = np.inf, -np.inf, np.inf, -np.inf
        behind = False
        for c in range(8):
            q0 = lo_world[i, 0] + edge_m * (c & 1) - t_wc[0]
            q1 = lo_world[i, 1] + edge_m * ((c >> 1) & 1) - t_wc[1]
            q2 = lo_world[i, 2] + edge_m * ((c >> 2) & 1) - t_wc[2]
            x = R_wc[0, 0] * q0 + R_wc[1, 0] * q1 + R_wc[2, 0] * q2
            y = R_wc[0, 1] * q0 + R_wc[1, 1] * q1 + R_wc[2, 1] * q2
            z = R_wc[0, 2] * q0 + R_wc[1, 2] * q1 + R_wc[2, 2] * q2
            if z <= 1e-6:
                behind = True
                break
            u, v = fx * x / z + cx, fy * y / z + cy
            umin, umax = min(umin, u), max(umax, u)
            vmin, vmax = min(vmin, v), max(vmax, v)
        if behind or umin < 0.0 or vmin < 0.0 or umax > w - 1 or vmax > h - 1:
            continue  # part of the cube lies outside what this frame can see
        in_view[i] = True
        if not test_rays:
            continue
        u0, v0 = int(np.ceil(umin / stride)) * stride, int(np.ceil(vmin / stride)) * stride
        hits = 0
        passed = True
        for v in range(v0, int(vmax) + 1, stride):
            if not passed:
                break
            for u in range(u0, int(umax) + 1, stride):
                dxc, dyc = (u - cx) / fx, (v - cy) / fy
                tmin, tmax = 0.0, np.inf
                for k in range(3):
                    d = R_wc[k, 0] * dxc + R_wc[k, 1] * dyc + R_wc[k, 2]
                    lo = lo_world[i, k] - t_wc[k]
                    hi = lo + edge_m
                    if abs(d) < 1e-12:
                        if lo > 0.0 or hi < 0.0:
                            tmax = -1.0
                            break
                        continue
                    t1, t2 = lo / d, hi / d
                    tmin, tmax = max(tmin, min(t1, t2)), min(tmax, max(t1, t2))
                if tmax <= tmin:
                    continue  # this ray misses the cube
                hits += 1
                z = depth[v, u]
                sigma = noise_base_m + noise_quad_m_per_m2 * (tmax - noise_z0_m) ** 2
                if not (z > tmax + tol_m + 3.0 * sigma and z < np.inf):  # nan and no return fail too
                    passed = False
                    break
        out[i] = passed and hits > 0


def cubes_seen_through(lo_corners_world: np.ndarray, edge_m: float, depth_m: np.ndarray,
                       intrinsics: CameraIntrinsics, T_world_camera: np.ndarray, stride_px: int = 2,
                       tol_m: float = 0.002, noise_base_m: float = 0.0, noise_quad_m_per_m2: float = 0.0,
                       noise_z0_m: float = 0.4, with_in_view: bool = False, rays: bool = True):
    """(N,) bool: which axis-aligned cubes (low corners ``lo_corners_world``, world frame, edge ``edge_m``, metres)
    this depth frame sees through: every ``stride_px``-th pixel ray that meets a cube returns farther than the
    cube's far side along it by ``tol_m`` plus three sigma of the axial noise sigma(z) = base + quad (z - z0)^2
    (z: the ray's camera depth where it leaves the cube), and the cube projects wholly into the image. No return
    (0, NaN, inf) along a ray through the cube fails it: a dropout, a shadow or a surface nearer than the sensor's
    near limit says nothing about the space. ``with_in_view``: also return which cubes project wholly into the
    image, in front of the camera (a pair of (N,) bool arrays; ``rays`` False: that only, the first all False)."""
    lo = np.ascontiguousarray(np.asarray(lo_corners_world, dtype=np.float64).reshape(-1, 3))
    out = np.zeros(len(lo), dtype=np.bool_)
    in_view = np.zeros(len(lo), dtype=np.bool_)
    if len(lo):
        T = np.asarray(T_world_camera, dtype=np.float64)
        _cubes_seen_through(lo, float(edge_m), np.require(depth_m, np.float32, ('C',)), float(intrinsics.fx),
                            float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy),
                            np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]), int(stride_px),
                            float(tol_m), float(noise_base_m), float(noise_quad_m_per_m2), float(noise_z0_m), out,
                            in_view, bool(rays))
    return (out, in_view) if with_in_view else out


def _in_blind_zone(blind_zone: Optional[tuple], points_world: np.ndarray) -> np.ndarray:
    """(N,) bool: which points (world, metres) lie nearer than the blind zone's depth limit along the view's optical
    axis (``blind_zone``: the axis n, n . camera and the limit, metres; None: no blind zone, all False)."""
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    if blind_zone is None:
        return np.zeros(len(pts), dtype=bool)
    n_cam, n_dot_cam, depth_limit_m = blind_zone
    return pts @ n_cam - n_dot_cam < depth_limit_m


def _cells_hold_points(lo_cells_m: np.ndarray, edge_m: float, points_m: np.ndarray) -> np.ndarray:
    """(N,) bool: which axis-aligned cells of edge ``edge_m`` (low corners ``lo_cells_m``, on one grid of that edge;
    metres) hold at least one of ``points_m`` (metres, the same frame)."""
    lo = np.asarray(lo_cells_m, dtype=np.float64).reshape(-1, 3)
    if len(lo) == 0:
        return np.zeros(0, dtype=bool)
    base = lo.min(axis=0)  # keys on the cells' own grid: its origin need not be a multiple of edge_m
    pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    return np.isin(cell_keys(lo - base + 0.5 * edge_m, edge_m), cell_keys(pts - base, edge_m))


def _see_through_cell_edge_m(res_m: float, p: 'SuctionGraspParams') -> float:
    """The edge of the cells a voxel of edge ``res_m`` splits into (``map_see_through_cell_m``; the voxel's own edge
    when that is 0 or not smaller)."""
    n_cell = int(np.ceil(res_m / p.map_see_through_cell_m - 1e-9)) if p.map_see_through_cell_m > 0.0 else 1
    return res_m / max(n_cell, 1)


def _map_obstacle_blocks(occupancy, gripper: GripperModel, contacts_world: np.ndarray, camera_m: np.ndarray,
                         p: 'SuctionGraspParams', target_points_world: np.ndarray,
                         blind_zone: Optional[tuple] = None, cloud_world: Optional[np.ndarray] = None,
                         seen_through=None):
    """(occupied, occupied without the target's voxels, unknown obstacles, resolution, occupied where the current
    frame is blind, the same without the target's voxels, the hidden cells of voxels it sees through in part, the
    same without the target's voxels) of the map, as voxel- or cell-centre ``PointBlocks``, within reach
    of these grasps (``MapSweeps``). An occupied voxel goes to the last two sets instead of the first two when the
    current cloud cannot check it: its centre lies nearer than the depth limit along the optical axis
    (``blind_zone``: the axis n, n . camera and the limit, metres; None: no near limit), or the current cloud
    (``cloud_world``, world, metres; None: every voxel outside the blind zone counts as checked) has no point in
    it. ``seen_through`` (None: off): a function of (low corners, edge) giving which cubes the current frame
    sees through (``cubes_seen_through``); such a voxel counts as checked (``map_see_through``), and one it sees
    through in part becomes the cells of edge <= ``map_see_through_cell_m`` it does not see through."""
    res = float(occupancy.resolution_m)
    corner = np.asarray(occupancy.origin_m, dtype=np.float64)
    states = occupancy.to_states()
    reach = gripper.length_m + gripper.radius_m + res
    lo = np.minimum(camera_m, contacts_world.min(axis=0)) - reach
    hi = np.maximum(camera_m, contacts_world.max(axis=0)) + reach
    hi[2] += p.extraction_m
    k = int(np.ceil(p.map_unknown_reach_m / res)) if p.map_unknown == 'near_occupied' else 0
    i0 = np.clip(np.floor((lo - corner) / res).astype(int) - k, 0, states.shape)
    i1 = np.clip(np.ceil((hi - corner) / res).astype(int) + k, 0, states.shape)
    sub = states[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]]
    sub_corner = corner + i0 * res
    occupied = sub == OCCUPIED
    occupied_lift = occupied.copy()
    tp = np.asarray(target_points_world, dtype=np.float64).reshape(-1, 3)
    if len(tp):
        ti = np.floor((tp - sub_corner) / res).astype(int)
        ti = ti[np.all((ti >= 0) & (ti < np.array(sub.shape)), axis=1)]
        occupied_lift[ti[:, 0], ti[:, 1], ti[:, 2]] = False
    blind = np.zeros_like(occupied)
    lift_trusted = np.zeros_like(occupied)  # blind in the approach only (map_checked_in_view)
    occ_idx = np.argwhere(occupied)  # the occupied voxels, once: every set below is a subset of them
    at = (occ_idx[:, 0], occ_idx[:, 1], occ_idx[:, 2])
    if blind_zone is not None:  # only the occupied voxels are split: their centres, as PointBlocks has them
        near = occ_idx[_in_blind_zone(blind_zone, sub_corner + (occ_idx + 0.5) * res)]
        blind[near[:, 0], near[:, 1], near[:, 2]] = True
    if cloud_world is not None:  # the voxels of the current cloud, indexed as the map indexes them
        seen = np.zeros_like(occupied)
        fi = np.floor((cloud_world - corner) / res).astype(np.int64) - i0
        fi = fi[np.all((fi >= 0) & (fi < np.array(sub.shape)), axis=1)]
        seen[fi[:, 0], fi[:, 1], fi[:, 2]] = True
        if seen_through is not None and p.map_checked_in_view:  # the cloud checks only the part of a cube in view
            si = occ_idx[seen[at]]
            out_of_view = si[~seen_through(sub_corner + si * res, res, with_in_view=True, rays=False)[1]]
            seen[out_of_view[:, 0], out_of_view[:, 1], out_of_view[:, 2]] = False
            # the approach only: the lift rises mostly out of view and keeps the half-voxel trust (MapSweeps)
            oi = (out_of_view[:, 0], out_of_view[:, 1], out_of_view[:, 2])
            lift_trusted[oi] = ~blind[oi]  # (so far ``blind`` holds the blind zone's voxels, blind in both phases)
        blind |= occupied & ~seen
    split = np.zeros_like(occupied)
    cells, cells_lift = np.zeros((0, 3)), np.zeros((0, 3))
    if seen_through is not None and blind.any():  # what this frame sees through, it has checked
        bi = np.argwhere(blind)
        lo_v = sub_corner + bi * res
        clear = seen_through(lo_v, res)
        edge = _see_through_cell_edge_m(res, p)
        n_cell = int(round(res / edge))
        if n_cell > 1 and not clear.all():
            rest = np.flatnonzero(~clear)
            offsets = np.stack(np.meshgrid(*[np.arange(n_cell)] * 3, indexing='ij'), axis=-1).reshape(-1, 3) * edge
            lo_c = lo_v[rest][:, None, :] + offsets[None]
            clear_c, in_view_c = seen_through(lo_c.reshape(-1, 3), edge, with_in_view=True)
            if cloud_world is not None and p.map_checked_in_view:  # a cell in view that holds a point: checked
                clear_c |= in_view_c & _cells_hold_points(lo_c.reshape(-1, 3), edge, cloud_world)
            clear_c = clear_c.reshape(len(rest), -1)
            part = clear_c.any(axis=1) & ~clear_c.all(axis=1)  # seen through in part: its hidden cells stay
            clear[rest[clear_c.all(axis=1)]] = True
            pv = bi[rest[part]]
            split[pv[:, 0], pv[:, 1], pv[:, 2]] = True
            hidden = ~clear_c[part]
            cells = lo_c[part][hidden] + 0.5 * edge
            lift_parent = np.repeat(occupied_lift[pv[:, 0], pv[:, 1], pv[:, 2]]
                                    & ~lift_trusted[pv[:, 0], pv[:, 1], pv[:, 2]], hidden.sum(axis=1))
            cells_lift = cells[lift_parent]
        cv = bi[clear]
        blind[cv[:, 0], cv[:, 1], cv[:, 2]] = False
    blind &= ~split
    if p.map_unknown == 'none':
        unknown = np.zeros_like(occupied)
    elif p.map_unknown == 'all':
        unknown = sub == UNKNOWN
    else:
        unknown = (sub == UNKNOWN) & _dilate(occupied, k)
    # the sets from the sparse voxel indices: one pass over the grid per state, not one per set
    is_blind, is_split, is_lift, is_lift_trusted = blind[at], split[at], occupied_lift[at], lift_trusted[at]
    is_checked = ~is_blind & ~is_split
    is_checked_lift = is_lift & (is_checked | is_lift_trusted)

    def blocks(keep: np.ndarray) -> PointBlocks:
        return PointBlocks.from_voxel_indices(occ_idx[keep], sub_corner, res)

    return (blocks(is_checked), blocks(is_checked_lift),
            PointBlocks.from_voxel_indices(np.argwhere(unknown), sub_corner, res), res,
            blocks(is_blind), blocks(is_blind & is_lift & ~is_lift_trusted),
            PointBlocks.build(cells), PointBlocks.build(cells_lift))


@dataclass
class MapSweeps:
    """Step 5 of the planner: the ranked candidates' approach and lift sweeps against what the robot knows beyond
    the current cloud (world frame, metres), tested in the order of ``MAP_REJECTIONS``.

    * **Workcell** faces (``core.workcell``: the counter, its back wall, the wall cabinet) block when they lie in
      the gripper's sweep, outside the contact patch: the robot knows its fixed surroundings, even the cabinet's
      underside that no camera view below it ever shows. The faces are points ``WORKCELL_SPACING_M`` apart, tested
      against the sweep grown by ``WORKCELL_GROW_M`` (half that grid's diagonal), so none slips between them.
    * **Occupied** voxels block when their centre lies in the sweep of the gripper shrunk by ``voxel_shrink_m``
      (``map_margin_m`` + half a voxel edge: the voxel's surface may lie anywhere in its cube, and the current cloud
      is checked exactly anyway); during the lift, voxels holding observed target points do not count (the target
      leaves with the cup). Where the current cloud does not check a voxel, the voxel's surface may lie anywhere in
      its cube, so there it blocks the approach once its centre lies in the gripper *grown* by half a voxel edge
      less ``map_margin_m`` (``blind_shrink_m``; ``map_exact_where_unseen``), and the lift once it lies in the
      gripper shrunk by ``map_margin_m`` alone (``blind_lift_shrink_m``): every occupied voxel that holds no point
      of the current cloud (mapped from an earlier view only: outside this field of view, hidden, nearer than the
      near limit, or where this frame dropped the returns), and every one in the sensor's **blind zone**
      (``sensor_near_m`` > 0: voxel centres nearer than the near limit plus half a voxel diagonal along the view's
      optical axis). At 3 cm the half-voxel shrink is 20 mm, more than the camera body's 15 mm half height: in
      realistic rollouts the flange rim and the camera body's corners met flashlight, spray-bottle and extinguisher
      surfaces that an earlier view had mapped, 0.28-0.43 m from the camera, where this frame returned nothing.
      Why not the grown gripper in the lift too: it stopped lifts that come out (it rises straight up, a few cm
      beside an occluder's top mapped by an earlier view), and in the 100-rollout runs every collision left was
      one of the approach (MEASUREMENTS.md, issue 12). With ``map_exact_where_unseen`` off, only the blind zone's voxels
      are tested apart, against the gripper shrunk by ``map_margin_m`` alone (the planner before 2026-12-24).
      A voxel that holds no point but that the frame sees through (``map_see_through``: every ray through it
      returns beyond it, ``cubes_seen_through``) counts as checked; one it sees through in part is replaced by its
      hidden cells (edge <= ``map_see_through_cell_m``), tested the same way at the cell's edge
      (``cell_shrink_m``; in the lift ``blind_lift_shrink_m``). Why: voxels an earlier view mapped from depth
      noise or a silhouette's flying pixels stopped grasps that come out (MEASUREMENTS.md, "Voxels the frame sees
      through"). With ``map_checked_in_view`` (off by default) a voxel that holds points of the current cloud
      counts as checked in the approach only when it lies wholly in the image; one reaching out of it is split the
      same way, a cell in view that holds a point counting as checked: the camera body's corners met surfaces
      outside the image in such voxels. The lift keeps trusting them: it rises mostly out of view, beside what
      the views mapped.
    * **Unknown** voxels (``map_unknown``: all of them, those within ``map_unknown_reach_m`` of an occupied voxel,
      i.e. the unseen side of what was seen, such as the back of an occluder, or none) block the same way. During
      the approach, unknown voxels behind the
      camera's image plane do not count: the wrist holding the camera is there.
    * **No return** (``sensor_near_m`` > 0): the points of ``no_return_points`` (rays of large holes in the depth
      image, from the tool's lip out to the sensor's near limit) block like cloud points, outside the contact patch,
      except where the map (when given, and at most ``no_return_map_clear_res_m`` coarse) knows the space free.
    * Voxels within the contact patch radius plus half a voxel diagonal of the contact never count (the patch the
      cup seals on, and the voxels the target's own surface falls in).
    * The approach is swept from where the tool is at the view (camera at the view pose, the lip ``cup_length_m`` +
      ``shaft_length_m`` ahead of it) to the contact, the lift by ``extraction_m`` straight up.
    Only the voxels in a box around the camera, the contacts, the gripper's reach and the lift are looked at.
    Why 'near_occupied' and not 'all' by default: from one view, the space the 0.3 m lift rises through is mostly
    outside the camera's frustum, so with 'all' nearly every grasp of a first view is rejected, also where the lift
    is free (measured in docs/grasp_map_check.md).
    """

    gripper: GripperModel
    contacts_world: np.ndarray
    Rs_world: np.ndarray
    standoffs: np.ndarray
    lift_dirs_tool: np.ndarray
    extraction_m: float
    workcell: PointBlocks
    occupied: PointBlocks
    occupied_lift: PointBlocks
    unknown: PointBlocks
    no_return: PointBlocks
    camera_halfspace: tuple
    patch_radius_m: float
    exclude_radius_m: float
    voxel_shrink_m: float
    occupied_blind: PointBlocks
    occupied_lift_blind: PointBlocks
    occupied_cells: PointBlocks  # the hidden cells of voxels the current frame sees through in part
    occupied_lift_cells: PointBlocks
    cell_shrink_m: float
    blind_zone: Optional[tuple]  # (optical axis, axis . camera, depth limit) or None: no near limit
    blind_shrink_m: float
    blind_lift_shrink_m: float

    @staticmethod
    def build(occupancy, gripper: GripperModel, contacts_world: np.ndarray, Rs_world: np.ndarray,
              standoffs: np.ndarray, p: 'SuctionGraspParams', T_world_camera: np.ndarray,
              target_points_world: np.ndarray, workcell: Optional[PointBlocks],
              no_return_world: Optional[np.ndarray] = None,
              cloud_world: Optional[np.ndarray] = None, seen_through=None) -> 'MapSweeps':
        """The obstacle sets for these candidates (occupancy None: the workcell only; ``no_return_world``: the
        points of ``no_return_points`` in the world, or None; ``cloud_world``: the current cloud in the world,
        whose voxels keep the half-voxel shrink, or None: every voxel outside the blind zone keeps it;
        ``seen_through``: which cubes the current frame sees through, which keep it too, or None)."""
        T_wc = np.asarray(T_world_camera, dtype=np.float64)
        cam, n_cam = T_wc[:3, 3], T_wc[:3, 2]
        R_t = np.transpose(Rs_world, (0, 2, 1))
        empty = PointBlocks(np.zeros((0, 3)), np.zeros(1, np.int64), np.zeros((0, 3)), 0.0)
        occupied = occupied_lift = unknown = occupied_blind = occupied_lift_blind = cells = cells_lift = empty
        res = 0.0 if occupancy is None else float(occupancy.resolution_m)
        blind_zone = ((n_cam, float(n_cam @ cam), float(p.sensor_near_m) + 0.5 * np.sqrt(3.0) * res)
                      if p.sensor_near_m > 0.0 else None)
        if occupancy is not None:
            (occupied, occupied_lift, unknown, res, occupied_blind, occupied_lift_blind, cells,
             cells_lift) = _map_obstacle_blocks(
                occupancy, gripper, contacts_world, cam, p, target_points_world, blind_zone, cloud_world,
                seen_through)
        # at the view the camera (the camera body's front face) is at the view pose, so the lip is cup + shaft ahead
        # of it: the approach the robot really sweeps starts there (the cloud check starts at the camera, harmless
        # for points, which are never behind it; for known faces and voxels it would test where the robot is now)
        approach_m = np.maximum(np.asarray(standoffs, dtype=np.float64) - gripper.lip_ahead_of_camera_m, 0.0)
        no_return = (empty if no_return_world is None or len(no_return_world) == 0
                     else PointBlocks.build(np.asarray(no_return_world, dtype=np.float64)))
        return MapSweeps(gripper, contacts_world, Rs_world, np.ascontiguousarray(approach_m),
                         np.ascontiguousarray(R_t @ WORLD_UP), float(p.extraction_m),
                         workcell if workcell is not None else empty, occupied, occupied_lift, unknown, no_return,
                         (n_cam, float(n_cam @ cam)), float(p.contact_patch_radius_m),
                         float(p.contact_patch_radius_m) + 0.5 * np.sqrt(3.0) * res,
                         float(p.map_margin_m) + 0.5 * res, occupied_blind, occupied_lift_blind, cells,
                         cells_lift, float(p.map_margin_m) - 0.5 * _see_through_cell_edge_m(res, p), blind_zone,
                         float(p.map_margin_m) - (0.5 * res if p.map_exact_where_unseen else 0.0),
                         float(p.map_margin_m))

    def _pose(self, j: int) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.Rs_world[j], self.contacts_world[j]
        return T

    def _grow_and_patch(self, reason: str, blind: bool | str = False) -> tuple[float, float]:
        """(grow_m, patch radius) of the sweep tested for ``reason``: workcell samples against the sweep grown by
        ``WORKCELL_GROW_M``, no-return points against the gripper itself (both surface points, outside the contact
        patch), voxel centres against the gripper shrunk by ``voxel_shrink_m`` (``blind``, occupied voxels the
        current cloud does not check: ``blind_shrink_m``, in the lift ``blind_lift_shrink_m``; ``blind`` = 'cell',
        the hidden cells of voxels the frame sees through in part: ``cell_shrink_m``, in the lift
        ``blind_lift_shrink_m``) outside ``exclude_radius_m``."""
        if reason.endswith('workcell'):
            return WORKCELL_GROW_M, self.patch_radius_m
        if reason.endswith('no_return'):
            return 0.0, self.patch_radius_m
        if blind == 'cell' and reason.endswith('occupied'):
            return -(self.blind_lift_shrink_m if reason.startswith('lift') else self.cell_shrink_m), \
                self.exclude_radius_m
        if blind and reason.endswith('occupied'):
            return -(self.blind_lift_shrink_m if reason.startswith('lift') else self.blind_shrink_m), \
                self.exclude_radius_m
        return -self.voxel_shrink_m, self.exclude_radius_m

    def first_block(self, j: int) -> Optional[tuple[str, np.ndarray, str, bool | str]]:
        """(reason, blocking voxel centre, 'approach' | 'lift', whether it was tested as unseen by the current frame
        with ``blind_shrink_m``: True, or as a hidden cell: 'cell') for candidate j, or None when its sweeps are
        free; the reasons are ``MAP_REJECTIONS``, tested in that order."""
        T = self._pose(j)
        c = self.contacts_world[j]
        down, up = (0.0, 0.0, -1.0), self.lift_dirs_tool[j]
        checks = (('approach_blocked_workcell', self.workcell, down, self.standoffs[j], None, 'approach', False),
                  ('approach_blocked_occupied', self.occupied, down, self.standoffs[j], None, 'approach', False),
                  ('approach_blocked_occupied', self.occupied_blind, down, self.standoffs[j], None, 'approach',
                   True),
                  ('approach_blocked_occupied', self.occupied_cells, down, self.standoffs[j], None, 'approach',
                   'cell'),
                  ('approach_blocked_unknown', self.unknown, down, self.standoffs[j], self.camera_halfspace,
                   'approach', False),
                  ('approach_blocked_no_return', self.no_return, down, self.standoffs[j], None, 'approach', False),
                  ('lift_blocked_workcell', self.workcell, up, self.extraction_m, None, 'lift', False),
                  ('lift_blocked_occupied', self.occupied_lift, up, self.extraction_m, None, 'lift', False),
                  ('lift_blocked_occupied', self.occupied_lift_blind, up, self.extraction_m, None, 'lift', True),
                  ('lift_blocked_occupied', self.occupied_lift_cells, up, self.extraction_m, None, 'lift', 'cell'),
                  ('lift_blocked_unknown', self.unknown, up, self.extraction_m, None, 'lift', False),
                  ('lift_blocked_no_return', self.no_return, up, self.extraction_m, None, 'lift', False))
        for reason, blocks, direction, length, keep, phase, blind in checks:
            if len(blocks.points) == 0 or length <= 0.0:
                continue
            grow, patch = self._grow_and_patch(reason, blind)
            hit = self.gripper.sweep_first_touch(blocks, T, direction, float(length), c, patch, grow, keep)
            if hit >= 0:
                return reason, blocks.points[hit].copy(), phase, blind
        return None

    def point_blocks(self, candidates: np.ndarray, point: np.ndarray, reason: str, blind: bool | str = False
                     ) -> np.ndarray:
        """(K,) bool: the obstacle ``point`` that blocked a better grasp for ``reason`` (``blind``: as a voxel unseen
        by the current frame, ``first_block``) lies in these candidates' sweep of the same phase, tested the same
        way."""
        idx = np.asarray(candidates, dtype=np.int64)
        if idx.size == 0:
            return np.zeros(0, dtype=bool)
        phase = reason.split('_', 1)[0]
        grow, patch = self._grow_and_patch(reason, blind)
        shapes = _grown_shapes(self.gripper, grow)
        if phase == 'approach':
            dirs = np.tile(np.array([0.0, 0.0, -1.0]), (idx.size, 1))
            lengths = self.standoffs[idx]
        else:
            dirs = self.lift_dirs_tool[idx]
            lengths = np.full(idx.size, self.extraction_m)
        return _point_in_sweeps(np.ascontiguousarray(point, dtype=np.float64),
                                np.ascontiguousarray(self.contacts_world[idx]),
                                np.ascontiguousarray(self.Rs_world[idx]), np.ascontiguousarray(dirs),
                                np.ascontiguousarray(lengths, dtype=np.float64), shapes, patch ** 2)


# ------------------------------------------------------------------------------------------------ planner
def _smoothed_depth(depth: np.ndarray, valid: np.ndarray, half_width_px: int,
                    with_counts: bool = False):
    """float32 depth averaged over the valid pixels of each (2 h + 1)^2 box (normalized convolution: no mixing
    with background or holes); invalid pixels keep their value. Why: a structured-light sensor's per-pixel axial
    noise (about 1.2-1.5 mm at 0.4-0.7 m) is as large as the 1 mm ring residual of q = 0.75, so unsmoothed, the
    planner reads sensor noise as curvature; a box of (2 h + 1)^2 pixels cuts white noise by 2 h + 1.
    ``with_counts``: also the float32 number of valid pixels each smoothed depth averages (1 where not smoothed), so
    the ring's noise discount can use the noise left after the mean (sigma^2 / count), not the raw sensor's."""
    import cv2

    k = 2 * int(half_width_px) + 1
    w = valid.astype(np.float32)
    num = cv2.boxFilter(np.where(valid, depth, 0.0).astype(np.float32), -1, (k, k), normalize=False,
                        borderType=cv2.BORDER_CONSTANT)
    den = cv2.boxFilter(w, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
    smoothed = valid & (den > 0)
    with np.errstate(invalid='ignore', divide='ignore'):
        out = np.where(smoothed, num / den, depth).astype(np.float32)
    if not with_counts:
        return out
    return out, np.where(smoothed, np.rint(den), 1.0).astype(np.float32)


def _angle_deg(cos_values: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(cos_values, -1.0, 1.0)))


class SuctionGraspPlanner:
    """Samples, scores and collision-checks suction grasps on the target (see the module docstring)."""

    def __init__(self, params: SuctionGraspParams = SuctionGraspParams()):
        self.params = params
        self._shapes = params.gripper_shapes()
        self._gripper = params.gripper
        self._obstacle_shapes = _grown_shapes(self._gripper, params.obstacle_clearance_m, ends=False)
        self._workcell = None
        if params.workcell != 'none':
            from avplug_nodes.core.workcell import workcell_surface_points

            self._workcell = PointBlocks.build(workcell_surface_points(params.workcell, WORKCELL_SPACING_M),
                                               block_m=0.04)

    # -- public API ---------------------------------------------------------------------------------------------
    def plan(self, depth_m: np.ndarray, mask: np.ndarray, intrinsics: CameraIntrinsics, T_world_camera: np.ndarray,
             rng: Optional[np.random.Generator] = None, occupancy=None) -> GraspPlanResult:
        """Best grasp on the target in one frame -> GraspPlanResult (status 'ok' | 'not_visible' | 'no_grasp').

        depth_m: H x W metres (optical-frame z), NaN = no return; mask: H x W bool target mask; T_world_camera: 4x4
        pose of the optical frame; rng: candidate sampling (None -> ``default_rng(0)``, deterministic); occupancy:
        the 3-state map (an ``occupancy_map`` map, world frame) for step 5, None = the cloud only.
        Raises ValueError when the image sizes disagree with the intrinsics.
        """
        return self.plan_with_candidates(depth_m, mask, intrinsics, T_world_camera, rng, occupancy)[0]

    def is_graspable(self, frame: RGBDFrame, mask: Optional[np.ndarray] = None) -> bool:
        """True iff ``plan(...)`` on the frame is 'ok'; ``mask`` defaults to the frame's ground-truth target mask."""
        m = frame.target_mask_gt if mask is None else mask
        if m is None:
            raise ValueError('is_graspable needs a mask: the frame has no target_mask_gt and none was given')
        return self.plan(frame.depth_m, m, frame.intrinsics, frame.T_world_camera).status == 'ok'

    def plan_with_candidates(self, depth_m: np.ndarray, mask: np.ndarray, intrinsics: CameraIntrinsics,
                             T_world_camera: np.ndarray, rng: Optional[np.random.Generator] = None,
                             occupancy=None) -> tuple[GraspPlanResult, GraspCandidates]:
        """``plan`` plus every candidate with its quality and verdict (for markers)."""
        p = self.params
        depth = np.asarray(depth_m, dtype=np.float32)
        m = np.asarray(mask).astype(bool, copy=False)
        shape = (intrinsics.height, intrinsics.width)
        if depth.shape != shape or m.shape != shape:
            raise ValueError(f'depth {depth.shape} and mask {m.shape} must both be {shape} (the intrinsics)')
        T = np.asarray(T_world_camera, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f'T_world_camera must be a finite 4x4 matrix, got shape {T.shape}')
        rng = np.random.default_rng(0) if rng is None else rng
        empty = GraspCandidates(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int8))

        with np.errstate(invalid='ignore'):
            valid_full = m & np.isfinite(depth) & (depth > 0)
        rows = np.flatnonzero(valid_full.any(axis=1))
        if rows.size == 0:
            return GraspPlanResult('not_visible', None, {}, 0, p.quality_threshold), empty
        cols = np.flatnonzero(valid_full[rows[0]:rows[-1] + 1].any(axis=0))
        v0, v1, u0, u1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1

        # everything below works on the mask's bounding box (ring and normal neighbours never leave the mask)
        V = valid_full[v0:v1, u0:u1]
        D = depth[v0:v1, u0:u1]
        averaged = None  # valid pixels behind each smoothed depth: its noise is sigma^2 / averaged
        if p.depth_smoothing_px > 0:
            D, averaged = _smoothed_depth(D, V, p.depth_smoothing_px, with_counts=True)
        h, w = V.shape
        fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
        xs = ((np.arange(u0, u1, dtype=np.float32) - np.float32(cx)) / np.float32(fx))
        ys = ((np.arange(v0, v1, dtype=np.float32) - np.float32(cy)) / np.float32(fy))
        P = np.empty((h, w, 3), dtype=np.float32)
        P[..., 0] = xs[None, :] * D
        P[..., 1] = ys[:, None] * D
        P[..., 2] = D

        pool = np.flatnonzero(V)
        n = min(p.num_candidates, pool.size)
        pick = np.sort(rng.choice(pool.size, size=n, replace=False)) if n < pool.size else np.arange(pool.size)
        flat = pool[pick]
        cv_, cu_ = np.divmod(flat, w)
        contact_cam = P[cv_, cu_].astype(np.float64)
        code = np.full(n, -1, dtype=np.int8)
        quality = np.full(n, np.nan)
        approach_cam = np.full((n, 3), np.nan)

        # --- 2. pixel normals -------------------------------------------------------------------------------
        z = contact_cam[:, 2]
        k = np.clip(np.rint(fx * p.normal_radius_m / z), 1, 50).astype(np.int64)

        def gather(dv: np.ndarray, du: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            vv, uu = cv_ + dv, cu_ + du
            inside = (vv >= 0) & (vv < h) & (uu >= 0) & (uu < w)
            vv, uu = np.clip(vv, 0, h - 1), np.clip(uu, 0, w - 1)
            return P[vv, uu].astype(np.float64), inside & V[vv, uu]

        pr, ok_r = gather(0, k)
        pl, ok_l = gather(0, -k)
        pd, ok_d = gather(k, 0)
        pu, ok_u = gather(-k, 0)
        normal = np.cross(pr - pl, pd - pu)  # x right, y down: points away from the camera for a facing surface
        nn = np.linalg.norm(normal, axis=1)
        has_normal = ok_r & ok_l & ok_d & ok_u & (nn > 1e-12)
        normal = normal / np.where(nn > 0, nn, 1.0)[:, None]
        normal *= np.where(normal[:, 2] < 0, -1.0, 1.0)[:, None]
        normal_angle = _angle_deg(normal[:, 2])
        code[~has_normal] = CANDIDATE_CODES.index('no_normal')
        normal_limit_deg = p.max_normal_angle_deg  # per candidate (an array) once the noise widens it
        noisy = p.has_noise_model
        if noisy and p.normal_noise_allowance_sigmas > 0.0:
            # each difference's z carries sqrt(2) sigma_z over a baseline of 2 k pixels at depth z: its slope, and
            # so the normal's tilt per image axis, errs by ~sqrt(2) sigma_z / baseline (~13 deg for 1.3 mm over
            # 8 mm), as much as psi itself, so a psi test on it turns away surfaces that face the camera; the ring
            # fit (32 points over the cup's 15 mm) decides the approach angle
            sigma = axial_noise_sigma_m(z, p.depth_noise_base_m, p.depth_noise_quad_m_per_m2, p.depth_noise_z0_m)
            baseline_m = 2.0 * k * z / fx
            tilt_sigma_deg = np.degrees(np.arctan(np.sqrt(2.0) * sigma / baseline_m))
            normal_limit_deg = np.minimum(normal_limit_deg + p.normal_noise_allowance_sigmas * tilt_sigma_deg,
                                          max(NORMAL_PREFILTER_CAP_DEG, p.max_normal_angle_deg))
        code[has_normal & (normal_angle > normal_limit_deg)] = CANDIDATE_CODES.index('normal_angle')

        # --- 3. ring planarity ------------------------------------------------------------------------------
        live = np.flatnonzero(code < 0)
        if live.size:
            nl = normal[live]
            ref = np.zeros_like(nl)
            ref[:, 0] = 1.0  # camera x: never parallel to a normal within psi (or the noise cap) of +z
            e1 = ref - (ref * nl).sum(axis=1, keepdims=True) * nl
            e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
            e2 = np.cross(nl, e1)
            theta = np.linspace(0.0, 2.0 * np.pi, p.ring_points, endpoint=False)
            r = p.cup_diameter_m / 2.0
            ring = (contact_cam[live, None, :] + r * (np.cos(theta)[None, :, None] * e1[:, None, :]
                                                       + np.sin(theta)[None, :, None] * e2[:, None, :]))
            with np.errstate(divide='ignore', invalid='ignore'):
                ru = np.rint(fx * ring[..., 0] / ring[..., 2] + cx).astype(np.int64) - u0
                rv = np.rint(fy * ring[..., 1] / ring[..., 2] + cy).astype(np.int64) - v0
            inside = (ring[..., 2] > 0) & (ru >= 0) & (ru < w) & (rv >= 0) & (rv < h)
            ru, rv = np.clip(ru, 0, w - 1), np.clip(rv, 0, h - 1)
            on_target = (inside & V[rv, ru]).all(axis=1)
            code[live[~on_target]] = CANDIDATE_CODES.index('ring_off_target')
            live, rv, ru = live[on_target], rv[on_target], ru[on_target]
        if live.size:
            S = P[rv, ru].astype(np.float64)  # (L, R, 3) surface under the ring
            centred = S - S.mean(axis=1, keepdims=True)
            cov = np.einsum('lri,lrj->lij', centred, centred) / p.ring_points
            evals, evecs = np.linalg.eigh(cov)  # ascending: column 0 is the plane normal
            axis = evecs[:, :, 0]
            axis *= np.where(axis[:, 2] < 0, -1.0, 1.0)[:, None]
            residual_var = np.maximum(evals[:, 0], 0.0)
            if noisy:
                # a least-squares plane through R noisy points keeps (R - 3) / R of the noise variance sigma^2 in
                # its mean squared residual: what is left beyond that is the surface's own deviation
                sigma = axial_noise_sigma_m(S[:, :, 2].mean(axis=1), p.depth_noise_base_m,
                                            p.depth_noise_quad_m_per_m2, p.depth_noise_z0_m)
                noise_var = sigma ** 2
                if averaged is not None:
                    # a smoothed depth is the mean of that many noisy pixels: its white noise is sigma^2 / n, and
                    # discounting the raw sigma^2 (1.5 mm^2 at 0.5 m, more than q = 0.75's whole 1 mm^2) would
                    # read rings up to ~1.5 mm off planar as flat. Neighbouring ring points share pixels, so a
                    # little of that noise is correlated and the plane absorbs it: what this over-discounts is
                    # at most sigma^2 / n (~0.06 mm^2 for a 5 x 5 box at 0.5 m)
                    noise_var = noise_var * (1.0 / averaged[rv, ru]).mean(axis=1)
                residual_var = np.maximum(residual_var - (p.ring_points - 3) / p.ring_points * noise_var, 0.0)
            rms = np.sqrt(residual_var)
            approach_cam[live] = axis
            quality[live] = np.clip(1.0 - rms / p.planarity_scale_m, 0.0, 1.0)
            bad_axis = _angle_deg(axis[:, 2]) > p.max_normal_angle_deg
            code[live[bad_axis]] = CANDIDATE_CODES.index('approach_angle')
            low = ~bad_axis & (quality[live] < p.quality_threshold)
            code[live[low]] = CANDIDATE_CODES.index('low_quality')

        # --- 4. collision, best first -----------------------------------------------------------------------
        R_wc, t_wc = T[:3, :3], T[:3, 3]
        contacts_world = contact_cam @ R_wc.T + t_wc
        approaches_world = approach_cam @ R_wc.T
        feasible = np.flatnonzero(code < 0)
        # rank: quality (to 1e-3, float noise on flat faces is not a preference), then the distance to the centroid
        # of the visible target (Dex-Net 3.0's planarity-centroid rule: central grasps resist more wrench)
        centroid = P[V].astype(np.float64).mean(axis=0)
        centre_dist = np.linalg.norm(contact_cam - centroid, axis=1)
        rank_q = np.round(np.where(np.isfinite(quality), quality, -1.0), 3)
        sight_bin = np.zeros(n)
        if p.rank_sight_bin_deg > 0.0:
            # the approach against the ray camera -> contact (camera frame: the camera at the origin)
            with np.errstate(invalid='ignore', divide='ignore'):
                sight = contact_cam / np.linalg.norm(contact_cam, axis=1, keepdims=True)
                sight_bin = np.nan_to_num(np.floor(_angle_deg((approach_cam * sight).sum(axis=1))
                                                   / p.rank_sight_bin_deg), nan=np.inf)
        order = feasible[np.lexsort((centre_dist[feasible], sight_bin[feasible], -rank_q[feasible]))]
        collision_free = np.zeros(n, dtype=bool)
        checked = np.zeros(n, dtype=bool)
        # writable C float32: a read-only depth (decoded in place from a ROS message) is another numba signature,
        # compiled again by every process that meets it first
        scene = {'depth': np.require(depth, np.float32, ('C', 'W')), 'is_target': np.ascontiguousarray(valid_full),
                 'intrinsics': intrinsics, 'up': np.ascontiguousarray(R_wc.T @ WORLD_UP)}
        use_map = occupancy is not None and p.check_map
        sweeps = None
        # the ranked candidates' tool frames, once: every cloud re-scan after a map rejection and the map checks
        # use slices of them
        frames = self._tool_frames(contact_cam[order], approach_cam[order]) if order.size else None
        no_return_world = None
        if p.check_collisions and order.size and p.sensor_near_m > 0.0:
            no_return_world = no_return_points(
                depth, intrinsics, near_m=p.sensor_near_m, start_m=self._gripper.lip_ahead_of_camera_m,
                blob_px=p.no_return_blob_px, stride_px=int(p.collision_stride_px), step_m=p.no_return_step_m,
                workcell=p.workcell if p.no_return_needs_workcell else 'none', T_world_camera=T,
                explain=p.no_return_explain, baseline_m=p.sensor_baseline_m, projector_side=p.sensor_projector_side,
                edge_px=p.no_return_edge_px, far_m=p.sensor_far_m if p.sensor_far_m > 0.0 else np.inf,
                grazing_deg=p.sensor_grazing_deg) @ R_wc.T + t_wc
            # space a ray (of this view or an earlier one) crossed is known free, where the map is fine enough to say
            if use_map and len(no_return_world) and occupancy.resolution_m <= p.no_return_map_clear_res_m + 1e-12:
                no_return_world = no_return_world[occupancy.states(no_return_world) != FREE]
        if p.check_collisions and order.size and (use_map or p.workcell != 'none' or no_return_world is not None):
            cloud_world = (self._cloud_world(depth, intrinsics, T, int(p.collision_stride_px))
                           if use_map and p.map_exact_where_unseen else None)
            seen_through = None
            if cloud_world is not None and p.map_see_through:
                def seen_through(lo_corners: np.ndarray, edge_m: float, with_in_view: bool = False,
                                 rays: bool = True):
                    return cubes_seen_through(lo_corners, edge_m, depth, intrinsics, T, int(p.collision_stride_px),
                                              p.map_see_through_tol_m, p.depth_noise_base_m,
                                              p.depth_noise_quad_m_per_m2, p.depth_noise_z0_m, with_in_view, rays)
            sweeps = self._map_sweeps(occupancy if use_map else None, T, contact_cam[order], approach_cam[order],
                                      P[V].astype(np.float64) @ R_wc.T + t_wc, frames, no_return_world,
                                      cloud_world, seen_through)
        chosen = -1
        remaining = np.arange(order.size)  # positions in ``order`` still to check, best first
        while remaining.size:
            k = self._first_free(contact_cam[order[remaining]], approach_cam[order[remaining]], scene,
                                 (np.ascontiguousarray(frames[0][remaining]),
                                  np.ascontiguousarray(frames[1][remaining])))
            n_checked = remaining.size if k < 0 else k + 1
            checked[order[remaining[:n_checked]]] = True
            code[order[remaining[:n_checked]]] = CANDIDATE_CODES.index('collision')
            if k < 0:
                break
            j = int(remaining[k])
            blocked = None if sweeps is None else sweeps.first_block(j)
            if blocked is None:
                chosen = int(order[j])
                collision_free[chosen] = True
                code[chosen] = -1
                break
            reason, point, _phase, blind = blocked
            code[order[j]] = CANDIDATE_CODES.index(reason)
            rest = remaining[k + 1:]
            # the obstacle that stopped this grasp stops every later one whose sweep it lies in: no need to look again
            same = sweeps.point_blocks(rest, point, reason, blind)
            code[order[rest[same]]] = CANDIDATE_CODES.index(reason)
            checked[order[rest[same]]] = True
            remaining = rest[~same]
        code[code < 0] = CANDIDATE_CODES.index('outranked')
        if chosen >= 0:
            code[chosen] = CANDIDATE_CODES.index('chosen')

        rejections = {}
        for reason in REJECTION_REASONS:
            count = int(np.count_nonzero(code == CANDIDATE_CODES.index(reason)))
            if count:
                rejections[reason] = count

        # best: the chosen grasp, else the highest-quality candidate with an approach axis (for reports)
        best = None
        best_idx = chosen
        if best_idx < 0:
            scored = np.flatnonzero(np.isfinite(quality))
            if scored.size:
                best_idx = int(scored[np.lexsort((centre_dist[scored], sight_bin[scored], -rank_q[scored]))[0]])
                if not checked[best_idx]:
                    collision_free[best_idx] = self._collision_free(contact_cam[best_idx], approach_cam[best_idx],
                                                                    scene)
        if best_idx >= 0:
            best = SuctionGrasp(contact_world=contacts_world[best_idx].copy(),
                                approach_world=approaches_world[best_idx].copy(),
                                quality=float(quality[best_idx]), collision_free=bool(collision_free[best_idx]),
                                normal_angle_deg=float(normal_angle[best_idx]))
        status = 'ok' if chosen >= 0 else 'no_grasp'
        result = GraspPlanResult(status, best, rejections, int(n), p.quality_threshold)
        return result, GraspCandidates(contacts_world, approaches_world, quality, code)

    # -- collision helpers --------------------------------------------------------------------------------------
    def _rays(self, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Per-column x / z and per-row y / z of the pixel rays (float64), cached per intrinsics."""
        if getattr(self, '_rays_key', None) != intrinsics:
            self._rays_key = intrinsics
            self._rays_xy = ((np.arange(intrinsics.width, dtype=np.float64) - intrinsics.cx) / intrinsics.fx,
                             (np.arange(intrinsics.height, dtype=np.float64) - intrinsics.cy) / intrinsics.fy)
        return self._rays_xy

    def _cloud_world(self, depth_m: np.ndarray, intrinsics: CameraIntrinsics, T_world_camera: np.ndarray,
                     stride_px: int) -> np.ndarray:
        """(N, 3) world points (metres) of every ``stride_px``-th pixel with a return: the samples the cloud check
        tests, whose map voxels it covers (``map_exact_where_unseen``)."""
        xs, ys = self._rays(intrinsics)
        depth = np.asarray(depth_m)[::stride_px, ::stride_px]
        with np.errstate(invalid='ignore'):
            vs, us = np.nonzero(np.isfinite(depth) & (depth > 0))
        z = depth[vs, us].astype(np.float64)
        cam = np.stack([xs[us * stride_px] * z, ys[vs * stride_px] * z, z], axis=1)
        T = np.asarray(T_world_camera, dtype=np.float64)
        return cam @ T[:3, :3].T + T[:3, 3]

    def _tool_frames(self, contacts_cam: np.ndarray, approaches_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3, 3) tool axes (columns x, y, z; z = approach, x = the camera's x made perpendicular) and (M,)
        approach standoffs: the tool tip starts at the camera (its depth of the contact along the approach) unless
        ``approach_standoff_m`` is set."""
        Rs = tool_axes(approaches_cam, np.array([1.0, 0.0, 0.0]))
        zt = Rs[:, :, 2]
        if self.params.approach_standoff_m is None:
            standoffs = np.maximum((contacts_cam * zt).sum(axis=1), 0.0)
        else:
            standoffs = np.full(len(zt), float(self.params.approach_standoff_m))
        return Rs, np.ascontiguousarray(standoffs)

    def _map_sweeps(self, occupancy, T_world_camera: np.ndarray, contacts_cam: np.ndarray,
                    approaches_cam: np.ndarray, target_points_world: np.ndarray,
                    frames: Optional[tuple[np.ndarray, np.ndarray]] = None,
                    no_return_world: Optional[np.ndarray] = None,
                    cloud_world: Optional[np.ndarray] = None, seen_through=None) -> 'MapSweeps':
        """The step-5 checks of these (ranked) candidates against ``occupancy`` (see ``MapSweeps``); ``frames``:
        their ``_tool_frames`` when already computed."""
        p = self.params
        Rs, standoffs = self._tool_frames(contacts_cam, approaches_cam) if frames is None else frames
        R_wc, t_wc = T_world_camera[:3, :3], T_world_camera[:3, 3]
        Rs_world = np.ascontiguousarray(np.einsum('ij,mjk->mik', R_wc, Rs))
        contacts_world = np.ascontiguousarray(contacts_cam @ R_wc.T + t_wc)
        return MapSweeps.build(occupancy, self._gripper, contacts_world, Rs_world, standoffs, p, T_world_camera,
                               target_points_world, self._workcell, no_return_world, cloud_world,
                               seen_through)

    def _first_free(self, contacts_cam: np.ndarray, approaches_cam: np.ndarray, scene: dict,
                    frames: Optional[tuple[np.ndarray, np.ndarray]] = None) -> int:
        """Position of the first collision-free grasp in the given order (all before it collide), or -1.
        ``frames``: their ``_tool_frames`` when already computed."""
        p = self.params
        if not p.check_collisions:
            return 0
        Rs, standoffs = self._tool_frames(contacts_cam, approaches_cam) if frames is None else frames
        xs, ys = self._rays(scene['intrinsics'])
        return int(_first_free(scene['depth'], scene['is_target'], xs, ys, int(p.collision_stride_px),
                               np.ascontiguousarray(contacts_cam, dtype=np.float64), Rs, standoffs, scene['up'],
                               float(p.extraction_m), float(p.contact_patch_radius_m), self._shapes,
                               self._obstacle_shapes))

    def _collision_free(self, contact_cam: np.ndarray, approach_cam: np.ndarray, scene: dict) -> bool:
        """Swept-gripper check of one grasp (camera frame) against the observed depth image (see the docstring)."""
        return self._first_free(contact_cam[None, :], approach_cam[None, :], scene) == 0


def grasp_pose_matrix(grasp: SuctionGrasp, T_world_camera: Optional[np.ndarray] = None) -> np.ndarray:
    """4x4 world pose of a grasp: translation = contact, z axis = approach; x axis = the camera's x made
    perpendicular to the approach when ``T_world_camera`` is given (else world x, or world y if parallel)."""
    zt = np.asarray(grasp.approach_world, dtype=np.float64)
    zt = zt / np.linalg.norm(zt)
    if T_world_camera is not None:
        ref = np.asarray(T_world_camera, dtype=np.float64)[:3, 0]
    else:
        ref = np.array([1.0, 0.0, 0.0]) if abs(zt[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    xt = ref - float(ref @ zt) * zt
    if np.linalg.norm(xt) < 1e-9:
        ref = np.array([0.0, 1.0, 0.0])
        xt = ref - float(ref @ zt) * zt
    xt /= np.linalg.norm(xt)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = xt, np.cross(zt, xt), zt, grasp.contact_world
    return T
