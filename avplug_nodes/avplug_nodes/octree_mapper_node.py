"""octree_mapper: the 3-state occupancy map of the workspace, fed by the wrist camera (a thin shell over the core).

Subscribes POINTS_TOPIC (sensor_msgs/PointCloud2, float32 x/y/z in the camera optical frame or in ``world``) and
CAMERA_POSE_TOPIC (geometry_msgs/PoseStamped in ``world``), pairs each cloud with the pose of the nearest stamp within
``pose_tolerance_s`` (a cloud waits at most ``pose_wait_s`` for its pose; at most ``max_pending_clouds`` wait),
transforms it to ``world`` and inserts it (``avplug_nodes.core.occupancy_map`` or, with ``backend:=octomap``,
``avplug_nodes.core.octomap_map``). A cloud whose stamp was already inserted is skipped (sim_bridge's idle-rate
republication keeps the stamp), also after a reset, so the map depends only on distinct frames.

After every insertion, each stamped with the cloud's stamp: SUPPORT_PLANE_TOPIC (nav_msgs/OccupancyGrid, the voxel
layer containing z = 0: -1 unknown, 0 free, 100 occupied; origin = outer corner of cell (0, 0) at the layer's centre
z), OCCUPIED_VOXELS_TOPIC (PointCloud2 of occupied voxel centres, world) and VOXEL_MAP_TOPIC (the full map,
``avplug_msgs_py.voxel_grid``), all LATCHED_QOS. A reset republishes the (empty) maps with the stamp of the last
inserted cloud, so a planner waiting for a newer frame keeps waiting.

Services: MAP_RESET_SERVICE (std_srvs/Trigger), GET_SUPPORT_PLANE_SERVICE (nav_msgs/GetMap, the current slice).

Resolution (seed §4: 1 cm when the target starts fully occluded, 3 cm otherwise): the parameter ``resolution_m`` may
be changed at run time (``ros2 param set`` / the standard ``~/set_parameters`` service; arm_executive does it after an
episode's first observation). The change rebuilds the map at the new resolution and re-inserts, in order, the clouds
inserted since the last reset (at most ``max_replay_clouds``; older ones are lost, with one warning), then republishes
the maps with the last inserted stamp — all before the set_parameters call answers. The voxel map is published first,
then the support plane, so a client that waits for the support plane's new resolution knows the voxel map is out.
A value that is not a positive number is rejected (the parameter keeps its value).

At start-up the numba kernels (insertion, ray casting, reset) are run once on a throwaway map, so the first frame is
not delayed by loading or compiling them.
Bad input (no x/y/z float32 fields, unexpected frame, no pose within the tolerance, a malformed pose) is dropped with
one warning naming the problem; NaN/inf points are dropped; an empty cloud is a no-op.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from collections import OrderedDict, deque
from dataclasses import dataclass
from typing import Optional

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from avplug_msgs_py import names, voxel_grid
from avplug_msgs_py.camera_model import transform_points
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.occupancy_grid import array_to_occupancy_grid, states_to_grid_values
from avplug_msgs_py.point_cloud2 import cloud_to_xyz, xyz_to_cloud
from avplug_msgs_py.pose import pose_stamped_to_matrix
from avplug_msgs_py.qos import LATCHED_QOS, SENSOR_DATA_QOS
from avplug_msgs_py.stamps import stamp_to_ns
from avplug_nodes.core.occupancy_map import MapParams, make_map
from avplug_nodes.core.params import ParamError, check_fields, param
from avplug_nodes.node_runner import declare_params, run_node, steady_timer

MAP_FIELDS = {f.name for f in dataclasses.fields(MapParams)}

_POSE_BUFFER = 256  # poses kept for pairing (~17 s of a 15 Hz camera)
_SEEN_STAMPS = 4096  # inserted stamps remembered for the duplicate check


@dataclass(frozen=True)
class MapperNodeParams:
    """The mapper node's own plumbing (the map itself: ``MapParams``)."""

    pose_tolerance_s: float = param(0.01, 'a cloud pairs with the pose nearest its stamp within this (s)', low=0.0)
    pose_wait_s: float = param(1.0, 'how long a cloud waits for its pose (s)', low=0.0)
    max_pending_clouds: int = param(4, 'clouds waiting for their pose at most', low=1)
    max_replay_clouds: int = param(32, 'clouds kept since the last reset for a resolution change', low=0)

    def __post_init__(self) -> None:
        check_fields(self)


class OctreeMapper(Node):
    """The mapper node (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__('octree_mapper')
        self.map_params: MapParams = declare_params(self, MapParams)
        node = declare_params(self, MapperNodeParams)
        self.backend = self.map_params.backend
        self.max_replay_clouds = node.max_replay_clouds
        self.pose_tolerance_s = node.pose_tolerance_s
        self.pose_wait_s = node.pose_wait_s
        self.max_pending = node.max_pending_clouds
        self.map = make_map(self.map_params)
        self._warm_up()
        # (points_world float32 (N,3), camera origin world (3,)) of every insertion since the last reset, oldest first:
        # what a resolution change re-inserts
        self._since_reset: deque = deque(maxlen=max(1, self.max_replay_clouds))
        self._since_reset_total = 0
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._poses: deque = deque(maxlen=_POSE_BUFFER)  # (stamp_ns, T_world_camera)
        self._pending: deque = deque()  # (stamp_ns, points (N,3) float32, frame_id, arrival monotonic s)
        self._inserted: OrderedDict = OrderedDict()  # stamp_ns -> None, oldest first
        self._last_stamp_ns = 0
        self.insert_count = 0

        self.create_service(Trigger, names.MAP_RESET_SERVICE, self._on_reset)
        self.create_service(GetMap, names.GET_SUPPORT_PLANE_SERVICE, self._on_get_map)
        # after the services: the support plane's publisher is the node topic (names.SERVICE_NODE_TOPICS)
        self.slice_pub = self.create_publisher(OccupancyGrid, names.SUPPORT_PLANE_TOPIC, LATCHED_QOS)
        self.occupied_pub = self.create_publisher(PointCloud2, names.OCCUPIED_VOXELS_TOPIC, LATCHED_QOS)
        self.voxels_pub = self.create_publisher(voxel_grid.MESSAGE_TYPE, names.VOXEL_MAP_TOPIC, LATCHED_QOS)
        self.create_subscription(PointCloud2, names.POINTS_TOPIC, self._on_cloud, SENSOR_DATA_QOS)
        self.create_subscription(PoseStamped, names.CAMERA_POSE_TOPIC, self._on_pose, SENSOR_DATA_QOS)
        steady_timer(self, 0.05, self._expire_pending)  # its waits are wall time (time.monotonic)
        shape = 'x'.join(str(s) for s in self.map.shape)
        self.get_logger().info(f'octree_mapper ready: backend {self.backend}, {shape} voxels at '
                               f'{self.map_params.resolution_m * 100:.1f} cm, {self.map.memory_bytes / 1e6:.2f} MB')

    def _warm_up(self) -> None:
        """Load (or compile) the numba kernels now, on a throwaway map, so the first frame is not delayed."""
        t0 = time.perf_counter()
        scratch = make_map(self.map_params)
        centre = 0.5 * (np.asarray(self.map_params.bounds_min_m) + np.asarray(self.map_params.bounds_max_m))
        # a tiny synthetic scan: a 5 x 5 patch of returns 5 cm below the camera
        offsets = np.stack(np.meshgrid(np.linspace(-0.02, 0.02, 5), np.linspace(-0.02, 0.02, 5)), -1).reshape(-1, 2)
        scan = np.column_stack([centre[0] + offsets[:, 0], centre[1] + offsets[:, 1],
                                np.full(len(offsets), centre[2])]).astype(np.float32)
        origin = centre + [0.0, 0.0, 0.05]
        scratch.insert_scan(scan, origin)
        scratch.support_plane_slice()
        scratch.occupied_centers()
        scratch.to_states()
        dirs = scan.astype(np.float64) - origin
        scratch.raycast(np.repeat(origin[None, :], len(dirs), axis=0),
                        dirs / np.linalg.norm(dirs, axis=1, keepdims=True), np.full(len(dirs), 0.1))
        scratch.reset()
        self.get_logger().debug(f'map kernels warm in {1e3 * (time.perf_counter() - t0):.0f} ms')

    # ------------------------------------------------------------------------------------------------ inputs
    def _on_pose(self, msg: PoseStamped) -> None:
        try:
            T = pose_stamped_to_matrix(msg, expected_frame=names.WORLD_FRAME)
            stamp = stamp_to_ns(msg.header.stamp)
        except MessageDecodeError as exc:
            self.get_logger().warning(f'dropped camera pose on {names.CAMERA_POSE_TOPIC}: {exc}')
            return
        self._poses.append((stamp, T))
        self._flush_pending()

    def _on_cloud(self, msg: PointCloud2) -> None:
        try:
            stamp = stamp_to_ns(msg.header.stamp)
        except MessageDecodeError as exc:
            self.get_logger().warning(f'dropped cloud on {names.POINTS_TOPIC}: {exc}')
            return
        if stamp in self._inserted or any(s == stamp for s, *_ in self._pending):
            return  # idle-rate republication of a frame already inserted (or waiting for its pose)
        frame = msg.header.frame_id
        if frame not in (names.CAMERA_OPTICAL_FRAME, names.WORLD_FRAME):
            self.get_logger().warning(
                f'dropped cloud {stamp} on {names.POINTS_TOPIC}: frame_id {frame!r} is neither '
                f'{names.CAMERA_OPTICAL_FRAME!r} nor {names.WORLD_FRAME!r}')
            return
        try:
            points = cloud_to_xyz(msg, remove_nans=True)
        except MessageDecodeError as exc:
            self.get_logger().warning(f'dropped cloud {stamp} on {names.POINTS_TOPIC}: {exc}')
            return
        if points.shape[0] == 0:
            self._remember(stamp)
            self.get_logger().debug(f'cloud {stamp} has no finite points: nothing to insert')
            return
        if len(self._pending) >= self.max_pending:
            old = self._pending.popleft()
            self.get_logger().warning(f'dropped cloud {old[0]}: {self.max_pending} clouds already waiting for '
                                      f'their camera pose on {names.CAMERA_POSE_TOPIC}')
        self._pending.append((stamp, points, frame, time.monotonic()))
        self._flush_pending()

    def _find_pose(self, stamp: int) -> Optional[np.ndarray]:
        best, best_dt = None, None
        for s, T in self._poses:
            dt = abs(s - stamp)
            if best_dt is None or dt < best_dt:
                best, best_dt = T, dt
        if best_dt is not None and best_dt <= self.pose_tolerance_s * 1e9:
            return best
        return None

    def _flush_pending(self) -> None:
        keep = deque()
        while self._pending:
            item = self._pending.popleft()
            T = self._find_pose(item[0])
            if T is None:
                keep.append(item)
            else:
                self._insert(item[0], item[1], item[2], T)
        self._pending = keep

    def _expire_pending(self) -> None:
        now = time.monotonic()
        while self._pending and now - self._pending[0][3] > self.pose_wait_s:
            stamp = self._pending.popleft()[0]
            nearest = min((abs(s - stamp) for s, _ in self._poses), default=None)
            near = 'no pose received yet' if nearest is None else f'nearest pose {nearest / 1e9:.3f} s away'
            self.get_logger().warning(
                f'dropped cloud {stamp}: no camera pose on {names.CAMERA_POSE_TOPIC} within '
                f'{self.pose_tolerance_s:g} s of its stamp after waiting {self.pose_wait_s:g} s ({near})')

    # ------------------------------------------------------------------------------------------------ mapping
    def _remember(self, stamp: int) -> None:
        self._inserted[stamp] = None
        while len(self._inserted) > _SEEN_STAMPS:
            self._inserted.popitem(last=False)

    def _insert(self, stamp: int, points: np.ndarray, frame: str, T_world_camera: np.ndarray) -> None:
        t0 = time.perf_counter()
        pts_world = points if frame == names.WORLD_FRAME else transform_points(T_world_camera, points)
        self.map.insert_scan(pts_world, T_world_camera[:3, 3])
        if self.max_replay_clouds > 0:
            self._since_reset.append((np.asarray(pts_world, dtype=np.float32), np.array(T_world_camera[:3, 3])))
        self._since_reset_total += 1
        self._remember(stamp)
        self._last_stamp_ns = stamp
        self.insert_count += 1
        t1 = time.perf_counter()
        self._publish(stamp)
        self.get_logger().info(f'inserted cloud {stamp}: {points.shape[0]} points, insert {1e3 * (t1 - t0):.1f} ms, '
                               f'publish {1e3 * (time.perf_counter() - t1):.1f} ms')

    def _slice_msg(self, stamp: int) -> OccupancyGrid:
        sl = self.map.support_plane_slice()
        return array_to_occupancy_grid(states_to_grid_values(sl.states), sl.resolution_m,
                                       (sl.origin_xy[0], sl.origin_xy[1], sl.z_m), names.WORLD_FRAME, stamp)

    def _publish(self, stamp: int) -> None:
        # the voxel map (the planner's input) first: a client that saw the support plane knows it went out before
        self.voxels_pub.publish(voxel_grid.voxel_grid_to_cloud(self.map.to_states(), self.map.origin_m,
                                                               self.map.resolution_m, stamp, names.WORLD_FRAME))
        self.occupied_pub.publish(xyz_to_cloud(self.map.occupied_centers(), names.WORLD_FRAME, stamp))
        self.slice_pub.publish(self._slice_msg(stamp))

    # ------------------------------------------------------------------------------------------------ parameters
    def _validate_parameters(self, params: list) -> SetParametersResult:
        """A runtime change must keep MapParams valid (only ``resolution_m`` is dynamic; rclpy refuses the rest)."""
        changes = {p.name: p.value for p in params if p.name in MAP_FIELDS}
        if changes:
            try:
                dataclasses.replace(self.map_params, **changes)
            except (ParamError, TypeError, ValueError) as exc:
                return SetParametersResult(successful=False, reason=f'parameter {exc}')
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: list) -> None:
        for prm in params:
            if prm.name == 'resolution_m':
                self.set_resolution(float(prm.value))

    def set_resolution(self, resolution_m: float) -> None:
        """Rebuild the map at ``resolution_m`` (m) with the clouds inserted since the last reset; republish."""
        if abs(resolution_m - float(self.map.resolution_m)) < 1e-12:
            return
        t0 = time.perf_counter()
        self.map_params = dataclasses.replace(self.map_params, resolution_m=float(resolution_m))
        self.map = make_map(self.map_params)
        for pts_world, origin in self._since_reset:
            self.map.insert_scan(pts_world, origin)
        lost = self._since_reset_total - len(self._since_reset)
        if lost > 0:
            self.get_logger().warning(f'resolution change: {lost} of the {self._since_reset_total} clouds inserted '
                                      f'since the last reset are not kept (max_replay_clouds '
                                      f'{self.max_replay_clouds}); the rebuilt map lacks them')
        self._publish(self._last_stamp_ns)
        self.get_logger().info(f'map rebuilt at {resolution_m * 100:.1f} cm ({"x".join(map(str, self.map.shape))} '
                               f'voxels) with {len(self._since_reset)} clouds in '
                               f'{1e3 * (time.perf_counter() - t0):.0f} ms')

    # ------------------------------------------------------------------------------------------------ services
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.map.reset()
        self._since_reset.clear()
        self._since_reset_total = 0
        self._publish(self._last_stamp_ns)
        response.success = True
        response.message = f'map reset: every voxel unknown (last inserted stamp {self._last_stamp_ns})'
        self.get_logger().info(response.message)
        return response

    def _on_get_map(self, request: GetMap.Request, response: GetMap.Response) -> GetMap.Response:
        response.map = self._slice_msg(self._last_stamp_ns)
        return response


def main(args=None) -> int:
    return run_node(OctreeMapper, args, name='octree_mapper')


if __name__ == '__main__':
    sys.exit(main())
