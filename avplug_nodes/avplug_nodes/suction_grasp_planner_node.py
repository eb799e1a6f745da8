"""suction_grasp_planner: plans a suction grasp on the latest frame when asked (a thin shell over the core).

Subscribes (SENSOR_DATA_QOS) DEPTH_IMAGE_TOPIC (32FC1 m or 16UC1 mm), DEPTH_CAMERA_INFO_TOPIC, CAMERA_POSE_TOPIC
(frame world) and TARGET_MASK_TOPIC (mono8 from target_detector, nonzero = target); depth, pose and mask are paired
by exact stamp (at most ``buffer_stamps`` incomplete stamps kept), camera info of the same stamp or else the latest.
The newest complete frame is kept.

Service PLAN_GRASP_SERVICE (std_srvs/Trigger): plans on that frame with
``avplug_nodes.core.suction_grasp.SuctionGraspPlanner`` (candidates drawn from ``default_rng(seed)``, so the same
frame always gives the same answer, the one ``is_graspable`` gives) and answers as ``avplug_msgs_py.grasp_msgs``
documents (success = a grasp cleared the threshold and is collision-free; message = one JSON object). An empty mask is
the normal answer "not_visible"; before any frame arrives the answer is "no_frame" with stamp_ns 0. Publishes the
chosen grasp on GRASP_POSE_TOPIC (PoseStamped, z axis = approach) and every candidate on GRASP_CANDIDATES_TOPIC
(MarkerArray). Parameters: every field of ``SuctionGraspParams`` under its own name (``approach_standoff_m`` < 0
means "from the camera"), ``seed``, ``buffer_stamps``, ``publish_markers``. Malformed messages, or a mask / depth /
camera info whose sizes disagree, give one warning naming the problem and are dropped; the node keeps running.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Optional

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from avplug_msgs_py import grasp_msgs, names
from avplug_msgs_py.camera_info import camera_info_to_intrinsics
from avplug_msgs_py.camera_model import CameraIntrinsics
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.image import image_to_array, image_to_depth_m
from avplug_msgs_py.pose import pose_stamped_to_matrix
from avplug_msgs_py.qos import SENSOR_DATA_QOS, qos_for_topic
from avplug_msgs_py.stamps import stamp_to_ns
from avplug_nodes.core.suction_grasp import CANDIDATE_CODES, SuctionGraspParams, SuctionGraspPlanner
from avplug_nodes.target_detector_node import StampedFrameBuffer


def declare_grasp_params(node: Node) -> SuctionGraspParams:
    """Declare one ROS parameter per SuctionGraspParams field (defaults from the dataclass) and build the params."""
    defaults = SuctionGraspParams()
    values = {}
    for f in dataclasses.fields(SuctionGraspParams):
        default = getattr(defaults, f.name)
        if f.name == 'approach_standoff_m':
            v = float(node.declare_parameter(f.name, -1.0 if default is None else float(default)).value)
            values[f.name] = None if v < 0 else v
        elif isinstance(default, bool):
            values[f.name] = bool(node.declare_parameter(f.name, default).value)
        elif isinstance(default, int):
            values[f.name] = int(node.declare_parameter(f.name, default).value)
        else:
            values[f.name] = float(node.declare_parameter(f.name, float(default)).value)
    return SuctionGraspParams(**values)


class SuctionGraspPlannerNode(Node):
    """The suction grasp planner node (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__('suction_grasp_planner')
        self.params = declare_grasp_params(self)
        self.planner = SuctionGraspPlanner(self.params)
        self.seed = int(self.declare_parameter('seed', 0).value)
        self.publish_markers = bool(self.declare_parameter('publish_markers', True).value)
        self.buffer = StampedFrameBuffer(('depth', 'pose', 'mask'),
                                         int(self.declare_parameter('buffer_stamps', 16).value))
        self._waiting_for_info: Optional[tuple] = None  # (stamp, parts) of a frame that came before any info
        self.latest: Optional[dict] = None  # {'stamp', 'depth', 'mask', 'pose', 'intrinsics', 'frame_id'}
        self._answer_cache: Optional[tuple[int, Trigger.Response]] = None

        self.pub_pose = self.create_publisher(PoseStamped, names.GRASP_POSE_TOPIC,
                                              qos_for_topic(names.GRASP_POSE_TOPIC))
        self.pub_markers = self.create_publisher(MarkerArray, names.GRASP_CANDIDATES_TOPIC,
                                                 qos_for_topic(names.GRASP_CANDIDATES_TOPIC))
        self.create_subscription(Image, names.DEPTH_IMAGE_TOPIC, self._on_depth, SENSOR_DATA_QOS)
        self.create_subscription(CameraInfo, names.DEPTH_CAMERA_INFO_TOPIC, self._on_info, SENSOR_DATA_QOS)
        self.create_subscription(PoseStamped, names.CAMERA_POSE_TOPIC, self._on_pose, SENSOR_DATA_QOS)
        self.create_subscription(Image, names.TARGET_MASK_TOPIC, self._on_mask, SENSOR_DATA_QOS)
        warm_ms = self._warm_up()  # before the service exists: the executive sees it only once it is warm
        self.create_service(Trigger, names.PLAN_GRASP_SERVICE, self._on_plan)
        self.get_logger().info(f'suction_grasp_planner ready (warm-up {warm_ms:.0f} ms, '
                               f'cup {self.params.cup_diameter_m * 1e3:.1f} mm, '
                               f'q >= {self.params.quality_threshold}, psi {self.params.max_normal_angle_deg} deg)')

    def _warm_up(self) -> float:
        """Plan once on a synthetic 160 x 120 frame (a 4 cm dome on a plane 0.4 m below a downward camera) so the
        numba kernels are loaded before the first request; the wall time (ms). Nothing of it is kept."""
        t0 = time.perf_counter()
        intr = CameraIntrinsics(160, 120, 120.0, 120.0, 79.5, 59.5)
        v, u = np.mgrid[0:120, 0:160].astype(np.float64)
        r_px = np.hypot(u - 79.5, v - 59.5)
        dome = r_px < 12.0
        depth = np.full((120, 160), 0.4, dtype=np.float32)
        depth[dome] -= (0.02 * np.sqrt(np.clip(1.0 - (r_px[dome] / 12.0) ** 2, 0.0, 1.0))).astype(np.float32)
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # optical +z = world -z: looking straight down
        T[2, 3] = 0.4
        try:
            self.planner.plan(depth, dome, intr, T, rng=np.random.default_rng(0))
        except Exception as exc:  # only the first plan time is at stake; say so and go on
            self.get_logger().warning(f'grasp planner warm-up failed ({type(exc).__name__}: {exc})')
        return 1e3 * (time.perf_counter() - t0)

    # --- inputs ------------------------------------------------------------------------------------------------
    def _decode(self, topic: str, msg, fn):
        try:
            return stamp_to_ns(msg.header.stamp), fn(msg)
        except (MessageDecodeError, ValueError) as exc:
            self.get_logger().warning(f'{topic}: dropped a malformed message: {exc}')
            return None, None

    def _add(self, kind: str, topic: str, msg, fn) -> None:
        stamp, value = self._decode(topic, msg, fn)
        if stamp is None or (self.latest is not None and stamp <= self.latest['stamp']):
            return  # a repeat (idle republication) or an older frame
        parts = self.buffer.add(kind, stamp, value)
        if parts is not None:
            self._complete(stamp, parts)

    def _on_depth(self, msg: Image) -> None:
        self._add('depth', names.DEPTH_IMAGE_TOPIC, msg, lambda m: (image_to_depth_m(m), m.header.frame_id))

    def _on_pose(self, msg: PoseStamped) -> None:
        self._add('pose', names.CAMERA_POSE_TOPIC, msg,
                  lambda m: pose_stamped_to_matrix(m, expected_frame=names.WORLD_FRAME))

    def _on_mask(self, msg: Image) -> None:
        self._add('mask', names.TARGET_MASK_TOPIC, msg, lambda m: image_to_array(m, 'mono8') > 0)

    def _on_info(self, msg: CameraInfo) -> None:
        stamp, intr = self._decode(names.DEPTH_CAMERA_INFO_TOPIC, msg, camera_info_to_intrinsics)
        if stamp is not None:
            self.buffer.add_info(stamp, intr)
            waiting, self._waiting_for_info = self._waiting_for_info, None
            if waiting is not None:  # a complete frame came before any camera info: finish it now
                self._complete(*waiting)

    def _complete(self, stamp: int, parts: dict) -> None:
        depth, frame_id = parts['depth']
        mask = parts['mask']
        intr = self.buffer.info_for(stamp)
        if intr is None:
            # best effort: the first camera info can trail the first complete frame; keep the newest such frame
            # until one arrives (frames are deduplicated by stamp, so a dropped frame would never come back)
            self._waiting_for_info = (stamp, parts)
            return
        shape = (intr.height, intr.width)
        if depth.shape != shape or mask.shape != shape:
            self.get_logger().warning(
                f'frame {stamp}: dropped, sizes disagree: depth {depth.shape[1]}x{depth.shape[0]}, mask '
                f'{mask.shape[1]}x{mask.shape[0]}, camera info {shape[1]}x{shape[0]}')
            return
        self.latest = {'stamp': stamp, 'depth': depth, 'mask': mask, 'pose': parts['pose'], 'intrinsics': intr,
                       'frame_id': frame_id}

    # --- service -----------------------------------------------------------------------------------------------
    def _on_plan(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        f = self.latest
        if f is None:
            return grasp_msgs.status_trigger_response('no_frame', 0, 'no paired depth + pose + mask frame yet',
                                                      self.params.quality_threshold, response)
        if self._answer_cache is not None and self._answer_cache[0] == f['stamp']:
            cached = self._answer_cache[1]
            response.success, response.message = cached.success, cached.message
            return response
        t0 = time.perf_counter()
        try:
            result, cands = self.planner.plan_with_candidates(f['depth'], f['mask'], f['intrinsics'], f['pose'],
                                                              np.random.default_rng(self.seed))
        except ValueError as exc:
            self.get_logger().warning(f'frame {f["stamp"]}: plan failed: {exc}')
            return grasp_msgs.status_trigger_response('error', f['stamp'], str(exc), self.params.quality_threshold,
                                                      response)
        plan_ms = 1e3 * (time.perf_counter() - t0)
        grasp_msgs.grasp_result_to_trigger_response(result, f['stamp'], plan_ms, '', response)
        self._answer_cache = (f['stamp'], Trigger.Response(success=response.success, message=response.message))
        best = result.best
        self.get_logger().info(
            f'frame {f["stamp"]}: {result.status}, q={best.quality if best else float("nan"):.3f}, '
            f'{result.num_candidates} candidates, {plan_ms:.1f} ms, rejections {result.rejections}')
        if result.status == 'ok':
            self.pub_pose.publish(grasp_msgs.grasp_to_pose_stamped(best.contact_world, best.approach_world,
                                                                   f['stamp'], x_hint_world=f['pose'][:3, 0]))
        if self.publish_markers:
            chosen = np.flatnonzero(cands.code == CANDIDATE_CODES.index('chosen'))
            self.pub_markers.publish(grasp_msgs.candidates_to_marker_array(
                cands.contacts_world, cands.approaches_world, cands.quality,
                int(chosen[0]) if chosen.size else None, f['stamp']))
        return response


def main(args=None) -> None:
    rclpy.init(args=args)  # Jazzy: returns None, no `with` form
    node = SuctionGraspPlannerNode()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
