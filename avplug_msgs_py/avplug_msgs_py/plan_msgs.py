"""How view plans travel in standard types (the ``view_planner`` node's interface).

Service ``names.PLAN_VIEW_SERVICE`` — ``nav_msgs/srv/GetPlan``:
  * ``request.start``: PoseStamped, frame ``world``, the current camera optical-frame pose T_world_camera (the view
    v_{t-1} of the objective; after a ``PLANNER_RESET_SERVICE`` call it is the episode's initial view).
  * ``request.goal.header.stamp``: the stamp of the frame whose map and target points the plan must include. The node
    waits (bounded by its ``wait_timeout_s`` parameter) until a map and target points with stamps >= it have arrived;
    a zero stamp means "whatever arrived" (still waits for a first map). ``goal.pose`` is unused.
  * ``request.tolerance``: the map resolution (m) the plan must be made on, 0 = any: after the executive switched the
    mapper's resolution (the seed's 1 cm / 3 cm rule) the planner waits for a map of that resolution.
  * ``response.plan``: nav_msgs/Path, ``header.frame_id = 'world'``, ``header.stamp`` = the stamp planned on;
    ``poses`` = ranked views, best first, each the camera optical pose T_world_camera of ``View.pose()`` (no roll,
    optical axis through the look-at point c on z = 0, so ``View.from_pose`` recovers (p, c)). GridSearch returns
    one view. An EMPTY path means no view: the planner found no view with positive gain (AVPLUG 'zero_gain', reset the
    map and plan again — recovery mode), no view is left (GridSearch 'exhausted'), or the inputs did not arrive in
    time; ``PLANNER_STATUS_TOPIC`` says which.
Service ``names.PLANNER_RESET_SERVICE`` — ``std_srvs/srv/Trigger``: new episode.

Topics (all frame ``world``, stamp = the stamp planned on):
  * ``CHOSEN_VIEW_TOPIC`` PoseStamped — the best view's camera pose;
  * ``CANDIDATE_VIEWS_TOPIC`` PoseArray — every evaluated candidate view (camera poses);
  * ``CANDIDATE_GAINS_TOPIC`` MarkerArray — one ARROW per candidate from p towards c (0.08 m), colour red (Delta I = 0)
    -> green (Delta I = 1), preceded by a DELETEALL marker; ``ns='avplug_gains'``, ``id`` = candidate index;
  * ``PLAN_TIME_TOPIC`` Float64 — wall time of the plan in milliseconds;
  * ``PLANNER_STATUS_TOPIC`` String (latched), one JSON object (``avplug_msgs_py.status``):
    ``{"status": "ok"|"zero_gain"|"exhausted"|"timeout"|"error", "policy": "avplug"|"gridsearch",
    "stamp_ns": int, "num_views": int, "gains": [...per returned view...], "scores": [...], "timings_ms": {...},
    "plan_ms": float, "reason": str, "info": {...scalars...}}``.

Everything here is numpy <-> messages; views go in as objects with ``.pose()`` (``avplug_nodes.core.sphere.View``)
or 4x4 matrices, and come out as 4x4 matrices or (p, c) pairs, so this package does not import ``avplug_nodes``
(``avplug_nodes`` builds its ``View`` objects from ``path_to_view_pairs``; this package never imports it).
"""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np
from geometry_msgs.msg import Point, PoseArray, PoseStamped, Vector3
from nav_msgs.msg import Path
from nav_msgs.srv import GetPlan
from std_msgs.msg import ColorRGBA, Float64, Header
from visualization_msgs.msg import Marker, MarkerArray

from avplug_msgs_py import names
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.pose import matrix_to_pose, pose_stamped_to_matrix, pose_to_matrix
from avplug_msgs_py.stamps import StampLike, stamp_to_ns, to_stamp

GAIN_MARKER_NS = 'avplug_gains'
GAIN_ARROW_LENGTH_M = 0.08


def _as_matrix(view_or_T) -> np.ndarray:
    if hasattr(view_or_T, 'pose'):
        return np.asarray(view_or_T.pose(), dtype=np.float64)
    T = np.asarray(view_or_T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f'expected a view with .pose() or a 4x4 matrix, got shape {T.shape}')
    return T


def look_at_of_pose(T_world_camera: np.ndarray) -> np.ndarray:
    """Where the optical axis (+z) of a camera pose meets z = 0 (world, metres). MessageDecodeError if it does not
    point down towards the worksurface."""
    T = np.asarray(T_world_camera, dtype=np.float64)
    p, z = T[:3, 3], T[:3, 2]
    if z[2] > -1e-9:
        raise MessageDecodeError('view pose: the optical axis does not point down towards the worksurface '
                                 f'(axis z component {z[2]:.3f})')
    c = p + z * (-p[2] / z[2])
    c[2] = 0.0
    return c


# --------------------------------------------------------------------------------------------------------- request
def make_plan_request(current_pose, stamp_ns: int = 0, resolution_m: float = 0.0) -> GetPlan.Request:
    """GetPlan request: start = the current camera pose (a View or 4x4 T_world_camera), goal stamp = the frame stamp
    the plan must include (0: no requirement), tolerance = the map resolution it must use (0: any)."""
    req = GetPlan.Request()
    req.tolerance = float(resolution_m)
    req.start.header = Header(frame_id=names.WORLD_FRAME, stamp=to_stamp(int(stamp_ns)))
    req.start.pose = matrix_to_pose(_as_matrix(current_pose))
    req.goal.header = Header(frame_id=names.WORLD_FRAME, stamp=to_stamp(int(stamp_ns)))
    req.goal.pose.orientation.w = 1.0
    return req


def parse_plan_request(req: GetPlan.Request) -> tuple[np.ndarray, int]:
    """-> (T_world_camera of the current view, required stamp in ns). MessageDecodeError on a bad start pose."""
    T = pose_stamped_to_matrix(req.start, expected_frame=names.WORLD_FRAME)
    look_at_of_pose(T)  # validates that it is a view of the worksurface
    return T, stamp_to_ns(req.goal.header.stamp)


def make_refused_view_request(view) -> GetPlan.Request:
    """PLANNER_NOTE_REFUSED_SERVICE request: goal = the camera pose (a View or 4x4 T_world_camera) of a view the
    arm refused to move to, in world."""
    req = GetPlan.Request()
    req.goal.header = Header(frame_id=names.WORLD_FRAME)
    req.goal.pose = matrix_to_pose(_as_matrix(view))
    req.start.header = Header(frame_id=names.WORLD_FRAME)
    req.start.pose.orientation.w = 1.0
    return req


def parse_refused_view_request(req: GetPlan.Request) -> np.ndarray:
    """-> T_world_camera of the refused view. MessageDecodeError on a bad pose or one that is no view of the
    worksurface."""
    T = pose_stamped_to_matrix(req.goal, expected_frame=names.WORLD_FRAME)
    look_at_of_pose(T)
    return T


# -------------------------------------------------------------------------------------------------------- response
def views_to_path(views: Iterable, stamp: StampLike, frame_id: str = names.WORLD_FRAME) -> Path:
    """Ranked views (Views or 4x4 T_world_camera), best first -> nav_msgs/Path of camera optical poses."""
    header = Header(frame_id=frame_id, stamp=to_stamp(stamp))
    path = Path(header=header)
    path.poses = [PoseStamped(header=header, pose=matrix_to_pose(_as_matrix(v))) for v in views]
    return path


def path_to_poses(path: Path) -> list[np.ndarray]:
    """nav_msgs/Path -> list of 4x4 T_world_camera. MessageDecodeError on a frame other than world."""
    if path.poses and path.header.frame_id != names.WORLD_FRAME:
        raise MessageDecodeError(f'Path.header.frame_id: expected {names.WORLD_FRAME!r}, got {path.header.frame_id!r}')
    return [pose_to_matrix(ps.pose, field=f'Path.poses[{i}].pose') for i, ps in enumerate(path.poses)]


def path_to_view_pairs(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """nav_msgs/Path -> list of (camera position p, look-at point c on z = 0), world metres."""
    return [(T[:3, 3].copy(), look_at_of_pose(T)) for T in path_to_poses(path)]


# ---------------------------------------------------------------------------------------------- visualization
def views_to_pose_array(views: Iterable, stamp: StampLike, frame_id: str = names.WORLD_FRAME) -> PoseArray:
    """Candidate views (Views or 4x4) -> PoseArray of camera optical poses."""
    msg = PoseArray(header=Header(frame_id=frame_id, stamp=to_stamp(stamp)))
    msg.poses = [matrix_to_pose(_as_matrix(v)) for v in views]
    return msg


def gain_color(gain: float) -> ColorRGBA:
    """Delta I in [0, 1] -> red (0) .. yellow .. green (1), opaque."""
    g = float(np.clip(gain, 0.0, 1.0)) if np.isfinite(gain) else 0.0
    return ColorRGBA(r=float(min(1.0, 2.0 * (1.0 - g))), g=float(min(1.0, 2.0 * g)), b=0.0, a=1.0)


def gains_to_marker_array(positions: np.ndarray, look_at: np.ndarray, gains: Sequence[float], stamp: StampLike,
                          frame_id: str = names.WORLD_FRAME) -> MarkerArray:
    """Candidate views as arrows from p (N x 3) towards c (N x 3), coloured by their gains (N), for RViz/Foxglove."""
    header = Header(frame_id=frame_id, stamp=to_stamp(stamp))
    out = MarkerArray()
    out.markers.append(Marker(header=header, ns=GAIN_MARKER_NS, id=0, action=Marker.DELETEALL))
    P = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    C = np.asarray(look_at, dtype=np.float64).reshape(-1, 3)
    for i, (p, c, g) in enumerate(zip(P, C, gains)):
        d = c - p
        tip = p + d / max(np.linalg.norm(d), 1e-9) * GAIN_ARROW_LENGTH_M
        m = Marker(header=header, ns=GAIN_MARKER_NS, id=i, type=Marker.ARROW, action=Marker.ADD)
        m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                    Point(x=float(tip[0]), y=float(tip[1]), z=float(tip[2]))]
        m.scale = Vector3(x=0.005, y=0.01, z=0.015)  # shaft diameter, head diameter, head length (m)
        m.color = gain_color(float(g))
        m.pose.orientation.w = 1.0
        out.markers.append(m)
    return out


def plan_time_msg(plan_ms: float) -> Float64:
    return Float64(data=float(plan_ms))


def plan_status(status: str, policy: str, stamp_ns: int, gains=(), scores=(), timings_ms=None, plan_ms: float = 0.0,
                reason: str = '', info=None) -> dict:
    """The PLANNER_STATUS_TOPIC JSON object (encode with ``status.json_to_string_msg``); info keeps scalars only."""
    scalars = {k: v for k, v in (info or {}).items()
               if isinstance(v, (bool, int, float, str, np.integer, np.floating)) or v is None}
    return {'status': status, 'policy': policy, 'stamp_ns': int(stamp_ns), 'num_views': len(gains),
            'gains': [float(g) for g in gains], 'scores': [float(s) for s in scores],
            'timings_ms': {k: float(v) for k, v in (timings_ms or {}).items()}, 'plan_ms': float(plan_ms),
            'reason': reason, 'info': scalars}
