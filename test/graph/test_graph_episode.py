"""Whole-graph integration: the real nodes as processes, one episode each (seeds chosen so episodes are short)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from avplug_nodes.core.types import views_from_pairs
from avplug_msgs_py import names
from ros_helpers import default_signals
from graph_helpers import (CONTRACT_KEYS, LAUNCHER, NODES, EPISODE_TIMEOUT_S, LauncherRun, launcher_argv, node_ros_args,
                           pid_alive, run_launcher, started_children, wait_until)

pytestmark = pytest.mark.integration

TABLETOP_SEED = 0
COUNTER_SEED = 1  # 1 move on the graph (HSV, planarity + map): the whole episode runs under the load test's hog
GRIDSEARCH_SEED = 3  # 1 move on the graph (HSV, planarity + map): two frames a move apart on simulated time


def assert_episode_ok(run, scene: str, policy: str, seed: int) -> dict:
    assert run.returncode == 0, run.logs()
    line = run.last_json
    assert CONTRACT_KEYS <= set(line), line
    assert line['success'] is True, (line, run.logs())
    assert (line['scene'], line['tier'], line['seed'], line['policy']) == (scene, 1, seed, policy)
    r = run.result
    assert r['success'] is True and r['failure'] is None
    assert line['steps'] == r['steps'] and len(r['views']) == r['steps'] + 1
    assert line['distance_m'] == pytest.approx(r['distance_m'], abs=1e-3)
    assert len(r['plan_ms']) >= r['steps']  # one per planning call (recoveries add calls)
    if r['plan_ms']:
        assert line['plan_ms_median'] == pytest.approx(r['plan_ms_median'], abs=0.01)
    assert r['grasp']['quality'] >= 0.75 and r['grasp']['collision_free'] is True
    return r


@pytest.fixture(scope='module')
def tabletop_run(tmp_path_factory):
    """One recorded tabletop episode (launcher, bag on), shared by the episode and the bag-replay tests."""
    return run_launcher(tmp_path_factory.mktemp('tabletop') / 'demo', 'tabletop', 1, TABLETOP_SEED, 'avplug')


def test_graph_tabletop_episode_succeeds_and_matches_its_bag(tabletop_run):
    from avplug_nodes.tools.bag import read_bag

    run = tabletop_run
    r = assert_episode_ok(run, 'tabletop', 'avplug', TABLETOP_SEED)
    bag = run.last_json['bag']
    assert bag and os.path.isdir(bag), run.logs()
    statuses, pose_stamps = [], set()
    for topic, msg, _t in read_bag(bag, topics=[names.EXECUTIVE_STATUS_TOPIC, names.CAMERA_POSE_TOPIC]):
        if topic == names.EXECUTIVE_STATUS_TOPIC:
            statuses.append(json.loads(msg.data))
        else:
            pose_stamps.add(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
    finals = [s for s in statuses if s.get('state') == 'finished']
    assert finals, f'no final executive status in the bag ({len(statuses)} status messages)'
    recorded = finals[-1]['result']
    for key in ('success', 'steps', 'failure', 'views', 'stamps_ns'):
        assert recorded[key] == r[key], key
    assert recorded['distance_m'] == pytest.approx(r['distance_m'])
    # every frame the episode observed is in the bag's camera poses
    assert set(r['stamps_ns']) <= pose_stamps
    report = run.last_json['report']
    assert report is None or os.path.isfile(report)
    # the seed's resolution rule (§4): 3 cm when the target is visible from the initial view, else 1 cm
    from avplug_nodes.core.episode import choose_resolution
    observed = [s['last_event'] for s in statuses if (s.get('last_event') or {}).get('event') == 'observed']
    assert observed, 'no observed event in the bag'
    assert r['resolution_rule'] == 'seed'
    assert r['resolution_m'] == pytest.approx(choose_resolution(observed[0]['target_visible']))


def test_graph_counter_episode_succeeds_while_a_cpu_hog_keeps_both_cores_busy(tmp_path):
    """Load (issue 15): from the moment the executive has the whole graph until the episode's end, one process per
    core spins; every observation, plan, move, grasp and extraction of the episode runs beside them, and it still
    succeeds. (Start-up under load is the stress test's: its trials start four executables at a time.)"""
    out = tmp_path / 'demo'
    out_path, err_path = tmp_path / 'launcher.out', tmp_path / 'launcher.err'
    executive_log = out / 'logs' / 'arm_executive.log'
    hog = 'import time\nwhile True:\n    time.perf_counter()\n'
    with open(out_path, 'w') as stdout, open(err_path, 'w') as stderr:
        proc = subprocess.Popen(launcher_argv(out, 'counter', 1, COUNTER_SEED, 'avplug', '--no-bag'), stdout=stdout,
                                stderr=stderr, env=dict(os.environ))
    try:
        graph_up = wait_until(lambda: proc.poll() is not None or (
            executive_log.exists() and 'graph up' in executive_log.read_text(errors='replace')), EPISODE_TIMEOUT_S)
        assert graph_up and proc.poll() is None, 'the graph did not come up:\n' + err_path.read_text()[-4000:]
        hogs = [subprocess.Popen([sys.executable, '-c', hog], start_new_session=True)
                for _ in range(os.cpu_count() or 2)]
        try:
            assert '[done]' not in executive_log.read_text(errors='replace')  # the episode is still ahead of them
            wait_until(lambda: proc.poll() is not None or '[done]' in executive_log.read_text(errors='replace'),
                       EPISODE_TIMEOUT_S + 60)
            assert all(h.poll() is None for h in hogs)  # spinning to the episode's end
        finally:
            for h in hogs:  # not through the graph's stop: the suite's other worker needs the cores
                h.kill()
                h.wait(timeout=10)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:  # a failed test: the launcher stops its children (SIGINT), bounded
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=60)
    run = LauncherRun(proc.returncode, out_path.read_text(), err_path.read_text(), out)
    assert_episode_ok(run, 'counter', 'avplug', COUNTER_SEED)


def test_graph_gridsearch_episode_succeeds_on_simulated_time_with_tf_in_its_bag(tmp_path):
    """--use-sim-time: every node on sim_bridge's /clock; the bag's times and the frames' stamps are simulated
    (from 1 s, moves lasting their length over the tool speed), and it carries /clock, /tf and /tf_static."""
    from avplug_nodes.tools.bag import read_bag

    run = run_launcher(tmp_path / 'demo', 'tabletop', 1, GRIDSEARCH_SEED, 'gridsearch', '--use-sim-time',
                       '--no-report')
    r = assert_episode_ok(run, 'tabletop', 'gridsearch', GRIDSEARCH_SEED)
    assert r['recoveries'] == 0  # GridSearch never reports zero gain
    sim_ns = 10**12  # ~17 min of simulated time: far more than an episode, far less than the wall clock's 1.8e18
    assert all(1_000_000_000 <= s < sim_ns for s in r['stamps_ns']), r['stamps_ns']
    # moves take simulated time: consecutive frames at least their straight-line distance / 0.25 m/s apart
    assert all(b - a >= 1e8 for a, b in zip(r['stamps_ns'], r['stamps_ns'][1:])), r['stamps_ns']
    got = {}
    for topic, msg, t_ns in read_bag(run.last_json['bag'], topics=[names.CLOCK_TOPIC, names.TF_TOPIC,
                                                                  names.TF_STATIC_TOPIC, names.CAMERA_POSE_TOPIC]):
        got.setdefault(topic, []).append((msg, t_ns))
    assert set(got) == {names.CLOCK_TOPIC, names.TF_TOPIC, names.TF_STATIC_TOPIC, names.CAMERA_POSE_TOPIC}, \
        sorted(got)
    assert all(t < sim_ns for msgs in got.values() for _m, t in msgs)  # recorded on simulated time
    tf_stamps = {m.transforms[0].header.stamp.sec * 10**9 + m.transforms[0].header.stamp.nanosec
                 for m, _t in got[names.TF_TOPIC]}
    assert set(r['stamps_ns']) <= tf_stamps  # a transform for every frame the episode observed


@pytest.mark.parametrize('stop_after, sig', [('arm_executive', signal.SIGINT), ('bag_record', signal.SIGTERM)])
def test_graph_launcher_stops_every_child_on_sigint(stop_after, sig, tmp_path):
    """Stopped as soon as a child is started: the child is still in its interpreter's start-up (site, before any
    project code can handle a signal), and the launcher must defer the stop until it can (run_graph.sh
    group_armed). The recorder stopped there leaves a readable bag."""
    out = tmp_path / 'demo'
    err_path = tmp_path / 'launcher.err'
    with open(err_path, 'w') as err, open(tmp_path / 'launcher.out', 'w') as stdout:
        proc = subprocess.Popen(['bash', str(LAUNCHER), '--scene', 'tabletop', '--tier', '1', '--seed', '0',
                                 '--policy', 'avplug', '--out', str(out), '--grace', '5', '--no-report'],
                                stdout=stdout, stderr=err, start_new_session=True, preexec_fn=default_signals)
        try:
            # every child started and alive; interrupt at once, while the executive still waits for the graph to come
            # up (node warm-ups take seconds), so the episode cannot have finished first (a quiet machine runs a
            # whole one-step episode in well under 30 s: waiting for a later event raced with it)
            assert wait_until(lambda: stop_after in started_children(err_path.read_text()),
                              EPISODE_TIMEOUT_S, step_s=0.01), err_path.read_text()
            os.kill(proc.pid, sig)
            children = started_children(err_path.read_text())
            assert set(NODES) | {stop_after} <= set(children)
            proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
    assert proc.returncode == 0, err_path.read_text()  # a stop is not a failure of the launcher
    assert wait_until(lambda: not any(pid_alive(pid) for pid in children.values()), 10.0), \
        {n: p for n, p in children.items() if pid_alive(p)}
    last = json.loads((tmp_path / 'launcher.out').read_text().strip().splitlines()[-1])
    assert last['success'] is False and last['failure'] == f'interrupted by {sig.name}'
    assert CONTRACT_KEYS <= set(last)
    logs = {p.stem: p.read_text(errors='replace') for p in (out / 'logs').glob('*.log')}
    assert not [n for n, text in logs.items() if 'Traceback' in text], logs  # no KeyboardInterrupt in start-up
    from avplug_nodes.tools.bag import bag_info, read_bag

    info = bag_info(out / 'bag')  # raises when the bag has no footer
    assert sum(1 for _ in read_bag(out / 'bag')) == info['message_count']


FRAME_TIMEOUT_S = 60.0  # one frame through mapper + detector on a loaded machine (~10x)
REPUBLISH_S = 5.0  # camera readers are best effort: a frame with no answer is sent again (nodes skip repeats)


def _views_equal(a, b) -> bool:
    return np.array_equal(a.p, b.p) and np.array_equal(a.c, b.c)


def test_graph_bag_replay_reproduces_the_recorded_views(tabletop_run, node_processes, ros_node):
    """Issue 7 at graph level: the recorded episode's camera topics, replayed frame by frame into mapper + detector +
    view_planner (no sim_bridge, no executive; the recorded bytes with the recorded QoS, as avplug-bag play sends
    them), give back the recorded chosen views exactly; so does the ROS-free ``replay_views`` on the same bag."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import OccupancyGrid
    from nav_msgs.srv import GetPlan
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import PointCloud2
    from std_srvs.srv import Trigger

    from avplug_msgs_py import plan_msgs
    from avplug_msgs_py.point_cloud2 import cloud_to_xyz
    from avplug_msgs_py.qos import LATCHED_QOS, qos_for_topic
    from avplug_msgs_py.stamps import stamp_to_ns
    from avplug_nodes.core.sphere import View
    from avplug_nodes.core.episode import choose_resolution
    from avplug_nodes.tools.bag import bag_info, bag_qos_to_rclpy, message_class
    from avplug_nodes.tools.replay import (PLANNER_RAN, episode_start_stamp, load_episode, raw_camera_frames,
                                           recorded_views, replay_views)

    assert tabletop_run.returncode == 0, tabletop_run.logs()
    bag = tabletop_run.last_json['bag']
    assert bag, tabletop_run.logs()
    recorded = recorded_views(bag)
    assert recorded, 'the recorded episode chose no view'
    frames, statuses, executive = load_episode(bag)
    start = episode_start_stamp(executive)
    assert start is not None
    raw = {s: parts for s, parts in raw_camera_frames(bag).items() if s >= start}
    calls = [st for st in statuses if st.get('status') in PLANNER_RAN]
    assert len(calls) >= len(recorded)

    for n in ('octree_mapper', 'target_detector', 'view_planner'):
        node_processes.start(n, ros_args=node_ros_args('tabletop', 1, TABLETOP_SEED, 'avplug'), name=n)
    node = ros_node.node
    info = {t.name: t for t in bag_info(bag)['topics']}
    pubs = {t: node.create_publisher(message_class(info[t].type_name), t, bag_qos_to_rclpy(info[t].qos))
            for t in {topic for parts in raw.values() for topic, _ in parts}}
    support: dict[int, float] = {}  # stamp -> resolution of the latest support plane with that stamp
    points: dict[int, int] = {}
    node.create_subscription(OccupancyGrid, names.SUPPORT_PLANE_TOPIC,
                             lambda m: support.__setitem__(stamp_to_ns(m.header.stamp), float(m.info.resolution)),
                             LATCHED_QOS)
    node.create_subscription(PointCloud2, names.TARGET_POINTS_TOPIC,
                             lambda m: points.__setitem__(stamp_to_ns(m.header.stamp), len(cloud_to_xyz(m))),
                             qos_for_topic(names.TARGET_POINTS_TOPIC))
    chosen_msgs: list = []
    node.create_subscription(PoseStamped, names.CHOSEN_VIEW_TOPIC, chosen_msgs.append,
                             qos_for_topic(names.CHOSEN_VIEW_TOPIC))
    plan_cli = node.create_client(GetPlan, names.PLAN_VIEW_SERVICE)
    planner_reset = node.create_client(Trigger, names.PLANNER_RESET_SERVICE)
    map_reset = node.create_client(Trigger, names.MAP_RESET_SERVICE)
    params_cli = node.create_client(SetParameters, '/octree_mapper/set_parameters')
    assert ros_node.spin_until(lambda: all(c.service_is_ready() for c in (plan_cli, planner_reset, map_reset,
                                                                          params_cli))
                               and all(p.get_subscription_count() > 0 for p in pubs.values()
                                       if p.topic_name != names.SIM_TARGET_MASK_TOPIC),
                               EPISODE_TIMEOUT_S), node_processes.logs()
    assert ros_node.call_service(planner_reset, Trigger.Request(), 30.0).success

    def feed(stamp: int) -> None:
        def done() -> bool:
            return any(s >= stamp for s in support) and stamp in points
        for _ in range(int(FRAME_TIMEOUT_S / REPUBLISH_S)):
            for topic, data in raw[stamp]:
                pubs[topic].publish(data)
            if ros_node.spin_until(done, REPUBLISH_S):
                return
        raise AssertionError(f'frame {stamp}: no map / target points from the nodes\n{node_processes.logs()}')

    fed: set[int] = set()
    resolution_m = None
    replayed: list[View] = []
    for st in calls:
        stamp_ns = int(st['stamp_ns'])
        for s in sorted(s for s in raw if s not in fed and s <= stamp_ns):
            feed(s)
            fed.add(s)
            if resolution_m is None:  # what arm_executive does after the episode's first observation
                resolution_m = float(choose_resolution(points[s] > 0))
                req = SetParameters.Request()
                req.parameters = [Parameter('resolution_m', Parameter.Type.DOUBLE, resolution_m).to_parameter_msg()]
                assert ros_node.call_service(params_cli, req, 30.0).results[0].successful
                assert ros_node.spin_until(lambda: abs(support.get(s, 0.0) - resolution_m) < 1e-6, FRAME_TIMEOUT_S)
        current = View.from_pose(frames[max(fed)].T_world_camera)
        req = plan_msgs.make_plan_request(current, stamp_ns)
        req.tolerance = resolution_m
        resp = ros_node.call_service(plan_cli, req, 60.0)
        views = views_from_pairs(plan_msgs.path_to_view_pairs(resp.plan))
        if views:
            replayed.append(views[0])
        elif st['status'] == 'zero_gain':  # the executive's recovery: map reset, plan again
            assert ros_node.call_service(map_reset, Trigger.Request(), 30.0).success
        else:
            raise AssertionError(f'replayed plan at {stamp_ns} returned no view (recorded: {st["status"]})')

    assert len(replayed) == len(recorded)
    assert all(_views_equal(a, b) for a, b in zip(replayed, recorded)), (replayed, recorded)
    assert ros_node.spin_until(lambda: len(chosen_msgs) >= 1, 10.0)  # the latched chosen view went out as well

    # the ROS-free replay (cores only) gives the same views on this real bag
    offline = replay_views(bag, {'scene': 'tabletop', 'seed': TABLETOP_SEED, 'policy': 'avplug', 'mask_source': 'hsv'})
    assert len(offline) == len(recorded)
    assert all(np.allclose(a.p, b.p, atol=1e-9) and np.allclose(a.c, b.c, atol=1e-9)
               for a, b in zip(offline, recorded)), (offline, recorded)
