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
* The numba cache is ``<repo>/.numba_cache`` (``NUMBA_CACHE_DIR``), shared with ``run_graph.sh``.
* Before and after the session, zombie Fast DDS shared-memory files (of processes killed by a signal) are removed
  from /dev/shm (``avplug_msgs_py.shm_clean``).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

TEST_DIR = Path(__file__).resolve().parent
sys.path.insert(0, str(TEST_DIR))
# one numba cache for the tests, their node processes and run_graph.sh's graphs (which default to the same folder),
# warmed by scripts/bootstrap.sh (sim_bridge.warm_jit); set before anything imports numba
os.environ.setdefault('NUMBA_CACHE_DIR', str(TEST_DIR.parent / '.numba_cache'))

from bag_audit import audit_mcap  # noqa: E402
from ros_helpers import NodeProcessLauncher, RosTestContext  # noqa: E402

_domain_cm = None
_shm_cleaned = None


def _clean_shm(config):
    """In the controlling process (not an xdist worker): remove the Fast DDS shared-memory files that killed node
    processes left in /dev/shm (``avplug_msgs_py.shm_clean``), before the session (an earlier run's) and after it
    (the fault tests kill nodes on purpose; left alone, each run held 2-3 GB of RAM)."""
    if hasattr(config, 'workerinput'):
        return None
    from avplug_msgs_py.shm_clean import clean_zombies

    return clean_zombies()


def pytest_configure(config):
    global _domain_cm, _shm_cleaned
    _shm_cleaned = _clean_shm(config)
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
    _clean_shm(config)


def pytest_report_header(config):
    header = (f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} "
              f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')}")
    if _shm_cleaned is not None and (_shm_cleaned.segments_removed or _shm_cleaned.ports_removed):
        header += (f'; removed {_shm_cleaned.segments_removed} zombie Fast DDS segments from /dev/shm '
                   f'({_shm_cleaned.bytes_freed / 1e6:.0f} MB)')
    return header


# Scheduling over xdist workers (``make test``: ``--dist loadgroup --no-loadscope-reorder``). Each test file is one
# unit that runs on one worker (its module fixtures are built once), except the files in ``SPREAD_FILES``, whose tests
# are units of their own (independent trials, no costly module fixture); units go out in this order: the longest
# first (LPT), so the two workers finish together instead of one idling while the other runs the stress test.
# Seconds: a two-worker fresh-clone run, 2026-12-17; a file not listed is short and keeps its collection order.
LONG_FILES_S = {
    'test/reliability/test_reliability_shutdown_stress.py': 225, 'test/bench/test_bench_rollouts.py': 111,
    'test/reliability/test_reliability_faults.py': 102, 'test/graph/test_graph_episode.py': 101,
    'test/sim/test_sim_target_plumbing.py': 56, 'test/graph/test_graph_ros2_mode.py': 48,
    'test/bench/test_bench_sensing_arm.py': 40, 'test/bags/test_bag_sim_time.py': 30,
    'test/graph/test_graph_executive_fake.py': 27, 'test/live/test_live_foxglove.py': 27,
    'test/bench/test_bench_planner_param.py': 23, 'test/sim/test_sim_node.py': 23,
}
SPREAD_FILES = {'test/reliability/test_reliability_shutdown_stress.py'}  # one executable's 20 trials per unit


def _test_file(item) -> str:
    return item.nodeid.split('::', 1)[0]


@pytest.hookimpl(tryfirst=True)  # before xdist's own hook, which turns the xdist_group marks into units
def pytest_collection_modifyitems(config, items):
    per_file: dict[str, int] = {}
    for item in items:
        per_file[_test_file(item)] = per_file.get(_test_file(item), 0) + 1

    def cost(item) -> float:
        f = _test_file(item)
        return LONG_FILES_S.get(f, 0.0) / (per_file[f] if f in SPREAD_FILES else 1)

    items.sort(key=lambda i: -cost(i))  # stable: within a file, and among the short files, collection order
    for item in items:
        f = _test_file(item)
        item.add_marker(pytest.mark.xdist_group(item.nodeid if f in SPREAD_FILES else f))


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
