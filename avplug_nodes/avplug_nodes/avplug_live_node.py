"""avplug_live: the graph's live view in Foxglove, with no ROS install on the viewing side (a thin shell over
``avplug_nodes.live_view``).

A Foxglove WebSocket server (``foxglove-sdk``, subprotocol ``foxglove.sdk.v1``) on ``host:port`` — by default
``127.0.0.1:8765``: a robot's camera images and map are not served to the network unless ``host`` is set on purpose
(a non-loopback ``host`` logs a warning; an ssh tunnel to 127.0.0.1 is the safer way to view from elsewhere).
``port:=0`` picks a free port; the log line ``serving Foxglove WebSocket on ws://HOST:PORT`` names it.

Every ``discovery_period_s`` the node polls the graph for the ``topics`` it serves (default: every topic of the
graph, ``live_view.default_topics``), so topics that appear later are picked up. Each one on the graph (one type,
a standard Jazzy interface) is advertised as a channel: encoding ``cdr``, schema encoding ``ros2msg``, schema name
the ROS 2 type, schema text its concatenated .msg definitions as rosbag2 writes them into MCAP
(``tools.bag.message_definition``). A topic is subscribed (``raw=True``: the serialized bytes, forwarded untouched,
log time = receive time in ns) only while a Foxglove client subscribes to its channel, with the publishers' QoS
(reliable / transient local only when every publisher is, the recorder's rule: latched maps and plans arrive at
once); at most ``max_rate_hz`` messages per topic are forwarded (0 = all).

``live_view.TRANSFORMS_TOPIC`` (``/avplug/transforms``) is a ``foxglove.FrameTransforms`` channel: for every camera
pose on CAMERA_POSE_TOPIC (PoseStamped in ``world``), ``world -> wrist_camera_optical_frame`` at the pose's stamp,
with the ``static_transforms`` (default ``world -> worksurface`` identity, as the recorder's ``/tf_static``); the
fixed frames are also sent every second while a client listens. Foxglove's 3D panel so places the cloud, the maps,
the poses and the markers in ``world``.

Parameters (``LiveParams``; ``ros2 param describe /avplug_live port``): ``port``, ``host``, ``topics``,
``max_rate_hz``, ``static_transforms``, ``discovery_period_s``, ``message_backlog``, ``startup_wait_s``. A bad value,
or a port that cannot be bound, is one line naming the parameter and exit code 2. SIGINT / SIGTERM: exit 0 at any
moment, the server stopped (``node_runner.run_node``).

A race in foxglove-sdk 0.30.3, worked around: a channel advertised while a client is connected is recorded for that
client only after its advertisement is sent, so a client that subscribes at once (a loaded machine; 1-2 of 40 here)
is refused with 'Unknown channel ID'. The topics already on the graph at start become channels before the server
accepts clients (``startup_wait_s``); a channel advertised later that has no subscriber ``READVERTISE_S`` after is
advertised once more under a new id, and a refused client subscribes to that one (again, up to
``READVERTISE_TRIES`` times: an advertisement can lose the race again).
"""
from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from typing import Optional

import foxglove
from foxglove.channels import FrameTransformsChannel
from foxglove.websocket import ServerListener
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.serialization import deserialize_message

from avplug_msgs_py import names
from avplug_nodes.core.params import ParamError, check_fields, param
from avplug_nodes.live_view import (TRANSFORMS_TOPIC, RateLimiter, camera_transform, default_topics,
                                    foxglove_frame_transforms, is_loopback_host, static_transforms, with_stamp)
from avplug_nodes.node_runner import ParameterError, declare_params, run_node, steady_timer
from avplug_nodes.tools.bag import (DEFAULT_STATIC_TRANSFORMS, message_class, message_definition,
                                    parse_static_transform, subscription_qos_for)

READER_DEPTH = 5  # a live view wants the newest messages, not a backlog of 3.7 MB clouds
STATIC_RESEND_S = 1.0  # the fixed frames, again, while a client listens (one that joins later gets them too)
GRAPH_SETTLED_S = 0.5  # at start: the graph's topics are taken as discovered once unchanged this long
READVERTISE_S = 1.0  # a channel advertised while clients may be connected, with no subscriber after this: once more
# ... and again, up to this many times: each advertisement can lose the race (a fresh clone's client was refused
# twice in a row for one channel on a loaded machine, 1-2 in 40 once)
READVERTISE_TRIES = 5


@dataclass(frozen=True)
class LiveParams:
    """The live view's parameters."""

    port: int = param(8765, 'TCP port of the Foxglove WebSocket server; 0 = any free port (logged)', low=0,
                      high=65535)
    host: str = param('127.0.0.1', 'address the server listens on: loopback by default, so the camera and the map '
                      'are not served to the network; 0.0.0.0 = every interface (on purpose only)')
    topics: tuple[str, ...] = param(default_topics(), 'ROS topics served as Foxglove channels (advertised once on '
                                    'the graph, subscribed while a client subscribes)')
    max_rate_hz: float = param(10.0, 'at most this many messages per second per topic are forwarded; 0 = all',
                               low=0.0)
    static_transforms: tuple[str, ...] = param(DEFAULT_STATIC_TRANSFORMS, "fixed frames on the transforms channel, "
                                               "'parent child x y z qx qy qz qw' each (metres, unit quaternion)")
    discovery_period_s: float = param(0.5, 'how often the graph is polled for the served topics and the clients\' '
                                      'subscriptions are applied', low=0.0, low_open=True)
    message_backlog: int = param(32, 'messages buffered per client before the oldest is dropped', low=1)
    startup_wait_s: float = param(2.0, 'at start, how long at most to wait for the running graph\'s topics (until '
                                  'they stop changing) before clients can connect', low=0.0)

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.host.strip():
            raise ParamError('host', "must be an address or a host name, e.g. '127.0.0.1'")
        bad = [t for t in self.topics if not t.startswith('/') or t == TRANSFORMS_TOPIC]
        if bad:
            raise ParamError('topics', f'expected absolute topic names other than {TRANSFORMS_TOPIC}, got {bad}')
        for spec in self.static_transforms:
            try:
                parse_static_transform(spec)
            except ValueError as exc:
                raise ParamError('static_transforms', str(exc)) from None


@dataclass
class _Topic:
    """One ROS topic on the graph: its type, its Foxglove channel (None for the camera pose when it is only the
    transforms' source) and its subscription while one is wanted."""

    name: str
    type_name: str
    cls: type
    channel: Optional[foxglove.Channel]
    sub: object = None
    latched: bool = False
    recheck_at: Optional[float] = None  # monotonic s: advertised while clients may be connected (see _recheck)
    readvertise_left: int = READVERTISE_TRIES


class _SubscribeListener(ServerListener):
    """foxglove ServerListener: remembers which channels a client subscribed to (called on the server's thread;
    the node applies it on its own), so a latched topic is delivered again to a client that joins later."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._topics: set[str] = set()

    def on_subscribe(self, client, channel) -> None:
        with self._lock:
            self._topics.add(channel.topic)

    def take(self) -> set[str]:
        with self._lock:
            out, self._topics = self._topics, set()
        return out


class AvplugLiveNode(Node):
    """The live view node (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__('avplug_live')
        p = declare_params(self, LiveParams)
        self.params = p
        self.limiter = RateLimiter(p.max_rate_hz)
        self.statics = static_transforms(parse_static_transform(s) for s in p.static_transforms)
        self.served = list(dict.fromkeys(p.topics))
        self._topics: dict[str, _Topic] = {}
        self._skipped: set[str] = set()
        self._last_pose_stamp_ns: Optional[int] = None
        self._warned: set[str] = set()
        self.messages_forwarded = 0
        self.server = None

        self._fox = foxglove.Context()
        self._tf_channel = FrameTransformsChannel(TRANSFORMS_TOPIC, context=self._fox)
        self._listener = _SubscribeListener()
        # the topics already on the graph become channels before any client can connect: foxglove-sdk 0.30 sends a
        # channel's advertisement before it records the channel for that client, so a client that subscribes at once
        # to a channel advertised while it is connected can be refused ('Unknown channel ID') on a loaded machine
        self._wait_for_graph(p.startup_wait_s)
        self._discover()
        try:
            self.server = foxglove.start_server(name='avplug_live', host=p.host, port=p.port, context=self._fox,
                                                server_listener=self._listener,
                                                message_backlog_size=p.message_backlog)
        except Exception as exc:  # noqa: BLE001 — the SDK raises RuntimeError('FoxgloveError: Failed to bind ...')
            text = str(exc).replace('FoxgloveError: ', '')
            which = 'host' if 'lookup' in text or 'assign requested address' in text else 'port'
            raise ParameterError(f'parameter {which}: cannot serve on {p.host}:{p.port}: {text}') from None
        self.port = int(self.server.port)
        self.url = f'ws://{p.host}:{self.port}'
        log = self.get_logger()
        log.info(f'serving Foxglove WebSocket on {self.url} (subprotocol foxglove.sdk.v1): {len(self.served)} '
                 f'topics, transforms on {TRANSFORMS_TOPIC}')
        if not is_loopback_host(p.host):
            log.warning(f'host {p.host!r} is not a loopback address: the camera images and the map are served to '
                        f'anyone who can reach this machine on port {self.port} (unencrypted, no authentication); '
                        'an ssh tunnel to 127.0.0.1 is the safer way to view from elsewhere')
        # steady: they must run before /clock exists and while simulated time stands still (use_sim_time)
        steady_timer(self, p.discovery_period_s, self._discover)
        steady_timer(self, STATIC_RESEND_S, self._send_statics)

    # --- the graph -> channels and subscriptions ----------------------------------------------------------------
    def _wait_for_graph(self, max_s: float) -> None:
        """Until some served topics are on the graph and stay the same for GRAPH_SETTLED_S (DDS discovery of the
        running graph), at most ``max_s``; no spinning needed (the graph cache fills on DDS threads)."""
        start = last_change = time.monotonic()
        seen: set[str] = set()
        while time.monotonic() - start < max_s:
            now_seen = {t for t, _ in self.get_topic_names_and_types()} & set(self.served)
            if now_seen != seen:
                seen, last_change = now_seen, time.monotonic()
            elif seen and time.monotonic() - last_change >= GRAPH_SETTLED_S:
                return  # nothing seen yet: discovery may still be under way (or no graph runs): wait it out
            time.sleep(0.05)

    def _discover(self) -> None:
        graph = dict(self.get_topic_names_and_types())
        resubscribe = self._listener.take()
        for name in [*self.served, names.CAMERA_POSE_TOPIC]:
            entry = self._topics.get(name)
            if entry is None:
                if name in self._skipped or name not in graph:
                    continue
                entry = self._advertise(name, graph[name])
                if entry is None:
                    continue
            elif entry.recheck_at is not None and time.monotonic() >= entry.recheck_at:
                self._recheck(entry)
            self._apply(entry, resubscribe=name in resubscribe)

    def _advertise(self, name: str, types: list) -> Optional[_Topic]:
        if len(types) != 1:
            self._skipped.add(name)
            self.get_logger().warning(f'not serving {name}: several types on the graph {types}')
            return None
        type_name = types[0]
        try:
            cls = message_class(type_name)
            channel = self._make_channel(name, type_name) if name in self.served else None
        except ValueError as exc:
            self._skipped.add(name)
            self.get_logger().warning(f'not serving {name}: {exc}')
            return None
        if name == names.CAMERA_POSE_TOPIC and cls is not PoseStamped:
            self.get_logger().warning(f'{name} is {type_name}, not geometry_msgs/msg/PoseStamped: no camera transform')
        entry = self._topics[name] = _Topic(name, type_name, cls, channel)
        if channel is not None:
            self.get_logger().info(f'advertising {name} ({type_name})')
            if self.server is not None:
                entry.recheck_at = time.monotonic() + READVERTISE_S
        return entry

    def _make_channel(self, name: str, type_name: str) -> foxglove.Channel:
        schema = foxglove.Schema(name=type_name, encoding='ros2msg', data=message_definition(type_name).encode())
        return foxglove.Channel(name, schema=schema, message_encoding='cdr', context=self._fox)

    def _recheck(self, entry: _Topic) -> None:
        """A channel advertised while the server runs, that no client subscribed to since: advertised once more
        under a new id, and checked again ``READVERTISE_S`` later, at most ``READVERTISE_TRIES`` times (the module
        docstring's known limit: a client refused with 'Unknown channel ID' subscribes again to the new
        advertisement; one that did not want it sees the topic that many times more)."""
        entry.recheck_at = None
        if entry.channel is None or entry.channel.has_sinks() or entry.readvertise_left <= 0:
            return
        entry.channel.close()
        entry.channel = self._make_channel(entry.name, entry.type_name)
        entry.readvertise_left -= 1
        entry.recheck_at = time.monotonic() + READVERTISE_S

    def _wanted(self, entry: _Topic) -> bool:
        if entry.channel is not None and entry.channel.has_sinks():
            return True
        return entry.name == names.CAMERA_POSE_TOPIC and entry.cls is PoseStamped and self._tf_channel.has_sinks()

    def _apply(self, entry: _Topic, resubscribe: bool = False) -> None:
        wanted = self._wanted(entry)
        if entry.sub is not None and (not wanted or (resubscribe and entry.latched)):
            self.destroy_subscription(entry.sub)  # a latched topic's history goes to a newly subscribed client
            entry.sub = None
        if wanted and entry.sub is None:
            offered = [info.qos_profile for info in self.get_publishers_info_by_topic(entry.name)]
            if not offered:
                return  # the publisher went away; the next poll tries again
            qos = subscription_qos_for(offered)
            qos.depth = READER_DEPTH
            entry.latched = qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
            entry.sub = self.create_subscription(entry.cls, entry.name, lambda data, e=entry: self._on_message(e, data),
                                                 qos, raw=True)

    # --- messages -----------------------------------------------------------------------------------------------
    def _on_message(self, entry: _Topic, data: bytes) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if entry.name == names.CAMERA_POSE_TOPIC and entry.cls is PoseStamped and self._tf_channel.has_sinks():
            self._send_camera_transform(data)
        if entry.channel is not None and entry.channel.has_sinks() and self.limiter.allow(entry.name, now_ns):
            entry.channel.log(bytes(data), log_time=now_ns)
            self.messages_forwarded += 1

    def _send_camera_transform(self, data: bytes) -> None:
        try:
            transform = camera_transform(deserialize_message(data, PoseStamped))
        except Exception as exc:  # noqa: BLE001 — a malformed pose is one warning, the view goes on
            self._warn_once('pose', f'no camera transform from a pose on {names.CAMERA_POSE_TOPIC}: {exc}')
            return
        self._last_pose_stamp_ns = transform.stamp_ns
        stamped = [with_stamp(t, transform.stamp_ns) for t in self.statics]
        self._tf_channel.log(foxglove_frame_transforms([*stamped, transform]),
                             log_time=self.get_clock().now().nanoseconds)

    def _send_statics(self) -> None:
        if not self.statics or not self._tf_channel.has_sinks():
            return
        now_ns = self.get_clock().now().nanoseconds
        stamp = self._last_pose_stamp_ns if self._last_pose_stamp_ns is not None else now_ns
        self._tf_channel.log(foxglove_frame_transforms([with_stamp(t, stamp) for t in self.statics]),
                             log_time=now_ns)

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text + ' (warned once)')

    def close(self) -> None:
        """Stop the server (clients see the connection close) and close the channels."""
        if self.server is not None:
            self.server.stop()
        for entry in self._topics.values():
            if entry.channel is not None:
                entry.channel.close()
        self._tf_channel.close()


def _close(node: AvplugLiveNode) -> None:
    node.close()


def main(args=None) -> int:
    return run_node(AvplugLiveNode, args, name='avplug_live', on_exit=_close)


if __name__ == '__main__':
    sys.exit(main())
