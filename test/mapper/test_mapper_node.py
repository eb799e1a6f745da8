"""octree_mapper as a process: fed by this test process over DDS, it publishes the maps and answers its services;
bad input is dropped with a warning and never kills it."""
from __future__ import annotations

import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap
from sensor_msgs.msg import PointCloud2, PointField
from std_srvs.srv import Trigger

from avplug_msgs_py import names, voxel_grid
from avplug_msgs_py.camera_model import transform_points
from avplug_msgs_py.occupancy_grid import occupancy_grid_to_array
from avplug_msgs_py.point_cloud2 import xyz_to_cloud
from avplug_msgs_py.pose import matrix_to_pose_stamped
from avplug_msgs_py.qos import LATCHED_QOS, SENSOR_DATA_QOS
from avplug_msgs_py.stamps import stamp_to_ns
from mapper_scenes import cast_scene, target_lattice

pytestmark = pytest.mark.integration

STARTUP_S = 90.0  # process start + rclpy + numba cache load on a loaded 2-core machine
WAIT_S = 30.0
BOX = (np.array([0.04, -0.04, 0.0]), np.array([0.12, 0.04, 0.08]))
MAP_ARGS = ['-p', 'resolution_m:=0.02', '-p', 'bounds_min_m:=[-0.2, -0.2, -0.03]',
            '-p', 'bounds_max_m:=[0.2, 0.2, 0.3]']


def camera_pose(origin) -> np.ndarray:
    """Optical frame looking straight down: x_cam = x_world, y_cam = -y_world, z_cam = -z_world."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = origin
    return T


def scene_cloud(T: np.ndarray, boxes, stamp_ns: int, half: float = 0.19) -> PointCloud2:
    pts_w = cast_scene(T[:3, 3], target_lattice(half, 41), list(boxes))
    pts_c = transform_points(np.linalg.inv(T), pts_w)
    return xyz_to_cloud(pts_c, names.CAMERA_OPTICAL_FRAME, stamp_ns)


class MapperClient:
    """Publishers, latched subscribers and service clients of the mapper's interface, on the test's node."""

    def __init__(self, ros):
        self.ros = ros
        node = ros.node
        self.cloud_pub = node.create_publisher(PointCloud2, names.POINTS_TOPIC, SENSOR_DATA_QOS)
        self.pose_pub = node.create_publisher(PoseStamped, names.CAMERA_POSE_TOPIC, SENSOR_DATA_QOS)
        self.slices: dict[int, OccupancyGrid] = {}
        self.voxels: dict[int, PointCloud2] = {}
        self.occupied: dict[int, PointCloud2] = {}
        node.create_subscription(OccupancyGrid, names.SUPPORT_PLANE_TOPIC,
                                 lambda m: self.slices.__setitem__(stamp_to_ns(m.header.stamp), m), LATCHED_QOS)
        node.create_subscription(PointCloud2, names.VOXEL_MAP_TOPIC,
                                 lambda m: self.voxels.__setitem__(stamp_to_ns(m.header.stamp), m), LATCHED_QOS)
        node.create_subscription(PointCloud2, names.OCCUPIED_VOXELS_TOPIC,
                                 lambda m: self.occupied.__setitem__(stamp_to_ns(m.header.stamp), m), LATCHED_QOS)
        self.reset_cli = node.create_client(Trigger, names.MAP_RESET_SERVICE)
        self.get_map_cli = node.create_client(GetMap, names.GET_SUPPORT_PLANE_SERVICE)

    def wait_connected(self, timeout_s: float) -> bool:
        return self.ros.spin_until(lambda: self.cloud_pub.get_subscription_count() > 0
                                   and self.pose_pub.get_subscription_count() > 0
                                   and self.get_map_cli.service_is_ready(), timeout_s)

    def feed_until(self, msgs, predicate, timeout_s: float, period_s: float = 0.3) -> bool:
        """Publish ``msgs`` (best effort) every ``period_s`` until ``predicate()`` holds or the timeout passes."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in msgs:
                (self.pose_pub if isinstance(m, PoseStamped) else self.cloud_pub).publish(m)
            if self.ros.spin_until(predicate, period_s):
                return True
        return bool(predicate())

    def get_map(self) -> OccupancyGrid:
        return self.ros.call_service(self.get_map_cli, GetMap.Request(), timeout_s=WAIT_S).map


def slice_cells(grid_msg: OccupancyGrid):
    grid, origin, res = occupancy_grid_to_array(grid_msg)
    xs = origin[0] + (np.arange(grid.shape[1]) + 0.5) * res
    ys = origin[1] + (np.arange(grid.shape[0]) + 0.5) * res
    return grid, xs, ys


@pytest.mark.parametrize('backend', ['dense', 'octomap'])
def test_node_publishes_maps_and_answers_services(ros_node, node_processes, backend):
    proc = node_processes.start('octree_mapper', ros_args=[*MAP_ARGS, '-p', f'backend:={backend}'])
    client = MapperClient(ros_node)
    assert client.wait_connected(STARTUP_S), 'octree_mapper did not come up'
    T = camera_pose([0.0013, 0.0021, 0.5])
    stamp1 = 5_000_000_000
    msgs = [matrix_to_pose_stamped(T, names.WORLD_FRAME, stamp1), scene_cloud(T, [BOX], stamp1)]
    assert client.feed_until(msgs, lambda: stamp1 in client.slices and stamp1 in client.voxels
                             and stamp1 in client.occupied, WAIT_S), 'no maps published for the cloud'
    grid, xs, ys = slice_cells(client.slices[stamp1])
    assert client.slices[stamp1].header.frame_id == names.WORLD_FRAME
    under_box = (xs[None, :] > 0.06) & (xs[None, :] < 0.1) & (np.abs(ys)[:, None] < 0.02)
    open_plane = (xs[None, :] < -0.05) & (xs[None, :] > -0.17) & (np.abs(ys)[:, None] < 0.15)
    assert (grid[under_box] == -1).all() and (grid[open_plane] == 100).all()
    g = voxel_grid.cloud_to_voxel_grid(client.voxels[stamp1])
    assert g.resolution_m == 0.02 and g.states.shape == (21, 21, 17)
    k0 = int(np.floor(-g.origin_m[2] / g.resolution_m))
    assert (np.where(g.states[:, :, k0].T == 1, 100, g.states[:, :, k0].T) == grid).all()
    assert client.occupied[stamp1].width == int((g.states == 1).sum())
    # GetMap answers the same slice
    got = client.get_map()
    assert (occupancy_grid_to_array(got)[0] == grid).all() and stamp_to_ns(got.header.stamp) == stamp1
    # reset: every cell unknown, maps republished
    client.voxels.clear()
    resp = ros_node.call_service(client.reset_cli, Trigger.Request(), timeout_s=WAIT_S)
    assert resp.success
    assert (occupancy_grid_to_array(client.get_map())[0] == -1).all()
    assert ros_node.spin_until(lambda: stamp1 in client.voxels, WAIT_S)
    assert (voxel_grid.cloud_to_voxel_grid(client.voxels[stamp1]).states == -1).all()
    # the idle-rate republication of the inserted frame is skipped (also after the reset); a new frame, seeing only
    # the -x half of the table, is inserted
    stamp2 = stamp1 + 66_666_666
    new = [matrix_to_pose_stamped(T, names.WORLD_FRAME, stamp2), scene_cloud(T, [], stamp2, half=0.04)]
    for _ in range(3):
        client.cloud_pub.publish(msgs[1])
    assert client.feed_until(new, lambda: stamp2 in client.slices, WAIT_S)
    grid2, xs, ys = slice_cells(client.slices[stamp2])
    assert (grid2[(xs[None, :] > 0.1) & (np.abs(ys)[:, None] < 0.15)] == -1).all()
    assert (grid2 == 100).any()
    assert proc.alive()


def make_cloud(fields, point_step, n, frame, stamp_ns, data=None) -> PointCloud2:
    msg = PointCloud2()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.height, msg.width = 1, n
    msg.fields = fields
    msg.point_step, msg.row_step = point_step, point_step * n
    msg.is_bigendian, msg.is_dense = False, True
    msg.data = bytes(point_step * n) if data is None else data
    return msg


def test_node_survives_bad_input(ros_node, node_processes):
    proc = node_processes.start('octree_mapper', ros_args=[*MAP_ARGS, '-p', 'pose_wait_s:=0.3'])
    client = MapperClient(ros_node)
    assert client.wait_connected(STARTUP_S), 'octree_mapper did not come up'
    T = camera_pose([0.0013, 0.0021, 0.5])
    base = 7_000_000_000
    f64 = [PointField(name=n, offset=8 * i, datatype=PointField.FLOAT64, count=1) for i, n in enumerate('xyz')]
    xy_only = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, n in enumerate('xy')]
    nan_cloud = xyz_to_cloud(np.full((10, 3), np.nan), names.CAMERA_OPTICAL_FRAME, base + 5)
    cases = [
        ('float64 x/y/z', [make_cloud(f64, 24, 5, names.CAMERA_OPTICAL_FRAME, base + 1)], 'FLOAT32'),
        ('no z field', [make_cloud(xy_only, 8, 5, names.CAMERA_OPTICAL_FRAME, base + 2)], "'z' is missing"),
        ('unexpected frame', [scene_cloud(T, [BOX], base + 3)], 'neither'),
        ('no pose', [scene_cloud(T, [BOX], base + 4)], 'no camera pose'),
        ('pose in a wrong frame', [matrix_to_pose_stamped(T, 'base_link', base + 6)], 'dropped camera pose'),
        ('short data', [make_cloud(f64[:0] + xy_only, 8, 5, names.CAMERA_OPTICAL_FRAME, base + 7, data=b'\0' * 7)],
         'dropped cloud'),
    ]
    cases[2][1][0].header.frame_id = names.BASE_FRAME
    for what, msgs, text in cases:
        before = proc.log_text().count(text)
        assert client.feed_until(msgs, lambda: proc.log_text().count(text) > before, WAIT_S), \
            f'{what}: no warning containing {text!r}'
        assert proc.alive(), f'octree_mapper died on {what}'
    # NaN-only and empty clouds: no-ops, no maps published for them
    empty = xyz_to_cloud(np.zeros((0, 3)), names.CAMERA_OPTICAL_FRAME, base + 8)
    poses = [matrix_to_pose_stamped(T, names.WORLD_FRAME, s) for s in (base + 5, base + 8)]
    client.feed_until([*poses, nan_cloud, empty], lambda: False, 1.5)
    assert proc.alive() and base + 5 not in client.slices and base + 8 not in client.slices
    # and a good frame afterwards is still inserted
    good = base + 9
    assert client.feed_until([matrix_to_pose_stamped(T, names.WORLD_FRAME, good), scene_cloud(T, [BOX], good)],
                             lambda: good in client.slices, WAIT_S)
    assert proc.alive()
    log = proc.log_text()
    assert 'Traceback' not in log
    for _, _, text in cases:
        assert log.count(text) >= 1


def test_node_rejects_bad_parameters(node_processes):
    proc = node_processes.start('octree_mapper', ros_args=['-p', 'backend:=voxblox'])
    deadline = time.monotonic() + STARTUP_S
    while proc.alive() and time.monotonic() < deadline:
        time.sleep(0.1)  # polling a process exit, bounded; not synchronisation between nodes
    assert not proc.alive(), 'octree_mapper kept running with backend:=voxblox'
    assert proc.proc.returncode == 2
    assert "parameter backend: expected one of dense, octomap, got 'voxblox'" in proc.log_text()
