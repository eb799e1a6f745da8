"""Faults and load over the whole graph (issue 15): nodes killed mid-episode, with and without ``--respawn``.

* With ``--respawn``, every node of the graph is killed (SIGKILL) once during one GridSearch episode (seed 7 takes
  16 views: long enough for all the kills, two views apart), the executive first. The launcher must notice each
  death at once and
  restart the node; the episode must either succeed or fail with a reason that names a node, within its timeout.
* Without ``--respawn``, a node killed mid-episode ends the episode at once, and the result names the node.
(An episode under a CPU hog on both cores: ``test_graph_episode.test_graph_counter_episode_succeeds``.)
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from graph.graph_helpers import CONTRACT_KEYS, NODES, launcher_argv, pid_alive, started_children, wait_until
from ros_helpers import default_signals

pytestmark = pytest.mark.integration

LONG_SEED = 7  # tabletop tier 1: GridSearch needs 16 views (in-process: HSV, planarity + map, same scene and start view)
KILL_SPACING_VIEWS = 2  # observations between two kills: the graph rides through each before the next
RUN_TIMEOUT_S = 300  # the launcher's own bound (--timeout); the test waits 60 s more
KILL_ORDER = ('arm_executive', 'octree_mapper', 'target_detector', 'suction_grasp_planner', 'view_planner',
              'sim_bridge')


def _observed(out: Path) -> int:
    """How many observations the executive (any instance) has logged."""
    try:
        return (out / 'logs' / 'arm_executive.log').read_text(errors='replace').count('[observed]')
    except OSError:
        return 0


def _start(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen, Path, Path]:
    out = tmp_path / 'graph'
    err = tmp_path / 'launcher.err'
    env = dict(os.environ)
    env.pop('ROS_DOMAIN_ID', None)  # the launcher reserves a domain of its own
    proc = subprocess.Popen(launcher_argv(out, 'tabletop', 1, LONG_SEED, 'gridsearch', '--no-report', *extra,
                                          timeout_s=RUN_TIMEOUT_S), stdout=open(tmp_path / 'launcher.out', 'w'),
                            stderr=open(err, 'w'), env=env, start_new_session=True, preexec_fn=default_signals)
    return proc, out, err


def _finish(proc: subprocess.Popen, tmp_path: Path) -> dict:
    try:
        proc.wait(timeout=RUN_TIMEOUT_S + 60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    lines = [ln for ln in (tmp_path / 'launcher.out').read_text().splitlines() if ln.strip()]
    assert lines, (tmp_path / 'launcher.err').read_text()[-3000:]
    return json.loads(lines[-1])


def _logs(out: Path, err: Path) -> str:
    parts = [f'===== launcher\n{err.read_text(errors="replace")[-4000:]}']
    for p in sorted((out / 'logs').glob('*.log')):
        parts.append(f'===== {p.name}\n{p.read_text(errors="replace")[-3000:]}')
    return '\n'.join(parts)


def test_reliability_respawned_nodes_are_ridden_through(tmp_path):
    proc, out, err = _start(tmp_path, '--respawn')
    t0 = time.monotonic()
    try:
        for k, name in enumerate(KILL_ORDER):
            # the executive after its first observation; every other node a few views later
            want = 1 if k == 0 else _observed(out) + KILL_SPACING_VIEWS
            assert wait_until(lambda: _observed(out) >= want or proc.poll() is not None, 120.0), _logs(out, err)
            assert proc.poll() is None, f'the episode ended before {name} was killed\n' + _logs(out, err)
            pid = started_children(err.read_text())[name]
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:  # the test's premise (a long episode) no longer holds: say so
                pytest.fail(f'{name} (pid {pid}) was gone before its kill: the episode ended too early for '
                            f'LONG_SEED\n' + _logs(out, err))
            assert wait_until(lambda: f'respawning {name}' in err.read_text(), 10.0), _logs(out, err)
    except BaseException:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        raise
    last = _finish(proc, tmp_path)
    elapsed = time.monotonic() - t0
    text = err.read_text()
    for name in KILL_ORDER:  # noticed at once and restarted, each
        assert re.search(rf'{name} \(pid \d+\) exited with code -?\d+', text) and f'respawning {name}' in text, name
    assert CONTRACT_KEYS <= set(last)
    if not last['grasp_found']:  # riding through may fail, but only with a reason that names a node, in time
        assert any(n in last.get('failure', '') for n in NODES + ('arm_executive',)), last
    assert elapsed < RUN_TIMEOUT_S, elapsed
    assert proc.returncode in (0, 1), _logs(out, err)
    assert wait_until(lambda: not any(pid_alive(p) for p in started_children(text).values()), 10.0)


def test_reliability_a_dead_node_without_respawn_ends_the_episode_naming_it(tmp_path):
    proc, out, err = _start(tmp_path)
    try:
        assert wait_until(lambda: _observed(out) >= 2 or proc.poll() is not None, 120.0), _logs(out, err)
        assert proc.poll() is None, _logs(out, err)
        os.killpg(started_children(err.read_text())['octree_mapper'], signal.SIGKILL)
        killed_at = time.monotonic()
        assert wait_until(lambda: proc.poll() is not None, 30.0), _logs(out, err)
        stopped_after_s = time.monotonic() - killed_at
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    last = _finish(proc, tmp_path)
    assert proc.returncode == 1, _logs(out, err)
    assert last['success'] is False and 'octree_mapper exited' in last['failure'], last
    assert stopped_after_s < 15.0, stopped_after_s  # noticed at once; the rest is stopping the graph
