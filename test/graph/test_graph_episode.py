"""Whole-graph integration: the real nodes as processes, one episode each (seeds chosen so episodes are short)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest

from avplug_msgs_py import names
from graph_helpers import (CONTRACT_KEYS, LAUNCHER, NODES, EPISODE_TIMEOUT_S, node_ros_args, pid_alive, run_launcher,
                           started_children, wait_until)

pytestmark = pytest.mark.integration

TABLETOP_SEED = 0
COUNTER_SEED = 0
GRIDSEARCH_SEED = 0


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


def test_graph_tabletop_episode_succeeds_and_matches_its_bag(tmp_path):
    from avplug_nodes.tools.bag import read_bag

    run = run_launcher(tmp_path / 'demo', 'tabletop', 1, TABLETOP_SEED, 'avplug')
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


def test_graph_counter_episode_succeeds(tmp_path):
    run = run_launcher(tmp_path / 'demo', 'counter', 1, COUNTER_SEED, 'avplug', '--no-bag')
    assert_episode_ok(run, 'counter', 'avplug', COUNTER_SEED)


def test_graph_gridsearch_episode_succeeds(tmp_path):
    run = run_launcher(tmp_path / 'demo', 'tabletop', 1, GRIDSEARCH_SEED, 'gridsearch', '--no-bag')
    r = assert_episode_ok(run, 'tabletop', 'gridsearch', GRIDSEARCH_SEED)
    assert r['recoveries'] == 0  # GridSearch never reports zero gain


def test_graph_executive_rides_through_a_view_planner_restart(node_processes, ros_node, tmp_path):
    from std_msgs.msg import String

    from avplug_msgs_py.qos import LATCHED_QOS

    scene, seed, policy = 'tabletop', TABLETOP_SEED, 'avplug'
    statuses: list[dict] = []
    ros_node.node.create_subscription(String, names.EXECUTIVE_STATUS_TOPIC,
                                      lambda m: statuses.append(json.loads(m.data)), LATCHED_QOS)
    procs = {n: node_processes.start(n, ros_args=node_ros_args(scene, 1, seed, policy), name=n) for n in NODES}
    result_path = tmp_path / 'result.json'
    executive = node_processes.start('arm_executive', name='arm_executive', ros_args=node_ros_args(
        scene, 1, seed, policy, '-p', f'result_path:={result_path}'))
    # kill the planner once the episode is running (graph up, planner reset), before its first plan request
    assert executive.wait_for_log('graph up', EPISODE_TIMEOUT_S), node_processes.logs()
    assert executive.alive(), executive.log_text()
    planner = procs['view_planner']
    os.kill(planner.pid, signal.SIGKILL)
    planner.proc.wait(timeout=10)
    node_processes.start('view_planner', ros_args=node_ros_args(scene, 1, seed, policy), name='view_planner_2')
    assert ros_node.spin_until(lambda: not executive.alive(), EPISODE_TIMEOUT_S), executive.log_text()
    assert executive.proc.returncode == 0, executive.log_text()
    result = json.loads(result_path.read_text())
    assert result['success'] is True and result['failure'] is None
    assert len(result['views']) == result['steps'] + 1 and result['steps'] >= 1
    assert statuses and statuses[-1]['state'] == 'finished'  # the latched status reached a late subscriber


def test_graph_launcher_stops_every_child_on_sigint(tmp_path):
    out = tmp_path / 'demo'
    err_path = tmp_path / 'launcher.err'
    with open(err_path, 'w') as err, open(tmp_path / 'launcher.out', 'w') as stdout:
        proc = subprocess.Popen(['bash', str(LAUNCHER), '--scene', 'tabletop', '--tier', '1', '--seed', '0',
                                 '--policy', 'avplug', '--out', str(out), '--grace', '5', '--no-report'],
                                stdout=stdout, stderr=err, start_new_session=True)
        try:
            # every child started and the graph is up (the executive is past its start: it published a frame event)
            assert wait_until(lambda: 'arm_executive' in started_children(err_path.read_text())
                              and (out / 'logs' / 'arm_executive.log').exists()
                              and '[observe]' in (out / 'logs' / 'arm_executive.log').read_text(errors='replace'),
                              EPISODE_TIMEOUT_S), err_path.read_text()
            children = started_children(err_path.read_text())
            assert set(NODES) | {'arm_executive'} <= set(children)
            assert all(pid_alive(pid) for pid in children.values()), children
            os.kill(proc.pid, signal.SIGINT)
            proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
    assert proc.returncode == 130, err_path.read_text()
    assert wait_until(lambda: not any(pid_alive(pid) for pid in children.values()), 10.0), \
        {n: p for n, p in children.items() if pid_alive(p)}
    last = json.loads((tmp_path / 'launcher.out').read_text().strip().splitlines()[-1])
    assert last['success'] is False and last['failure'] == 'interrupted by SIGINT'
    assert CONTRACT_KEYS <= set(last)
