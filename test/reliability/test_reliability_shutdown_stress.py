"""Race-free shutdown: every executable, started and stopped 20 times at random moments, exits 0 (issue 15).

Each trial starts the executable as a test would (its own session, default SIGINT / SIGTERM), waits a random time
drawn over its whole life — importing, building / warming up, idle (the executive waiting for a graph, the recorder
recording, the player playing, the DDS probes' talker publishing and listener waiting) — sends SIGINT or SIGTERM
(alternating), and requires exit code 0 within ``EXIT_S``. The launcher's trials include moments after the executive
saw the whole graph, i.e. mid-episode. The recorder must leave a readable bag every time (also when stopped while
importing), the report a complete page or none, the executive a complete result file or none, the listener (fed
a small cloud by the test) a complete digest or none, and no temporary file.

Not covered (and documented in README): the first ~50 ms of interpreter start-up, before any project code runs,
where a signal still has its default action (SIGTERM kills, an inherited SIG_IGN ignores).
"""
from __future__ import annotations

import contextlib
import json
import os
import random
import re
import signal
import subprocess
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from ros_helpers import console_script, default_signals, deferred_signals

pytestmark = pytest.mark.integration

TRIALS = int(os.environ.get('AVPLUG_STRESS_TRIALS', '20'))
PARALLEL = 4  # trials at a time: the moments are random in each process's own progress either way
EXIT_S = 20.0  # a clean exit takes < 1 s; 20x for a loaded machine
# the launcher: its children finish starting (run_graph.sh ARM_WAIT_S, ~1 s), stop (--grace 10), and it reports
LAUNCHER_EXIT_S = 45.0
ROOT = Path(__file__).resolve().parents[2]
STRESS_CLOUD_TOPIC = '/avplug_test/stress_cloud'  # what the listener trials receive (from the test's node)
STRESS_CLOUD_SHAPE = (4, 4, 3)
LAUNCHER = ROOT / 'ros_ws' / 'run_graph.sh'

# name -> (argv builder (tmp dir, trial) -> argv, latest stop moment (s) after start)
# the latest moment covers the executable's start-up on a loaded machine plus a stretch of running; the launcher's
# covers its own start and its children's start-ups (the stop deferred until each is armed), its mid-episode trials
# the rest
LATEST_S = {'sim_bridge': 6.0, 'octree_mapper': 3.0, 'target_detector': 2.0, 'suction_grasp_planner': 2.5,
            'view_planner': 3.5, 'arm_executive': 2.0, 'avplug_live': 5.0, 'avplug-bag record': 2.0,
            'avplug-bag play': 2.0, 'avplug-report': 2.5, 'avplug-cloud-talker': 2.0, 'avplug-cloud-listener': 3.0,
            'launcher': 2.0}


@pytest.fixture(scope='module')
def episode_bag(tmp_path_factory):
    from episode_bag import write_episode

    path = tmp_path_factory.mktemp('stress') / 'episode'
    write_episode(path)
    return path


def _argv(name: str, tmp: Path, i: int, bag: Path) -> list[str]:
    if name == 'avplug-bag record':
        return [console_script('avplug-bag'), 'record', '--out', str(tmp / f'rec_{i}')]
    if name == 'avplug-bag play':
        return [console_script('avplug-bag'), 'play', str(bag), '--loop', '--rate', '1']
    if name == 'avplug-report':
        return [console_script('avplug-report'), str(bag), '--out', str(tmp / f'report_{i}.html')]
    if name == 'avplug-cloud-talker':  # a topic each, which no listener reads: it publishes until stopped
        return [console_script(name), '--topic', f'/avplug_test/stress_cloud_{i}', '--ack-topic',
                f'/avplug_test/stress_ack_{i}', '--timeout-s', '60']
    if name == 'avplug-cloud-listener':  # the test publishes a small cloud: it decodes, writes, acks and lingers
        return [console_script(name), '--topic', STRESS_CLOUD_TOPIC, '--ack-topic', f'/avplug_test/stress_ack_{i}',
                '--output', str(tmp / f'digest_{i}.json'), '--timeout-s', '60']
    if name == 'launcher':
        return ['bash', str(LAUNCHER), '--out', str(tmp / f'graph_{i}'), '--no-report', '--grace', '10']
    if name == 'avplug_live':  # a free port each: several trials run at a time
        return [console_script(name), '--ros-args', '-p', 'port:=0']
    if name == 'arm_executive':
        return [console_script(name), '--ros-args', '-p', f'result_path:={tmp / f"result_{i}.json"}',
                '-p', 'startup_timeout_s:=60.0']
    return [console_script(name)]


def _check_artifacts(name: str, tmp: Path, i: int, log: str) -> None:
    if name == 'avplug-bag record':
        from avplug_nodes.tools.bag import bag_info, read_bag

        bag = tmp / f'rec_{i}'
        info = bag_info(bag)  # raises when the bag is not readable
        assert sum(1 for _ in read_bag(bag)) == info['message_count'], log
    elif name == 'avplug-report':
        page = tmp / f'report_{i}.html'
        if page.exists():
            assert page.read_text().rstrip().endswith('</html>'), log
        assert not list(tmp.glob(f'.report_{i}.html.*.tmp')), 'a temporary file was left behind'
    elif name == 'avplug-cloud-listener':  # a digest, complete, or none (stopped before the cloud came)
        digest = tmp / f'digest_{i}.json'
        if digest.exists():
            assert json.loads(digest.read_text())['shape'] == list(STRESS_CLOUD_SHAPE), log
        assert not list(tmp.glob(f'.digest_{i}.json.*.tmp')), 'a temporary file was left behind'
    elif name == 'arm_executive':
        result = tmp / f'result_{i}.json'
        if result.exists():
            json.loads(result.read_text())
    elif name == 'launcher':
        last = [ln for ln in log.splitlines() if ln.startswith('{')]
        assert last and json.loads(last[-1])['failure'].startswith('interrupted by SIG'), log[-3000:]


def _trial(name: str, tmp: Path, i: int, bag: Path, rng: random.Random) -> tuple[int, str, float, str]:
    sig = signal.SIGINT if i % 2 else signal.SIGTERM
    log_path = tmp / f'{name.replace(" ", "_")}_{i}.log'
    env = dict(os.environ, PYTHONFAULTHANDLER='1')  # a hung process is sent SIGABRT: Python's stacks in its log
    if name == 'launcher':
        env.pop('ROS_DOMAIN_ID', None)  # each graph reserves a domain of its own: two run at a time
    with open(log_path, 'wb') as log:
        # a signal before the interpreter runs our first line (its start-up is ~0.1 s) is deferred the way a
        # supervisor defers it, blocked across exec until shutdown.install (see deferred_signals); from then on
        # the moments are anywhere in start-up, warm-up and running
        preexec = default_signals if name == 'launcher' else deferred_signals
        proc = subprocess.Popen(_argv(name, tmp, i, bag), stdout=log, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True, preexec_fn=preexec)
        if name == 'launcher' and i % 10 == 9:
            # mid-episode: once the executive has the whole graph, then a little later
            deadline = time.monotonic() + 90.0
            while time.monotonic() < deadline and proc.poll() is None and b'graph up' not in _graph_log(tmp, i):
                time.sleep(0.1)
            moment = rng.uniform(0.0, 3.0)
        else:
            moment = rng.uniform(0.05, LATEST_S[name])
        time.sleep(moment)
        proc.send_signal(sig)
        try:
            code = proc.wait(timeout=LAUNCHER_EXIT_S if name == 'launcher' else EXIT_S)
        except subprocess.TimeoutExpired:
            code = 'hung'
    text = log_path.read_text(errors='replace')
    if code == 'hung':
        text += _stop_hung(proc, text if name == 'launcher' else '')
    return code, sig.name, moment, text


def _stop_hung(proc: subprocess.Popen, launcher_log: str) -> str:
    """Ends a hung trial and everything it started, and says what each process was doing.

    A launcher's children run in process groups of their own (``run_graph.sh`` spawns them with job control): they
    are stopped too, so a hung trial cannot leave a graph behind to load the machine and flood its bag."""
    groups = [proc.pid] + [int(pid) for pid in re.findall(r'started \S+ \(pid (\d+)\)', launcher_log)]
    table = subprocess.run(['ps', '-e', '-o', 'pid,pgid,stat,etime,wchan:24,args'], capture_output=True,
                           text=True).stdout.splitlines()
    snapshot = '\n'.join(table[:1] + [ln for ln in table[1:] if int(ln.split()[1]) in groups])
    for sig in (signal.SIGABRT, signal.SIGKILL):  # SIGABRT first: faulthandler writes every thread's stack
        for pgid in groups:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pgid, sig)
        try:
            proc.wait(timeout=5)
            if sig == signal.SIGABRT:
                time.sleep(1.0)  # the children's stacks reach their logs
        except subprocess.TimeoutExpired:
            pass
    proc.wait(timeout=10)
    return f'\n--- processes when it hung:\n{snapshot}'


def _graph_log(tmp: Path, i: int) -> bytes:
    try:
        return (tmp / f'graph_{i}' / 'logs' / 'arm_executive.log').read_bytes()
    except OSError:
        return b''


@pytest.mark.parametrize('name', list(LATEST_S))
def test_reliability_stopped_at_random_moments_exits_0(name, tmp_path, episode_bag, ros_node):
    rng = random.Random(f'{name}-stress')
    stop = threading.Event()
    if name == 'avplug-cloud-listener':  # a cloud for it to decode and write while it runs
        from sensor_msgs.msg import PointCloud2

        from avplug_msgs_py.point_cloud2 import xyz_to_cloud
        from avplug_msgs_py.qos import SENSOR_DATA_QOS

        cloud = xyz_to_cloud(np.ones(STRESS_CLOUD_SHAPE), 'wrist_camera_optical_frame', 0)
        cloud_pub = ros_node.node.create_publisher(PointCloud2, STRESS_CLOUD_TOPIC, SENSOR_DATA_QOS)
        ros_node.node.create_timer(0.05, lambda: cloud_pub.publish(cloud))
    if name == 'avplug-bag record':  # something to record while it runs
        from std_msgs.msg import String

        from avplug_msgs_py import names
        from avplug_msgs_py.qos import LATCHED_QOS

        pub = ros_node.node.create_publisher(String, names.EXECUTIVE_STATUS_TOPIC, LATCHED_QOS)
        ros_node.node.create_timer(0.05, lambda: pub.publish(String(data='{"state": "stress"}')))
    with ThreadPoolExecutor(2 if name == 'launcher' else PARALLEL) as pool:  # a graph is six processes
        futures = [pool.submit(_trial, name, tmp_path, i, episode_bag, random.Random(rng.random()))
                   for i in range(TRIALS)]
        while not all(f.done() for f in futures):
            ros_node.spin_for(0.1)
        stop.set()
    bad = []
    for i, f in enumerate(futures):
        code, sig, moment, log = f.result()
        if code != 0:
            bad.append(f'trial {i}: {sig} after {moment:.2f} s -> exit {code}\n{log[-6000:]}')
            continue
        try:
            _check_artifacts(name, tmp_path, i, log)
        except Exception as exc:  # noqa: BLE001 — report every bad trial, not just the first
            bad.append(f'trial {i}: {sig} after {moment:.2f} s -> {type(exc).__name__}: {exc}\n{log[-2500:]}')
    assert not bad, f'{len(bad)} of {TRIALS} trials of {name} failed:\n' + '\n\n'.join(bad[:3])
