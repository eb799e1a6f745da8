"""``view_planner`` node: a view policy — AVPLUG, GridSearch, Random or NBV (``avplug_nodes.core.policies``) — behind
a nav_msgs/GetPlan service (wire format: avplug_msgs_py.plan_msgs).

Subscribes: VOXEL_MAP_TOPIC (the mapper's 3-state map, ``avplug_msgs_py.voxel_grid``), TARGET_POINTS_TOPIC
(PointCloud2, world, possibly empty). Services: PLAN_VIEW_SERVICE (GetPlan), PLANNER_RESET_SERVICE (Trigger).
Publishes: CHOSEN_VIEW_TOPIC, CANDIDATE_VIEWS_TOPIC, CANDIDATE_GAINS_TOPIC, PLAN_TIME_TOPIC, PLANNER_STATUS_TOPIC.

Parameters (``PlannerNodeParams``, ``AvplugParams``, ``BaselineParams``, each described for ``ros2 param describe``):
``policy`` (avplug | gridsearch | random | nbv), ``scene`` (tabletop | counter | physical_counter: the sphere V and its
limits) or explicit ``sphere_radius_m`` / ``theta_min_deg`` / ``theta_max_deg`` / ``phi_min_deg`` /
``phi_max_deg`` (NaN = the scene's), ``alpha`` and the other AvplugParams fields (NBV uses ``alpha`` and the FOV
cone too), the baselines' fields, ``grid_step_deg``,
``target`` (the known target: a packaged model, ``avplug_nodes.target_models``: a19_bulb | mug | cracker_box |
mustard_bottle; the simulator's ``target`` names the same ones), ``target_mesh_path`` (any other STL / OBJ model
instead; '' = the packaged ``target``), ``seed`` (the planner's rng is re-seeded with it on
every reset, so an episode replays identically), ``wait_timeout_s`` (how long a plan request waits for the map and
target points of its stamp), and the grasp planner's settings that AVPLUG's graspability gain reads
(``core.graspability.GAIN_GRASP_FIELDS``: the cup, ``max_normal_angle_deg``, ``planarity_scale_m``,
``quality_threshold``, the gripper, and the sensor's ``depth_noise_*`` model), declared under the
``suction_grasp_planner``'s own names: give both nodes the same values (the launchers do, ``--sensing realistic``
included), or the gain judges the seen surface by other tests than the grasp planner's.

Map resolution: a request whose ``tolerance`` field is > 0 (arm_executive puts the resolution it asked the mapper for
there; plan_msgs leaves the field otherwise unused) also waits for a map of that resolution (within 1e-6 m), so a plan
right after the mapper's resolution change never runs on the map of the old resolution.

Warm-up: before the node reports ready, AVPLUG plans once on an empty map and once on a small synthetic one (numba
kernels, cv2 / scipy paths loaded), so the first real plan costs what every later one does (NBV likewise);
GridSearch and Random need none (they do not read the map, and answer without waiting for it).
The planner is reset before the first real plan, so the warm-up leaves no trace in the episode.

Threading: subscriptions and services are in separate callback groups of a MultiThreadedExecutor, so a plan
request can wait for the inputs of its stamp while they arrive.
"""
from __future__ import annotations

import math
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Path as PathMsg
from nav_msgs.srv import GetPlan
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from avplug_msgs_py import names, plan_msgs
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.point_cloud2 import cloud_to_xyz
from avplug_msgs_py.pose import matrix_to_pose_stamped
from avplug_msgs_py.qos import qos_for_topic
from avplug_msgs_py.stamps import ns_to_stamp, stamp_to_ns
from avplug_msgs_py.status import json_to_string_msg
from avplug_nodes import shutdown, target_models
from avplug_nodes.core.baselines import BaselineParams
from avplug_nodes.core.graspability import GAIN_GRASP_FIELDS
from avplug_nodes.core.occupancy_map import MapParams, OccupancyMap
from avplug_nodes.core.params import ParamError, check_fields, param
from avplug_nodes.core.policies import POLICIES, make_view_planner
from avplug_nodes.core.sphere import SCENE_SPHERES, View, ViewSphere
from avplug_nodes.core.suction_grasp import SuctionGraspParams
from avplug_nodes.core.view_planner import AvplugParams
from avplug_nodes.camera_inputs import MapInput
from avplug_nodes.node_runner import ParameterError, declare_params, run_node

DEFAULT_MESH = target_models.model_path(target_models.DEFAULT_TARGET)
_NAN = float('nan')


@dataclass(frozen=True)
class PlannerNodeParams:
    """The view planner node's own parameters (AVPLUG's: ``AvplugParams``)."""

    policy: str = param('avplug', 'the view policy', choices=POLICIES)
    scene: str = param('tabletop', 'the scene whose sphere V (radius, theta / phi limits) is used',
                       choices=tuple(SCENE_SPHERES))
    sphere_radius_m: Optional[float] = param(None, "radius of V (m); not set: the scene's", low=0.0, low_open=True,
                                             none_value=_NAN)
    theta_min_deg: Optional[float] = param(None, "smallest elevation from vertical (deg); not set: the scene's",
                                           none_value=_NAN)
    theta_max_deg: Optional[float] = param(None, "largest elevation from vertical (deg); not set: the scene's",
                                           none_value=_NAN)
    phi_min_deg: Optional[float] = param(None, "smallest azimuth (deg); not set: the scene's", none_value=_NAN)
    phi_max_deg: Optional[float] = param(None, "largest azimuth (deg); not set: the scene's", none_value=_NAN)
    grid_step_deg: float = param(5.0, "GridSearch's lattice spacing (deg, seed: 5)", low=0.0, low_open=True)
    target: str = param(target_models.DEFAULT_TARGET, "the known target: a packaged model (avplug_nodes/models), "
                        'the one the simulator places', choices=target_models.PACKAGED_TARGETS)
    target_mesh_path: str = param('', "the known target's mesh (STL / OBJ, metres, resting at z = 0) instead of a "
                                      "packaged target; '' = the packaged target's")
    seed: int = param(0, "the planner's rng seed, re-seeded at every reset (an episode replays identically)", low=0)
    wait_timeout_s: float = param(10.0, 'how long a plan request waits for the map and target points of its stamp '
                                        '(s)', low=0.0, low_open=True)

    def __post_init__(self) -> None:
        check_fields(self)

    def sphere(self) -> ViewSphere:
        """The scene's V with the explicit overrides applied."""
        base = SCENE_SPHERES[self.scene]
        vals = {'radius_m': self.sphere_radius_m, 'theta_min_deg': self.theta_min_deg,
                'theta_max_deg': self.theta_max_deg, 'phi_min_deg': self.phi_min_deg, 'phi_max_deg': self.phi_max_deg}
        vals = {k: getattr(base, k) if v is None else float(v) for k, v in vals.items()}
        if vals['theta_min_deg'] > vals['theta_max_deg']:
            raise ParamError('theta_max_deg', f"must be >= theta_min_deg {vals['theta_min_deg']:g}, got "
                             f"{vals['theta_max_deg']:g}")
        if vals['phi_min_deg'] > vals['phi_max_deg']:
            raise ParamError('phi_max_deg', f"must be >= phi_min_deg {vals['phi_min_deg']:g}, got "
                             f"{vals['phi_max_deg']:g}")
        custom = any(vals[k] != getattr(base, k) for k in vals)
        return ViewSphere(self.scene + ('_custom' if custom else ''), vals['radius_m'], vals['theta_min_deg'],
                          vals['theta_max_deg'], vals['phi_min_deg'], vals['phi_max_deg'],
                          base.worksurface_half_extent_m)


class ViewPlannerNode(Node):
    """Thin shell over AvplugPlanner / GridSearchPlanner (module docstring)."""

    def __init__(self):
        super().__init__('view_planner')
        node = declare_params(self, PlannerNodeParams)
        avplug = declare_params(self, AvplugParams)
        baselines = declare_params(self, BaselineParams)
        # the graspability gain's view of the grasp planner: its cup, tests and sensor model, under its own names
        grasp = declare_params(self, SuctionGraspParams, fields=GAIN_GRASP_FIELDS)
        self.policy = node.policy
        try:
            self.sphere = node.sphere()
        except ParamError as exc:
            raise ParameterError(f'parameter {exc}') from None
        self.seed = node.seed
        self.wait_timeout_s = node.wait_timeout_s
        if node.target_mesh_path and node.target != target_models.DEFAULT_TARGET:
            raise ParameterError(f'parameter target_mesh_path: give either target ({node.target!r}, a packaged '
                                 f'model) or target_mesh_path, not both')
        self.target = node.target_mesh_path or node.target
        mesh = self._load_mesh(node.target_mesh_path, node.target) if self.policy == 'avplug' else None
        self.planner = make_view_planner(self.policy, self.sphere, mesh, avplug, node.grid_step_deg, baselines,
                                         grasp_params=grasp)

        self._cond = threading.Condition()
        self._points: Optional[np.ndarray] = None
        self._points_stamp_ns: Optional[int] = None
        self._pending_reset = True  # the first request's start is the initial view
        self._rng = np.random.default_rng(self.seed)
        warm_ms = self._warm_up() if self.planner.uses_map else 0.0
        shutdown.on_request(self._wake_waiters)  # a plan request waiting for its inputs ends at once

        inputs = MutuallyExclusiveCallbackGroup()
        services = MutuallyExclusiveCallbackGroup()
        self._maps = MapInput(self, self._cond, callback_group=inputs)
        self.create_subscription(PointCloud2, names.TARGET_POINTS_TOPIC, self._on_points,
                                 qos_for_topic(names.TARGET_POINTS_TOPIC), callback_group=inputs)
        self.create_service(GetPlan, names.PLAN_VIEW_SERVICE, self._on_plan, callback_group=services)
        self.create_service(Trigger, names.PLANNER_RESET_SERVICE, self._on_reset, callback_group=services)
        # same group as the plan service: a refusal is in the planner before the next plan request is served
        self.create_service(GetPlan, names.PLANNER_NOTE_REFUSED_SERVICE, self._on_note_refused,
                            callback_group=services)
        self.chosen_pub = self.create_publisher(PoseStamped, names.CHOSEN_VIEW_TOPIC,
                                                qos_for_topic(names.CHOSEN_VIEW_TOPIC))
        self.candidates_pub = self.create_publisher(PoseArray, names.CANDIDATE_VIEWS_TOPIC,
                                                    qos_for_topic(names.CANDIDATE_VIEWS_TOPIC))
        self.gains_pub = self.create_publisher(MarkerArray, names.CANDIDATE_GAINS_TOPIC,
                                               qos_for_topic(names.CANDIDATE_GAINS_TOPIC))
        self.time_pub = self.create_publisher(Float64, names.PLAN_TIME_TOPIC, qos_for_topic(names.PLAN_TIME_TOPIC))
        self.status_pub = self.create_publisher(String, names.PLANNER_STATUS_TOPIC,
                                                qos_for_topic(names.PLANNER_STATUS_TOPIC))
        self.get_logger().info(
            f'view_planner ready: policy={self.policy} target={self.target} sphere={self.sphere.name} '
            f'r={self.sphere.radius_m:.3f} m '
            f'theta=[{self.sphere.theta_min_deg:g}, {self.sphere.theta_max_deg:g}] deg '
            f'phi=[{self.sphere.phi_min_deg:g}, {self.sphere.phi_max_deg:g}] deg, warm-up {warm_ms:.0f} ms'
            + (f', graspability gain: q >= {grasp.quality_threshold:g}, psi {grasp.max_normal_angle_deg:g} deg, '
               f'depth noise {1e3 * grasp.depth_noise_base_m:g} mm + {1e3 * grasp.depth_noise_quad_m_per_m2:g} '
               f'mm/m^2' if self.policy == 'avplug' and avplug.graspability_gain else ''))

    def _wake_waiters(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def _warm_up(self) -> float:
        """Plan on an empty and on a small synthetic map (octree_mapper's default bounds); the wall time (ms)."""
        t0 = time.perf_counter()
        s = self.sphere
        view = View(s.position(0.5 * (s.theta_min_deg + s.theta_max_deg),
                               0.5 * (s.phi_min_deg + s.phi_max_deg)).reshape(3), np.zeros(3))
        rng = np.random.default_rng(0)  # throwaway: the episode's rng is re-seeded at its first plan
        bounds = {k: v for k, v in MapParams().map_kwargs().items() if k.startswith('bounds')}  # the mapper's default
        try:
            self.planner.reset(view)
            self.planner.plan(OccupancyMap(resolution_m=0.01, **bounds), np.zeros((0, 3)), view, rng)
            # a worksurface patch with a box on it and a few target points beside the box
            xs = np.linspace(-0.2, 0.2, 41)
            X, Y = np.meshgrid(xs, xs)
            pts = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
            pts[(np.abs(pts[:, 0]) < 0.05) & (np.abs(pts[:, 1]) < 0.05), 2] = 0.08
            occ = OccupancyMap(resolution_m=0.03, **bounds)
            occ.insert_scan(pts.astype(np.float32), view.p)
            self.planner.reset(view)
            self.planner.plan(occ, np.array([[0.08, 0.0, 0.03], [0.09, 0.01, 0.04]]), view, rng)
        except Exception as exc:  # a warm-up failure only costs the first plan time; say so and go on
            self.get_logger().warning(f'planner warm-up failed ({type(exc).__name__}: {exc}); the first plan '
                                      f'loads the kernels instead')
        self._pending_reset = True
        return 1e3 * (time.perf_counter() - t0)

    # ------------------------------------------------------------------------------------------------ setup
    def _load_mesh(self, path_text: str, target: str = target_models.DEFAULT_TARGET):
        """The known target's model: the mesh file ``path_text``, or the packaged model of ``target``."""
        path = Path(path_text) if path_text else target_models.model_path(target)
        try:
            return target_models.load_mesh(path)
        except FileNotFoundError as exc:
            raise ParameterError(f"parameter {'target_mesh_path' if path_text else 'target'}: {exc}") from None

    # ----------------------------------------------------------------------------------------------- inputs
    def _on_points(self, msg: PointCloud2) -> None:
        try:
            if msg.header.frame_id != names.WORLD_FRAME:
                raise MessageDecodeError(f'PointCloud2.header.frame_id: expected {names.WORLD_FRAME!r}, '
                                         f'got {msg.header.frame_id!r}')
            pts = np.array(cloud_to_xyz(msg, remove_nans=True), dtype=np.float64)
            stamp = stamp_to_ns(msg.header.stamp)
        except MessageDecodeError as exc:
            self.get_logger().warning(f'dropped malformed target points on {names.TARGET_POINTS_TOPIC}: {exc}')
            return
        with self._cond:
            self._points, self._points_stamp_ns = pts, stamp
            self._cond.notify_all()

    # ---------------------------------------------------------------------------------------------- services
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._pending_reset = True
        response.success = True
        response.message = 'planner reset: the next plan request starts a new episode'
        return response

    def _on_note_refused(self, request: GetPlan.Request, response: GetPlan.Response) -> GetPlan.Response:
        """The arm refused the move to this view: the planner does not propose it (or one next to it) again this
        episode (``note_refused`` of the policy; GridSearch's raster just moves on). Empty path; a malformed pose
        is one warning, and the frame id of the answer says 'refused: <reason>'."""
        response.plan = PathMsg()
        response.plan.header.frame_id = names.WORLD_FRAME
        try:
            view = View.from_pose(plan_msgs.parse_refused_view_request(request))
        except (MessageDecodeError, ValueError) as exc:
            self.get_logger().warning(f'{names.PLANNER_NOTE_REFUSED_SERVICE}: dropped a malformed view: {exc}')
            response.plan.header.frame_id = f'refused: {exc}'
            return response
        if self._pending_reset:
            return response  # a new episode starts with the next plan request: nothing to remember yet
        self.planner.note_refused(view)
        self.get_logger().info(f'refused view noted: position {np.round(view.p, 3).tolist()}')
        return response

    def _inputs_ready(self, stamp_ns: int, resolution_m: float = 0.0) -> bool:
        if not self.planner.uses_map:
            return True  # GridSearch and Random do not look at the map
        return (self._maps.map is not None and self._points is not None
                and self._maps.stamp_ns >= stamp_ns and self._points_stamp_ns >= stamp_ns
                and (resolution_m <= 0.0 or abs(float(self._maps.map.resolution_m) - resolution_m) <= 1e-6))

    def _on_plan(self, request: GetPlan.Request, response: GetPlan.Response) -> GetPlan.Response:
        response.plan = PathMsg()
        response.plan.header.frame_id = names.WORLD_FRAME
        try:
            T, stamp_ns = plan_msgs.parse_plan_request(request)
            current = View.from_pose(T)
            want_res_m = float(request.tolerance) if math.isfinite(request.tolerance) else 0.0
        except (MessageDecodeError, ValueError) as exc:
            self.get_logger().warning(f'plan request rejected, empty plan: {exc}')
            self._publish_status(plan_msgs.plan_status('error', self.policy, 0, reason=str(exc)))
            return response
        with self._cond:
            ready = self._cond.wait_for(lambda: self._inputs_ready(stamp_ns, want_res_m) or shutdown.requested(),
                                        timeout=self.wait_timeout_s)
            ready = ready and not shutdown.requested()
            occ, points = self._maps.map, self._points
            planned_stamp = max(self._maps.stamp_ns or 0, stamp_ns)
        response.plan.header.stamp = ns_to_stamp(int(stamp_ns))
        if not ready:
            res_txt = f' at {want_res_m * 100:.1f} cm' if want_res_m > 0 else ''
            got_res = '' if self._maps.map is None else f' at {float(self._maps.map.resolution_m) * 100:.1f} cm'
            reason = (f'no map{res_txt} / target points with stamp >= {stamp_ns} ns within '
                      f'{self.wait_timeout_s:.1f} s (latest map: {self._maps.stamp_ns}{got_res}, latest target '
                      f'points: {self._points_stamp_ns})')
            self.get_logger().warning(f'empty plan: {reason}')
            self._publish_status(plan_msgs.plan_status('timeout', self.policy, stamp_ns, reason=reason))
            return response
        if self._pending_reset:
            self.planner.reset(current)
            self._rng = np.random.default_rng(self.seed)
            self._pending_reset = False
        t0 = time.perf_counter()
        try:
            plan = self.planner.plan(occ, points if points is not None else np.zeros((0, 3)), current, self._rng)
        except Exception as exc:  # a planner bug must not take the node down; say what happened
            self.get_logger().error(f'planner failed, empty plan: {type(exc).__name__}: {exc}')
            self._publish_status(plan_msgs.plan_status('error', self.policy, stamp_ns, reason=str(exc)))
            return response
        plan_ms = 1e3 * (time.perf_counter() - t0)
        response.plan = plan_msgs.views_to_path(plan.views, planned_stamp)
        self._publish_plan(plan, planned_stamp, plan_ms)
        return response

    # -------------------------------------------------------------------------------------------- publishing
    def _publish_status(self, status: dict) -> None:
        self.status_pub.publish(json_to_string_msg(status))

    def _publish_plan(self, plan, stamp_ns: int, plan_ms: float) -> None:
        if plan.views:
            self.chosen_pub.publish(matrix_to_pose_stamped(plan.views[0].pose(), names.WORLD_FRAME, stamp_ns))
        P = plan.info.get('candidate_positions')
        C = plan.info.get('candidate_look_at')
        G = plan.info.get('candidate_gains')
        if P is None:  # GridSearch: the chosen view is the only candidate
            P = np.array([v.p for v in plan.views]).reshape(-1, 3)
            C = np.array([v.c for v in plan.views]).reshape(-1, 3)
            G = np.zeros(len(P))
        cand_views = [View.from_arrays(p, c) for p, c in zip(P, C)]
        self.candidates_pub.publish(plan_msgs.views_to_pose_array(cand_views, stamp_ns))
        self.gains_pub.publish(plan_msgs.gains_to_marker_array(P, C, G, stamp_ns))
        self.time_pub.publish(plan_msgs.plan_time_msg(plan_ms))
        self._publish_status(plan_msgs.plan_status(plan.status, self.policy, stamp_ns, plan.gains, plan.scores,
                                                   plan.timings_ms, plan_ms, info=plan.info))
        self.get_logger().info(f'plan {plan.status}: {len(plan.views)} views, {plan_ms:.1f} ms, stamp {stamp_ns}')


def main(args=None) -> int:
    # subscriptions and services in separate callback groups: a plan request waits while its inputs arrive
    return run_node(ViewPlannerNode, args, name='view_planner', spin='multi', num_threads=3)


if __name__ == '__main__':
    sys.exit(main())
