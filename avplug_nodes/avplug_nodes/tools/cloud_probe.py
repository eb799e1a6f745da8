"""DDS round-trip probe: ``avplug-cloud-talker`` and ``avplug-cloud-listener``.

The talker publishes a deterministic organized PointCloud2 (default 640x480, float32 x, y, z in metres in the camera
optical frame, seeded, ~10 % NaN points) on ``--topic`` every ``--period-s`` until a listener acknowledges it on
``--ack-topic`` or ``--timeout-s`` passes. The listener takes the first cloud, decodes it with
``avplug_msgs_py.point_cloud2.cloud_to_xyz(organized=True)``, and writes the SHA-256 of the decoded array's bytes
(C order, little-endian float32) with its shape as one JSON object to ``--output`` (a file, or ``-`` = stdout),
then acknowledges with the same JSON on ``--ack-topic``. The talker checks the listener's digest against its own:
exit 0 only when they are equal. Both exit non-zero with a one-line reason on timeout, mismatch or bad arguments.

Wire format of the ack: std_msgs/String carrying one JSON object (``avplug_msgs_py.status``):
``{"sha256": hex, "shape": [H, W, 3], "dtype": "float32", "stamp_ns": int, "frame_id": str, ...}``.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from avplug_msgs_py import names
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.point_cloud2 import cloud_to_xyz, xyz_to_cloud
from avplug_msgs_py.stamps import stamp_to_ns
from avplug_nodes import shutdown
from avplug_nodes.tools.cli import int_at_least, one_line_error, positive_float

PROBE_STAMP_NS = 1_700_000_000_123_456_789  # fixed, so the decoded header is deterministic too


def make_probe_points(seed: int = 0, height: int = 480, width: int = 640, nan_fraction: float = 0.1) -> np.ndarray:
    """Deterministic organized (H, W, 3) float32 cloud in metres: x, y in [-0.5, 0.5), z in [0.3, 1.5), with about
    ``nan_fraction`` of the points all-NaN (no return) and a few with only z NaN (exercises NaN bit patterns)."""
    rng = np.random.default_rng(seed)
    pts = np.empty((height, width, 3), dtype=np.float32)
    pts[..., :2] = rng.uniform(-0.5, 0.5, size=(height, width, 2))
    pts[..., 2] = rng.uniform(0.3, 1.5, size=(height, width))
    pts[rng.random((height, width)) < nan_fraction] = np.nan
    pts[rng.random((height, width)) < nan_fraction / 10, 2] = np.nan
    return pts


def make_probe_extra_fields(seed: int, height: int, width: int) -> dict[str, np.ndarray]:
    """The ``padded`` layout's extra per-point fields: an int8 ``state`` in {-1, 0, 1} and a float64 ``range_m``."""
    rng = np.random.default_rng(seed + 1)
    return {'state': rng.integers(-1, 2, size=(height, width)).astype(np.int8),
            'range_m': rng.uniform(0.0, 2.0, size=(height, width))}


def points_digest(points: np.ndarray) -> dict:
    """{'sha256': hex digest of the C-order little-endian float32 bytes, 'shape': [...], 'dtype': 'float32'}."""
    arr = np.ascontiguousarray(points, dtype='<f4')
    return {'sha256': hashlib.sha256(arr.tobytes()).hexdigest(), 'shape': list(arr.shape), 'dtype': 'float32'}


def _qos(kind: str):
    from avplug_msgs_py.qos import RELIABLE_QOS, SENSOR_DATA_QOS

    return SENSOR_DATA_QOS if kind == 'sensor' else RELIABLE_QOS


def _strip_ros_args(args: Optional[list[str]]) -> list[str]:
    from rclpy.utilities import remove_ros_args

    argv = sys.argv if args is None else ['prog', *args]
    return remove_ros_args(argv)[1:]


def _spin_until(node, done: Callable[[], bool], timeout_s: float) -> bool:
    """Spin ``node`` until ``done()`` or ``timeout_s`` (s) has passed; returns ``done()``."""
    import rclpy

    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    return done()


def _fail(prog: str, reason: str) -> int:
    print(f'{prog}: error: {reason}', file=sys.stderr, flush=True)
    return 1


# ------------------------------------------------------------------------------------------------------------ talker
def _talker_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='avplug-cloud-talker',
                                description='Publish a deterministic PointCloud2 until acked.')
    p.error = one_line_error(p.prog)  # bad arguments: one line, exit 2
    p.add_argument('--topic', default=names.PROBE_CLOUD_TOPIC, help='PointCloud2 topic')
    p.add_argument('--ack-topic', default=names.PROBE_ACK_TOPIC, help='std_msgs/String topic of the ack')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--height', type=int_at_least(1), default=480)
    p.add_argument('--width', type=int_at_least(1), default=640)
    p.add_argument('--layout', choices=('packed', 'padded'), default='packed',
                   help='packed: x,y,z only (point_step 12); padded: plus int8 state and float64 range_m fields')
    p.add_argument('--qos', choices=('sensor', 'reliable'), default='sensor', help='QoS of the cloud topic')
    p.add_argument('--period-s', type=positive_float, default=0.25, help='republication period')
    p.add_argument('--timeout-s', type=positive_float, default=60.0, help='give up without an ack after this long')
    return p


class CloudTalker:
    """Publishes the probe cloud periodically; records the first ack's JSON."""

    def __init__(self, opts: argparse.Namespace):
        from rclpy.node import Node
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import String

        from avplug_msgs_py.qos import LATCHED_QOS

        self.node = Node('avplug_cloud_talker')
        pts = make_probe_points(opts.seed, opts.height, opts.width)
        extra = make_probe_extra_fields(opts.seed, opts.height, opts.width) if opts.layout == 'padded' else None
        self.expected = points_digest(pts)
        self.msg = xyz_to_cloud(pts, names.CAMERA_OPTICAL_FRAME, PROBE_STAMP_NS, extra_fields=extra)
        self.ack: Optional[dict] = None
        self.sent = 0
        self.pub = self.node.create_publisher(PointCloud2, opts.topic, _qos(opts.qos))
        self.sub = self.node.create_subscription(String, opts.ack_topic, self._on_ack, LATCHED_QOS)
        self.timer = self.node.create_timer(opts.period_s, self._publish)
        self.node.get_logger().info(f'publishing {opts.height}x{opts.width} {opts.layout} cloud on {opts.topic} '
                                    f'(point_step {self.msg.point_step}, sha256 {self.expected["sha256"][:16]}...)')

    def _publish(self) -> None:
        if self.ack is None:
            self.pub.publish(self.msg)
            self.sent += 1

    def _on_ack(self, msg) -> None:
        from avplug_msgs_py.status import string_msg_to_json

        try:
            self.ack = string_msg_to_json(msg)
        except MessageDecodeError as exc:
            self.node.get_logger().warning(f'dropped ack: {exc}')


def talker_main(args: Optional[list[str]] = None) -> int:
    """Console script ``avplug-cloud-talker``: exit 0 when a listener acked the same digest, 1 otherwise."""
    import rclpy

    opts = _talker_parser().parse_args(_strip_ros_args(args))
    rclpy.init(args=args)
    talker = None
    try:
        talker = CloudTalker(opts)
        if not _spin_until(talker.node, lambda: talker.ack is not None, opts.timeout_s):
            return _fail('avplug-cloud-talker', f'no ack on {opts.ack_topic} within {opts.timeout_s:g} s '
                                                f'({talker.sent} clouds sent on {opts.topic})')
        got = {k: talker.ack.get(k) for k in ('sha256', 'shape')}
        want = {k: talker.expected[k] for k in ('sha256', 'shape')}
        if got != want:
            return _fail('avplug-cloud-talker', f'listener decoded {got}, expected {want}')
        talker.node.get_logger().info(f'acknowledged after {talker.sent} publications: digest matches '
                                      f'{want["sha256"][:16]}...')
        return 0
    finally:
        if talker is not None:
            talker.node.destroy_node()
        rclpy.try_shutdown()


# ---------------------------------------------------------------------------------------------------------- listener
def _listener_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='avplug-cloud-listener',
                                description='Receive one PointCloud2, write its digest as JSON.')
    p.error = one_line_error(p.prog)  # bad arguments: one line, exit 2
    p.add_argument('--topic', default=names.PROBE_CLOUD_TOPIC, help='PointCloud2 topic')
    p.add_argument('--ack-topic', default=names.PROBE_ACK_TOPIC, help='std_msgs/String topic of the ack')
    p.add_argument('--output', default='-', help="JSON result file ('-' = stdout)")
    p.add_argument('--qos', choices=('sensor', 'reliable'), default='sensor', help='QoS of the cloud topic')
    p.add_argument('--timeout-s', type=positive_float, default=60.0, help='give up without a cloud after this long')
    p.add_argument('--linger-s', type=positive_float, default=10.0,
                   help='after acking, wait at most this long for the talker to leave (so the ack is delivered)')
    return p


class CloudListener:
    """Decodes the first valid PointCloud2 into a digest; malformed clouds are dropped with one warning."""

    def __init__(self, opts: argparse.Namespace):
        from rclpy.node import Node
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import String

        from avplug_msgs_py.qos import LATCHED_QOS

        self.node = Node('avplug_cloud_listener')
        self.result: Optional[dict] = None
        self.sub = self.node.create_subscription(PointCloud2, opts.topic, self._on_cloud, _qos(opts.qos))
        self.ack_pub = self.node.create_publisher(String, opts.ack_topic, LATCHED_QOS)

    def _on_cloud(self, msg) -> None:
        if self.result is not None:
            return
        try:
            pts = cloud_to_xyz(msg, organized=True)
        except MessageDecodeError as exc:
            self.node.get_logger().warning(f'dropped PointCloud2: {exc}')
            return
        digest = points_digest(pts)
        digest.update(frame_id=msg.header.frame_id, stamp_ns=stamp_to_ns(msg.header.stamp),
                      point_step=int(msg.point_step), is_dense=bool(msg.is_dense),
                      nan_points=int(np.isnan(pts).any(axis=2).sum()))
        self.result = digest


def _write_json(obj: dict, output: str) -> None:
    text = json.dumps(obj, sort_keys=True)
    if output == '-':
        print(text, flush=True)
        return
    shutdown.write_text_atomic(Path(output), text + '\n')  # a reader, or a stop, never sees half a file


def listener_main(args: Optional[list[str]] = None) -> int:
    """Console script ``avplug-cloud-listener``: exit 0 after writing the digest, 1 on timeout or write failure."""
    import rclpy

    from avplug_msgs_py.status import json_to_string_msg

    opts = _listener_parser().parse_args(_strip_ros_args(args))
    rclpy.init(args=args)
    listener = None
    try:
        listener = CloudListener(opts)
        if not _spin_until(listener.node, lambda: listener.result is not None, opts.timeout_s):
            return _fail('avplug-cloud-listener', f'no valid PointCloud2 on {opts.topic} within {opts.timeout_s:g} s')
        try:
            _write_json(listener.result, opts.output)
        except OSError as exc:
            return _fail('avplug-cloud-listener', f'cannot write {opts.output}: {exc}')
        # transient-local ack: a talker that matches late still gets it; stay until it has left (bounded)
        listener.ack_pub.publish(json_to_string_msg(listener.result))
        seen_talker = False

        def talker_left() -> bool:
            nonlocal seen_talker
            count = listener.ack_pub.get_subscription_count()
            seen_talker = seen_talker or count > 0
            return seen_talker and count == 0

        _spin_until(listener.node, talker_left, opts.linger_s)
        listener.node.get_logger().info(f'decoded {listener.result["shape"]} sha256 '
                                        f'{listener.result["sha256"][:16]}..., acked on {opts.ack_topic}')
        return 0
    finally:
        if listener is not None:
            listener.node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(listener_main())
