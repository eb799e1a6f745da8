"""`avplug-bag`: record / play / info of rosbag2 folders with MCAP storage (Jazzy's default), via ``rosbags``.

Format: a rosbag2 folder (``metadata.yaml`` version 9 + one ``.mcap`` file) written by ``rosbags.rosbag2.Writer``, then
rewritten on close by the official ``mcap`` writer with real CRCs and each channel's ``topic_type_hash``
(``add_crcs_and_type_hashes``), as rosbag2 itself writes them.
Payloads are the CDR bytes of ``rclpy.serialization.serialize_message`` (or the raw bytes a subscription received),
stored untouched, so a read gives back the exact bytes and header stamps. Each connection carries the ROS 2 type name
(``sensor_msgs/msg/Image``), the message definition and RIHS01 type hash from the rosbags Jazzy typestore (what
``ros2 bag`` and Foxglove need to decode) and the offered QoS profiles of the recorded publishers. The bag's
timestamps are receive times (ns of the recorder's ROS clock: simulated time under ``use_sim_time``, from ``/clock``);
header stamps stay inside the payloads.

TF without tf2 wheels: when the camera pose is among the recorded topics, the recorder writes ``/tf_static`` (the ``static_transforms`` parameter, default
``world -> worksurface`` identity) once, and ``/tf`` (``world -> wrist_camera_optical_frame``, stamped with the pose's
header stamp) for every new camera pose on ``/wrist_camera/pose``, as ``tf2_msgs/msg/TFMessage`` serialized through the
rosbags Jazzy typestore, so Foxglove / RViz / ``ros2 bag play`` can place ``/wrist_camera/points`` in ``world``.
``play`` publishes ``/clock`` (``rosgraph_msgs/Clock``) on the bag's timeline, so nodes run with ``use_sim_time``
see the recorded time at any ``--rate``; topics whose type has no Python message class here (``/tf``) are skipped.

Commands:
  avplug-bag record --out DIR [--topics T ...] [--duration S] [--max-messages N]
                                                (SIGINT / SIGTERM close the bag properly)
  avplug-bag play BAG [--rate R] [--topics T ...] [--loop yes|no] [--wait-for-subscribers N] [--clock yes|no]
  avplug-bag info BAG

Library: ``BagWriter``, ``read_bag(path, topics=None) -> iterator of (topic, msg, t_ns)``, ``read_bag_raw``,
``bag_info``, ``format_info``, ``BagRecorder`` (an rclpy node), ``play_bag``, ``message_definition`` (the ros2msg
schema text of a type, shared with the live view).
"""
from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Optional, Sequence

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from avplug_msgs_py import names
from avplug_nodes import shutdown
from avplug_nodes.node_runner import run_node, steady_timer
from avplug_nodes.tools.cli import OneLineArgumentParser, int_at_least, positive_float

NS_PER_S = 1_000_000_000
_TYPESTORE = None


def typestore():
    """The rosbags typestore of ROS 2 Jazzy (message definitions and type hashes of the standard interfaces)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


# written by the recorder itself from the camera pose (no tf2 here), never subscribed to
TF_TOPICS = (names.TF_TOPIC, names.TF_STATIC_TOPIC)
TF_MESSAGE_TYPE = 'tf2_msgs/msg/TFMessage'
DEFAULT_STATIC_TRANSFORMS = (f'{names.WORLD_FRAME} {names.WORKSURFACE_FRAME} 0 0 0 0 0 0 1',)


def default_record_topics() -> list[str]:
    """Every topic constant of ``avplug_msgs_py.names`` (``*_TOPIC``), in the order they are declared, but the TF
    topics (the recorder writes those itself, ``TF_TOPICS``)."""
    return [v for k, v in vars(names).items()
            if k.endswith('_TOPIC') and isinstance(v, str) and v not in TF_TOPICS]


# --- TF messages without tf2 wheels: CDR through the rosbags typestore ---------------------------------------
def parse_static_transform(text: str) -> tuple[str, str, tuple[float, ...], tuple[float, ...]]:
    """``'parent child x y z qx qy qz qw'`` (metres, unit quaternion) -> (parent, child, xyz, xyzw);
    ValueError naming what is wrong."""
    parts = str(text).split()
    if len(parts) != 9:
        raise ValueError(f"static transform {text!r}: expected 'parent child x y z qx qy qz qw' (9 fields)")
    try:
        vals = [float(v) for v in parts[2:]]
    except ValueError:
        raise ValueError(f'static transform {text!r}: x y z qx qy qz qw must be numbers') from None
    q = vals[3:]
    norm = sum(v * v for v in q) ** 0.5
    if not all(abs(v) < float('inf') for v in vals) or abs(norm - 1.0) > 1e-3:
        raise ValueError(f'static transform {text!r}: the quaternion must be finite and of unit length '
                         f'(|q| = {norm:.4f})')
    return parts[0], parts[1], tuple(vals[:3]), tuple(v / norm for v in q)


def tf_message_cdr(transforms: Sequence[tuple[str, str, int, Sequence[float], Sequence[float]]]) -> bytes:
    """A ``tf2_msgs/msg/TFMessage`` as CDR bytes: one ``TransformStamped`` per (parent, child, stamp_ns,
    translation xyz in metres, rotation quaternion xyzw), serialized by the rosbags Jazzy typestore."""
    ts = typestore()
    Time = ts.types['builtin_interfaces/msg/Time']
    Header = ts.types['std_msgs/msg/Header']
    Vector3 = ts.types['geometry_msgs/msg/Vector3']
    Quaternion = ts.types['geometry_msgs/msg/Quaternion']
    Transform = ts.types['geometry_msgs/msg/Transform']
    TransformStamped = ts.types['geometry_msgs/msg/TransformStamped']
    out = []
    for parent, child, stamp_ns, xyz, q in transforms:
        sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
        out.append(TransformStamped(
            header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=str(parent)), child_frame_id=str(child),
            transform=Transform(translation=Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                                rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))))
    msg = ts.types[TF_MESSAGE_TYPE](transforms=out)
    return bytes(ts.serialize_cdr(msg, TF_MESSAGE_TYPE))


def camera_tf_cdr(pose_stamped) -> tuple[int, bytes]:
    """An rclpy ``geometry_msgs/PoseStamped`` of the camera (CAMERA_POSE_TOPIC, in its header frame) -> (stamp_ns,
    the ``/tf`` TFMessage CDR of header frame -> CAMERA_OPTICAL_FRAME at the pose's stamp); the pose is read and
    checked as the live view reads it (``live_view.camera_transform``: ValueError for a non-finite pose or a
    quaternion far from unit length)."""
    from avplug_nodes.live_view import camera_transform

    tf = camera_transform(pose_stamped)
    return tf.stamp_ns, tf_message_cdr([(tf.parent, tf.child, tf.stamp_ns, tf.translation, tf.rotation)])


def type_name_of(msg_or_class) -> str:
    """ROS 2 type name of a message instance or class: ``sensor_msgs.msg.Image`` -> ``sensor_msgs/msg/Image``."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    return f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'


def message_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text of a standard Jazzy type as rosbag2 stores it in MCAP (the type's .msg, then each
    nested type's after a line of 80 ``=`` and ``MSG: pkg/Name``); what the bags and the live view (``avplug_live``)
    give Foxglove to decode CDR payloads. ValueError when the Jazzy typestore does not know the type."""
    ts = typestore()
    if type_name not in ts.fielddefs:
        raise ValueError(f'{type_name!r} is not a standard ROS 2 Jazzy interface (no message definition)')
    return ts.generate_msgdef(type_name, ros_version=2)[0]


def message_class(type_name: str):
    """``sensor_msgs/msg/Image`` -> the rclpy message class; ValueError naming the type when it is not installed."""
    parts = type_name.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        raise ValueError(f'not a ROS 2 message type name: {type_name!r} (expected pkg/msg/Name)')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError):
        raise ValueError(f'message type {type_name!r} is not installed in this environment') from None


# --- QoS: rclpy <-> rosbags (both use the rmw enum values) -------------------------------------------------------
def _ns_to_qostime(ns: int) -> QosTime:
    sec, nsec = divmod(int(ns), NS_PER_S)
    return QosTime(sec, nsec)


def rclpy_qos_to_bag(profile) -> Qos:
    """An ``rclpy.qos.QoSProfile`` -> the rosbags ``Qos`` stored in metadata.yaml / the MCAP channel."""
    return Qos(
        QosHistory(int(profile.history)), int(profile.depth), QosReliability(int(profile.reliability)),
        QosDurability(int(profile.durability)), _ns_to_qostime(profile.deadline.nanoseconds),
        _ns_to_qostime(profile.lifespan.nanoseconds), QosLiveliness(int(profile.liveliness)),
        _ns_to_qostime(profile.liveliness_lease_duration.nanoseconds),
        bool(profile.avoid_ros_namespace_conventions))


def bag_qos_to_rclpy(profiles: Sequence[Qos]):
    """Recorded offered QoS -> the profile to republish with (reliability, durability, history and depth kept;
    reliable + transient local when any recorded publisher was latched, so a latched topic replays latched)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    if not profiles:
        return QoSProfile(depth=10)
    latched = any(p.durability == QosDurability.TRANSIENT_LOCAL for p in profiles)
    reliable = all(p.reliability == QosReliability.RELIABLE for p in profiles) or latched
    depth = max(1, max(int(p.depth) for p in profiles))
    keep_all = any(p.history == QosHistory.KEEP_ALL for p in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def subscription_qos_for(offered) -> object:
    """The profile a recorder subscribes with, given the publishers' offered rclpy profiles (rosbag2's rule: reliable
    only when every publisher is reliable, transient local only when every one is), deep enough for bursts."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    offered = list(offered)
    reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


# --- writing ---------------------------------------------------------------------------------------------------
class BagWriter:
    """Writes a rosbag2 folder (version 9, MCAP). Thread-safe; use as a context manager or call ``close()``.

    ``add_topic(topic, type_name, qos_profiles=())`` declares a connection (qos profiles: rclpy QoSProfile or rosbags
    Qos); ``write(topic, data, t_ns)`` stores serialized CDR bytes; ``write_message(topic, msg, t_ns)`` serializes a
    message (declaring the topic on first use).
    """

    def __init__(self, path, custom_data: Optional[dict] = None):
        self.path = Path(path)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        for k, v in (custom_data or {}).items():
            self._writer.set_custom_data(str(k), str(v))
        self._writer.open()
        self._connections: dict[str, object] = {}
        self._types: dict[str, str] = {}
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.closed = False

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def add_topic(self, topic: str, type_name: str, qos_profiles: Iterable = ()) -> None:
        """Declare a topic; ValueError for a second declaration or a type the Jazzy typestore does not know."""
        ts = typestore()
        if type_name not in ts.fielddefs:
            raise ValueError(f'type {type_name!r} of topic {topic!r} is not a standard ROS 2 Jazzy interface '
                             '(no message definition to store)')
        msgdef = message_definition(type_name)
        qos = [q if isinstance(q, Qos) else rclpy_qos_to_bag(q) for q in qos_profiles]
        with self._lock:
            if topic in self._connections:
                raise ValueError(f'topic {topic!r} is already declared in {self.path}')
            self._connections[topic] = self._writer.add_connection(topic, type_name, msgdef=msgdef,
                                                                   rihs01=ts.hash_rihs01(type_name),
                                                                   offered_qos_profiles=qos)
            self._types[topic] = type_name
            self.counts[topic] = 0

    def write(self, topic: str, data: bytes, t_ns: int) -> None:
        """Store serialized bytes on a declared topic at bag time ``t_ns`` (int nanoseconds)."""
        with self._lock:
            if self.closed:
                return
            self._writer.write(self._connections[topic], int(t_ns), bytes(data))
            self.counts[topic] += 1

    def write_message(self, topic: str, msg, t_ns: int, qos_profiles: Iterable = ()) -> None:
        from rclpy.serialization import serialize_message

        if topic not in self._connections:
            self.add_topic(topic, type_name_of(msg), qos_profiles)
        self.write(topic, serialize_message(msg), t_ns)

    def close(self) -> None:
        """Write the MCAP summary and metadata.yaml, then give the file real CRCs and ``topic_type_hash`` channel
        metadata (``add_crcs_and_type_hashes``); idempotent."""
        with self._lock:
            if not self.closed:
                self.closed = True
                self._writer.close()
                for mcap_file in self.path.glob('*.mcap'):
                    add_crcs_and_type_hashes(mcap_file)

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def add_crcs_and_type_hashes(mcap_path) -> None:
    """Rewrite an MCAP file (as ``rosbags`` writes it: every CRC 0, no type hash) with the official ``mcap`` writer:
    CRC-32 of every chunk, of the data section and of the summary, so ``validate_crcs`` checks something, and each
    channel's ``topic_type_hash`` (the RIHS01 hash of its type, from the Jazzy typestore) as rosbag2 writes it.
    Schemas, channels (their other metadata too), messages in their stored order, log / publish times and the
    file's metadata records are kept. The new file replaces the old one atomically."""
    import os

    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer as McapFileWriter

    src = Path(mcap_path)
    tmp = src.with_name(src.name + '.tmp')
    ts = typestore()
    with open(src, 'rb') as f_in, open(tmp, 'wb') as f_out:
        reader = make_reader(f_in)
        header = reader.get_header()
        summary = reader.get_summary()
        out = McapFileWriter(f_out, compression=CompressionType.NONE, enable_crcs=True, enable_data_crcs=True)
        out.start(profile=header.profile, library=header.library)
        schema_ids = {sid: out.register_schema(sc.name, sc.encoding, sc.data)
                      for sid, sc in sorted(summary.schemas.items())}
        channel_ids = {}
        for cid, ch in sorted(summary.channels.items()):
            metadata = dict(ch.metadata)
            type_name = summary.schemas[ch.schema_id].name
            if type_name in ts.fielddefs:
                metadata.setdefault('topic_type_hash', ts.hash_rihs01(type_name))
            channel_ids[cid] = out.register_channel(ch.topic, ch.message_encoding, schema_ids[ch.schema_id],
                                                    metadata)
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            out.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time,
                            message.sequence)
        for record in reader.iter_metadata():
            out.add_metadata(record.name, dict(record.metadata))
        out.finish()
    os.replace(tmp, src)


# --- reading ---------------------------------------------------------------------------------------------------
def read_bag_raw(path, topics: Optional[Iterable[str]] = None) -> Iterator[tuple[str, str, bytes, int]]:
    """(topic, type_name, serialized bytes, t_ns) in bag-time order, optionally only ``topics``."""
    wanted = None if topics is None else set(topics)
    with Reader(Path(path)) as reader:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not conns:
            return
        for conn, t_ns, data in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, bytes(data), int(t_ns)


def read_bag(path, topics: Optional[Iterable[str]] = None) -> Iterator[tuple[str, object, int]]:
    """(topic, message, t_ns) in bag-time order, optionally only ``topics``: an rclpy message, or for a type with no
    Python class installed (``tf2_msgs/msg/TFMessage`` here) the rosbags typestore's dataclass of it."""
    from rclpy.serialization import deserialize_message

    classes: dict[str, object] = {}
    for topic, type_name, data, t_ns in read_bag_raw(path, topics):
        if type_name not in classes:
            try:
                classes[type_name] = message_class(type_name)
            except ValueError:
                classes[type_name] = None
        cls = classes[type_name]
        if cls is None:
            yield topic, typestore().deserialize_cdr(data, type_name), t_ns
        else:
            yield topic, deserialize_message(data, cls), t_ns


def header_stamp_ns(data: bytes) -> int:
    """Header stamp (int ns) of a serialized message whose first field is ``std_msgs/Header`` (Image, PointCloud2,
    CameraInfo, PoseStamped, ...), read from the CDR bytes without deserializing the payload (cheap for images)."""
    import struct

    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError('not a CDR payload (bad encapsulation header)')
    sec, nanosec = struct.unpack_from('<iI' if data[1] == 1 else '>iI', data, 4)
    return sec * NS_PER_S + nanosec


@dataclass
class TopicInfo:
    name: str
    type_name: str
    count: int
    qos: list = field(default_factory=list)


def bag_info(path) -> dict:
    """Summary of a bag: {'path', 'storage', 'duration_s', 'start_ns', 'end_ns', 'message_count', 'size_bytes',
    'topics': [TopicInfo ...]} (counts from the bag's index)."""
    path = Path(path)
    with Reader(path) as reader:
        topics = []
        for c in reader.connections:
            topics.append(TopicInfo(c.topic, c.msgtype, int(c.msgcount), list(c.ext.offered_qos_profiles)))
        count = int(reader.message_count)
        start = int(reader.start_time) if count else 0
        end = int(reader.end_time) - 1 if count else 0  # rosbags end_time is one past the last message
    files = [path] if path.is_file() else sorted(path.iterdir())
    return {'path': str(path), 'storage': 'mcap', 'duration_s': (end - start) / 1e9 if count else 0.0,
            'start_ns': start, 'end_ns': end, 'message_count': count,
            'size_bytes': int(sum(f.stat().st_size for f in files if f.is_file())), 'topics': topics}


def format_info(info: dict) -> str:
    """Text like ``ros2 bag info``: files, duration, start/end, message count, one line per topic."""
    def stamp(ns: int) -> str:
        return f'{time.strftime("%b %d %Y %H:%M:%S", time.localtime(ns / 1e9))}.{ns % NS_PER_S:09d} ({ns / 1e9:.9f})'

    lines = [
        f'Files:             {info["path"]}',
        f'Bag size:          {info["size_bytes"] / 1e6:.3f} MB',
        f'Storage id:        {info["storage"]}',
        f'Duration:          {info["duration_s"]:.9f}s',
        f'Start:             {stamp(info["start_ns"])}',
        f'End:               {stamp(info["end_ns"])}',
        f'Messages:          {info["message_count"]}',
        'Topic information:' + ('' if info['topics'] else ' (none)'),
    ]
    width = max((len(t.name) for t in info['topics']), default=0)
    for i, t in enumerate(info['topics']):
        durability = ('transient_local' if any(q.durability == QosDurability.TRANSIENT_LOCAL for q in t.qos)
                      else 'volatile')
        reliability = ('best_effort' if any(q.reliability == QosReliability.BEST_EFFORT for q in t.qos)
                       else 'reliable')
        lines.append(f'  Topic: {t.name:<{width}} | Type: {t.type_name} | Count: {t.count} | '
                     f'Serialization Format: cdr | QoS: {reliability}, {durability}')
    return '\n'.join(lines)


# --- recording over the graph -------------------------------------------------------------------------------------
_RECORDER_CLASS = None


def _make_recorder_class():
    global _RECORDER_CLASS
    if _RECORDER_CLASS is None:
        _RECORDER_CLASS = _define_recorder_class()
    return _RECORDER_CLASS


def _define_recorder_class():
    from rclpy.node import Node

    class BagRecorder(Node):
        """Subscribes (raw bytes) to the requested topics as their publishers appear and writes every message at
        its receive time. Types and offered QoS come from the graph; topics are re-discovered every 0.5 s."""

        def __init__(self, writer: BagWriter, topics: Sequence[str], node_name: str = 'avplug_bag_recorder',
                     context=None, max_messages: Optional[int] = None):
            super().__init__(node_name, context=context)
            self.writer = writer
            self.max_messages = max_messages
            self.total = 0
            self.topics = list(dict.fromkeys(topics))
            self._subs: dict[str, object] = {}
            self._skipped: set[str] = set()
            self.declare_parameter('discovery_period_s', 0.5)
            self.declare_parameter('write_tf', True)
            self.declare_parameter('static_transforms', list(DEFAULT_STATIC_TRANSFORMS))
            # /tf comes from the camera pose: written when the pose is recorded (``--topics`` without it: no TF)
            self.write_tf = bool(self.get_parameter('write_tf').value) and names.CAMERA_POSE_TOPIC in self.topics
            # ValueError (-> a one-line parameter error) for a malformed entry, before anything is written
            try:
                self._static = [parse_static_transform(t) for t in self.get_parameter('static_transforms').value]
            except ValueError as exc:
                from avplug_nodes.node_runner import ParameterError

                raise ParameterError(f'parameter static_transforms: {exc}') from None
            self._static_written = False
            self._matched: set[str] = set()
            self._tf_stamps: dict[int, None] = {}  # the camera pose stamps already in /tf (the newest 256)
            self._pose_class = None
            if self.write_tf:
                from avplug_msgs_py.qos import TF_QOS, TF_STATIC_QOS

                self.topics = [t for t in self.topics if t not in TF_TOPICS]
                for topic, static in ((names.TF_STATIC_TOPIC, True), (names.TF_TOPIC, False)):
                    if not self.writer.has_topic(topic):
                        self.writer.add_topic(topic, TF_MESSAGE_TYPE, [TF_STATIC_QOS if static else TF_QOS])
            self._discover()
            steady_timer(self, float(self.get_parameter('discovery_period_s').value), self._discover)

        def _discover(self) -> None:
            for topic, sub in self._subs.items():  # 'matched': the subscription has a publisher (the launcher waits
                if topic not in self._matched and sub.get_publisher_count() > 0:  # for the camera's, run_graph.sh)
                    self._matched.add(topic)
                    self.get_logger().info(f'matched {topic}')
            graph = dict(self.get_topic_names_and_types())
            for topic in self.topics:
                if topic in self._subs or topic in self._skipped or topic not in graph:
                    continue
                pubs = self.get_publishers_info_by_topic(topic)
                if not pubs:
                    continue
                types = graph[topic]
                if len(types) != 1:
                    self._skipped.add(topic)
                    self.get_logger().warning(f'not recording {topic}: several types on the graph {types}')
                    continue
                type_name = types[0]
                try:
                    cls = message_class(type_name)
                    offered = [p.qos_profile for p in pubs]
                    if not self.writer.has_topic(topic):
                        self.writer.add_topic(topic, type_name, offered)
                except ValueError as exc:
                    self._skipped.add(topic)
                    self.get_logger().warning(f'not recording {topic}: {exc}')
                    continue
                qos = subscription_qos_for(offered)
                self._subs[topic] = self.create_subscription(
                    cls, topic, lambda data, t=topic: self._on_message(t, data), qos, raw=True)
                self.get_logger().info(f'recording {topic} ({type_name})')

        def _on_message(self, topic: str, data: bytes) -> None:
            if self.max_messages is not None and self.total >= self.max_messages:
                return
            t_ns = self.get_clock().now().nanoseconds
            if self.write_tf and not self._static_written:
                self.write_static_transforms(t_ns)
            self.writer.write(topic, data, t_ns)
            self.total += 1
            if self.writer.counts[topic] == 1:
                self.get_logger().info(f'first message on {topic}')
            if topic not in self._matched:  # a message came: matched, even while a flood of them starves the timer
                self._matched.add(topic)
                self.get_logger().info(f'matched {topic}')
            if self.write_tf and topic == names.CAMERA_POSE_TOPIC:
                self._write_camera_tf(data, t_ns)

        def write_static_transforms(self, t_ns: int) -> None:
            """/tf_static once (at the first recorded message, so a sim-time bag has it at sim time)."""
            self._static_written = True
            self.writer.write(names.TF_STATIC_TOPIC, tf_message_cdr(
                [(parent, child, t_ns, xyz, q) for parent, child, xyz, q in self._static]), t_ns)

        def _write_camera_tf(self, data: bytes, t_ns: int) -> None:
            from rclpy.serialization import deserialize_message

            if self._pose_class is None:
                self._pose_class = message_class('geometry_msgs/msg/PoseStamped')
            try:
                stamp_ns, cdr = camera_tf_cdr(deserialize_message(data, self._pose_class))
            except Exception as exc:  # noqa: BLE001 - a foreign type on the pose topic: record it, no /tf
                self.get_logger().warning(f'no /tf from a {names.CAMERA_POSE_TOPIC} message: {exc}',
                                          throttle_duration_sec=10.0)
                return
            if stamp_ns not in self._tf_stamps:  # sim_bridge's idle re-publication repeats a stamp
                self._tf_stamps[stamp_ns] = None
                if len(self._tf_stamps) > 256:
                    self._tf_stamps.pop(next(iter(self._tf_stamps)))
                self.writer.write(names.TF_TOPIC, cdr, t_ns)

        @property
        def done(self) -> bool:
            return self.max_messages is not None and self.total >= self.max_messages

        @property
        def subscribed_topics(self) -> list[str]:
            return list(self._subs)

    return BagRecorder


def __getattr__(name: str):
    # BagRecorder is built lazily so that importing this module (read_bag, BagWriter) does not need rclpy's Node
    if name == 'BagRecorder':
        return _make_recorder_class()
    raise AttributeError(name)


def _record(args) -> int:
    out = Path(args.out)
    if out.exists():
        print(f'avplug-bag record: {out} exists already, not overwriting', file=sys.stderr)
        return 2
    topics = args.topics or default_record_topics()
    # the bag exists before anything can stop the recorder (the whole command runs inside shutdown.deferred(), see
    # avplug_nodes.entry_points), so a stop at any moment leaves a readable bag with what was recorded
    writer = BagWriter(out)
    deadline = None if args.duration is None else time.monotonic() + args.duration

    def make_node():
        node = _make_recorder_class()(writer, topics, max_messages=args.max_messages)
        node.get_logger().info(f'recording to {out}: {len(topics)} topics requested')
        return node

    def record(node, executor) -> int:
        while (not shutdown.requested() and node.context.ok() and not node.done
               and (deadline is None or time.monotonic() < deadline)):
            executor.spin_once(timeout_sec=0.1)
        return 0

    def close(node) -> None:
        writer.close()  # the MCAP summary and metadata.yaml: the bag is readable after Ctrl-C
        node.get_logger().info(f'bag closed: {out} ({sum(writer.counts.values())} messages)')

    try:
        code = run_node(make_node, args.ros_args, name='avplug-bag record', spin=record, on_exit=close)
    finally:
        writer.close()  # also when the node never came up
    print(f'avplug-bag: wrote {out} ({sum(writer.counts.values())} messages)', flush=True)
    return code


# --- playback ---------------------------------------------------------------------------------------------------
def play_bag(node, path, rate: float = 1.0, topics: Optional[Iterable[str]] = None, loop: bool = False,
             wait_for_subscribers: int = 0, wait_timeout_s: float = 10.0, should_stop=lambda: False,
             clock: bool = True, clock_period_s: float = 0.02) -> int:
    """Republish a bag's messages from ``node`` at recorded timing / ``rate`` (0 = as fast as possible, in order),
    with the recorded QoS (latched topics latched). Publishers are created for every topic first (a topic whose type
    has no Python class here, e.g. ``/tf``, is skipped with one log line); with ``wait_for_subscribers`` N it then
    waits (at most ``wait_timeout_s``) until the publishers have N matched subscriptions in total, ``/clock``'s
    included (so the first messages are not lost to DDS discovery).

    ``clock``: also publish ``/clock`` on the bag's timeline (rosbag2's ``--clock``): the bag time of each message
    just before it, and every ``clock_period_s`` of wall time in between (the bag time reached at ``rate``; never past
    the next message), so a node with ``use_sim_time`` sees the recorded time at any rate. A ``/clock`` recorded in
    the bag is not replayed then (this one replaces it). Returns the number of messages published."""
    from rosgraph_msgs.msg import Clock

    from avplug_msgs_py.qos import CLOCK_QOS
    from avplug_msgs_py.stamps import ns_to_stamp

    info = bag_info(path)
    wanted = None if topics is None else set(topics)
    publishers = {}
    for t in info['topics']:
        if wanted is not None and t.name not in wanted:
            continue
        if clock and t.name == names.CLOCK_TOPIC:
            continue
        try:
            cls = message_class(t.type_name)
        except ValueError as exc:
            node.get_logger().info(f'not playing {t.name}: {exc}')
            continue
        publishers[t.name] = node.create_publisher(cls, t.name, bag_qos_to_rclpy(t.qos))
    clock_pub = node.create_publisher(Clock, names.CLOCK_TOPIC, CLOCK_QOS) if clock else None

    def publish_clock(t_ns: int) -> None:
        if clock_pub is not None:
            clock_pub.publish(Clock(clock=ns_to_stamp(int(t_ns))))

    if wait_for_subscribers > 0:
        deadline = time.monotonic() + wait_timeout_s
        while time.monotonic() < deadline and not should_stop():
            matched = sum(p.get_subscription_count() for p in publishers.values())
            if clock_pub is not None:
                matched += clock_pub.get_subscription_count()  # the nodes on simulated time
            if matched >= wait_for_subscribers:
                break
            time.sleep(0.02)
    node.get_logger().info(f'playing {path}: {len(publishers)} topics at rate {rate:g}'
                           + (', publishing /clock' if clock else ''))
    published = 0
    while True:
        wall0 = time.monotonic()
        t0 = None
        for topic, _type, data, t_ns in read_bag_raw(path, publishers.keys()):
            if should_stop():
                return published
            if t0 is None:
                t0 = t_ns
            if rate > 0:
                # sleep in small slices so a stop request is honoured promptly; /clock ticks on the bag timeline
                target = wall0 + (t_ns - t0) / 1e9 / rate
                while (delay := target - time.monotonic()) > 0 and not should_stop():
                    time.sleep(min(delay, clock_period_s if clock else 0.05))
                    if clock:
                        elapsed_ns = (time.monotonic() - wall0) * 1e9 * rate
                        publish_clock(min(t0 + int(elapsed_ns), t_ns))
            publish_clock(t_ns)
            publishers[topic].publish(data)
            published += 1
        if not loop or t0 is None:
            return published


def _play(args) -> int:
    if args.rate < 0:
        print(f'avplug-bag play: --rate must be >= 0, got {args.rate}', file=sys.stderr)
        return 2
    try:
        info = bag_info(args.bag)
    except Exception as exc:  # noqa: BLE001 - any unreadable bag is a one-line CLI error
        print(f'avplug-bag play: cannot read {args.bag}: {exc}', file=sys.stderr)
        return 2
    if args.topics:
        missing = sorted(set(args.topics) - {t.name for t in info['topics']})
        if missing:
            print(f'avplug-bag play: topics not in the bag: {" ".join(missing)}', file=sys.stderr)
            return 2
    count = [0]

    def make_node():
        import rclpy

        return rclpy.create_node('avplug_bag_player')

    def play(node, executor) -> int:
        def should_stop() -> bool:
            return shutdown.requested() or not node.context.ok()

        # publishing needs no spinning; the executor only services the node's own graph events in between
        count[0] = play_bag(node, args.bag, rate=args.rate, topics=args.topics or None, loop=args.loop == 'yes',
                            wait_for_subscribers=args.wait_for_subscribers, wait_timeout_s=args.wait_timeout,
                            should_stop=should_stop, clock=args.clock == 'yes')
        # keep latched data available a moment for late subscribers before the publishers go away
        deadline = time.monotonic() + args.linger
        while time.monotonic() < deadline and not should_stop():
            executor.spin_once(timeout_sec=0.05)
        return 0

    code = run_node(make_node, args.ros_args, name='avplug-bag play', spin=play)
    print(f'avplug-bag: published {count[0]} messages from {args.bag}', flush=True)
    return code


def _info(args) -> int:
    try:
        info = bag_info(args.bag)
    except Exception as exc:  # noqa: BLE001
        print(f'avplug-bag info: cannot read {args.bag}: {exc}', file=sys.stderr)
        return 2
    print(format_info(info))
    return 0


# --- CLI ---------------------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineArgumentParser(prog='avplug-bag',
                                   description='rosbag2 (MCAP) record / play / info for the AVPLUG graph')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', parser_class=OneLineArgumentParser)
    sub.required = True
    rec = sub.add_parser('record', help='record topics of the graph into a new bag folder')
    rec.add_argument('--out', required=True, help='bag folder to create (must not exist)')
    rec.add_argument('--topics', nargs='+', default=None,
                     help='topics to record (default: every topic of avplug_msgs_py.names)')
    rec.add_argument('--duration', type=positive_float, default=None,
                     help='stop after S seconds (default: until Ctrl-C)')
    rec.add_argument('--max-messages', type=int_at_least(1), default=None, metavar='N',
                     help='stop after N messages in total (scripted captures)')
    play = sub.add_parser('play', help='republish a bag on the graph')
    play.add_argument('bag')
    play.add_argument('--rate', type=float, default=1.0, help='time scale; 0 = as fast as possible, in order')
    play.add_argument('--topics', nargs='+', default=None)
    play.add_argument('--loop', choices=['yes', 'no'], nargs='?', const='yes', default='no')
    play.add_argument('--wait-for-subscribers', type=int_at_least(0), default=0, metavar='N',
                      help='before playing, wait until N subscriptions (summed over topics, /clock included) '
                           'have matched')
    play.add_argument('--wait-timeout', type=positive_float, default=10.0, metavar='S')
    play.add_argument('--clock', choices=['yes', 'no'], default='yes',
                      help='publish /clock on the bag timeline for nodes with use_sim_time (default yes)')
    play.add_argument('--linger', type=float, default=0.5, metavar='S',
                      help='keep the publishers up S seconds after the last message')
    info = sub.add_parser('info', help='topics, types, counts and duration of a bag')
    info.add_argument('bag')
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # --ros-args ... goes to rclpy untouched
    ros_args: list[str] = []
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        argv, ros_args = argv[:i], argv[i:]
    args = build_parser().parse_args(argv)
    args.ros_args = ['avplug-bag', *ros_args]
    if args.command == 'record':
        return _record(args)
    if args.command == 'play':
        return _play(args)
    return _info(args)


if __name__ == '__main__':
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    sys.exit(main())
