"""Helpers of the whole-graph tests: run the launcher, start the graph node by node, read results and logs."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / 'ros_ws' / 'run_graph.sh'
PARAMS = ROOT / 'avplug_nodes' / 'avplug_nodes' / 'config' / 'avplug.yaml'
NODES = ('sim_bridge', 'octree_mapper', 'target_detector', 'suction_grasp_planner', 'view_planner')
CONTRACT_KEYS = {'success', 'steps', 'distance_m', 'plan_ms_median', 'scene', 'tier', 'seed', 'policy', 'bag',
                 'report'}
EPISODE_TIMEOUT_S = 150  # ~5x a demo episode on a loaded machine (graph start-up included)


@dataclass
class LauncherRun:
    returncode: int
    stdout: str
    stderr: str
    out_dir: Path

    @property
    def last_json(self) -> dict:
        lines = [ln for ln in self.stdout.splitlines() if ln.strip()]
        assert lines, f'launcher printed nothing on stdout; stderr:\n{self.stderr[-4000:]}'
        return json.loads(lines[-1])

    @property
    def result(self) -> dict:
        return json.loads((self.out_dir / 'result.json').read_text())

    def logs(self) -> str:
        parts = []
        for p in sorted((self.out_dir / 'logs').glob('*.log')):
            parts.append(f'===== {p.name}\n{p.read_text(errors="replace")[-6000:]}')
        return '\n'.join(parts) + f'\n===== launcher stderr\n{self.stderr[-4000:]}'


def run_launcher(out_dir: Path, scene: str, tier: int, seed: int, policy: str, *extra: str,
                 timeout_s: int = EPISODE_TIMEOUT_S) -> LauncherRun:
    """Run ros_ws/run_graph.sh to completion (in the test session's ROS domain) and collect its output."""
    argv = launcher_argv(out_dir, scene, tier, seed, policy, *extra, timeout_s=timeout_s)
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s + 60, env=dict(os.environ))
    return LauncherRun(proc.returncode, proc.stdout, proc.stderr, Path(out_dir))


def launcher_argv(out_dir: Path, scene: str, tier: int, seed: int, policy: str, *extra: str,
                  timeout_s: int = EPISODE_TIMEOUT_S) -> list[str]:
    """The ros_ws/run_graph.sh command line of one episode."""
    return ['bash', str(LAUNCHER), '--scene', scene, '--tier', str(tier), '--seed', str(seed), '--policy', policy,
            '--out', str(out_dir), '--timeout', str(timeout_s), *extra]


def started_children(stderr_text: str) -> dict[str, int]:
    """The children the launcher reported as started: name -> pid (the latest start of each name)."""
    return {m.group(1): int(m.group(2)) for m in re.finditer(r'started (\S+) \(pid (\d+)\)', stderr_text)}


def pid_alive(pid: int) -> bool:
    """Whether a process exists and is not a zombie."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            state = f.read().rsplit(')', 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ('Z', 'X')


def wait_until(pred, timeout_s: float, step_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step_s)
    return bool(pred())


def node_ros_args(scene: str, tier: int, seed: int, policy: str, *more: str) -> list[str]:
    """The --ros-args the launcher gives every node (params file + the episode's scene/tier/seed/policy)."""
    return ['--params-file', str(PARAMS), '-p', f'scene:={scene}', '-p', f'tier:={tier}', '-p', f'seed:={seed}',
            '-p', f'policy:={policy}', *more]
