"""TF and time in bags (issue 13 item 2): the recorder's /tf and /tf_static, bag times on simulated time, and
``avplug-bag play``'s /clock, with which the mapper, detector and planner give the same plans at any --rate."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from avplug_msgs_py import names, plan_msgs, voxel_grid
from avplug_msgs_py.point_cloud2 import cloud_to_xyz
from avplug_msgs_py.pose import matrix_to_pose_stamped
from avplug_msgs_py.qos import CLOCK_QOS, EVENT_LOG_QOS, LATCHED_QOS, SENSOR_DATA_QOS
from avplug_msgs_py.stamps import stamp_to_ns
from avplug_msgs_py.status import string_msg_to_json
from avplug_nodes.core.sphere import View
from avplug_nodes.core.types import views_from_pairs
from avplug_nodes.tools.bag import BagWriter, bag_info, read_bag, read_bag_raw
from episode_bag import write_episode

pytestmark = pytest.mark.integration

WAIT_S = 60.0  # generous: the suite shares 2 cores


def _pose(x: float, stamp_ns: int):
    T = np.eye(4)
    T[:3, 3] = (x, 0.1, 0.5)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down
    return T, matrix_to_pose_stamped(T, names.WORLD_FRAME, Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9))


def test_bag_recorder_writes_tf_from_the_camera_pose_on_simulated_time(ros_node, node_processes, tmp_path):
    out = tmp_path / 'tf'
    rec = node_processes.start('avplug-bag', args=['record', '--out', str(out), '--topics', names.CAMERA_POSE_TOPIC,
                                                   '--max-messages', '6'],
                               ros_args=['-p', 'use_sim_time:=true'], name='recorder')
    n = ros_node.node
    clock = n.create_publisher(Clock, names.CLOCK_TOPIC, CLOCK_QOS)
    pose_pub = n.create_publisher(type(_pose(0, 1)[1]), names.CAMERA_POSE_TOPIC, SENSOR_DATA_QOS)
    sim_ns = 42 * 10**9
    assert rec.wait_for_log(f'recording {names.CAMERA_POSE_TOPIC}', WAIT_S), rec.log_text()
    # simulated time first, so the recorder's clock reads it when the poses arrive
    for _ in range(20):
        clock.publish(Clock(clock=Time(sec=42)))
        ros_node.spin_for(0.05)
    poses = [_pose(0.1, 5 * 10**9), _pose(0.1, 5 * 10**9), _pose(-0.2, 6 * 10**9)]  # a repeated stamp: one /tf

    def publish_until_done() -> bool:
        clock.publish(Clock(clock=Time(sec=42)))
        for _T, msg in poses:
            pose_pub.publish(msg)
        return not rec.alive()

    assert ros_node.spin_until(publish_until_done, WAIT_S, step_s=0.2), rec.log_text()
    assert rec.proc.returncode == 0, rec.log_text()
    got = list(read_bag(out))
    topics = {t.name: t.type_name for t in bag_info(out)['topics']}
    assert topics[names.TF_TOPIC] == topics[names.TF_STATIC_TOPIC] == 'tf2_msgs/msg/TFMessage'
    pose_times = [t for topic, _m, t in got if topic == names.CAMERA_POSE_TOPIC]
    assert pose_times and all(sim_ns <= t < sim_ns + 10**9 for t in pose_times)  # receive times on /clock
    static = [m for topic, m, _t in got if topic == names.TF_STATIC_TOPIC]
    assert len(static) == 1 and len(static[0].transforms) == 1
    st = static[0].transforms[0]
    assert (st.header.frame_id, st.child_frame_id) == (names.WORLD_FRAME, names.WORKSURFACE_FRAME)
    assert st.transform.rotation.w == 1.0
    tfs = [m.transforms[0] for topic, m, _t in got if topic == names.TF_TOPIC]
    stamps = [stamp_to_ns(tf.header.stamp) for tf in tfs]
    assert stamps == sorted(set(stamps)) and 5 * 10**9 in stamps  # one /tf per new camera pose stamp
    for tf in tfs:
        assert (tf.header.frame_id, tf.child_frame_id) == (names.WORLD_FRAME, names.CAMERA_OPTICAL_FRAME)
        T = dict((s, T) for T, m in poses for s in [stamp_to_ns(m.header.stamp)])[stamp_to_ns(tf.header.stamp)]
        tr = tf.transform.translation
        assert np.allclose([tr.x, tr.y, tr.z], T[:3, 3])


def test_bag_recorder_rejects_a_malformed_static_transform(node_processes, tmp_path):
    rec = node_processes.start('avplug-bag', args=['record', '--out', str(tmp_path / 'x')],
                               ros_args=['-p', "static_transforms:=['world foo 0 0 0 0 0 0 2']"], name='recorder')
    assert rec.proc.wait(timeout=WAIT_S) == 2, rec.log_text()
    assert 'static_transforms' in rec.log_text() and 'unit length' in rec.log_text()


def _digest(data) -> str:
    return hashlib.sha256(bytes(data)).hexdigest()


def test_bag_play_clock_gives_the_same_plans_at_any_rate(ros_node, node_processes, tmp_path):
    """The camera topics of a recorded episode, played at two rates into octree_mapper, target_detector and
    view_planner (all on use_sim_time, /clock from the player): the same map and target points per frame, the same
    plan, and every /clock value on the bag's timeline."""
    packed = tmp_path / 'episode'
    ep = write_episode(packed, num_plans=3, seed=0)
    # write_episode packs a message every 10 ms of bag time; spread the camera topics 4x (a frame every ~0.6 s, a
    # real episode has about one a second), so that rate 1.5 stays within what the nodes' best-effort camera readers
    # (keep last 5) keep up with on a loaded machine
    bag = tmp_path / 'episode_camera'
    camera = [names.COLOR_IMAGE_TOPIC, names.DEPTH_IMAGE_TOPIC, names.DEPTH_CAMERA_INFO_TOPIC, names.POINTS_TOPIC,
              names.CAMERA_POSE_TOPIC]
    topics = {t.name: t for t in bag_info(packed)['topics']}
    with BagWriter(bag) as w:
        for t in camera:
            w.add_topic(t, topics[t].type_name, topics[t].qos)
        for topic, _type, data, t_ns in read_bag_raw(packed, camera):
            w.write(topic, data, 1_000_000_000 + 4 * (t_ns - 1_000_000_000))
    sim = ['-p', 'use_sim_time:=true']

    def start_nodes(rate: str) -> list:
        # fresh nodes per rate: the mapper and detector skip a stamp they have processed, even after a reset
        return [node_processes.start('octree_mapper', ros_args=[*sim, '-p', f'resolution_m:={ep["resolution_m"]}'],
                                     name=f'mapper-{rate}'),
                node_processes.start('target_detector', ros_args=sim, name=f'detector-{rate}'),
                node_processes.start('view_planner', ros_args=[*sim, '-p', 'policy:=avplug', '-p', 'scene:=tabletop',
                                                               '-p', 'seed:=7'], name=f'planner-{rate}')]

    n = ros_node.node
    maps: dict[int, str] = {}
    points: dict[int, str] = {}
    clocks: list[int] = []
    status: list[dict] = []
    # every frame's map and points: the nodes publish them latched (reliable, depth 1), and a reader of depth 1
    # keeps only the newest of two that arrive before this executor takes the first (a fresh clone's CI run lost
    # the episode's first frame so, its next one 50 ms behind it): this reader keeps up to 100
    map_sub = n.create_subscription(PointCloud2, names.VOXEL_MAP_TOPIC,
                                    lambda m: maps.__setitem__(stamp_to_ns(m.header.stamp), _digest(m.data)),
                                    EVENT_LOG_QOS)
    points_sub = n.create_subscription(PointCloud2, names.TARGET_POINTS_TOPIC,
                                       lambda m: points.__setitem__(stamp_to_ns(m.header.stamp),
                                                                    _digest(cloud_to_xyz(m).tobytes())),
                                       EVENT_LOG_QOS)
    n.create_subscription(Clock, names.CLOCK_TOPIC, lambda m: clocks.append(stamp_to_ns(m.clock)), CLOCK_QOS)
    n.create_subscription(String, names.PLANNER_STATUS_TOPIC, lambda m: status.append(string_msg_to_json(m)),
                          LATCHED_QOS)
    from nav_msgs.srv import GetPlan
    from std_srvs.srv import Trigger

    plan_cli = n.create_client(GetPlan, names.PLAN_VIEW_SERVICE)
    planner_reset = n.create_client(Trigger, names.PLANNER_RESET_SERVICE)
    map_reset = n.create_client(Trigger, names.MAP_RESET_SERVICE)
    frames = sorted({stamp_to_ns(m.header.stamp) for t, m, _ in read_bag(bag, [names.CAMERA_POSE_TOPIC])})
    poses = {stamp_to_ns(m.header.stamp): m for t, m, _ in read_bag(bag, [names.CAMERA_POSE_TOPIC])}
    bag_times = [t for _t, _m, t in read_bag(bag, camera)]
    last = frames[-1]
    from avplug_msgs_py.pose import pose_stamped_to_matrix

    current = View.from_pose(pose_stamped_to_matrix(poses[last]))
    # every node subscribed to the camera topics it needs (mapper: cloud + pose; detector: colour, depth, info, pose)
    def camera_subscriptions() -> int:
        return sum(len([i for i in n.get_subscriptions_info_by_topic(t) if i.node_name != n.get_name()])
                   for t in camera)

    runs = {}
    for rate in ('0.5', '1.5'):
        procs = start_nodes(rate)
        assert ros_node.spin_until(lambda: camera_subscriptions() >= 6, WAIT_S), camera_subscriptions()
        # and /clock: the three nodes on simulated time and this test
        assert ros_node.spin_until(lambda: len(n.get_subscriptions_info_by_topic(names.CLOCK_TOPIC)) >= 4, WAIT_S)
        # and this test hears the new mapper's maps and detector's points before the first frame goes out
        assert ros_node.spin_until(lambda: map_sub.get_publisher_count() >= 1
                                   and points_sub.get_publisher_count() >= 1, WAIT_S)
        n_subs = camera_subscriptions() + len(n.get_subscriptions_info_by_topic(names.CLOCK_TOPIC))
        for cli in (map_reset, planner_reset):
            assert ros_node.call_service(cli, Trigger.Request(), WAIT_S, wait_for_service_s=WAIT_S).success
        maps.clear()
        points.clear()
        clocks.clear()
        player = node_processes.start('avplug-bag', args=['play', str(bag), '--rate', rate, '--topics', *camera,
                                                          '--wait-for-subscribers', str(n_subs), '--wait-timeout', '60',
                                                          '--linger', '2'], name=f'player-{rate}')
        assert ros_node.spin_until(lambda: not player.alive(), WAIT_S), player.log_text()
        assert player.proc.returncode == 0, player.log_text()
        assert ros_node.spin_until(lambda: last in maps and last in points, WAIT_S), (sorted(maps), sorted(points))
        n_status = len(status)
        resp = ros_node.call_service(plan_cli, plan_msgs.make_plan_request(current, last), WAIT_S)
        assert ros_node.spin_until(lambda: len(status) > n_status, WAIT_S)
        views = views_from_pairs(plan_msgs.path_to_view_pairs(resp.plan))
        runs[rate] = {'maps': dict(maps), 'points': dict(points), 'status': status[-1]['status'],
                      'views': [(tuple(np.round(v.p, 9)), tuple(np.round(v.c, 9))) for v in views]}
        # /clock on the bag's timeline: from its first message to its last, never backwards
        assert clocks and clocks == sorted(clocks), player.log_text()
        assert bag_times[0] <= clocks[0] and clocks[-1] == bag_times[-1]
        for proc in procs:
            assert proc.stop() == 0, proc.log_text()
        assert ros_node.spin_until(lambda: camera_subscriptions() == 0, WAIT_S)
    a, b = runs['0.5'], runs['1.5']
    assert a['status'] == b['status'] == 'ok' and len(a['views']) > 0
    assert a['views'] == b['views']
    common = set(a['maps']) & set(b['maps'])
    assert last in common and all(a['maps'][s] == b['maps'][s] for s in common)
    assert a['points'] == b['points'] and set(a['points']) >= set(ep['stamps'])
