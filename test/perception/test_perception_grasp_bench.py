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


def test_grasp_bench_realistic_sensing_times_the_robot_side_configuration():
    """``--sensing realistic`` times a frame of the structured-light sensor model through the HSV detector's mask
    with the planner configured for that sensor, as the rollouts plan: a grasp is found on the cloud alone and with
    the map, and the frame is named so a reader knows which case a figure is."""
    proc = subprocess.run([sys.executable, '-m', 'sim_bridge.bench.cli', 'grasp', '--repeats', '1', '--sensing',
                           'realistic'], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out['frame'] == 'SimWorld tabletop tier 1 seed 0 sensing realistic' and out['sensing'] == 'realistic', out
    assert out['status'] == out['status_map'] == 'ok', out
    assert out['plan_ms_median'] > 0 and out['plan_ms_median_map'] > 0, out


def test_grasp_bench_refuses_realistic_sensing_on_the_synthetic_frame():
    """The synthetic open3d frame has no sensor model: asking for one is a one-line error and exit 2."""
    proc = subprocess.run([sys.executable, '-m', 'sim_bridge.bench.cli', 'grasp', '--synthetic', '--sensing',
                           'realistic'], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and 'needs the SimWorld frame' in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
