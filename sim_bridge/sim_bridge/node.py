"""The ``sim_bridge`` node: a ``SimWorld`` behind the CONTRACT camera topics and the sim commands of ``sim_msgs``.

Publishes (every frame on all of them with ONE stamp): colour ``rgb8``, depth ``32FC1`` (metres, NaN = no return),
camera info, the organized ``PointCloud2`` in the optical frame, the camera ``PoseStamped`` in ``world``,
``/joint_states`` (Fetch joints, or the floating tool's view state), and the ground-truth mask on
``SIM_TARGET_MASK_TOPIC``; the scene as a latched MarkerArray on ``SIM_SCENE_MARKERS_TOPIC``. A new frame (a new
stamp) is captured after every completed motion; the last frame is re-published at ``idle_rate_hz`` KEEPING its stamp
(the mapper and detector dedupe by stamp). Commands: ``/sim/move_camera``, ``/sim/execute_grasp``,
``/sim/reset_scene`` — see ``avplug_msgs_py.sim_msgs``.

Parameters (``SimBridgeParams``, each with its description and range: ``ros2 param describe``): ``scene``
('tabletop'), ``tier`` (1), ``seed`` (0), ``target`` ('a19_bulb' | 'mug' | 'cracker_box' | 'mustard_bottle': the
tier's known target; a scene file names its own), ``scene_file`` ('' = none), ``sensing`` ('ideal' | 'realistic'),
``arm_mode`` ('floating' | 'fetch'),
``idle_rate_hz`` (1.0; 0 = off), ``depth_noise_std_m`` (0.0), ``initial_view`` ('sample': rejection sampling until
``start_view_oracle`` — the planarity planner by default, or 'dexnet3' — calls the view non-graspable; or
'theta_deg,phi_deg,cx_m,cy_m'). The planarity judge decides as the graph's first grasp plan will
(``sim_bridge.robot_side.first_frame_judge``): the mask of ``start_view_detector`` ('hsv', the target_detector's
default), the scene's workcell and, with realistic sensing, the sensor's near limit (as ``run_graph.sh --sensing
realistic`` configures the grasp planner), and the map of that one frame at the executive's default resolution rule.

Simulated time: with rclpy's ``use_sim_time`` set (``-p use_sim_time:=true``, as on every node of the graph), the
node publishes ``/clock`` (``rosgraph_msgs/Clock``) from a ``SimClock`` (``sim_bridge.sim_clock``: real time while
idle at ``real_time_factor``, ticked at ``clock_rate_hz`` on the steady clock; each move and grasp advances it by its
simulated duration at ``tool_speed_m_s``) and stamps every frame with it. Without it, frames carry the node's ROS
(wall) time as before.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Optional

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.srv import GetPlan
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from avplug_msgs_py import names, sim_msgs
from avplug_msgs_py.camera_info import intrinsics_to_camera_info
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.image import array_to_image
from avplug_msgs_py.point_cloud2 import xyz_to_cloud
from avplug_msgs_py.pose import matrix_to_pose_stamped
from avplug_msgs_py.qos import CAMERA_PUBLISHER_QOS, CLOCK_QOS, LATCHED_QOS
from avplug_msgs_py.stamps import ns_to_stamp
from avplug_msgs_py.status import json_to_string_msg
from avplug_nodes.core.episode import ExecutiveParams
from avplug_nodes.core.occupancy_map import MapParams
from avplug_nodes.core.params import check_fields, param
from avplug_nodes.core.sphere import View
from avplug_nodes.core.types import SuctionGrasp
from avplug_nodes.node_runner import ParameterError, declare_params, run_node, steady_timer
from sim_bridge.grasp_oracle import ORACLES, SimGraspOracle
from sim_bridge.objects import TARGET_KINDS, TARGET_OBJECT
from sim_bridge.robot_side import DETECTORS, first_frame_judge, robot_grasp_params, target_detector
from sim_bridge.scene import ARM_MODES, SCENES
from sim_bridge.seeding import STREAM_INITIAL_VIEW, derived_rng
from sim_bridge.sim_clock import SimClock
from sim_bridge.world import FIRST_STAMP_NS, SceneConfig, SimWorld


@dataclass(frozen=True)
class SimBridgeParams:
    """The simulator node's parameters."""

    scene: str = param('tabletop', 'the scene (fixed bodies and the sphere V)', choices=SCENES)
    tier: int = param(1, 'clutter tier (seed §4), ignored with a scene file', low=1, high=3)
    seed: int = param(0, 'scene seed: placement, initial view and noise derive from it', low=0)
    scene_file: str = param('', "a YAML scene file (README 'Scene files'); '' = the built-in tier")
    target: str = param(TARGET_OBJECT, "the tier's known target (the view_planner's target names the same model); "
                                       'ignored with a scene file, which names its own', choices=TARGET_KINDS)
    arm_mode: str = param('floating', "'floating' (the seed's floating tool) or 'fetch' (IK, refuses unreachable "
                                      'views)', choices=ARM_MODES)
    idle_rate_hz: float = param(1.0, 'idle republication of the current frame, same stamp; 0 = off (Hz)', low=0.0)
    depth_noise_std_m: float = param(0.0, 'Gaussian depth noise at 1 m, growing with depth squared (m)', low=0.0)
    sensing: str = param('ideal', "'ideal' (exact depth and colour) or 'realistic' (a structured-light sensor: "
                                  "depth noise, quantization, holes, varied lighting; sim_bridge.sensing)",
                         choices=('ideal', 'realistic'))
    initial_view: str = param('sample', "'sample' (rejection sampling of a non-graspable view, seed §4) or "
                                        "'theta_deg,phi_deg,cx_m,cy_m'")
    start_view_oracle: str = param('planarity', "who says 'non-graspable' when sampling the initial view: the graph's "
                                                "own planarity planner, or the seed's 'dexnet3' oracle",
                                   choices=ORACLES)
    start_view_detector: str = param('hsv', "the target mask the start-view judge gives the planarity planner: 'hsv' "
                                            "(the graph's target_detector) or 'ground_truth' (set it with that "
                                            'node\'s use_ground_truth_mask:=true)', choices=DETECTORS)
    clock_rate_hz: float = param(50.0, '/clock publication rate under use_sim_time (Hz, steady clock)', low=1.0,
                                 high=1000.0)
    real_time_factor: float = param(1.0, 'simulated seconds per wall second while the world stands still '
                                         '(use_sim_time)', low=0.0, high=100.0)
    tool_speed_m_s: float = param(0.25, 'simulated tool speed: a move or grasp lasts its path length over it '
                                        '(use_sim_time; m/s)', low=0.001, high=10.0)

    def __post_init__(self) -> None:
        check_fields(self)


def parse_initial_view(text: str, sphere) -> Optional[View]:
    """'sample' -> None; 'theta_deg,phi_deg,cx_m,cy_m' -> that View on ``sphere``. ValueError otherwise."""
    if text.strip().lower() == 'sample':
        return None
    parts = [p for p in text.replace(' ', '').split(',') if p]
    if len(parts) != 4:
        raise ValueError(f"initial_view must be 'sample' or 'theta_deg,phi_deg,cx_m,cy_m', got {text!r}")
    theta, phi, cx, cy = (float(p) for p in parts)
    return View.from_arrays(sphere.position(theta, phi), (cx, cy, 0.0))


def scene_markers(world: SimWorld, stamp) -> bytes:
    """The scene's MarkerArray, serialized (``sim_msgs.scene_markers_cdr``): every fixed body and object as posed."""
    return sim_msgs.scene_markers_cdr([(name, np.asarray(mesh.vertices)[np.asarray(mesh.faces).reshape(-1)], color)
                                       for name, mesh, color, _is_target in world.scene_meshes()], stamp)


class SimBridge(Node):
    """The simulator node; see the module docstring."""

    def __init__(self) -> None:
        super().__init__('sim_bridge')
        self.params: SimBridgeParams = declare_params(self, SimBridgeParams)
        self.idle_rate_hz = self.params.idle_rate_hz

        # reliable writers (keep last 5): the nodes' best-effort readers match them, and the bag recorder, which
        # subscribes with the offered QoS, gets every frame (issue 2 / the recorder missing frames under load)
        q = CAMERA_PUBLISHER_QOS
        self.pub_color = self.create_publisher(Image, names.COLOR_IMAGE_TOPIC, q)
        self.pub_depth = self.create_publisher(Image, names.DEPTH_IMAGE_TOPIC, q)
        self.pub_info = self.create_publisher(CameraInfo, names.DEPTH_CAMERA_INFO_TOPIC, q)
        self.pub_points = self.create_publisher(PointCloud2, names.POINTS_TOPIC, q)
        self.pub_pose = self.create_publisher(PoseStamped, names.CAMERA_POSE_TOPIC, q)
        self.pub_joints = self.create_publisher(JointState, names.JOINT_STATES_TOPIC, q)
        self.pub_mask = self.create_publisher(Image, names.SIM_TARGET_MASK_TOPIC, q)
        self.pub_markers = self.create_publisher(MarkerArray, names.SIM_SCENE_MARKERS_TOPIC, LATCHED_QOS)
        self.pub_grasp = self.create_publisher(String, names.SIM_GRASP_RESULT_TOPIC, LATCHED_QOS)

        self.world: Optional[SimWorld] = None
        self._last_msgs: Optional[list] = None
        self._last_stamp_ns = 0
        self.sim_clock: Optional[SimClock] = None
        if self.get_parameter('use_sim_time').value:
            p = self.params
            self.sim_clock = SimClock(FIRST_STAMP_NS, p.tool_speed_m_s, p.real_time_factor)
            self.pub_clock = self.create_publisher(Clock, names.CLOCK_TOPIC, CLOCK_QOS)
            self._publish_clock()
            # the steady clock drives the tick: a timer on the node's own (simulated) clock would wait for itself
            steady_timer(self, 1.0 / p.clock_rate_hz, self._tick_clock)
        self._rebuild()

        self.create_service(GetPlan, names.SIM_MOVE_CAMERA_SERVICE, self._on_move)
        self.create_service(GetPlan, names.SIM_EXECUTE_GRASP_SERVICE, self._on_grasp)
        self.create_service(Trigger, names.SIM_RESET_SCENE_SERVICE, self._on_reset)
        # after the services: a new publisher on the status topic tells the executive that a restarted simulator
        # serves (names.SERVICE_NODE_TOPICS)
        self.pub_status = self.create_publisher(String, names.SIM_STATUS_TOPIC, LATCHED_QOS)
        if self.idle_rate_hz > 0:
            steady_timer(self, 1.0 / self.idle_rate_hz, self._republish)  # a wall rate, whatever the clock
        self.get_logger().info(f'sim_bridge ready: {self._describe()}')

    # --- scene ---------------------------------------------------------------------------------------------------
    def _config(self) -> SceneConfig:
        p = self.params
        return SceneConfig(scene=p.scene, tier=p.tier, seed=p.seed, scene_file=p.scene_file or None,
                           arm_mode=p.arm_mode, depth_noise_std_m=p.depth_noise_std_m, sensing=p.sensing,
                           target=p.target)

    def _describe(self) -> str:
        c = self.world.config
        theta, phi = self.world.current_view.angles_deg()
        return (f'scene={self.world.scene.scene_kind} tier={c.tier} seed={c.seed} '
                f'target={self.world.scene.target.kind} arm_mode={c.arm_mode} '
                f'view theta={theta:.1f} phi={phi:.1f} stamp={self._last_stamp_ns}')

    def _rebuild(self) -> View:
        """Build the world from the parameters, choose the initial view, move there and publish (ValueError when
        the parameters are bad, RuntimeError when no initial view is found)."""
        cfg = self._config()
        if self.world is None:
            self.world = SimWorld(cfg)
        else:
            self.world.reset(cfg)
        view = parse_initial_view(self.params.initial_view, self.world.sphere)
        if view is None:  # the initial view's rejection test (seed §4), judged as the graph's first grasp plan will
            # judge that frame: its detector, its planner's settings, the map of the one frame (robot_side)
            planarity = robot_grasp_params(self.world.scene.scene_kind, cfg.sensing)
            oracle = SimGraspOracle(self.world, self.params.start_view_oracle, planarity=planarity)
            judge = first_frame_judge(oracle, target_detector(self.params.start_view_detector), MapParams(),
                                      ExecutiveParams())
            view = self.world.sample_initial_view(judge, derived_rng(cfg.seed, STREAM_INITIAL_VIEW))
        res = self.world.move_to(view)
        if not res.ok:
            raise RuntimeError(f'initial view refused: {res.reason}')
        self.pub_markers.publish(scene_markers(self.world, ns_to_stamp(self._next_stamp_ns(advance=False))))
        self._capture_and_publish()
        return view

    # --- time ----------------------------------------------------------------------------------------------------
    def _publish_clock(self) -> None:
        self.pub_clock.publish(Clock(clock=ns_to_stamp(self.sim_clock.now_ns)))

    def _tick_clock(self) -> None:
        self.sim_clock.tick_wall(1.0 / self.params.clock_rate_hz)
        self._publish_clock()

    def _simulate_duration(self, waypoints_m) -> None:
        """A step's simulated duration (use_sim_time): the clock jumps by it and says so at once."""
        if self.sim_clock is not None:
            self.sim_clock.advance_s(self.sim_clock.path_duration_s(waypoints_m))
            self._publish_clock()

    # --- frames --------------------------------------------------------------------------------------------------
    def _next_stamp_ns(self, advance: bool = True) -> int:
        now = self.sim_clock.now_ns if self.sim_clock is not None else int(self.get_clock().now().nanoseconds)
        stamp = max(now, self._last_stamp_ns + 1)
        if advance:
            self._last_stamp_ns = stamp
        return stamp

    def _capture_and_publish(self) -> int:
        frame = self.world.render()
        stamp_ns = self._next_stamp_ns()
        st = ns_to_stamp(stamp_ns)
        of = names.CAMERA_OPTICAL_FRAME
        intr = frame.intrinsics
        joint_names, q = self.world.joint_state()
        js = JointState()
        js.header.stamp = st
        js.header.frame_id = names.BASE_FRAME
        js.name = list(joint_names)
        js.position = [float(v) for v in q]
        msgs = [
            (self.pub_color, array_to_image(frame.rgb, 'rgb8', of, st)),
            (self.pub_depth, array_to_image(frame.depth_m, '32FC1', of, st)),
            (self.pub_info, intrinsics_to_camera_info(intr, of, st)),
            (self.pub_points, xyz_to_cloud(intr.deproject(frame.depth_m), of, st)),
            (self.pub_mask, array_to_image(frame.target_mask_gt, 'mono8', of, st)),
            (self.pub_joints, js),
            # the pose last: a subscriber that has the pose of a stamp has had the chance to get its images
            (self.pub_pose, matrix_to_pose_stamped(frame.T_world_camera, names.WORLD_FRAME, st)),
        ]
        self._last_msgs = msgs
        for pub, msg in msgs:
            pub.publish(msg)
        return stamp_ns

    def _republish(self) -> None:
        """Idle re-publication of the last frame with its ORIGINAL stamp."""
        if self._last_msgs is not None:
            for pub, msg in self._last_msgs:
                pub.publish(msg)

    def _status(self, event: str, **fields) -> None:
        self.pub_status.publish(json_to_string_msg({'event': event, 'stamp_ns': self._last_stamp_ns, **fields}))

    # --- services ------------------------------------------------------------------------------------------------
    def _on_move(self, req: GetPlan.Request, resp: GetPlan.Response) -> GetPlan.Response:
        try:
            T_goal = sim_msgs.decode_move_request(req)
            view = View.from_pose(T_goal)
        except (MessageDecodeError, ValueError) as exc:
            reason = f'malformed goal: {exc}'
            self.get_logger().warning(f'{names.SIM_MOVE_CAMERA_SERVICE}: refused, {reason}')
            self._status('refused', reason=reason)
            return sim_msgs.encode_move_response(False, reason=reason)
        T_start = self.world.current_view.pose()
        res = self.world.move_to(view)
        if not res.ok:
            self.get_logger().warning(f'{names.SIM_MOVE_CAMERA_SERVICE}: refused, {res.reason}')
            self._status('refused', reason=res.reason)
            return sim_msgs.encode_move_response(False, reason=res.reason)
        self._simulate_duration([T_start[:3, 3], view.pose()[:3, 3]])
        stamp_ns = self._capture_and_publish()
        self._status('moved', reason='', view={'position': list(view.position), 'look_at': list(view.look_at)})
        return sim_msgs.encode_move_response(True, stamp_ns, T_start, view.pose())

    def _on_grasp(self, req: GetPlan.Request, resp: GetPlan.Response) -> GetPlan.Response:
        try:
            contact, approach = sim_msgs.decode_grasp_pose(req.goal)
        except MessageDecodeError as exc:
            reason = f'malformed grasp pose: {exc}'
            self.get_logger().warning(f'{names.SIM_EXECUTE_GRASP_SERVICE}: refused, {reason}')
            self._status('refused', reason=reason)
            return sim_msgs.encode_trajectory_response([], reason=reason)
        result = self.world.execute_grasp(SuctionGrasp(contact, approach, quality=float('nan')))
        self._simulate_duration([np.asarray(T, float)[:3, 3] for T in result.trajectory])
        out = result.to_dict()
        out['stamp_ns'] = self._last_stamp_ns
        self.pub_grasp.publish(sim_msgs.grasp_result_to_msg(out))
        self._status('grasp', reason=result.reason, success=result.success)
        self.get_logger().info(f'grasp: success={result.success} ({result.reason}), lift '
                               f'{result.target_lift_m:.3f} m, disturbed {result.disturbed}')
        self.pub_markers.publish(scene_markers(self.world, ns_to_stamp(self._last_stamp_ns)))
        return sim_msgs.encode_trajectory_response(result.trajectory, self._last_stamp_ns, reason=result.reason)

    def _on_reset(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        try:
            view = self._rebuild()
        except (ValueError, RuntimeError, KeyError) as exc:
            resp.success = False
            resp.message = f'reset failed: {exc}'
            self.get_logger().warning(f'{names.SIM_RESET_SCENE_SERVICE}: {resp.message}')
            return resp
        c = self.world.config
        info = {'scene': self.world.scene.scene_kind, 'tier': c.tier, 'seed': c.seed,
                'target': self.world.scene.target.kind, 'stamp_ns': self._last_stamp_ns,
                'initial_view': {'position': list(view.position), 'look_at': list(view.look_at)}}
        self._status('reset', reason='', **info)
        self.get_logger().info(f'scene reset: {self._describe()}')
        resp.success = True
        resp.message = json_to_string_msg(info).data
        return resp

    def destroy_node(self) -> None:
        if self.world is not None:
            self.world.close()
        super().destroy_node()


def _make_node() -> SimBridge:
    try:
        return SimBridge()
    except (ValueError, RuntimeError, FileNotFoundError) as exc:  # a bad scene file, no initial view, ...
        if isinstance(exc, ParameterError):
            raise
        raise ParameterError(str(exc)) from None


def main(args=None) -> int:
    return run_node(_make_node, args, name='sim_bridge')


if __name__ == '__main__':
    sys.exit(main())
