"""arm_executive: runs ONE AVPLUG episode over the ROS graph (the EpisodeIO of ``avplug_nodes.core.episode`` over ROS).

The state machine itself is ``run_episode`` (ROS-free); this node only moves data:
* observe: wait (bounded) until the mapper published SUPPORT_PLANE_TOPIC and the detector TARGET_POINTS_TOPIC with the
  stamp of the latest frame (the stamp of the initial camera pose, then the stamp that each move answers with).
* plan grasp: PLAN_GRASP_SERVICE (std_srvs/Trigger, JSON answer); a stale answer (older stamp) is asked again.
* plan view: PLAN_VIEW_SERVICE (nav_msgs/GetPlan; start = current camera pose, goal.header.stamp = latest frame);
  planning time from the planner's answer or PLAN_TIME_TOPIC.
* reset map: MAP_RESET_SERVICE (Trigger); move: the sim's move service (GetPlan; empty Path = refused);
  execute grasp: the sim's execute-grasp service + its JSON result topic.
* set map resolution (the loop applies the seed's rule, ``ExecutiveParams.resolution_rule``, after the first
  observation): sets the mapper's ``resolution_m`` through the standard ``/<mapper_node>/set_parameters`` service;
  the mapper rebuilds its map with the episode's clouds, and the executive waits for the support plane of the new
  resolution. Every plan request then carries that resolution in GetPlan's ``tolerance`` so the planner waits for a
  map of it; with ``resolution_rule: fixed`` requests carry 0 (any map).
Every wait is bounded (``ExecutiveNodeParams``, ``*_timeout_s``), service calls are retried (``service_retries``) and
a vanished service is waited for again up to ``service_wait_s`` — a restarted view_planner is ridden through.
Parameters: ``ExecutiveParams`` (the episode: H, grasp execution, resolution rule ...) and ``ExecutiveNodeParams``
(scene, timeouts, retries ...), each with its description and range (``ros2 param describe``).

Publishes EXECUTIVE_STATUS_TOPIC (std_msgs/String JSON, latched): ``state``, ``step``, ``distance_m``, ``plan_ms``,
and when finished ``result`` (CONTRACT fields). Writes the result JSON to ``result_path`` (when set) and exits 0 on
success, 1 on failure, 2 when the episode could not start (or a parameter is bad). Stopped by SIGINT / SIGTERM at
any moment, it ends the episode with ``failure = 'interrupted by SIG... during <stage>'``, still writes the result
(what it counted so far) and exits 0.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetPlan
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from avplug_msgs_py import names
from avplug_msgs_py import grasp_msgs, plan_msgs, sim_msgs
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.point_cloud2 import cloud_to_xyz
from avplug_msgs_py.pose import pose_stamped_to_matrix
from avplug_msgs_py.qos import LATCHED_QOS, RELIABLE_QOS, SENSOR_DATA_QOS, qos_for_topic
from avplug_msgs_py.stamps import stamp_to_ns
from avplug_msgs_py.status import json_to_string_msg, string_msg_to_json
from avplug_nodes import shutdown
from avplug_nodes.core.episode import EpisodeResult, ExecutiveParams, MoveOutcome, Observation, run_episode
from avplug_nodes.core.params import check_fields, param
from avplug_nodes.core.sphere import SCENE_SPHERES, View
from avplug_nodes.core.types import GraspPlanResult, SuctionGrasp, ViewPlan, views_from_pairs
from avplug_nodes.node_runner import declare_params, run_node



@dataclass(frozen=True)
class ExecutiveNodeParams:
    """The executive node's own parameters: what it runs and how long it waits (the episode's: ExecutiveParams)."""

    policy: str = param('avplug', "the view planner's policy (recorded in the result)")
    scene: str = param('tabletop', 'the scene (its sphere V measures the distance travelled)',
                       choices=tuple(SCENE_SPHERES))
    tier: int = param(1, 'clutter tier (recorded in the result)', low=1, high=3)
    seed: int = param(0, 'scene seed (recorded in the result)', low=0)
    reset_scene: bool = param(False, "call the simulator's reset service first (else start from the current view)")
    result_path: str = param('', 'write the result JSON here (atomically); empty = do not')
    mapper_node: str = param('octree_mapper', "the mapper's node name (its set_parameters service)")
    startup_timeout_s: float = param(60.0, 'graph start-up incl. numba compiles (s)', low=0.0, low_open=True)
    service_wait_s: float = param(30.0, 'how long a vanished service is waited for (s)', low=0.0, low_open=True)
    service_retries: int = param(2, 're-sends after a call got no answer in time', low=0)
    observe_timeout_s: float = param(30.0, "the mapper's support plane of the frame's stamp (s)", low=0.0,
                                     low_open=True)
    target_points_timeout_s: float = param(15.0, "the detector's target points of the frame (s)", low=0.0,
                                           low_open=True)
    plan_grasp_timeout_s: float = param(30.0, 'a grasp plan answer (s)', low=0.0, low_open=True)
    plan_view_timeout_s: float = param(30.0, 'a view plan answer (s)', low=0.0, low_open=True)
    move_timeout_s: float = param(30.0, 'a move answer (s)', low=0.0, low_open=True)
    grasp_exec_timeout_s: float = param(60.0, 'a grasp execution and its result (s)', low=0.0, low_open=True)
    reset_timeout_s: float = param(60.0, 'a reset answer (s)', low=0.0, low_open=True)
    planner_status_timeout_s: float = param(2.0, 'the planner status JSON that comes with each plan (s)', low=0.0,
                                            low_open=True)
    stale_timeout_s: float = param(30.0, 'grasp answers for an older frame are asked again this long (s)', low=0.0,
                                   low_open=True)
    stale_retry_delay_s: float = param(0.2, 'pause between such re-asks (s)', low=0.0)
    fresh_start: bool = param(True, 'reset the map and take a fresh frame once the whole graph is up')
    plan_view_recaptures: int = param(2, "planner inputs missing (e.g. it restarted): fresh frame, ask again", low=0)
    linger_s: float = param(0.5, 'keep the final status up this long for late subscribers (s)', low=0.0)

    def __post_init__(self) -> None:
        check_fields(self)


# --- the wire conventions the executive reads and writes (each owner's codec module documents its own) ------------
class xm:  # noqa: N801 — a namespace of adapters, one per payload
    @staticmethod
    def decode_camera_pose(msg: PoseStamped) -> tuple[int, np.ndarray]:
        """(stamp, T_world_camera); a pose that is no view of the worksurface (its optical axis does not meet it)
        is malformed for the executive too (MessageDecodeError): the episode's views all are."""
        T = pose_stamped_to_matrix(msg, expected_frame=names.WORLD_FRAME)
        try:
            View.from_pose(T)
        except ValueError as exc:
            raise MessageDecodeError(f'PoseStamped: not a view of the worksurface: {exc}') from None
        return stamp_to_ns(msg.header.stamp), T

    @staticmethod
    def decode_target_points_count(msg: PointCloud2) -> tuple[int, int]:
        pts = cloud_to_xyz(msg, remove_nans=True)
        return stamp_to_ns(msg.header.stamp), int(len(pts))

    @staticmethod
    def make_reset_scene_request(scene: str, tier: int, seed: int):
        return Trigger.Request()

    @staticmethod
    def decode_grasp_response(resp) -> tuple[GraspPlanResult, Optional[int]]:
        """Trigger response of the grasp planner -> (result, stamp_ns of the frame it planned on or None)."""
        fields = grasp_msgs.trigger_response_to_grasp_fields(resp)
        return GraspPlanResult.from_fields(fields), fields['stamp_ns']

    @staticmethod
    def decode_move_response(resp) -> tuple[bool, Optional[int], str]:
        return sim_msgs.decode_move_response(resp)

    @staticmethod
    def decode_grasp_result(msg: String) -> dict:
        return sim_msgs.msg_to_grasp_result(msg)


class _InputsMissing(Exception):
    """The planner answered 'timeout': its map / target points for the frame did not arrive."""


class ArmExecutive(Node):
    """The executive node; its public methods are the EpisodeIO the episode loop drives."""

    def __init__(self) -> None:
        super().__init__('arm_executive')
        self.params: ExecutiveParams = declare_params(self, ExecutiveParams)
        self.node_params: ExecutiveNodeParams = declare_params(self, ExecutiveNodeParams)
        n = self.node_params
        self.policy, self.scene, self.tier, self.seed = n.policy, n.scene, n.tier, n.seed
        self.mapper_node = n.mapper_node.strip('/')
        self._resolution_m: Optional[float] = None  # what the seed rule set for this episode (None: not yet / fixed)
        self.sphere = SCENE_SPHERES[self.scene]
        self._executor = None  # the executor run_node spins this node with (``run``)

        # latest values from topics (stamp ns -> payload)
        self._pose_stamp_ns: Optional[int] = None
        self._pose_T: Optional[np.ndarray] = None
        self._pose_by_stamp: dict[int, np.ndarray] = {}
        self._support_stamp_ns: Optional[int] = None
        self._support_resolution_m: Optional[float] = None
        self._target_points: dict[int, int] = {}  # stamp -> number of points
        self._plan_times_ms: list[tuple[float, float]] = []  # (receive monotonic s, ms)
        self._grasp_results: list[dict] = []
        self._planner_status: list[tuple[float, dict]] = []  # (receive monotonic s, JSON)
        self._latest_stamp_ns: Optional[int] = None
        self._status: dict = {'state': 'starting', 'step': 0, 'distance_m': 0.0, 'plan_ms': [],
                              'policy': self.policy, 'scene': self.scene, 'tier': self.tier, 'seed': self.seed}

        self.create_subscription(PoseStamped, names.CAMERA_POSE_TOPIC, self._on_pose, SENSOR_DATA_QOS)
        self.create_subscription(OccupancyGrid, names.SUPPORT_PLANE_TOPIC, self._on_support, LATCHED_QOS)
        self.create_subscription(PointCloud2, names.TARGET_POINTS_TOPIC, self._on_target_points,
                                 qos_for_topic(names.TARGET_POINTS_TOPIC))
        self.create_subscription(Float64, names.PLAN_TIME_TOPIC, self._on_plan_time, RELIABLE_QOS)
        self.create_subscription(String, names.PLANNER_STATUS_TOPIC, self._on_planner_status, LATCHED_QOS)
        self.create_subscription(String, names.SIM_GRASP_RESULT_TOPIC, self._on_grasp_result, LATCHED_QOS)
        self._status_pub = self.create_publisher(String, names.EXECUTIVE_STATUS_TOPIC,
                                                qos_for_topic(names.EXECUTIVE_STATUS_TOPIC))

        self._grasp_cli = self.create_client(Trigger, names.PLAN_GRASP_SERVICE)
        self._view_cli = self.create_client(GetPlan, names.PLAN_VIEW_SERVICE)
        self._planner_reset_cli = self.create_client(Trigger, names.PLANNER_RESET_SERVICE)
        self._refused_cli = self.create_client(GetPlan, names.PLANNER_NOTE_REFUSED_SERVICE)
        self._refused_unheard = False  # said once when the planner offers no note_refused service
        self._map_reset_cli = self.create_client(Trigger, names.MAP_RESET_SERVICE)
        self._move_cli = self.create_client(GetPlan, names.SIM_MOVE_CAMERA_SERVICE)
        self._exec_cli = self.create_client(GetPlan, names.SIM_EXECUTE_GRASP_SERVICE)
        self._scene_reset_cli = self.create_client(Trigger, names.SIM_RESET_SCENE_SERVICE)
        self._mapper_params_cli = self.create_client(SetParameters, f'/{self.mapper_node}/set_parameters')
        self._publish_status()

    # --- subscriptions (a malformed message: one warning, dropped) -------------------------------------------
    def _on_pose(self, msg: PoseStamped) -> None:
        try:
            stamp, T = xm.decode_camera_pose(msg)
        except MessageDecodeError as exc:
            self.get_logger().warning(f'{names.CAMERA_POSE_TOPIC}: dropped malformed PoseStamped: {exc}')
            return
        self._pose_stamp_ns, self._pose_T = stamp, T
        self._pose_by_stamp[stamp] = T
        if len(self._pose_by_stamp) > 64:
            self._pose_by_stamp.pop(next(iter(self._pose_by_stamp)))

    def _on_support(self, msg: OccupancyGrid) -> None:
        try:
            self._support_stamp_ns = stamp_to_ns(msg.header.stamp)
            self._support_resolution_m = float(msg.info.resolution)
        except MessageDecodeError as exc:
            self.get_logger().warning(f'{names.SUPPORT_PLANE_TOPIC}: dropped OccupancyGrid with a bad stamp: {exc}')

    def _on_target_points(self, msg: PointCloud2) -> None:
        try:
            stamp, n = xm.decode_target_points_count(msg)
        except MessageDecodeError as exc:
            self.get_logger().warning(f'{names.TARGET_POINTS_TOPIC}: dropped malformed PointCloud2: {exc}')
            return
        self._target_points[stamp] = n
        if len(self._target_points) > 64:
            self._target_points.pop(next(iter(self._target_points)))

    def _on_plan_time(self, msg: Float64) -> None:
        self._plan_times_ms.append((time.monotonic(), float(msg.data)))
        del self._plan_times_ms[:-16]

    def _on_planner_status(self, msg: String) -> None:
        try:
            self._planner_status.append((time.monotonic(), string_msg_to_json(msg)))
        except MessageDecodeError as exc:
            self.get_logger().warning(f'{names.PLANNER_STATUS_TOPIC}: dropped malformed String: {exc}')
            return
        del self._planner_status[:-16]

    def _on_grasp_result(self, msg: String) -> None:
        try:
            self._grasp_results.append(xm.decode_grasp_result(msg))
        except MessageDecodeError as exc:
            self.get_logger().warning(f'{names.SIM_GRASP_RESULT_TOPIC}: dropped malformed String: {exc}')

    # --- bounded waits --------------------------------------------------------------------------------------
    def spin_until(self, predicate: Callable[[], bool], timeout_s: float, step_s: float = 0.02) -> bool:
        """Spin this node until ``predicate()`` or ``timeout_s`` passes; the predicate's last value."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            if shutdown.requested() or not self.context.ok():
                raise ExternalShutdownException()
            self._executor.spin_once(timeout_sec=step_s)
        return bool(predicate())

    def _call(self, client, request, timeout_s: float, what: str):
        """Call a service: wait for it (``service_wait_s``), bounded answer, ``service_retries`` retries. A server
        that is restarted while the call is in flight (a respawned node: a new publisher appears on its node's topic,
        ``names.SERVICE_NODE_TOPICS``) or vanishes ends that attempt at once — the dead one will never answer — and
        the request is sent again, instead of waiting out ``timeout_s``."""
        attempts = self.node_params.service_retries + 1
        replaced: Optional[set] = None  # after a server died or restarted: its node-topic publishers back then
        for attempt in range(1, attempts + 1):
            if not self.spin_until(client.service_is_ready, self.node_params.service_wait_s):
                raise TimeoutError(f'{what}: service {client.srv_name} not available after '
                                   f'{self.node_params.service_wait_s:g} s (is {self._provider(client.srv_name)} '
                                   f'running?)')
            if replaced is not None and names.SERVICE_NODE_TOPICS.get(client.srv_name) is not None:
                # a restarted node creates its node-topic publisher right after its services: until it is there,
                # the new server may still be starting (and a watch made now would take it for another restart)
                self.spin_until(lambda: bool(self._node_gids(client.srv_name) - replaced),
                                self.node_params.service_wait_s)
            restarted, before = self._restart_watch(client.srv_name)
            future = client.call_async(request)
            self.spin_until(lambda: future.done() or not client.service_is_ready() or restarted(), timeout_s)
            if future.done():
                result = future.result()
                if result is None:
                    raise RuntimeError(f'{what}: service {client.srv_name} returned no response')
                return result
            client.remove_pending_request(future)
            gone, again = not client.service_is_ready(), restarted()
            if gone or again:
                replaced = before
            why = ('its server went away' if gone
                   else 'its node was restarted' if again else f'no answer within {timeout_s:g} s')
            self.get_logger().warning(f'{what}: {client.srv_name} ({self._provider(client.srv_name)}): {why} '
                                      f'(attempt {attempt}/{attempts}); waiting for it again')
        raise TimeoutError(f'{what}: {client.srv_name} ({self._provider(client.srv_name)}) did not answer within '
                           f'{timeout_s:g} s, {attempts} attempts')

    def _node_gids(self, service: str) -> set:
        """Endpoint ids of the publishers on the service node's topic (``names.SERVICE_NODE_TOPICS``)."""
        topic = names.SERVICE_NODE_TOPICS.get(service)
        if topic is None:
            return set()
        return {bytes(i.endpoint_gid) for i in self.get_publishers_info_by_topic(topic)}

    def _restart_watch(self, service: str) -> tuple[Callable[[], bool], set]:
        """(check, publishers now): the check (polled at most every 0.25 s) turns True once a publisher that was not
        there when it was made appears on the service node's topic: the node was restarted."""
        if names.SERVICE_NODE_TOPICS.get(service) is None:
            return (lambda: False), set()
        before = self._node_gids(service)
        state = {'next': time.monotonic() + 0.25, 'seen': False}

        def restarted() -> bool:
            if not state['seen'] and time.monotonic() >= state['next']:
                state['next'] = time.monotonic() + 0.25
                state['seen'] = bool(self._node_gids(service) - before)
            return state['seen']
        return restarted, before

    def _provider(self, name: str) -> str:
        """The node that provides ``name`` (for messages), e.g. 'octree_mapper'; the mapper's parameter service is
        the configured mapper node's."""
        if name.endswith('/set_parameters'):
            return self.mapper_node
        return names.provider_of(name)

    def _missing(self, topic: str) -> str:
        """' (octree_mapper is not running: no publisher of ...)' when nobody publishes ``topic``, else ''."""
        if self.count_publishers(topic) == 0:
            return f' ({self._provider(topic)} is not running: no publisher of {topic})'
        return 

    # --- EpisodeIO ------------------------------------------------------------------------------------------
    def _episode_clients(self) -> tuple:
        clients = (self._grasp_cli, self._view_cli, self._planner_reset_cli, self._map_reset_cli, self._move_cli)
        return clients + ((self._mapper_params_cli,) if self.params.resolution_rule == 'seed' else ())

    def _graph_ready(self) -> bool:
        clients = self._episode_clients()
        return (all(c.service_is_ready() for c in clients) and self._pose_stamp_ns is not None
                and self.count_publishers(names.TARGET_POINTS_TOPIC) > 0
                and self.count_publishers(names.SUPPORT_PLANE_TOPIC) > 0)

    def start_episode(self) -> None:
        """Reset the scene (when asked), wait for the whole graph, reset planner and map, take a fresh frame.

        The fresh frame (a move to the current pose) is taken once every node is up, so every subscriber — the
        planner's best-effort target points included — sees the episode's initial frame.
        """
        if self.node_params.reset_scene:
            self._call(self._scene_reset_cli, xm.make_reset_scene_request(self.scene, self.tier, self.seed),
                       self.node_params.reset_timeout_s, 'reset scene')
            self._pose_stamp_ns = None  # the reset publishes a new frame: wait for it
        self.get_logger().info(f'arm_executive: waiting up to {self.node_params.startup_timeout_s:g} s for the graph '
                               f'(policy={self.policy} scene={self.scene} tier={self.tier} seed={self.seed})')
        if not self.spin_until(self._graph_ready, self.node_params.startup_timeout_s):
            missing = [c.srv_name for c in self._episode_clients() if not c.service_is_ready()]
            if self._pose_stamp_ns is None:
                missing.append(names.CAMERA_POSE_TOPIC)
            for topic in (names.TARGET_POINTS_TOPIC, names.SUPPORT_PLANE_TOPIC):
                if self.count_publishers(topic) == 0:
                    missing.append(f'a publisher of {topic}')
            raise TimeoutError(f'graph not up within {self.node_params.startup_timeout_s:g} s: missing {", ".join(missing)}')
        self._latest_stamp_ns = self._pose_stamp_ns
        self.get_logger().info(f'arm_executive: graph up, current frame {self._latest_stamp_ns}')
        self._resolution_m = None
        resp = self._call(self._planner_reset_cli, Trigger.Request(), self.node_params.reset_timeout_s, 'reset view planner')
        if not resp.success:
            raise RuntimeError(f'view planner reset refused: {resp.message}')
        if self.node_params.fresh_start:
            self.reset_map()
            self._recapture('start')

    def _recapture(self, why: str) -> None:
        """A new frame at the current view (a move to the current pose): every node processes it afresh."""
        T = self._current_T()
        resp = self._call(self._move_cli, sim_msgs.encode_move_request(T, T), self.node_params.move_timeout_s, f'recapture ({why})')
        moved, stamp, reason = xm.decode_move_response(resp)
        if not moved:
            raise RuntimeError(f'recapture ({why}): the arm refused to stay at its pose: {reason}')
        self._latest_stamp_ns = stamp
        self.get_logger().info(f'recapture ({why}): new frame {stamp}')

    def observe(self) -> Observation:
        stamp = self._latest_stamp_ns
        if stamp is None:
            raise RuntimeError('observe before any frame')
        if not self.spin_until(lambda: self._support_stamp_ns is not None and self._support_stamp_ns >= stamp,
                               self.node_params.observe_timeout_s):
            raise TimeoutError(f'no {names.SUPPORT_PLANE_TOPIC} for frame {stamp} within '
                               f'{self.node_params.observe_timeout_s:g} s (latest {self._support_stamp_ns})'
                               + self._missing(names.SUPPORT_PLANE_TOPIC))
        if (self._resolution_m is not None and self._support_resolution_m is not None
                and abs(self._support_resolution_m - self._resolution_m) > 1e-6):
            # a restarted mapper came back at its start-up resolution: give it the episode's again
            self.get_logger().warning(f'the map is at {self._support_resolution_m * 100:.1f} cm, the episode at '
                                      f'{self._resolution_m * 100:.1f} cm (a restarted mapper?): setting it again')
            self.set_map_resolution(self._resolution_m)
        # target points are best effort and the detector publishes each frame once: bounded, not required
        got_points = self.spin_until(lambda: any(s >= stamp for s in self._target_points),
                                     self.node_params.target_points_timeout_s)
        n_points = max((n for s, n in self._target_points.items() if s >= stamp), default=0)
        if not got_points:
            self.get_logger().warning(f'no {names.TARGET_POINTS_TOPIC} for frame {stamp} within '
                                      f'{self.node_params.target_points_timeout_s:g} s; continuing (the grasp planner '
                                      f'decides){self._missing(names.TARGET_POINTS_TOPIC)}')
        self.spin_until(lambda: stamp in self._pose_by_stamp, 2.0)
        T = self._pose_by_stamp.get(stamp, self._pose_T)
        info = {'target_points_seen': got_points}
        if self._resolution_m is not None:
            info['resolution_m'] = self._resolution_m
        return Observation(stamp_ns=int(stamp), view=View.from_pose(T), target_visible=n_points > 0,
                           num_target_points=int(n_points), info=info)

    def set_map_resolution(self, resolution_m: float) -> None:
        """Set the mapper's resolution and wait until its map of the latest frame has it (bounded)."""
        res = float(resolution_m)
        stamp = self._latest_stamp_ns
        req = SetParameters.Request()
        req.parameters = [Parameter('resolution_m', Parameter.Type.DOUBLE, res).to_parameter_msg()]
        resp = self._call(self._mapper_params_cli, req, self.node_params.observe_timeout_s, 'set map resolution')
        if not resp.results or not resp.results[0].successful:
            reason = resp.results[0].reason if resp.results else 'no result'
            raise RuntimeError(f'set map resolution {res} m: the mapper refused: {reason}')
        if not self.spin_until(lambda: self._support_resolution_m is not None
                               and abs(self._support_resolution_m - res) <= 1e-6
                               and self._support_stamp_ns is not None and self._support_stamp_ns >= stamp,
                               self.node_params.observe_timeout_s):
            raise TimeoutError(f'no {names.SUPPORT_PLANE_TOPIC} at {res * 100:.1f} cm for frame {stamp} within '
                               f'{self.node_params.observe_timeout_s:g} s (latest at {self._support_resolution_m} m)'
                               + self._missing(names.SUPPORT_PLANE_TOPIC))
        self._resolution_m = res
        self._status['resolution_m'] = res
        self.get_logger().info(f'map resolution {res * 100:.1f} cm (frame {stamp})')

    def plan_grasp(self) -> GraspPlanResult:
        """Ask until the answer is for the latest frame (the planner pairs frames itself), up to stale_timeout_s."""
        stamp = self._latest_stamp_ns
        deadline = time.monotonic() + self.node_params.stale_timeout_s
        answers = 0
        while True:
            resp = self._call(self._grasp_cli, Trigger.Request(), self.node_params.plan_grasp_timeout_s, 'plan grasp')
            result, result_stamp = xm.decode_grasp_response(resp)
            answers += 1
            if result_stamp is None or stamp is None or result_stamp >= stamp:
                return result
            if time.monotonic() >= deadline:
                raise TimeoutError(f'plan grasp: still stale (frame {result_stamp} < {stamp}) after {answers} '
                                   f'answers in {self.node_params.stale_timeout_s:g} s')
            self.spin_until(lambda: False, self.node_params.stale_retry_delay_s)

    def plan_view(self) -> ViewPlan:
        for attempt in range(self.node_params.plan_view_recaptures + 1):
            try:
                return self._plan_view_once()
            except _InputsMissing as exc:
                if attempt == self.node_params.plan_view_recaptures:
                    raise TimeoutError(f"plan view: the planner's inputs did not arrive after "
                                       f'{attempt + 1} tries: {exc}') from None
                # e.g. a restarted planner missed the frame's best-effort target points: show it a new frame
                self.get_logger().warning(f'plan view: {exc}; taking a fresh frame and asking again')
                self._recapture('planner inputs missing')
                self.observe()
        raise AssertionError('unreachable')

    def _plan_view_once(self) -> ViewPlan:
        # the planner waits for a map of the resolution the executive asked the mapper for (0: any)
        req = plan_msgs.make_plan_request(self._current_T(), int(self._latest_stamp_ns or 0),
                                          float(self._resolution_m or 0.0))
        t_call = time.monotonic()
        resp = self._call(self._view_cli, req, self.node_params.plan_view_timeout_s, 'plan view')
        views = views_from_pairs(plan_msgs.path_to_view_pairs(resp.plan))
        # the planner's status (latched JSON, one per plan) says why a path is empty and how long the plan took
        self.spin_until(lambda: any(t >= t_call for t, _ in self._planner_status), self.node_params.planner_status_timeout_s)
        fresh = [st for t, st in self._planner_status if t >= t_call]
        st = fresh[-1] if fresh else {}
        status = 'ok' if views else str(st.get('status', 'zero_gain'))
        if status == 'timeout':
            raise _InputsMissing(str(st.get('reason', '')))
        if status == 'error':
            raise RuntimeError(f"plan view: planner error: {st.get('reason', '')}")
        timings = {k: float(v) for k, v in (st.get('timings_ms') or {}).items()}
        if st.get('plan_ms') is not None:
            timings['total'] = float(st['plan_ms'])
        else:
            fresh_ms = [ms for t, ms in self._plan_times_ms if t >= t_call]
            if fresh_ms:
                timings['total'] = fresh_ms[-1]
        return ViewPlan(status, views=views, gains=np.asarray(st.get('gains', []), dtype=np.float64),
                        scores=np.asarray(st.get('scores', []), dtype=np.float64), timings_ms=timings,
                        info={'planner_status': st.get('status'), 'reason': st.get('reason', '')})

    def reset_map(self) -> None:
        resp = self._call(self._map_reset_cli, Trigger.Request(), self.node_params.reset_timeout_s, 'reset map')
        if not resp.success:
            raise RuntimeError(f'map reset refused: {resp.message}')

    def move_to(self, view: View) -> MoveOutcome:
        req = sim_msgs.encode_move_request(view.pose(), self._current_T())
        resp = self._call(self._move_cli, req, self.node_params.move_timeout_s, 'move')
        moved, stamp, reason = xm.decode_move_response(resp)
        if not moved:
            return MoveOutcome(False, reason or 'refused by the arm')
        self._latest_stamp_ns = stamp
        return MoveOutcome(True)

    def note_refused(self, view: View) -> None:
        """EpisodeIO.note_refused over ROS: tell the view_planner (PLANNER_NOTE_REFUSED_SERVICE) so its next plan
        offers another view. A planner without the service (an older or a user's node) is told nothing, once."""
        if not self.spin_until(self._refused_cli.service_is_ready, min(2.0, self.node_params.service_wait_s)):
            if not self._refused_unheard:
                self._refused_unheard = True
                self.get_logger().warning(f'{names.PLANNER_NOTE_REFUSED_SERVICE} not offered by the view planner: '
                                          'refused views are not reported to it')
            return
        self._call(self._refused_cli, plan_msgs.make_refused_view_request(view), self.node_params.reset_timeout_s,
                   'note refused view')

    def execute_grasp(self, grasp: SuctionGrasp) -> dict:
        n_before = len(self._grasp_results)
        req = sim_msgs.encode_grasp_request(grasp)
        resp = self._call(self._exec_cli, req, self.node_params.grasp_exec_timeout_s, 'execute grasp')
        if not self.spin_until(lambda: len(self._grasp_results) > n_before, self.node_params.grasp_exec_timeout_s):
            raise TimeoutError(f'no {names.SIM_GRASP_RESULT_TOPIC} within {self.node_params.grasp_exec_timeout_s:g} s '
                               f'(execute answered with {len(resp.plan.poses)} poses)')
        return dict(self._grasp_results[-1])

    def _current_T(self) -> np.ndarray:
        if self._latest_stamp_ns is not None and self._latest_stamp_ns in self._pose_by_stamp:
            return self._pose_by_stamp[self._latest_stamp_ns]
        if self._pose_T is None:
            raise RuntimeError('no camera pose received yet')
        return self._pose_T

    # --- status ---------------------------------------------------------------------------------------------
    def _publish_status(self) -> None:
        if self.context.ok():  # after an external shutdown there is nobody to tell
            self._status_pub.publish(json_to_string_msg(self._status))

    def on_event(self, ev: dict) -> None:
        self._status.update({'state': ev['event'], 'step': ev['step'], 'last_event': ev})
        if 'distance_m' in ev:
            self._status['distance_m'] = ev['distance_m']
        if 'plan_ms' in ev:
            self._status['plan_ms'] = list(self._status['plan_ms']) + [ev['plan_ms']]
        self._publish_status()
        self.get_logger().info(f"[{ev['event']}] " + json.dumps({k: v for k, v in ev.items() if k != 'event'},
                                                               default=str))

    def result_json(self, res: Optional[EpisodeResult], failure: Optional[str] = None) -> dict:
        """The CONTRACT result fields plus the episode's details."""
        d = res.to_dict() if res is not None else {'success': False, 'steps': 0, 'distance_m': 0.0, 'plan_ms': [],
                                                   'plan_ms_median': None, 'failure': failure, 'resolution_m': None}
        d.update({'scene': self.scene, 'tier': self.tier, 'seed': self.seed, 'policy': self.policy,
                  'resolution_rule': self.params.resolution_rule})
        return d

    def _interrupted(self) -> Optional[str]:
        """'SIGINT' / 'SIGTERM' / 'shutdown' (the context went away) once the process is stopping, else None."""
        if shutdown.requested():
            return shutdown.signal_name()
        return None if self.context.ok() else 'shutdown'

    def _write_result(self, result: dict) -> None:
        path = Path(self.node_params.result_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        shutdown.write_text_atomic(path, json.dumps(result, indent=1))  # a reader never sees half a file

    def run(self, executor) -> int:
        """Run the episode; publish and write the result; the process exit code (0 success, 1 failure, 2 no start;
        0 as well when stopped from outside, after writing what was counted)."""
        self._executor = executor
        res: Optional[EpisodeResult] = None
        try:
            self.start_episode()
        except Exception as exc:  # noqa: BLE001 — report why the episode could not start
            why = self._interrupted()
            if why:
                failure = f'interrupted by {why} during start'
                self.get_logger().info(failure)
            else:
                failure = f'start failed: {type(exc).__name__}: {exc}'
                self.get_logger().error(failure)
            result = self.result_json(None, failure)
            code = 2
        else:
            res = run_episode(self, self.sphere, self.params, on_event=self.on_event, interrupted=self._interrupted)
            result = self.result_json(res)
            # 0: the target came out (or, with execution off, a grasp was found)
            code = 0 if (res.success or (res.success is None and res.grasp_found)) else 1
        self._status.update({'state': 'finished', 'result': result})
        self._publish_status()
        if self.node_params.result_path:
            self._write_result(result)
        self.get_logger().info('RESULT ' + json.dumps({k: result.get(k) for k in (
            'success', 'steps', 'distance_m', 'plan_ms_median', 'failure')}))
        if self._interrupted():
            return 0  # stopped from outside: the result says where it stopped
        try:
            self.spin_until(lambda: False, self.node_params.linger_s)
        except ExternalShutdownException:
            pass
        return code


def main(args=None) -> int:
    return run_node(ArmExecutive, args, name='arm_executive', spin=lambda node, executor: node.run(executor))


if __name__ == '__main__':
    sys.exit(main())
