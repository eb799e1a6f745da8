"""How the simulator's commands travel in standard types (the ``sim_bridge`` node's interface).

Service ``names.SIM_MOVE_CAMERA_SERVICE`` (``/sim/move_camera``) — ``nav_msgs/srv/GetPlan``:
  * ``request.goal``: PoseStamped, frame ``world``, the desired camera optical-frame pose T_world_camera. Its view
    (p, c) is recovered with the no-roll rule (``View.from_pose``: p = origin, c = where the optical axis meets
    z = 0); ``request.start`` and ``tolerance`` are ignored. Moving to the current pose is allowed and captures a
    fresh frame (a "recapture").
  * ``response.plan``: moved -> Path with ``header.frame_id = 'world'``, ``header.stamp`` = the stamp of the frame
    captured at the new view (published on every camera topic BEFORE the response returns), ``poses`` = [start, goal]
    camera poses. Refused (off V, unreachable, in collision) -> EMPTY ``poses`` and ``header.frame_id`` =
    ``'refused: <reason>'`` (``REFUSED_PREFIX``); the reason is also logged and published on
    ``names.SIM_STATUS_TOPIC``.
Service ``names.SIM_EXECUTE_GRASP_SERVICE`` (``/sim/execute_grasp``) — ``nav_msgs/srv/GetPlan``:
  * ``request.goal``: the grasp pose, PoseStamped in ``world``: position = contact point, orientation whose z axis
    is the approach direction (the direction the tool moves, into the surface; roll about it is irrelevant).
  * ``response.plan``: the executed tool trajectory (grasp-frame poses: approach start, contact, lift end — as far
    as the tool got), frame ``world``; EMPTY when the request was malformed (``'refused: <reason>'`` as above).
  * The detailed outcome goes out on the latched ``names.SIM_GRASP_RESULT_TOPIC`` (``/sim/grasp_result``,
    std_msgs/String, one JSON object, published before the response returns):
    ``{"success": bool, "reason": str, "target_lift_m": float, "displacements": {name: {"moved_m", "tilt_deg"}},
    "disturbed": [names], "trajectory": [[16 floats row-major], ...], "stamp_ns": int}``.
Service ``names.SIM_RESET_SCENE_SERVICE`` (``/sim/reset_scene``) — ``std_srvs/srv/Trigger``: rebuild the scene from
  the node's current parameters ``scene``, ``tier``, ``seed`` (``scene_file``, ``arm_mode``, ...; set them first with
  the standard parameter services), sample the initial view, move there and publish; ``message`` is a JSON object
  ``{"scene", "tier", "seed", "stamp_ns", "initial_view": {"position", "look_at"}}``.
Topic ``names.SIM_STATUS_TOPIC`` (``/sim/status``) — std_msgs/String (latched), JSON ``{"event": "moved" | "refused" |
  "reset" | "grasp", "reason": str, "stamp_ns": int, ...}``.
Topic ``names.SIM_TARGET_MASK_TOPIC`` — sensor_msgs/Image ``mono8`` (255 = target), same stamp as the colour image.
Topic ``names.SIM_SCENE_MARKERS_TOPIC`` — visualization_msgs/MarkerArray (latched): one TRIANGLE_LIST marker per
  fixed body and object (``ns = 'sim_scene'``, frame ``world``, ``text`` = the object's name), after a DELETEALL.
  Published already serialized (``scene_markers_cdr``): subscribers get an ordinary MarkerArray.
"""
from __future__ import annotations

import struct
from typing import Optional, Sequence

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from nav_msgs.srv import GetPlan
from std_msgs.msg import String
from visualization_msgs.msg import Marker

from avplug_msgs_py import names
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.pose import matrix_to_pose_stamped, pose_stamped_to_matrix
from avplug_msgs_py.stamps import StampLike, ns_to_stamp, stamp_to_ns, to_stamp
from avplug_msgs_py.status import json_to_string_msg, string_msg_to_json

REFUSED_PREFIX = 'refused: '
SCENE_MARKER_NS = 'sim_scene'


def approach_frame(contact_world: np.ndarray, approach_world: np.ndarray) -> np.ndarray:
    """4x4 pose at the contact point whose z axis is the (normalised) approach; x/y by the no-roll rule (image down
    = world -z projected; straight down: the horizontal direction from the origin to the contact, else +x)."""
    z = np.asarray(approach_world, dtype=np.float64).reshape(3)
    n = np.linalg.norm(z)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError('approach direction must be a finite non-zero vector')
    z = z / n
    down = np.array([0.0, 0.0, -1.0])
    y = down - z * float(down @ z)
    if np.linalg.norm(y) < 1e-6:
        c = np.asarray(contact_world, dtype=np.float64).reshape(3)
        y = np.array([c[0], c[1], 0.0]) if np.linalg.norm(c[:2]) > 1e-9 else np.array([1.0, 0.0, 0.0])
        y -= z * float(y @ z)
    y /= np.linalg.norm(y)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = np.cross(y, z), y, z
    T[:3, 3] = np.asarray(contact_world, dtype=np.float64).reshape(3)
    return T


# --- move --------------------------------------------------------------------------------------------------------
def encode_move_request(T_goal: np.ndarray, T_start: Optional[np.ndarray] = None,
                        stamp: StampLike = 0) -> GetPlan.Request:
    """A move request to the camera pose T_goal (world); ``T_start`` (default T_goal) is informational."""
    req = GetPlan.Request()
    req.goal = matrix_to_pose_stamped(T_goal, names.WORLD_FRAME, stamp)
    req.start = matrix_to_pose_stamped(T_goal if T_start is None else T_start, names.WORLD_FRAME, stamp)
    return req


def decode_move_request(req: GetPlan.Request) -> np.ndarray:
    """GetPlan request -> the goal camera pose T_world_camera; MessageDecodeError when malformed."""
    return pose_stamped_to_matrix(req.goal, expected_frame=names.WORLD_FRAME)


def encode_move_response(moved: bool, stamp_ns: int = 0, T_start: Optional[np.ndarray] = None,
                         T_goal: Optional[np.ndarray] = None, reason: str = '') -> GetPlan.Response:
    """The move answer: [start, goal] stamped with the new frame's stamp, or an empty refused path with a reason."""
    resp = GetPlan.Response()
    resp.plan = Path()
    resp.plan.header.stamp = ns_to_stamp(int(stamp_ns))
    if moved:
        resp.plan.header.frame_id = names.WORLD_FRAME
        resp.plan.poses = [matrix_to_pose_stamped(T, names.WORLD_FRAME, int(stamp_ns))
                           for T in (T_start if T_start is not None else T_goal, T_goal)]
    else:
        resp.plan.header.frame_id = REFUSED_PREFIX + (reason or 'refused')
    return resp


def decode_move_response(resp: GetPlan.Response) -> tuple[bool, Optional[int], str]:
    """(moved, stamp_ns of the new frame or None, refusal reason or '')."""
    plan = resp.plan
    if plan.poses:
        return True, stamp_to_ns(plan.header.stamp), ''
    frame = str(plan.header.frame_id)
    return False, None, frame[len(REFUSED_PREFIX):] if frame.startswith(REFUSED_PREFIX) else (frame or 'refused')


# --- grasp -------------------------------------------------------------------------------------------------------
def encode_grasp_pose(grasp, stamp: StampLike = 0) -> PoseStamped:
    """A grasp (anything with ``contact_world`` and ``approach_world``, e.g. ``SuctionGrasp``) -> PoseStamped."""
    return matrix_to_pose_stamped(approach_frame(grasp.contact_world, grasp.approach_world), names.WORLD_FRAME,
                                  stamp)


def decode_grasp_pose(msg: PoseStamped) -> tuple[np.ndarray, np.ndarray]:
    """PoseStamped -> (contact point (3,), unit approach direction (3,)), world; MessageDecodeError if malformed."""
    T = pose_stamped_to_matrix(msg, expected_frame=names.WORLD_FRAME)
    return T[:3, 3].copy(), T[:3, 2].copy()


def encode_grasp_request(grasp, stamp: StampLike = 0) -> GetPlan.Request:
    req = GetPlan.Request()
    req.goal = encode_grasp_pose(grasp, stamp)
    req.start = req.goal
    return req


def encode_trajectory_response(trajectory: Sequence[np.ndarray], stamp_ns: int = 0,
                               reason: str = '') -> GetPlan.Response:
    """Executed tool trajectory (4x4 poses, world) -> response; empty + reason when the grasp was refused."""
    resp = GetPlan.Response()
    resp.plan.header.stamp = ns_to_stamp(int(stamp_ns))
    resp.plan.header.frame_id = names.WORLD_FRAME if trajectory else REFUSED_PREFIX + (reason or 'refused')
    resp.plan.poses = [matrix_to_pose_stamped(T, names.WORLD_FRAME, int(stamp_ns)) for T in trajectory]
    return resp


def grasp_result_to_msg(result: dict) -> String:
    """The grasp outcome dict (see the module docstring) -> std_msgs/String."""
    return json_to_string_msg(result)


def msg_to_grasp_result(msg: String) -> dict:
    """std_msgs/String -> grasp outcome dict; MessageDecodeError when it is not the documented JSON object."""
    d = string_msg_to_json(msg)
    for key in ('success', 'reason', 'displacements', 'disturbed'):
        if key not in d:
            raise MessageDecodeError(f'grasp result: missing key {key!r}')
    return d


class _CdrWriter:
    """Little-endian plain CDR (XCDR1, as rmw_fastrtps_cpp writes ROS 2 messages): each primitive aligned to its
    size, counted from the end of the 4-byte encapsulation header; strings as uint32 length (with the NUL) + bytes
    + NUL; sequences as a uint32 count + their elements."""

    def __init__(self) -> None:
        self._buf = bytearray(b'\x00\x01\x00\x00')  # encapsulation CDR_LE, options 0

    def _align(self, size: int) -> None:
        self._buf += bytes(-(len(self._buf) - 4) % size)

    def pack(self, codes: str, *values) -> None:
        """Primitives of one size (``struct`` codes, e.g. 'iI', 'ddd'), aligned to that size."""
        self._align(struct.calcsize(codes[0]))
        self._buf += struct.pack('<' + codes, *values)

    def string(self, text: str) -> None:
        raw = text.encode() + b'\0'
        self.pack('I', len(raw))
        self._buf += raw

    def float64_rows(self, rows: np.ndarray) -> None:
        """A sequence of all-float64 structs (geometry_msgs/Point: x, y, z): count, then the rows as they lie."""
        rows = np.ascontiguousarray(rows, dtype='<f8')
        self.pack('I', len(rows))
        if len(rows):
            self._align(8)
            self._buf += rows.tobytes()

    def getvalue(self) -> bytes:
        return bytes(self._buf)


def _write_marker(w: _CdrWriter, sec: int, nanosec: int, frame_id: str, marker_id: int, action: int,
                  marker_type: int = 0, scale: float = 0.0, rgba: tuple = (0.0, 0.0, 0.0, 0.0), text: str = '',
                  ns: str = '', points: Optional[np.ndarray] = None) -> None:
    """One visualization_msgs/Marker, its fields in the Jazzy definition's order; the rest at their defaults."""
    w.pack('iI', sec, nanosec)
    w.string(frame_id)                                  # header
    w.string(ns)
    w.pack('iii', marker_id, marker_type, action)
    w.pack('ddddddd', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # pose: identity (Quaternion's default w = 1)
    w.pack('ddd', scale, scale, scale)
    w.pack('ffff', *rgba)
    w.pack('iI', 0, 0)                                  # lifetime
    w.pack('?', False)                                  # frame_locked
    w.float64_rows(np.zeros((0, 3)) if points is None else points)
    w.pack('I', 0)                                      # colors
    w.string('')                                        # texture_resource
    w.pack('iI', 0, 0)
    w.string('')                                        # texture: header
    w.string('')                                        # texture.format
    w.pack('I', 0)                                      # texture.data
    w.pack('I', 0)                                      # uv_coordinates
    w.string(text)
    w.string('')                                        # mesh_resource
    w.string('')                                        # mesh_file.filename
    w.pack('I', 0)                                      # mesh_file.data
    w.pack('?', False)                                  # mesh_use_embedded_materials


def scene_markers_cdr(bodies: Sequence[tuple[str, np.ndarray, Sequence[int]]], stamp: StampLike,
                      frame_id: str = names.WORLD_FRAME) -> bytes:
    """The scene's visualization_msgs/MarkerArray, serialized (rclpy's ``Publisher.publish`` sends bytes as they
    are): a DELETEALL, then per body (name, triangle vertices (3·F, 3) in metres in ``frame_id``, RGB 0–255) one
    TRIANGLE_LIST marker, id = its index from 0, ``ns`` ``SCENE_MARKER_NS``, ``text`` = the name, scale 1, alpha 1.

    Laid out as ``rclpy.serialization.serialize_message`` lays out the same MarkerArray, its padding bytes aside
    (Fast-CDR leaves them uninitialized, these are zero; tested), and written with numpy: a tier-3 scene's ~160,000
    vertices took 0.9 s as geometry_msgs/Point objects, here ~1 ms."""
    t = to_stamp(stamp)
    w = _CdrWriter()
    w.pack('I', 1 + len(bodies))
    _write_marker(w, 0, 0, '', 0, Marker.DELETEALL)
    for i, (name, vertices_m, rgb) in enumerate(bodies):
        vertices_m = np.asarray(vertices_m, dtype=np.float64)
        if vertices_m.ndim != 2 or vertices_m.shape[1] != 3 or len(vertices_m) % 3:
            raise ValueError(f'{name}: triangle vertices must be (3*F, 3), got {vertices_m.shape}')
        _write_marker(w, t.sec, t.nanosec, frame_id, i, Marker.ADD, Marker.TRIANGLE_LIST, 1.0,
                      (rgb[0] / 255.0, rgb[1] / 255.0, rgb[2] / 255.0, 1.0), name, SCENE_MARKER_NS, vertices_m)
    return w.getvalue()
