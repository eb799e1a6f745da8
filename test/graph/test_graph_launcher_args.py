"""ros_ws/run_graph.sh: bad arguments exit non-zero with a one-line reason, before anything starts."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / 'ros_ws' / 'run_graph.sh'


@pytest.mark.parametrize('args, needle', [
    (['--scene', 'kitchen'], '--scene must be tabletop or counter'),
    (['--tier', '4'], '--tier must be 1, 2 or 3'),
    (['--seed', '-3'], '--seed must be a non-negative integer'),
    (['--policy', 'teleport'], '--policy must be avplug, gridsearch, random or nbv'),
    (['--timeout', '0'], '--timeout must be a positive integer'),
    (['--sensing', 'lidar'], '--sensing must be ideal or realistic'),
    (['--arm', 'ur5'], '--arm must be floating or fetch'),
    (['--params', '/nonexistent/avplug.yaml'], 'params file not found'),
    (['--frobnicate'], "unknown argument '--frobnicate'"),
])
def test_graph_launcher_rejects_bad_arguments(args, needle, tmp_path):
    proc = subprocess.run(['bash', str(LAUNCHER), '--out', str(tmp_path / 'out'), *args], capture_output=True,
                          text=True, timeout=30)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert proc.stdout == ''
    assert not (tmp_path / 'out').exists()  # rejected before anything was created or started


def test_graph_launcher_help_lists_the_options():
    proc = subprocess.run(['bash', str(LAUNCHER), '--help'], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0
    for opt in ('--scene', '--tier', '--seed', '--policy', '--out', '--timeout', '--sensing', '--arm'):
        assert opt in proc.stdout
