"""target_detector: the target's mask and visible world points per camera frame (a thin shell over the core).

Subscribes (SENSOR_DATA_QOS) COLOR_IMAGE_TOPIC (rgb8 or bgr8), DEPTH_IMAGE_TOPIC (32FC1 m or 16UC1 mm),
DEPTH_CAMERA_INFO_TOPIC and CAMERA_POSE_TOPIC (PoseStamped, frame world); with ``use_ground_truth_mask:=true`` also
SIM_TARGET_MASK_TOPIC (mono8, nonzero = target), which then replaces the HSV detector. Messages are paired by exact
stamp (at most ``buffer_stamps`` incomplete stamps are kept, oldest dropped); camera info of the same stamp is used
when it came, else the latest one (intrinsics are static). Each distinct stamp is processed once (sim_bridge's idle
republication repeats stamps).

Publishes, per frame: TARGET_MASK_TOPIC (mono8, 255 = target, the colour image's header) and TARGET_POINTS_TOPIC
(PointCloud2 x, y, z in world, possibly empty, the same stamp). Parameters: ``use_ground_truth_mask``, the HSV
thresholds of ``avplug_nodes.core.target_detection.HsvParams`` (``hue_ranges`` as a flat list lo0, hi0, lo1, hi1...),
``buffer_stamps``. A malformed message, or images whose sizes disagree with each other or the camera info, give one
warning naming the problem and are dropped; the node keeps running.
"""
from __future__ import annotations

from collections import OrderedDict, deque
from typing import Any, Optional

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from avplug_msgs_py import names
from avplug_msgs_py.camera_info import camera_info_to_intrinsics
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.image import array_to_image, image_to_array, image_to_depth_m, image_to_rgb
from avplug_msgs_py.point_cloud2 import xyz_to_cloud
from avplug_msgs_py.pose import pose_stamped_to_matrix
from avplug_msgs_py.qos import SENSOR_DATA_QOS, qos_for_topic
from avplug_msgs_py.stamps import stamp_to_ns
from avplug_nodes.core.target_detection import HsvParams, HsvTargetDetector, target_points_world

_SEEN_STAMPS = 4096  # processed stamps remembered for the duplicate check


class StampedFrameBuffer:
    """Pairs decoded parts of a camera frame by exact stamp (int ns); at most ``max_stamps`` incomplete stamps.

    ``add(kind, stamp_ns, value)`` returns the dict {kind: value} once every kind of ``required`` has arrived for
    that stamp (the stamp is then removed), else None. Camera infos are kept apart: ``info_for(stamp_ns)`` gives the
    one of that stamp, else the latest, else None.
    """

    def __init__(self, required: tuple, max_stamps: int = 16):
        self.required = tuple(required)
        self.max_stamps = max(1, int(max_stamps))
        self._parts: OrderedDict[int, dict] = OrderedDict()
        self._infos: OrderedDict[int, Any] = OrderedDict()

    def add(self, kind: str, stamp_ns: int, value: Any) -> Optional[dict]:
        parts = self._parts.setdefault(int(stamp_ns), {})
        parts[kind] = value
        if all(k in parts for k in self.required):
            del self._parts[int(stamp_ns)]
            return parts
        while len(self._parts) > self.max_stamps:
            self._parts.popitem(last=False)
        return None

    def add_info(self, stamp_ns: int, info: Any) -> None:
        self._infos[int(stamp_ns)] = info
        self._infos.move_to_end(int(stamp_ns))
        while len(self._infos) > self.max_stamps:
            self._infos.popitem(last=False)

    def info_for(self, stamp_ns: int) -> Any:
        if int(stamp_ns) in self._infos:
            return self._infos[int(stamp_ns)]
        return next(reversed(self._infos.values())) if self._infos else None

    def __len__(self) -> int:
        return len(self._parts)


def hsv_params_from_flat(hue_ranges_flat, **kwargs) -> HsvParams:
    """HsvParams from a flat hue list [lo0, hi0, lo1, hi1, ...] (a ROS parameter cannot hold nested lists)."""
    flat = [int(v) for v in hue_ranges_flat]
    if len(flat) == 0 or len(flat) % 2:
        raise ValueError(f'hue_ranges must hold pairs lo, hi (OpenCV hue 0..180), got {flat}')
    return HsvParams(hue_ranges=tuple((flat[i], flat[i + 1]) for i in range(0, len(flat), 2)), **kwargs)


class TargetDetectorNode(Node):
    """The target detector node (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__('target_detector')
        p = self.declare_parameter
        d = HsvParams()
        self.use_gt = bool(p('use_ground_truth_mask', False).value)
        hue_flat = list(p('hue_ranges', [int(v) for pair in d.hue_ranges for v in pair]).value)
        params = hsv_params_from_flat(
            hue_flat, sat_min=int(p('sat_min', d.sat_min).value), val_min=int(p('val_min', d.val_min).value),
            open_px=int(p('open_px', d.open_px).value), close_px=int(p('close_px', d.close_px).value),
            min_area_px=int(p('min_area_px', d.min_area_px).value),
            fragment_radius_px=int(p('fragment_radius_px', d.fragment_radius_px).value),
            highlight_val_min=int(p('highlight_val_min', d.highlight_val_min).value),
            highlight_fill_fraction=float(p('highlight_fill_fraction', d.highlight_fill_fraction).value),
            highlight_rel_val=float(p('highlight_rel_val', d.highlight_rel_val).value))
        self.detector = HsvTargetDetector(params)
        required = ('color', 'depth', 'pose') + (('mask',) if self.use_gt else ())
        self.buffer = StampedFrameBuffer(required, int(p('buffer_stamps', 16).value))
        self._seen: set[int] = set()
        self._seen_order: deque[int] = deque()
        self.frames_processed = 0

        self.pub_mask = self.create_publisher(Image, names.TARGET_MASK_TOPIC, qos_for_topic(names.TARGET_MASK_TOPIC))
        self.pub_points = self.create_publisher(PointCloud2, names.TARGET_POINTS_TOPIC,
                                                qos_for_topic(names.TARGET_POINTS_TOPIC))
        self.create_subscription(Image, names.COLOR_IMAGE_TOPIC, self._on_color, SENSOR_DATA_QOS)
        self.create_subscription(Image, names.DEPTH_IMAGE_TOPIC, self._on_depth, SENSOR_DATA_QOS)
        self.create_subscription(CameraInfo, names.DEPTH_CAMERA_INFO_TOPIC, self._on_info, SENSOR_DATA_QOS)
        self.create_subscription(PoseStamped, names.CAMERA_POSE_TOPIC, self._on_pose, SENSOR_DATA_QOS)
        if self.use_gt:
            self.create_subscription(Image, names.SIM_TARGET_MASK_TOPIC, self._on_gt_mask, SENSOR_DATA_QOS)
        self.get_logger().info(f'target_detector ready (mask from {"ground truth" if self.use_gt else "HSV"})')

    # --- callbacks: decode on arrival (one warning per malformed message), then pair --------------------------
    def _decode(self, topic: str, msg, fn):
        try:
            return stamp_to_ns(msg.header.stamp), fn(msg)
        except (MessageDecodeError, ValueError) as exc:
            self.get_logger().warning(f'{topic}: dropped a malformed message: {exc}')
            return None, None

    def _add(self, kind: str, topic: str, msg, fn) -> None:
        stamp, value = self._decode(topic, msg, fn)
        if stamp is None or stamp in self._seen:
            return
        parts = self.buffer.add(kind, stamp, value)
        if parts is not None:
            self._process(stamp, parts)

    def _on_color(self, msg: Image) -> None:
        self._add('color', names.COLOR_IMAGE_TOPIC, msg, lambda m: (image_to_rgb(m), m.header))

    def _on_depth(self, msg: Image) -> None:
        self._add('depth', names.DEPTH_IMAGE_TOPIC, msg, image_to_depth_m)

    def _on_pose(self, msg: PoseStamped) -> None:
        self._add('pose', names.CAMERA_POSE_TOPIC, msg,
                  lambda m: pose_stamped_to_matrix(m, expected_frame=names.WORLD_FRAME))

    def _on_gt_mask(self, msg: Image) -> None:
        self._add('mask', names.SIM_TARGET_MASK_TOPIC, msg, lambda m: image_to_array(m, 'mono8') > 0)

    def _on_info(self, msg: CameraInfo) -> None:
        stamp, intr = self._decode(names.DEPTH_CAMERA_INFO_TOPIC, msg, camera_info_to_intrinsics)
        if stamp is not None:
            self.buffer.add_info(stamp, intr)

    # --- one frame ---------------------------------------------------------------------------------------------
    def _mark_seen(self, stamp: int) -> None:
        self._seen.add(stamp)
        self._seen_order.append(stamp)
        while len(self._seen_order) > _SEEN_STAMPS:
            self._seen.discard(self._seen_order.popleft())

    def _process(self, stamp: int, parts: dict) -> None:
        rgb, color_header = parts['color']
        depth = parts['depth']
        intr = self.buffer.info_for(stamp)
        if intr is None:
            self.get_logger().warning(f'frame {stamp}: dropped, no {names.DEPTH_CAMERA_INFO_TOPIC} received yet')
            return
        shape = (intr.height, intr.width)
        sizes = {'colour': rgb.shape[:2], 'depth': depth.shape}
        if self.use_gt:
            sizes['ground-truth mask'] = parts['mask'].shape
        bad = {k: v for k, v in sizes.items() if tuple(v) != shape}
        if bad:
            self.get_logger().warning(
                f'frame {stamp}: dropped, image sizes disagree with the camera info {shape[1]}x{shape[0]}: '
                + ', '.join(f'{k} {v[1]}x{v[0]}' for k, v in bad.items()))
            return
        self._mark_seen(stamp)
        mask = parts['mask'] if self.use_gt else self.detector.detect(np.asarray(rgb))
        points = target_points_world(mask, depth, intr, parts['pose'])
        self.pub_mask.publish(array_to_image(np.asarray(mask, dtype=bool), 'mono8', color_header.frame_id,
                                             color_header.stamp))
        self.pub_points.publish(xyz_to_cloud(points, names.WORLD_FRAME, color_header.stamp))
        self.frames_processed += 1


def main(args=None) -> None:
    rclpy.init(args=args)  # Jazzy: returns None, no `with` form
    node = TargetDetectorNode()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
