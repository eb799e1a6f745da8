"""`avplug-bench grasp` (sim_bridge/bench/grasp_bench.py): the timed frame is one the planner finds a grasp on."""
from __future__ import annotations

import json
import subprocess
import sys


def test_grasp_bench_times_a_frame_whose_candidates_reach_the_sweep_checks():
    """The SimWorld frame offers a grasp, so the map and lift checks run for the candidates that pass the angle test
    (a frame where every candidate fails at psi would time only that), and every case plans the same grasp."""
    proc = subprocess.run([sys.executable, '-m', 'sim_bridge.bench.cli', 'grasp', '--repeats', '1'],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out['frame'] == 'SimWorld tabletop tier 1 seed 0', out
    assert out['status'] == out['status_map'] == out['status_map_unseen_off'] == 'ok', out
    qualities = [line.split('quality ')[1].split(',')[0] for line in proc.stdout.splitlines() if 'quality ' in line]
    assert len(qualities) == 5 and len(set(qualities[:3])) == 1, proc.stdout  # the map of this frame changes nothing
    assert out['map_views'] == 4 and out['status_map_views'] in ('ok', 'no_grasp'), out
    assert out['plan_ms_median_map_views'] > 0 and out['plan_ms_median_map_views_see_through_off'] > 0, out
