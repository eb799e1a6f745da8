"""The live view (``avplug_live``, issue 13): Foxglove WebSocket protocol over foxglove-sdk, with no ROS on the
client side.

Unit: the pure parts (``avplug_nodes.live_view``: default topics, loopback check, camera pose -> FrameTransform,
rate limit), the parameters' validation, and the ros2msg schema text (``tools.bag.message_definition``, the same text
the bags store in MCAP).

Integration (a real ``avplug_live`` process over DDS, a ``websockets`` client speaking ``foxglove.sdk.v1``): the
served topics are advertised with encoding ``cdr``, schema encoding ``ros2msg`` and their ROS 2 type as schema name,
plus the FrameTransforms channel; after subscribing, message-data frames arrive for a PointCloud2 (decoded back with
rclpy, equal to what was published), a latched MarkerArray published before the client came, and the camera's
FrameTransforms (world -> wrist_camera_optical_frame at the pose's stamp, with world -> worksurface); the server
listens on 127.0.0.1 only by default; SIGINT stops it with exit 0 and the port closes; a malformed or busy port
exits 2 with one line. Every wait is bounded (about 10x what it takes here).
"""
from __future__ import annotations

import json
import math
import queue
import re
import socket
import struct
import subprocess
import threading
import time

import numpy as np
import pytest

from avplug_msgs_py import names
from avplug_nodes import live_view
from ros_helpers import console_script

START_S = 60.0  # the node is up in ~2 s here (rclpy, foxglove import); a loaded 2-core machine is slower
DATA_S = 60.0  # first message data ~1 s after subscribing (one discovery period + DDS matching)
SERVING = re.compile(r'serving Foxglove WebSocket on ws://([\d.]+):(\d+)')


# ---------------------------------------------------------------------------------------------------- unit
def test_live_default_topics_are_the_graphs():
    topics = live_view.default_topics()
    for name in ('POINTS_TOPIC', 'COLOR_IMAGE_TOPIC', 'DEPTH_IMAGE_TOPIC', 'CAMERA_POSE_TOPIC', 'VOXEL_MAP_TOPIC',
                 'OCCUPIED_VOXELS_TOPIC', 'SUPPORT_PLANE_TOPIC', 'CANDIDATE_VIEWS_TOPIC', 'CHOSEN_VIEW_TOPIC',
                 'CANDIDATE_GAINS_TOPIC', 'GRASP_POSE_TOPIC', 'GRASP_CANDIDATES_TOPIC', 'EXECUTIVE_STATUS_TOPIC',
                 'TARGET_POINTS_TOPIC', 'SIM_SCENE_MARKERS_TOPIC'):
        assert getattr(names, name) in topics, name
    assert names.PROBE_CLOUD_TOPIC not in topics and names.PROBE_ACK_TOPIC not in topics
    assert len(set(topics)) == len(topics) and live_view.TRANSFORMS_TOPIC not in topics


@pytest.mark.parametrize('host,loopback', [('127.0.0.1', True), ('127.3.2.1', True), ('localhost', True),
                                           ('::1', True), ('[::1]', True), ('0.0.0.0', False), ('::', False),
                                           ('192.168.1.20', False), ('robot.example.com', False)])
def test_live_loopback_check(host, loopback):
    assert live_view.is_loopback_host(host) is loopback


def _pose(x, y, z, q, frame='world', sec=12, nanosec=345):
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, y, z
    (msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z,
     msg.pose.orientation.w) = q
    return msg


def test_live_camera_pose_becomes_a_transform():
    s = math.sqrt(0.5)
    tr = live_view.camera_transform(_pose(0.1, -0.2, 0.5, (0.0, 0.0, s * 1.0005, s * 1.0005)))
    assert tr.parent == names.WORLD_FRAME and tr.child == names.CAMERA_OPTICAL_FRAME
    assert tr.stamp_ns == 12 * 10 ** 9 + 345
    assert tr.translation == pytest.approx((0.1, -0.2, 0.5))
    assert tr.rotation == pytest.approx((0.0, 0.0, s, s))  # normalised
    assert math.isclose(sum(v * v for v in tr.rotation), 1.0)


@pytest.mark.parametrize('pose,what', [
    (dict(x=float('nan'), y=0.0, z=0.0, q=(0, 0, 0, 1)), 'non-finite'),
    (dict(x=0.0, y=0.0, z=0.0, q=(0, 0, 0, 0)), 'unit quaternion'),
    (dict(x=0.0, y=0.0, z=0.0, q=(0, 0, 0, 1), frame=names.CAMERA_OPTICAL_FRAME), 'its own parent'),
])
def test_live_bad_pose_is_refused(pose, what):
    with pytest.raises(ValueError, match=what):
        live_view.camera_transform(_pose(**pose))


def test_live_static_transforms_and_foxglove_message():
    from avplug_nodes.tools.bag import DEFAULT_STATIC_TRANSFORMS, parse_static_transform

    statics = live_view.static_transforms(parse_static_transform(s) for s in DEFAULT_STATIC_TRANSFORMS)
    assert [(t.parent, t.child, t.translation, t.rotation) for t in statics] == [
        (names.WORLD_FRAME, names.WORKSURFACE_FRAME, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))]
    cam = live_view.camera_transform(_pose(0.1, 0.2, 0.3, (0.0, 0.0, 0.0, 1.0)))
    data = live_view.foxglove_frame_transforms([live_view.with_stamp(statics[0], cam.stamp_ns), cam]).encode()
    decoded = decode_frame_transforms(data)
    assert [(d['parent'], d['child']) for d in decoded] == [(names.WORLD_FRAME, names.WORKSURFACE_FRAME),
                                                            (names.WORLD_FRAME, names.CAMERA_OPTICAL_FRAME)]
    assert decoded[1]['translation'] == pytest.approx((0.1, 0.2, 0.3))
    assert decoded[1]['rotation'] == pytest.approx((0.0, 0.0, 0.0, 1.0))
    assert all(d['stamp_ns'] == 12 * 10 ** 9 + 345 for d in decoded)


def test_live_rate_limiter():
    lim = live_view.RateLimiter(10.0)  # one per 100 ms per topic
    t0 = 5 * 10 ** 9
    assert lim.allow('/a', t0) and not lim.allow('/a', t0 + 50_000_000) and lim.allow('/b', t0 + 50_000_000)
    assert lim.allow('/a', t0 + 100_000_000)
    unlimited = live_view.RateLimiter(0.0)
    assert all(unlimited.allow('/a', t0) for _ in range(5))


def test_live_params_validation():
    from avplug_nodes.avplug_live_node import LiveParams
    from avplug_nodes.core.params import ParamError

    p = LiveParams()
    assert (p.port, p.host) == (8765, '127.0.0.1') and names.POINTS_TOPIC in p.topics
    for bad, field in ((dict(port=70000), 'port'), (dict(port=-5), 'port'), (dict(host=' '), 'host'),
                       (dict(topics=('relative/name',)), 'topics'), (dict(max_rate_hz=-1.0), 'max_rate_hz'),
                       (dict(static_transforms=('world worksurface 0 0 0 0 0 0 2',)), 'static_transforms')):
        with pytest.raises(ParamError) as info:
            LiveParams(**bad)
        assert info.value.name == field


def test_live_schema_text_is_the_bags():
    """The channel schema is the ros2msg text rosbag2 writes into MCAP: one function, shared with the bag writer."""
    from mcap.reader import make_reader
    from sensor_msgs.msg import PointCloud2

    from avplug_nodes.tools.bag import BagWriter, message_definition

    text = message_definition('sensor_msgs/msg/PointCloud2')
    assert text.startswith('std_msgs/Header header\n')
    assert '\n' + '=' * 80 + '\nMSG: sensor_msgs/PointField\n' in text
    with pytest.raises(ValueError, match='not a standard ROS 2 Jazzy interface'):
        message_definition('avplug_msgs/msg/Nothing')
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        with BagWriter(Path(tmp) / 'bag') as w:
            w.write_message(names.POINTS_TOPIC, PointCloud2(), 1)
        with open(next((Path(tmp) / 'bag').glob('*.mcap')), 'rb') as f:
            schemas = make_reader(f).get_summary().schemas
    (schema,) = schemas.values()
    assert (schema.name, schema.encoding, schema.data.decode()) == ('sensor_msgs/msg/PointCloud2', 'ros2msg', text)


# ---------------------------------------------------------------------------------------------------- helpers
def _varint(buf: bytes, i: int) -> tuple[int, int]:
    out = shift = 0
    while True:
        b = buf[i]
        i += 1
        out |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return out, i


def _fields(buf: bytes):
    """Protobuf wire format -> (field number, value) pairs (varint int, fixed64 bytes, length-delimited bytes)."""
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            val, i = _varint(buf, i)
        elif wt == 1:
            val, i = buf[i:i + 8], i + 8
        elif wt == 2:
            n, i = _varint(buf, i)
            val, i = buf[i:i + n], i + n
        elif wt == 5:
            val, i = buf[i:i + 4], i + 4
        else:
            raise ValueError(f'wire type {wt}')
        yield num, val


def _doubles(buf: bytes, n: int) -> tuple[float, ...]:
    vals = [0.0] * n  # proto3: a zero double is not written
    for num, val in _fields(buf):
        vals[num - 1] = struct.unpack('<d', val)[0]
    return tuple(vals)


def decode_frame_transforms(data: bytes) -> list[dict]:
    """foxglove.FrameTransforms (protobuf; field numbers from its schema: transforms 1; FrameTransform timestamp 1,
    parent_frame_id 2, child_frame_id 3, translation 4, rotation 5; Timestamp seconds 1, nanos 2)."""
    out = []
    for num, tr in _fields(data):
        assert num == 1
        d = {'parent': '', 'child': '', 'translation': (0.0,) * 3, 'rotation': (0.0,) * 4, 'stamp_ns': 0}
        for f, val in _fields(tr):
            if f == 1:
                parts = dict(_fields(val))
                d['stamp_ns'] = parts.get(1, 0) * 10 ** 9 + parts.get(2, 0)
            elif f in (2, 3):
                d['parent' if f == 2 else 'child'] = val.decode()
            elif f == 4:
                d['translation'] = _doubles(val, 3)
            elif f == 5:
                d['rotation'] = _doubles(val, 4)
        out.append(d)
    return out


class FoxgloveClient:
    """A Foxglove WebSocket client on its own thread (``websockets`` sync client, subprotocol foxglove.sdk.v1): it
    records the advertised channels and subscribes to those whose topic is in ``subscribe`` (subscription id =
    channel id); message-data frames (opcode 1) are kept per topic as (log time ns, payload)."""

    def __init__(self, url: str, subscribe: set[str]):
        self.url = url
        self.want = set(subscribe)
        self.channels: dict[int, dict] = {}
        self.data: dict[str, list[tuple[int, bytes]]] = {}
        self.server_info: dict = {}
        self.statuses: list[dict] = []
        self.advertised: list[str] = []  # topics, once per advertisement
        self.subprotocol = None
        self.errors: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from websockets.sync.client import connect

        try:
            with connect(self.url, subprotocols=[live_view.SUBPROTOCOL], max_size=None, open_timeout=20) as ws:
                self.subprotocol = ws.subprotocol
                while not self._stop.is_set():
                    try:
                        frame = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    if isinstance(frame, str):
                        self._on_text(ws, json.loads(frame))
                    elif frame[0] == 1:  # MessageData: opcode, uint32 subscription id, uint64 log time, payload
                        sub_id, log_time = struct.unpack_from('<IQ', frame, 1)
                        with self._lock:
                            topic = self.channels[sub_id]['topic']
                            self.data.setdefault(topic, []).append((log_time, bytes(frame[13:])))
        except Exception as exc:  # noqa: BLE001 — reported by the test
            self.errors.put(exc)

    def _on_text(self, ws, msg: dict) -> None:
        if msg['op'] == 'serverInfo':
            self.server_info = msg
        elif msg['op'] == 'status':
            self.statuses.append(msg)
        elif msg['op'] == 'advertise':
            subs = []
            with self._lock:
                for ch in msg['channels']:
                    self.channels[ch['id']] = ch
                    self.advertised.append(ch['topic'])
                    if ch['topic'] in self.want:
                        subs.append({'id': ch['id'], 'channelId': ch['id']})
            if subs:
                ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))

    def channel(self, topic: str):
        with self._lock:
            return next((c for c in self.channels.values() if c['topic'] == topic), None)

    def messages(self, topic: str) -> list[tuple[int, bytes]]:
        with self._lock:
            return list(self.data.get(topic, []))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


def _start_live(node_processes, *ros_args: str):
    proc = node_processes.start('avplug_live', ros_args=['-p', 'port:=0', *ros_args], name='avplug_live')
    assert proc.wait_for_log('serving Foxglove WebSocket on', START_S), proc.log_text()
    host, port = SERVING.search(proc.log_text()).groups()
    return proc, host, int(port)


def _listening_addresses(pid: int, port: int) -> set[str]:
    import psutil

    return {c.laddr.ip for c in psutil.Process(pid).net_connections(kind='inet')
            if c.status == psutil.CONN_LISTEN and c.laddr.port == port}


# ---------------------------------------------------------------------------------------------------- integration
@pytest.mark.integration
def test_live_serves_the_graph_to_a_foxglove_client(node_processes, ros_node):
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import Marker, MarkerArray

    from avplug_msgs_py.point_cloud2 import cloud_to_xyz, xyz_to_cloud
    from avplug_msgs_py.qos import CAMERA_PUBLISHER_QOS, LATCHED_QOS
    from avplug_nodes.tools.bag import message_definition

    node = ros_node.node
    pub_cloud = node.create_publisher(PointCloud2, names.POINTS_TOPIC, CAMERA_PUBLISHER_QOS)
    pub_pose = node.create_publisher(PoseStamped, names.CAMERA_POSE_TOPIC, CAMERA_PUBLISHER_QOS)
    pub_markers = node.create_publisher(MarkerArray, names.GRASP_CANDIDATES_TOPIC, LATCHED_QOS)
    markers = MarkerArray(markers=[Marker(ns='live_test', id=3, type=Marker.SPHERE)])
    markers.markers[0].header.frame_id = names.WORLD_FRAME
    pub_markers.publish(markers)  # once, before anyone listens: latched, it must still reach the client

    rng = np.random.default_rng(3)
    points = rng.uniform(-0.5, 0.5, size=(40, 30, 3)).astype(np.float32)
    stamp_ns = 1_700_000_000_123_456_789
    s = math.sqrt(0.5)
    pose = _pose(0.05, -0.1, 0.6, (s, 0.0, 0.0, s), sec=stamp_ns // 10 ** 9, nanosec=stamp_ns % 10 ** 9)

    def publish() -> None:
        pub_cloud.publish(xyz_to_cloud(points, names.CAMERA_OPTICAL_FRAME, stamp_ns))
        pub_pose.publish(pose)

    node.create_timer(0.2, publish)
    ros_node.spin_for(0.5)  # the topics are on the graph before the node starts polling it

    t_start = time.time_ns()
    live, host, port = _start_live(node_processes)
    assert host == '127.0.0.1'
    wanted = {names.POINTS_TOPIC, names.CAMERA_POSE_TOPIC, names.GRASP_CANDIDATES_TOPIC, live_view.TRANSFORMS_TOPIC}
    client = FoxgloveClient(f'ws://127.0.0.1:{port}', wanted)
    try:
        assert ros_node.spin_until(lambda: all(client.messages(t) for t in wanted) or not client.errors.empty(),
                                   DATA_S), (f'no data on {sorted(t for t in wanted if not client.messages(t))}; '
                                             f'advertised {sorted(c["topic"] for c in client.channels.values())}')
        assert client.errors.empty(), client.errors.get()
        assert client.subprotocol == 'foxglove.sdk.v1'
        assert client.server_info.get('name') == 'avplug_live'

        # advertised channels: ROS 2 CDR with the ros2msg schema of their type; Foxglove's FrameTransforms
        for topic, type_name in ((names.POINTS_TOPIC, 'sensor_msgs/msg/PointCloud2'),
                                 (names.CAMERA_POSE_TOPIC, 'geometry_msgs/msg/PoseStamped'),
                                 (names.GRASP_CANDIDATES_TOPIC, 'visualization_msgs/msg/MarkerArray')):
            ch = client.channel(topic)
            assert ch is not None, topic
            assert (ch['encoding'], ch['schemaEncoding'], ch['schemaName']) == ('cdr', 'ros2msg', type_name)
            assert ch['schema'] == message_definition(type_name)
        tf = client.channel(live_view.TRANSFORMS_TOPIC)
        assert (tf['encoding'], tf['schemaName']) == ('protobuf', 'foxglove.FrameTransforms')

        # the cloud's payload is the CDR rclpy serialized: decoded back, it is what was published
        log_time, payload = client.messages(names.POINTS_TOPIC)[0]
        msg = deserialize_message(payload, PointCloud2)
        assert msg.header.frame_id == names.CAMERA_OPTICAL_FRAME
        assert msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec == stamp_ns
        np.testing.assert_array_equal(cloud_to_xyz(msg, organized=True), points)
        assert t_start <= log_time <= time.time_ns()  # log time = receive time

        # the latched MarkerArray published before the client came
        got = deserialize_message(client.messages(names.GRASP_CANDIDATES_TOPIC)[0][1], MarkerArray)
        assert [(m.ns, m.id) for m in got.markers] == [('live_test', 3)]

        # FrameTransforms: world -> camera at the pose's stamp (and the fixed world -> worksurface)
        cams = [d for _, data in client.messages(live_view.TRANSFORMS_TOPIC) for d in decode_frame_transforms(data)
                if d['child'] == names.CAMERA_OPTICAL_FRAME]
        assert cams, client.messages(live_view.TRANSFORMS_TOPIC)
        assert cams[0]['parent'] == names.WORLD_FRAME and cams[0]['stamp_ns'] == stamp_ns
        assert cams[0]['translation'] == pytest.approx((0.05, -0.1, 0.6))
        assert cams[0]['rotation'] == pytest.approx((s, 0.0, 0.0, s))
        frames = {(d['parent'], d['child']) for _, data in client.messages(live_view.TRANSFORMS_TOPIC)
                  for d in decode_frame_transforms(data)}
        assert (names.WORLD_FRAME, names.WORKSURFACE_FRAME) in frames

        # by default the server listens on the loopback address only
        assert _listening_addresses(live.pid, port) == {'127.0.0.1'}
        assert 'not a loopback address' not in live.log_text()
    finally:
        client.close()

    # SIGINT: exit 0, the server is gone
    assert live.stop(timeout_s=20.0) == 0, live.log_text()
    with pytest.raises(OSError):
        socket.create_connection(('127.0.0.1', port), timeout=2).close()


@pytest.mark.integration
def test_live_rate_limit_and_no_subscription_without_a_client(node_processes, ros_node):
    """Nothing is subscribed on the ROS side until a client subscribes; then at most max_rate_hz per topic."""
    from std_msgs.msg import String

    from avplug_msgs_py.qos import LATCHED_QOS

    pub = ros_node.node.create_publisher(String, names.EXECUTIVE_STATUS_TOPIC, LATCHED_QOS)
    ros_node.node.create_timer(0.02, lambda: pub.publish(String(data='{"state": "live"}')))  # 50 Hz
    live, _host, port = _start_live(node_processes, '-p', 'max_rate_hz:=2.0')
    assert live.wait_for_log(f'advertising {names.EXECUTIVE_STATUS_TOPIC}', START_S), live.log_text()
    ros_node.spin_for(1.5)
    assert ros_node.node.get_subscriptions_info_by_topic(names.EXECUTIVE_STATUS_TOPIC) == []

    client = FoxgloveClient(f'ws://127.0.0.1:{port}', {names.EXECUTIVE_STATUS_TOPIC})
    try:
        assert ros_node.spin_until(lambda: client.messages(names.EXECUTIVE_STATUS_TOPIC)
                                   or not client.errors.empty(), DATA_S), live.log_text()
        first = client.messages(names.EXECUTIVE_STATUS_TOPIC)[0][0]
        ros_node.spin_for(3.0)
        times = [t for t, _ in client.messages(names.EXECUTIVE_STATUS_TOPIC)]
        assert ros_node.node.get_subscriptions_info_by_topic(names.EXECUTIVE_STATUS_TOPIC)
    finally:
        client.close()
    span_s = (times[-1] - first) / 1e9
    assert len(times) <= 2.0 * span_s + 2, (len(times), span_s)  # 2 Hz, not the publisher's 50 Hz
    assert all(b - a >= 0.45e9 for a, b in zip(times, times[1:])), times
    # the client left: the ROS subscription goes again
    assert ros_node.spin_until(
        lambda: not ros_node.node.get_subscriptions_info_by_topic(names.EXECUTIVE_STATUS_TOPIC), 20.0)
    assert live.stop(timeout_s=20.0) == 0


@pytest.mark.integration
def test_live_picks_up_topics_that_appear_later(node_processes, ros_node):
    """A topic published after the live view (and its client) started is advertised and delivered; a late channel
    nobody subscribed to is advertised again ``READVERTISE_TRIES`` times (the SDK race workaround), then no more."""
    from geometry_msgs.msg import PoseArray, PoseStamped
    from rclpy.serialization import deserialize_message

    from avplug_msgs_py.qos import LATCHED_QOS

    live, _host, port = _start_live(node_processes, '-p', 'startup_wait_s:=0.0')
    client = FoxgloveClient(f'ws://127.0.0.1:{port}', {names.CHOSEN_VIEW_TOPIC})
    try:
        assert ros_node.spin_until(lambda: client.channel(live_view.TRANSFORMS_TOPIC) is not None, DATA_S)
        assert client.channel(names.CHOSEN_VIEW_TOPIC) is None
        chosen = PoseStamped()
        chosen.header.frame_id = names.WORLD_FRAME
        chosen.pose.position.z = 0.42
        chosen.pose.orientation.w = 1.0
        ros_node.node.create_publisher(PoseStamped, names.CHOSEN_VIEW_TOPIC, LATCHED_QOS).publish(chosen)
        ros_node.node.create_publisher(PoseArray, names.CANDIDATE_VIEWS_TOPIC, LATCHED_QOS).publish(PoseArray())
        assert ros_node.spin_until(lambda: client.messages(names.CHOSEN_VIEW_TOPIC) or not client.errors.empty(),
                                   DATA_S), live.log_text()
        got = deserialize_message(client.messages(names.CHOSEN_VIEW_TOPIC)[0][1], PoseStamped)
        assert got.pose.position.z == pytest.approx(0.42)
        from avplug_nodes.avplug_live_node import READVERTISE_S, READVERTISE_TRIES

        most = 1 + READVERTISE_TRIES
        assert ros_node.spin_until(lambda: client.advertised.count(names.CANDIDATE_VIEWS_TOPIC) >= most,
                                   20.0 + 10 * most * READVERTISE_S), client.advertised
        ros_node.spin_for(3.0 * READVERTISE_S)
        assert client.advertised.count(names.CANDIDATE_VIEWS_TOPIC) == most, client.advertised
        assert 1 <= client.advertised.count(names.CHOSEN_VIEW_TOPIC) <= most, client.advertised
    finally:
        client.close()
    assert live.stop(timeout_s=20.0) == 0


@pytest.mark.integration
@pytest.mark.parametrize('port', ['-5', '70000'])
def test_live_malformed_port_exits_2_with_one_line(port):
    result = subprocess.run([console_script('avplug_live'), '--ros-args', '-p', f'port:={port}'],
                            capture_output=True, text=True, timeout=START_S)
    assert result.returncode == 2, result.stdout + result.stderr
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert lines == ['avplug_live: parameter port: must be in [0, 65535]'], result.stderr


@pytest.mark.integration
def test_live_busy_port_exits_2_with_one_line():
    with socket.socket() as busy:
        busy.bind(('127.0.0.1', 0))
        busy.listen()
        port = busy.getsockname()[1]
        result = subprocess.run([console_script('avplug_live'), '--ros-args', '-p', f'port:={port}'],
                                capture_output=True, text=True, timeout=START_S)
    assert result.returncode == 2, result.stdout + result.stderr
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f'avplug_live: parameter port: cannot serve on 127.0.0.1:{port}')
    assert 'in use' in lines[0], lines
