"""arm_executive: runs ONE AVPLUG episode over the ROS graph (the EpisodeIO of ``avplug_nodes.core.episode`` over ROS).

The state machine itself is ``run_episode`` (ROS-free); this node only moves data:
* observe: wait (bounded) until the mapper published SUPPORT_PLANE_TOPIC and the detector TARGET_POINTS_TOPIC with the
  stamp of the latest frame (the stamp of the initial camera pose, then the stamp that each move answers with).
* plan grasp: PLAN_GRASP_SERVICE (std_srvs/Trigger, JSON answer); a stale answer (older stamp) is asked again.
* plan view: PLAN_VIEW_SERVICE (nav_msgs/GetPlan; start = current camera pose, goal.header.stamp = latest frame);
  planning time from the planner's answer or PLAN_TIME_TOPIC.
* reset map: MAP_RESET_SERVICE (Trigger); move: the sim's move service (GetPlan; empty Path = refused);
  execute grasp: the sim's execute-grasp service + its JSON result topic.
* map resolution (seed §4, parameter ``resolution_rule``: ``seed`` | ``fixed``): with ``seed``, after the episode's
  first observation the executive knows whether the target is visible and sets the mapper's ``resolution_m``
  (``view_planner.choose_resolution``: ``resolution_full_m`` 1 cm when fully occluded, ``resolution_partial_m`` 3 cm
  otherwise) through the standard ``/<mapper_node>/set_parameters`` service; the mapper rebuilds its map with the
  episode's clouds, and the executive waits for the support plane of the new resolution. Every plan request then
  carries that resolution in GetPlan's ``tolerance`` so the planner waits for a map of it. ``fixed``: the mapper's
  own ``resolution_m`` (YAML), requests carry 0 (any map).
Every wait is bounded (parameters ``*_timeout_s``), service calls are retried (``service_retries``) and a vanished
service is waited for again up to ``service_wait_s`` — a restarted view_planner is ridden through.

Publishes EXECUTIVE_STATUS_TOPIC (std_msgs/String JSON, latched): ``state``, ``step``, ``distance_m``, ``plan_ms``,
and when finished ``result`` (CONTRACT fields). Writes the result JSON to ``result_path`` (when set) and exits 0 on
success, 1 on failure, 2 when the episode could not start.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetPlan
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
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
from avplug_nodes.core.episode import (DEFAULT_MAX_STEPS, EpisodeResult, MoveOutcome, Observation, run_episode)
from avplug_nodes.core.sphere import SCENE_SPHERES, View
from avplug_nodes.core.types import GraspPlanResult, SuctionGrasp, ViewPlan

RESOLUTION_RULES = ('seed', 'fixed')

# --- the wire conventions the executive reads and writes (each owner's codec module documents its own) ------------
class xm:  # noqa: N801 — a namespace of adapters, one per payload
    @staticmethod
    def decode_camera_pose(msg: PoseStamped) -> tuple[int, np.ndarray]:
        return stamp_to_ns(msg.header.stamp), pose_stamped_to_matrix(msg, expected_frame=names.WORLD_FRAME)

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
        return grasp_msgs.trigger_response_to_grasp_result(resp)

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
        p = self.declare_parameter
        self.policy = str(p('policy', 'avplug').value)
        self.scene = str(p('scene', 'tabletop').value)
        self.tier = int(p('tier', 1).value)
        self.seed = int(p('seed', 0).value)
        self.max_steps = int(p('max_steps', DEFAULT_MAX_STEPS).value)
        self.execute_grasp_enabled = bool(p('execute_grasp', True).value)
        self.reset_scene = bool(p('reset_scene', False).value)
        self.result_path = str(p('result_path', '').value)
        self.episode_time_limit_s = float(p('episode_time_limit_s', 0.0).value)  # 0 = no limit
        self.startup_timeout_s = float(p('startup_timeout_s', 60.0).value)  # graph start-up incl. numba compiles
        self.service_wait_s = float(p('service_wait_s', 30.0).value)  # how long a vanished service is waited for
        self.service_retries = int(p('service_retries', 2).value)
        self.observe_timeout_s = float(p('observe_timeout_s', 30.0).value)
        self.target_points_timeout_s = float(p('target_points_timeout_s', 15.0).value)
        self.plan_grasp_timeout_s = float(p('plan_grasp_timeout_s', 30.0).value)
        self.plan_view_timeout_s = float(p('plan_view_timeout_s', 30.0).value)
        self.move_timeout_s = float(p('move_timeout_s', 30.0).value)
        self.grasp_exec_timeout_s = float(p('grasp_exec_timeout_s', 60.0).value)
        self.reset_timeout_s = float(p('reset_timeout_s', 60.0).value)
        self.planner_status_timeout_s = float(p('planner_status_timeout_s', 2.0).value)
        self.stale_timeout_s = float(p('stale_timeout_s', 30.0).value)
        self.stale_retry_delay_s = float(p('stale_retry_delay_s', 0.2).value)
        self.fresh_start = bool(p('fresh_start', True).value)
        self.plan_view_recaptures = int(p('plan_view_recaptures', 2).value)
        self.max_move_attempts = int(p('max_move_attempts', 2).value)
        self.linger_s = float(p('linger_s', 0.5).value)  # keep the final status up a little for late subscribers
        self.resolution_rule = str(p('resolution_rule', 'seed').value)
        from avplug_nodes.core.view_planner import AvplugParams
        d = AvplugParams()
        self.resolution_full_m = float(p('resolution_full_m', d.resolution_full_m).value)
        self.resolution_partial_m = float(p('resolution_partial_m', d.resolution_partial_m).value)
        self.mapper_node = str(p('mapper_node', 'octree_mapper').value).strip('/')
        if self.resolution_rule not in RESOLUTION_RULES:
            raise ValueError(f'parameter resolution_rule: expected one of {RESOLUTION_RULES}, '
                             f'got {self.resolution_rule!r}')
        if not (self.resolution_full_m > 0 and self.resolution_partial_m > 0):
            raise ValueError('parameters resolution_full_m and resolution_partial_m must be > 0 (m)')
        self._resolution_m: Optional[float] = None  # what the seed rule set for this episode (None: not yet / fixed)
        self._resolution_pending = False
        if self.scene not in SCENE_SPHERES:
            raise ValueError(f'parameter scene: expected one of {sorted(SCENE_SPHERES)}, got {self.scene!r}')
        self.sphere = SCENE_SPHERES[self.scene]

        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)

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
        self._status_pub = self.create_publisher(String, names.EXECUTIVE_STATUS_TOPIC, LATCHED_QOS)

        self._grasp_cli = self.create_client(Trigger, names.PLAN_GRASP_SERVICE)
        self._view_cli = self.create_client(GetPlan, names.PLAN_VIEW_SERVICE)
        self._planner_reset_cli = self.create_client(Trigger, names.PLANNER_RESET_SERVICE)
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
            self._executor.spin_once(timeout_sec=step_s)
            if not self.context.ok():
                raise ExternalShutdownException()
        return bool(predicate())

    def _call(self, client, request, timeout_s: float, what: str):
        """Call a service: wait for it (``service_wait_s``), bounded answer, ``service_retries`` retries."""
        attempts = self.service_retries + 1
        for attempt in range(1, attempts + 1):
            if not self.spin_until(client.service_is_ready, self.service_wait_s):
                raise TimeoutError(f'{what}: service {client.srv_name} not available after {self.service_wait_s:g} s')
            future = client.call_async(request)
            if self.spin_until(future.done, timeout_s):
                result = future.result()
                if result is None:
                    raise RuntimeError(f'{what}: service {client.srv_name} returned no response')
                return result
            client.remove_pending_request(future)
            self.get_logger().warning(f'{what}: {client.srv_name} did not answer within {timeout_s:g} s '
                                      f'(attempt {attempt}/{attempts}); waiting for it again')
        raise TimeoutError(f'{what}: {client.srv_name} did not answer within {timeout_s:g} s, {attempts} attempts')

    # --- EpisodeIO ------------------------------------------------------------------------------------------
    def _episode_clients(self) -> tuple:
        clients = (self._grasp_cli, self._view_cli, self._planner_reset_cli, self._map_reset_cli, self._move_cli)
        return clients + ((self._mapper_params_cli,) if self.resolution_rule == 'seed' else ())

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
        if self.reset_scene:
            self._call(self._scene_reset_cli, xm.make_reset_scene_request(self.scene, self.tier, self.seed),
                       self.reset_timeout_s, 'reset scene')
            self._pose_stamp_ns = None  # the reset publishes a new frame: wait for it
        self.get_logger().info(f'arm_executive: waiting up to {self.startup_timeout_s:g} s for the graph '
                               f'(policy={self.policy} scene={self.scene} tier={self.tier} seed={self.seed})')
        if not self.spin_until(self._graph_ready, self.startup_timeout_s):
            missing = [c.srv_name for c in self._episode_clients() if not c.service_is_ready()]
            if self._pose_stamp_ns is None:
                missing.append(names.CAMERA_POSE_TOPIC)
            for topic in (names.TARGET_POINTS_TOPIC, names.SUPPORT_PLANE_TOPIC):
                if self.count_publishers(topic) == 0:
                    missing.append(f'a publisher of {topic}')
            raise TimeoutError(f'graph not up within {self.startup_timeout_s:g} s: missing {", ".join(missing)}')
        self._latest_stamp_ns = self._pose_stamp_ns
        self.get_logger().info(f'arm_executive: graph up, current frame {self._latest_stamp_ns}')
        self._resolution_m = None
        self._resolution_pending = self.resolution_rule == 'seed'
        resp = self._call(self._planner_reset_cli, Trigger.Request(), self.reset_timeout_s, 'reset view planner')
        if not resp.success:
            raise RuntimeError(f'view planner reset refused: {resp.message}')
        if self.fresh_start:
            self.reset_map()
            self._recapture('start')

    def _recapture(self, why: str) -> None:
        """A new frame at the current view (a move to the current pose): every node processes it afresh."""
        T = self._current_T()
        resp = self._call(self._move_cli, sim_msgs.encode_move_request(T, T), self.move_timeout_s, f'recapture ({why})')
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
                               self.observe_timeout_s):
            raise TimeoutError(f'no {names.SUPPORT_PLANE_TOPIC} for frame {stamp} within {self.observe_timeout_s:g} s'
                               f' (latest {self._support_stamp_ns})')
        # target points are best effort and the detector publishes each frame once: bounded, not required
        got_points = self.spin_until(lambda: any(s >= stamp for s in self._target_points), self.target_points_timeout_s)
        n_points = max((n for s, n in self._target_points.items() if s >= stamp), default=0)
        if not got_points:
            self.get_logger().warning(f'no {names.TARGET_POINTS_TOPIC} for frame {stamp} within '
                                      f'{self.target_points_timeout_s:g} s; continuing (the grasp planner decides)')
        self.spin_until(lambda: stamp in self._pose_by_stamp, 2.0)
        T = self._pose_by_stamp.get(stamp, self._pose_T)
        if self._resolution_pending:  # the episode's first observation: the seed's resolution rule
            self._apply_resolution(n_points > 0, stamp)
        info = {'target_points_seen': got_points}
        if self._resolution_m is not None:
            info['resolution_m'] = self._resolution_m
        return Observation(stamp_ns=int(stamp), view=View.from_pose(T), target_visible=n_points > 0,
                           num_target_points=int(n_points), info=info)

    def _apply_resolution(self, target_visible: bool, stamp: int) -> None:
        """Seed §4: set the mapper's resolution for this episode and wait until its map has it (bounded)."""
        from avplug_nodes.core.view_planner import AvplugParams, choose_resolution

        res = float(choose_resolution(target_visible, AvplugParams(resolution_full_m=self.resolution_full_m,
                                                                   resolution_partial_m=self.resolution_partial_m)))
        req = SetParameters.Request()
        req.parameters = [Parameter('resolution_m', Parameter.Type.DOUBLE, res).to_parameter_msg()]
        resp = self._call(self._mapper_params_cli, req, self.observe_timeout_s, 'set map resolution')
        if not resp.results or not resp.results[0].successful:
            reason = resp.results[0].reason if resp.results else 'no result'
            raise RuntimeError(f'set map resolution {res} m: the mapper refused: {reason}')
        if not self.spin_until(lambda: self._support_resolution_m is not None
                               and abs(self._support_resolution_m - res) <= 1e-6
                               and self._support_stamp_ns is not None and self._support_stamp_ns >= stamp,
                               self.observe_timeout_s):
            raise TimeoutError(f'no {names.SUPPORT_PLANE_TOPIC} at {res * 100:.1f} cm for frame {stamp} within '
                               f'{self.observe_timeout_s:g} s (latest at {self._support_resolution_m} m)')
        self._resolution_m = res
        self._resolution_pending = False
        self._status['resolution_m'] = res
        self.get_logger().info(f'map resolution {res * 100:.1f} cm (seed rule: target '
                               f'{"visible" if target_visible else "fully occluded"} in frame {stamp})')

    def plan_grasp(self) -> GraspPlanResult:
        """Ask until the answer is for the latest frame (the planner pairs frames itself), up to stale_timeout_s."""
        stamp = self._latest_stamp_ns
        deadline = time.monotonic() + self.stale_timeout_s
        answers = 0
        while True:
            resp = self._call(self._grasp_cli, Trigger.Request(), self.plan_grasp_timeout_s, 'plan grasp')
            result, result_stamp = xm.decode_grasp_response(resp)
            answers += 1
            if result_stamp is None or stamp is None or result_stamp >= stamp:
                return result
            if time.monotonic() >= deadline:
                raise TimeoutError(f'plan grasp: still stale (frame {result_stamp} < {stamp}) after {answers} '
                                   f'answers in {self.stale_timeout_s:g} s')
            self.spin_until(lambda: False, self.stale_retry_delay_s)

    def plan_view(self) -> ViewPlan:
        for attempt in range(self.plan_view_recaptures + 1):
            try:
                return self._plan_view_once()
            except _InputsMissing as exc:
                if attempt == self.plan_view_recaptures:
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
        resp = self._call(self._view_cli, req, self.plan_view_timeout_s, 'plan view')
        views = plan_msgs.path_to_views(resp.plan)
        # the planner's status (latched JSON, one per plan) says why a path is empty and how long the plan took
        self.spin_until(lambda: any(t >= t_call for t, _ in self._planner_status), self.planner_status_timeout_s)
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
        resp = self._call(self._map_reset_cli, Trigger.Request(), self.reset_timeout_s, 'reset map')
        if not resp.success:
            raise RuntimeError(f'map reset refused: {resp.message}')

    def move_to(self, view: View) -> MoveOutcome:
        req = sim_msgs.encode_move_request(view.pose(), self._current_T())
        resp = self._call(self._move_cli, req, self.move_timeout_s, 'move')
        moved, stamp, reason = xm.decode_move_response(resp)
        if not moved:
            return MoveOutcome(False, reason or 'refused by the arm')
        self._latest_stamp_ns = stamp
        return MoveOutcome(True)

    def execute_grasp(self, grasp: SuctionGrasp) -> dict:
        n_before = len(self._grasp_results)
        req = sim_msgs.encode_grasp_request(grasp)
        resp = self._call(self._exec_cli, req, self.grasp_exec_timeout_s, 'execute grasp')
        if not self.spin_until(lambda: len(self._grasp_results) > n_before, self.grasp_exec_timeout_s):
            raise TimeoutError(f'no {names.SIM_GRASP_RESULT_TOPIC} within {self.grasp_exec_timeout_s:g} s '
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
                                                   'plan_ms_median': None, 'failure': failure}
        d.update({'scene': self.scene, 'tier': self.tier, 'seed': self.seed, 'policy': self.policy,
                  'resolution_rule': self.resolution_rule, 'resolution_m': self._resolution_m})
        return d

    def run(self) -> int:
        """Run the episode; publish and write the result; the process exit code (0 success, 1 failure, 2 no start)."""
        res: Optional[EpisodeResult] = None
        try:
            self.start_episode()
        except ExternalShutdownException:
            raise
        except Exception as exc:  # noqa: BLE001 — report why the episode could not start
            failure = f'start failed: {type(exc).__name__}: {exc}'
            self.get_logger().error(failure)
            result = self.result_json(None, failure)
            code = 2
        else:
            res = run_episode(self, self.sphere, max_steps=self.max_steps, execute_grasp=self.execute_grasp_enabled,
                              on_event=self.on_event, max_move_attempts=self.max_move_attempts,
                              time_limit_s=self.episode_time_limit_s or None)
            result = self.result_json(res)
            code = 0 if res.success else 1
        self._status.update({'state': 'finished', 'result': result})
        self._publish_status()
        if self.result_path:
            path = Path(self.result_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(path.suffix + '.tmp')
            tmp.write_text(json.dumps(result, indent=1))
            os.replace(tmp, path)  # atomic: a reader never sees half a file
        self.get_logger().info('RESULT ' + json.dumps({k: result.get(k) for k in (
            'success', 'steps', 'distance_m', 'plan_ms_median', 'failure')}))
        if not self.context.ok():
            return 130  # shut down from outside mid-episode: the result says where it stopped
        self.spin_until(lambda: False, self.linger_s)
        return code


def main(args=None) -> None:
    rclpy.init(args=args)  # Jazzy: returns None, no `with` form
    node = None
    code = 1
    try:
        node = ArmExecutive()
        code = node.run()
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    except ValueError as exc:  # bad parameters
        print(f'arm_executive: {exc}', file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(code)


if __name__ == '__main__':
    main()
