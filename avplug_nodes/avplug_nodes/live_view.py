"""The live view's pure parts (``avplug_live``, ``avplug_nodes.avplug_live_node``): which topics it serves, how a
camera pose becomes a Foxglove ``FrameTransform``, the per-topic rate limit, the loopback check. ROS-free (no rclpy,
no message classes: poses are read by attribute); ``foxglove_frame_transforms`` imports the ``foxglove`` SDK lazily.

Wire conventions of the live view (Foxglove WebSocket protocol, subprotocol ``foxglove.sdk.v1``):

* one channel per served ROS topic that is on the graph: encoding ``cdr`` (the ROS 2 serialized bytes, untouched),
  schema encoding ``ros2msg``, schema name the ROS 2 type (``sensor_msgs/msg/PointCloud2``), schema text the
  concatenated .msg definitions as rosbag2 writes them into MCAP (``avplug_nodes.tools.bag.message_definition``);
  log time = the receive time (ns);
* ``TRANSFORMS_TOPIC``: Foxglove's own ``foxglove.FrameTransforms`` (protobuf): ``world -> wrist_camera_optical_frame``
  from each camera pose (the pose's header stamp), plus the fixed frames (``static_transforms``, by default
  ``world -> worksurface`` identity, the recorder's ``/tf_static``), so the 3D panel places the cloud in ``world``.
"""
from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass
from typing import Iterable, Sequence

from avplug_msgs_py import names

NS_PER_S = 1_000_000_000
SUBPROTOCOL = 'foxglove.sdk.v1'  # what foxglove-sdk's server accepts (it refuses the older foxglove.websocket.v1)
TRANSFORMS_TOPIC = '/avplug/transforms'  # the live view's FrameTransforms channel (a Foxglove channel, not a ROS topic)
QUAT_NORM_TOL = 1e-3  # as avplug_msgs_py.pose: a quaternion this close to unit length is normalised, else refused

# never served by default: the DDS probe's traffic, and /tf, /tf_static (no publisher here: TRANSFORMS_TOPIC is the
# live view's TF) -- looked up by name so a missing constant does not break the import
_NOT_SERVED = ('PROBE_CLOUD_TOPIC', 'PROBE_ACK_TOPIC', 'TF_TOPIC', 'TF_STATIC_TOPIC', 'CLOCK_TOPIC')


def default_topics() -> tuple[str, ...]:
    """The graph's topics, in the order of ``names``: the camera streams, the mapper's support plane / voxel maps,
    the detector's mask and points, the grasp planner's pose and candidates, the view planner's chosen view,
    candidates, gains, timing and status, the executive's status, and sim_bridge's scene markers, ground-truth mask,
    grasp result and status. A topic nobody publishes is simply not advertised until it appears."""
    skip = {getattr(names, k) for k in _NOT_SERVED if hasattr(names, k)}
    return tuple(v for k, v in vars(names).items()
                 if k.endswith('_TOPIC') and isinstance(v, str) and v not in skip)


def is_loopback_host(host: str) -> bool:
    """True for an address that only this machine reaches: 127.0.0.0/8, ::1, ``localhost``. ``0.0.0.0`` / ``::``
    (every interface) and any other address or name are not loopback."""
    text = str(host).strip().strip('[]')
    if text.lower() in ('localhost', 'localhost.localdomain', 'ip6-localhost'):
        return True
    try:
        return ipaddress.ip_address(text).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class Transform:
    """One rigid transform: the pose of ``child`` in ``parent`` (translation in metres, unit quaternion x, y, z, w),
    valid at ``stamp_ns``."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    stamp_ns: int = 0


def make_transform(parent: str, child: str, translation: Sequence[float], rotation_xyzw: Sequence[float],
                   stamp_ns: int = 0) -> Transform:
    """A validated ``Transform``: ValueError for empty or equal frame names, non-finite values, or a quaternion whose
    norm is not within ``QUAT_NORM_TOL`` of 1 (it is normalised otherwise)."""
    if not parent or not child:
        raise ValueError(f'transform {parent!r} -> {child!r}: both frame names are needed')
    if parent == child:
        raise ValueError(f'transform {parent!r} -> {child!r}: a frame cannot be its own parent')
    t = tuple(float(v) for v in translation)
    q = tuple(float(v) for v in rotation_xyzw)
    if len(t) != 3 or len(q) != 4:
        raise ValueError(f'transform {parent!r} -> {child!r}: expected x, y, z and qx, qy, qz, qw')
    if not all(math.isfinite(v) for v in t + q):
        raise ValueError(f'transform {parent!r} -> {child!r}: non-finite values {list(t + q)}')
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise ValueError(f'transform {parent!r} -> {child!r}: expected a unit quaternion, got norm {norm:.6g}')
    return Transform(str(parent), str(child), t, tuple(v / norm for v in q), int(stamp_ns))


def camera_transform(pose_stamped, child: str = names.CAMERA_OPTICAL_FRAME) -> Transform:
    """A ``geometry_msgs/PoseStamped`` of the camera (CAMERA_POSE_TOPIC: the pose of ``child`` in its header frame,
    ``world``) -> the ``header.frame_id -> child`` transform at the header stamp. Read by attribute (any object of
    that shape); ValueError for a bad pose (``make_transform``)."""
    h = pose_stamped.header
    stamp_ns = int(h.stamp.sec) * NS_PER_S + int(h.stamp.nanosec)
    p, q = pose_stamped.pose.position, pose_stamped.pose.orientation
    return make_transform(h.frame_id or names.WORLD_FRAME, child, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), stamp_ns)


def static_transforms(specs: Iterable[tuple[str, str, Sequence[float], Sequence[float]]]) -> list[Transform]:
    """(parent, child, xyz, xyzw) tuples (``avplug_nodes.tools.bag.parse_static_transform``'s) -> Transforms at
    stamp 0 (valid at any time)."""
    return [make_transform(parent, child, xyz, q, 0) for parent, child, xyz, q in specs]


def with_stamp(transform: Transform, stamp_ns: int) -> Transform:
    return Transform(transform.parent, transform.child, transform.translation, transform.rotation, int(stamp_ns))


def foxglove_frame_transforms(transforms: Sequence[Transform]):
    """Transforms -> a ``foxglove.messages.FrameTransforms`` (what a ``FrameTransformsChannel`` logs)."""
    from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3

    out = []
    for tr in transforms:
        sec, nsec = divmod(int(tr.stamp_ns), NS_PER_S)
        x, y, z = tr.translation
        qx, qy, qz, qw = tr.rotation
        out.append(FrameTransform(timestamp=Timestamp(sec=sec, nsec=nsec), parent_frame_id=tr.parent,
                                  child_frame_id=tr.child, translation=Vector3(x=x, y=y, z=z),
                                  rotation=Quaternion(x=qx, y=qy, z=qz, w=qw)))
    return FrameTransforms(transforms=out)


class RateLimiter:
    """At most ``max_rate_hz`` messages per key (topic): ``allow(key, now_ns)`` is True for a message to pass, at
    least 1 / max_rate_hz after the last one that passed. ``max_rate_hz <= 0``: everything passes."""

    def __init__(self, max_rate_hz: float):
        self.period_ns = int(NS_PER_S / max_rate_hz) if max_rate_hz > 0 else 0
        self._last: dict[str, int] = {}

    def allow(self, key: str, now_ns: int) -> bool:
        if self.period_ns <= 0:
            return True
        last = self._last.get(key)
        if last is not None and 0 <= now_ns - last < self.period_ns:
            return False
        self._last[key] = int(now_ns)
        return True

