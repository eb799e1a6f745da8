"""The sim_bridge node in its own process, seen by an rclpy subscriber in this one."""
import json

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.srv import GetPlan
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from avplug_msgs_py import names, sim_msgs
from avplug_msgs_py.image import image_to_array
from avplug_msgs_py.point_cloud2 import cloud_to_xyz
from avplug_msgs_py.qos import LATCHED_QOS, SENSOR_DATA_QOS
from avplug_msgs_py.stamps import stamp_to_ns
from avplug_nodes.core.sphere import SCENE_SPHERES, View

pytestmark = pytest.mark.integration

CAMERA_TOPICS = {
    names.COLOR_IMAGE_TOPIC: Image, names.DEPTH_IMAGE_TOPIC: Image, names.DEPTH_CAMERA_INFO_TOPIC: CameraInfo,
    names.POINTS_TOPIC: PointCloud2, names.CAMERA_POSE_TOPIC: PoseStamped, names.JOINT_STATES_TOPIC: JointState,
    names.SIM_TARGET_MASK_TOPIC: Image,
}


def test_sim_node_publishes_all_topics_and_serves_commands(node_processes, ros_node):
    proc = node_processes.start('sim_bridge', ros_args=['-p', 'initial_view:=30,0,0,0', '-p', 'idle_rate_hz:=4.0',
                                                        '-p', 'seed:=3'])
    got = {t: [] for t in CAMERA_TOPICS}
    latched = {'markers': [], 'grasp': [], 'status': []}
    n = ros_node.node
    for topic, typ in CAMERA_TOPICS.items():
        n.create_subscription(typ, topic, lambda m, t=topic: got[t].append(m), SENSOR_DATA_QOS)
    n.create_subscription(MarkerArray, names.SIM_SCENE_MARKERS_TOPIC, latched['markers'].append, LATCHED_QOS)
    n.create_subscription(String, names.SIM_GRASP_RESULT_TOPIC, latched['grasp'].append, LATCHED_QOS)
    n.create_subscription(String, names.SIM_STATUS_TOPIC, latched['status'].append, LATCHED_QOS)

    def stamps(topic):
        return [stamp_to_ns(m.header.stamp) for m in got[topic]]

    assert ros_node.spin_until(lambda: all(got.values()) and latched['markers'], 90.0), \
        {t: len(v) for t, v in got.items()}
    assert proc.alive()
    first = stamps(names.CAMERA_POSE_TOPIC)[0]
    # all topics carry the frame's one stamp; the idle republication keeps it
    assert ros_node.spin_until(lambda: all(first in stamps(t) for t in CAMERA_TOPICS), 30.0)
    assert ros_node.spin_until(lambda: stamps(names.CAMERA_POSE_TOPIC).count(first) >= 2, 30.0)
    depth = next(m for m in got[names.DEPTH_IMAGE_TOPIC] if stamp_to_ns(m.header.stamp) == first)
    assert depth.encoding == '32FC1' and (depth.height, depth.width) == (480, 640)
    assert next(m for m in got[names.COLOR_IMAGE_TOPIC]).encoding == 'rgb8'
    cloud = got[names.POINTS_TOPIC][0]
    assert cloud.header.frame_id == names.CAMERA_OPTICAL_FRAME and (cloud.height, cloud.width) == (480, 640)
    pts = cloud_to_xyz(cloud, organized=True)
    d = image_to_array(depth)
    ok = np.isfinite(d)
    assert np.allclose(pts[..., 2][ok], d[ok])
    assert got[names.CAMERA_POSE_TOPIC][0].header.frame_id == names.WORLD_FRAME
    assert len(got[names.JOINT_STATES_TOPIC][0].position) == 5
    markers = latched['markers'][-1].markers
    assert len(markers) == 1 + 1 + 10 and any(m.text == 'target' for m in markers)

    # move: the response stamp is that of a frame published before the response
    move = n.create_client(GetPlan, names.SIM_MOVE_CAMERA_SERVICE)
    sphere = SCENE_SPHERES['tabletop']
    goal = View.from_arrays(sphere.position(45.0, -30.0), (0.02, 0.01, 0.0)).pose()
    resp = ros_node.call_service(move, sim_msgs.encode_move_request(goal), 60.0)
    moved, stamp, reason = sim_msgs.decode_move_response(resp)
    assert moved and reason == '' and stamp > first and len(resp.plan.poses) == 2
    assert ros_node.spin_until(lambda: all(stamp in stamps(t) for t in CAMERA_TOPICS), 30.0)
    pose_msg = next(m for m in got[names.CAMERA_POSE_TOPIC] if stamp_to_ns(m.header.stamp) == stamp)
    assert pose_msg.pose.position.z == pytest.approx(goal[2, 3], abs=1e-6)

    # refused move (off V) and a malformed one: empty path, reason, node alive
    bad = View.from_arrays(sphere.position(89.0, 0.0)).pose()
    moved, _, reason = sim_msgs.decode_move_response(ros_node.call_service(move, sim_msgs.encode_move_request(bad),
                                                                           60.0))
    assert not moved and 'off V' in reason
    req = sim_msgs.encode_move_request(goal)
    req.goal.header.frame_id = 'map'
    moved, _, reason = sim_msgs.decode_move_response(ros_node.call_service(move, req, 60.0))
    assert not moved and 'malformed' in reason
    assert ros_node.spin_until(lambda: any('refused' in s.data for s in latched['status']), 30.0)

    # grasp execution: outcome on the latched result topic
    grasp = n.create_client(GetPlan, names.SIM_EXECUTE_GRASP_SERVICE)

    class G:
        contact_world = np.array([0.3, 0.3, 0.5])  # mid-air: no seal
        approach_world = np.array([0.0, 0.0, -1.0])

    resp = ros_node.call_service(grasp, sim_msgs.encode_grasp_request(G), 60.0)
    assert len(resp.plan.poses) >= 2
    assert ros_node.spin_until(lambda: latched['grasp'], 30.0)
    outcome = sim_msgs.msg_to_grasp_result(latched['grasp'][-1])
    assert outcome['success'] is False and 'no seal' in outcome['reason']
    assert len(outcome['displacements']) == 9

    # reset: new scene from the parameters, a new frame
    reset = n.create_client(Trigger, names.SIM_RESET_SCENE_SERVICE)
    before = max(stamps(names.CAMERA_POSE_TOPIC))
    r = ros_node.call_service(reset, Trigger.Request(), 90.0)
    assert r.success, r.message
    info = json.loads(r.message)
    assert info['seed'] == 3 and info['stamp_ns'] > before
    assert ros_node.spin_until(lambda: info['stamp_ns'] in stamps(names.DEPTH_IMAGE_TOPIC), 30.0)
    assert proc.alive()


def test_sim_node_publishes_clock_and_stamps_frames_on_simulated_time(node_processes, ros_node):
    """use_sim_time: /clock from 1 s on, advancing while idle; a frame's stamp is the simulated time of its capture
    and a move advances the clock by at least its straight-line length over tool_speed_m_s."""
    from rosgraph_msgs.msg import Clock

    from avplug_msgs_py.qos import CLOCK_QOS

    speed = 0.5
    node_processes.start('sim_bridge', ros_args=['-p', 'use_sim_time:=true', '-p', 'initial_view:=30,0,0,0',
                                                 '-p', 'idle_rate_hz:=0.0', '-p', f'tool_speed_m_s:={speed}'])
    n = ros_node.node
    clocks: list[int] = []
    poses: list[PoseStamped] = []
    n.create_subscription(Clock, names.CLOCK_TOPIC, lambda m: clocks.append(stamp_to_ns(m.clock)), CLOCK_QOS)
    n.create_subscription(PoseStamped, names.CAMERA_POSE_TOPIC, poses.append, SENSOR_DATA_QOS)
    move = n.create_client(GetPlan, names.SIM_MOVE_CAMERA_SERVICE)
    assert ros_node.spin_until(lambda: len(clocks) >= 10 and move.service_is_ready(), 90.0), len(clocks)
    assert clocks == sorted(clocks) and 10**9 <= clocks[0] < 10**12  # simulated, not the wall clock's ~1.8e18
    sphere = SCENE_SPHERES['tabletop']
    start = View.from_arrays(sphere.position(30.0, 0.0), (0.0, 0.0, 0.0))
    goal = View.from_arrays(sphere.position(45.0, -60.0), (0.02, 0.01, 0.0))
    before = clocks[-1]
    moved, stamp, reason = sim_msgs.decode_move_response(
        ros_node.call_service(move, sim_msgs.encode_move_request(goal.pose()), 60.0))
    assert moved, reason
    min_duration_ns = np.linalg.norm(goal.p - start.p) / speed * 1e9
    assert stamp - before >= 0.99 * min_duration_ns
    assert ros_node.spin_until(lambda: clocks[-1] >= stamp and any(stamp_to_ns(p.header.stamp) == stamp
                                                                   for p in poses), 30.0)
    assert stamp < 10**12


def test_sim_node_realistic_fetch_starts_where_the_bench_starts(node_processes, ros_node):
    """Graph mode with ``sensing:=realistic arm_mode:=fetch`` (issue 12): the published frames are the realistic
    sensor's (holes, no return nearer than its near limit), the joints are Fetch's, and the sampled start view is the
    one the in-process benchmark starts the same scene from: both judge it as the episode's first grasp plan will
    (sim_bridge.robot_side.first_frame_judge: the HSV mask, the workcell and near limit, the frame's map)."""
    from sim_bridge.inprocess import RolloutConfig, first_frame_judge
    from sim_bridge.grasp_oracle import SimGraspOracle
    from sim_bridge.robot_side import robot_grasp_params
    from sim_bridge.seeding import STREAM_INITIAL_VIEW, derived_rng
    from sim_bridge.world import SceneConfig, SimWorld

    proc = node_processes.start('sim_bridge', ros_args=['-p', 'scene:=counter', '-p', 'seed:=0', '-p',
                                                        'sensing:=realistic', '-p', 'arm_mode:=fetch',
                                                        '-p', 'idle_rate_hz:=2.0'])
    cfg = RolloutConfig('counter', 1, 'avplug', 0, oracle='planarity', detector='hsv', sensing='realistic',
                        arm='fetch')
    world = SimWorld(SceneConfig('counter', 1, 0, sensing='realistic', arm_mode='fetch'))
    try:  # what inprocess.run_rollouts samples for this scene
        oracle = SimGraspOracle(world, 'planarity', planarity=robot_grasp_params('counter', 'realistic'))
        bench_view = world.sample_initial_view(first_frame_judge(oracle, cfg), derived_rng(0, STREAM_INITIAL_VIEW))
    finally:
        world.close()

    got = {names.CAMERA_POSE_TOPIC: [], names.DEPTH_IMAGE_TOPIC: [], names.JOINT_STATES_TOPIC: []}
    for topic, typ in ((names.CAMERA_POSE_TOPIC, PoseStamped), (names.DEPTH_IMAGE_TOPIC, Image),
                       (names.JOINT_STATES_TOPIC, JointState)):
        ros_node.node.create_subscription(typ, topic, got[topic].append, SENSOR_DATA_QOS)
    assert ros_node.spin_until(lambda: all(got.values()), 120.0), {t: len(v) for t, v in got.items()}
    assert proc.alive()
    p = got[names.CAMERA_POSE_TOPIC][0].pose.position
    assert np.allclose([p.x, p.y, p.z], bench_view.p, atol=1e-6)
    d = image_to_array(got[names.DEPTH_IMAGE_TOPIC][0])
    returns = d[np.isfinite(d)]
    assert 0.0 < np.isnan(d).mean() < 1.0 and returns.min() >= 0.35 - 1e-6  # holes; nothing nearer than 0.35 m
    assert len(got[names.JOINT_STATES_TOPIC][0].position) > 5  # Fetch's joints, not the floating tool's 5
