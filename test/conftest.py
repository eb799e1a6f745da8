"""Test harness shared by every test under test/.

* The whole session runs in its own ROS domain (a free ``ROS_DOMAIN_ID`` reserved through ``domain_coordinator``) with
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, set in the environment before any test runs, so in-process rclpy nodes
  and node processes started by tests see each other and nothing else on the machine.
* ``node_processes``: start console scripts from .venv/bin as processes (``launcher.start('octree_mapper', ...)``);
  they are stopped by PID at teardown and their logs are attached to a failing test's report.
* ``ros_node``: a fresh rclpy context with one helper node; see ``ros_helpers`` for spinning with timeouts.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

TEST_DIR = Path(__file__).resolve().parent
sys.path.insert(0, str(TEST_DIR))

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
