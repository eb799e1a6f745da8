"""Test harness shared by every test under test/.

* The whole session runs in its own ROS domain (a free ``ROS_DOMAIN_ID`` reserved through ``domain_coordinator``) with
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, set in the environment before any test runs, so in-process rclpy nodes
  and node processes started by tests see each other and nothing else on the machine.
* ``node_processes``: start console scripts from .venv/bin as processes (``launcher.start('octree_mapper', ...)``);
  they are stopped by PID at teardown and their logs are attached to a failing test's report.
* ``ros_node``: a fresh rclpy context with one helper node; see ``ros_helpers`` for spinning with timeouts.
* After every test, each new ``.mcap`` file under the session's temporary directory (bags written by the test, its
  node processes or its fixtures) must pass the official reader strictly (``bag_audit.audit_mcap``: CRCs, type
  hashes, every message decoded by ``mcap_ros2``); a bag that does not fails the test that wrote it.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

TEST_DIR = Path(__file__).resolve().parent
sys.path.insert(0, str(TEST_DIR))

from bag_audit import audit_mcap  # noqa: E402
from ros_helpers import NodeProcessLauncher, RosTestContext  # noqa: E402

_domain_cm = None


def pytest_configure(config):
    global _domain_cm
    # AVPLUG_TEST_DOMAIN_ID pins a domain by hand (debugging); otherwise reserve a free one for this session
    if os.environ.get('AVPLUG_TEST_DOMAIN_ID'):
        os.environ['ROS_DOMAIN_ID'] = os.environ['AVPLUG_TEST_DOMAIN_ID']
    else:
        from domain_coordinator import domain_id

        _domain_cm = domain_id()
        os.environ['ROS_DOMAIN_ID'] = str(_domain_cm.__enter__())
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    # 640x480 camera messages through shared memory, not lossy UDP fragments (see the profile's comment)
    from avplug_msgs_py import FASTDDS_PROFILES_FILE

    os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', FASTDDS_PROFILES_FILE)
    os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    os.environ.setdefault('PYTHONUNBUFFERED', '1')


def pytest_unconfigure(config):
    if _domain_cm is not None:
        _domain_cm.__exit__(None, None, None)


def pytest_report_header(config):
    return (f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')}")


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    launcher = getattr(item, '_avplug_launcher', None)
    if launcher is not None and report.failed:
        for name, text in launcher.logs().items():
            report.sections.append((f'node log: {name}', text[-20000:]))


@pytest.fixture
def node_processes(request, tmp_path):
    launcher = NodeProcessLauncher(log_dir=tmp_path / 'node_logs')
    request.node._avplug_launcher = launcher
    yield launcher
    launcher.stop_all()


@pytest.fixture
def ros_node(request):
    ctx = RosTestContext(node_name=f'test_{request.node.name}'[:60].replace('[', '_').replace(']', '_')
                         .replace('-', '_').replace('.', '_'))
    yield ctx
    ctx.close()


_AUDITED_BAGS: dict[Path, tuple[int, int]] = {}  # path -> (size, mtime_ns) when audited


@pytest.fixture(autouse=True)
def _every_bag_passes_the_official_reader(tmp_path_factory):
    yield
    base = tmp_path_factory.getbasetemp()
    for path in sorted(base.rglob('*.mcap')):
        try:
            st = path.stat()
        except FileNotFoundError:
            continue
        key = (st.st_size, st.st_mtime_ns)
        if _AUDITED_BAGS.get(path) == key:
            continue
        _AUDITED_BAGS[path] = key  # a bad bag fails the test that wrote it, not every later one
        try:
            audit_mcap(path)
        except AssertionError as exc:
            # the recorder's log beside the bag (run_graph.sh: OUT/bag + OUT/logs) says how it ended
            log = path.parent.parent / 'logs' / 'bag_record.log'
            tail = log.read_text(errors='replace')[-3000:] if log.exists() else '(no recorder log beside it)'
            raise AssertionError(f'{exc}\n--- {log}:\n{tail}') from None
