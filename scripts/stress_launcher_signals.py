#!/usr/bin/env python3
"""Interrupts the launcher's own start-up with SIGINT, many times, over a graph of stand-in nodes (the figures in
test/reliability/test_reliability_launcher_signals.py's docstring and README's reliability section).

``ros_ws/run_graph.sh`` runs in a scratch checkout whose ``.venv/bin`` holds stand-in nodes, bash scripts that start
in milliseconds, handle SIGINT / SIGTERM at once and idle (the executive: a 2 s episode, then its result), and the
real interpreter (for the launcher's own helpers: the domain reservation, the result line). The signals thus land in
the launcher's moments (argument checks, domain reservation, spawning, waiting for the recorder), not in the nodes'
Python start-up, which the suite's real-graph stress test covers. A trial passes when the launcher exits 0 and its
last line says ``interrupted by SIGINT``; a missed signal shows as an episode run to its end. ``--cpu-hogs N`` keeps
N busy-looping processes running meanwhile: the race needs the launcher descheduled at the wrong instant, which a
loaded machine (CI: two test workers, each starting graphs) makes likelier. Prints one JSON line.

    .venv/bin/python scripts/stress_launcher_signals.py --trials 300 --cpu-hogs 4
    git show 0e3065d:ros_ws/run_graph.sh > /tmp/old_run_graph.sh     # before command substitutions were removed
    .venv/bin/python scripts/stress_launcher_signals.py --trials 300 --cpu-hogs 4 --launcher /tmp/old_run_graph.sh
"""
from __future__ import annotations

import argparse
import ctypes
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from avplug_nodes.tools.cli import one_line_error

ROOT = Path(__file__).resolve().parents[1]
EXIT_S = 30.0  # an interrupted stand-in graph stops in < 1 s; a missed signal runs its 2 s episode to the end
STAND_IN = r'''#!/usr/bin/env bash
# a node of the graph: handles SIGINT / SIGTERM at once (the launcher sees it armed), idles until stopped
trap 'exit 0' INT TERM
name="${0##*/}"
if [ "$name" = avplug-bag ]; then  # the recorder hears the camera at once
  for t in /wrist_camera/color/image_raw /wrist_camera/depth/image_raw /wrist_camera/depth/camera_info \
           /wrist_camera/pose; do echo "matched $t"; done
fi
if [ "$name" = arm_executive ]; then  # an episode of 2 s, then its result
  for a in "$@"; do case "$a" in result_path:=*) result="${a#result_path:=}" ;; esac; done
  sleep 2 & wait $!
  echo '{"success": true, "steps": 1}' >"$result"
  exit 0
fi
while :; do sleep 1 & wait $!; done
'''
NODES = ('sim_bridge', 'octree_mapper', 'target_detector', 'suction_grasp_planner', 'view_planner', 'arm_executive',
         'avplug-bag')
CONFIG_FILES = ('avplug_nodes/avplug_nodes/config/avplug.yaml',
                'avplug_msgs_py/avplug_msgs_py/config/fastdds_large_data.xml')


def make_stand_in_checkout(root: Path, launcher: Path) -> Path:
    """Lays out a checkout under ``root`` with ``launcher`` as its run_graph.sh; returns that script's path."""
    script = root / 'ros_ws' / 'run_graph.sh'
    for src, rel in [(launcher, 'ros_ws/run_graph.sh')] + [(ROOT / rel, rel) for rel in CONFIG_FILES]:
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(src, root / rel)
    bin_dir = root / '.venv' / 'bin'
    bin_dir.mkdir(parents=True)
    python = bin_dir / 'python'
    python.write_text(f'#!/bin/sh\nexec {sys.executable} "$@"\n')  # a symlink would lose the venv
    (bin_dir / 'stand_in').write_text(STAND_IN)
    for path in (python, bin_dir / 'stand_in'):
        path.chmod(0o755)
    for name in NODES:
        (bin_dir / name).symlink_to('stand_in')
    return script


def _default_signals() -> None:  # the launcher must not inherit an ignored SIGINT (a shell cannot trap it then)
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def interrupt_once(script: Path, out_dir: Path, moment_s: float) -> dict:
    """Starts the launcher, sends SIGINT after ``moment_s``, and says how it ended."""
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}  # each reserves a domain of its own
    proc = subprocess.Popen(['bash', str(script), '--out', str(out_dir), '--no-report', '--grace', '10'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, start_new_session=True,
                            preexec_fn=_default_signals)
    time.sleep(moment_s)
    proc.send_signal(signal.SIGINT)  # only SIGINT: bash's SIGTERM trap has no such gap
    try:
        out, err = proc.communicate(timeout=EXIT_S)
        code: int | str = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        code = 'hung'
    last = out.decode(errors='replace').strip().splitlines()[-1:] or ['']
    try:
        failure = json.loads(last[0]).get('failure', '')
    except ValueError:
        failure = ''
    return {'moment_s': round(moment_s, 3), 'exit': code, 'failure': failure,
            'ok': code == 0 and failure == 'interrupted by SIGINT', 'stderr_tail': err.decode(errors='replace')[-1500:]}


def _die_with_parent() -> None:  # preexec_fn of a CPU hog: it must not outlive this script (prctl PR_SET_PDEATHSIG)
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)


def _stop_on_sigterm(*_) -> None:
    raise KeyboardInterrupt


def run(trials: int, parallel: int, latest_s: float, launcher: Path, seed: str, cpu_hogs: int = 0) -> dict:
    rng = random.Random(seed)
    moments = [rng.uniform(0.01, latest_s) for _ in range(trials)]
    hogs = [subprocess.Popen([sys.executable, '-c', 'while True: pass'], preexec_fn=_die_with_parent)
            for _ in range(cpu_hogs)]
    try:
        with tempfile.TemporaryDirectory(prefix='avplug_launcher_stress_') as tmp:
            script = make_stand_in_checkout(Path(tmp) / 'checkout', launcher)
            with ThreadPoolExecutor(parallel) as pool:
                results = list(pool.map(lambda im: interrupt_once(script, Path(tmp) / f'graph_{im[0]}', im[1]),
                                        enumerate(moments)))
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    missed = [r for r in results if not r['ok']]
    return {'launcher': str(launcher), 'trials': trials, 'parallel': parallel, 'latest_s': latest_s,
            'cpu_hogs': cpu_hogs, 'missed': len(missed), 'missed_moments_s': [r['moment_s'] for r in missed],
            'first_missed': missed[:1]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.error = one_line_error('stress_launcher_signals.py')  # a bad argument: one line, exit 2
    parser.add_argument('--trials', type=int, default=200)
    parser.add_argument('--parallel', type=int, default=4, help='trials at a time (default 4)')
    parser.add_argument('--latest-s', type=float, default=0.4,
                        help='moments are uniform in [0.01, this] s after the start (default 0.4: start-up)')
    parser.add_argument('--launcher', type=Path, default=ROOT / 'ros_ws' / 'run_graph.sh')
    parser.add_argument('--seed', default='launcher-sigint')
    parser.add_argument('--cpu-hogs', type=int, default=0, help='busy-looping processes meanwhile (default 0)')
    args = parser.parse_args(argv)
    if args.trials < 1 or args.parallel < 1 or args.latest_s <= 0.01 or args.cpu_hogs < 0:
        parser.error('--trials and --parallel must be >= 1, --latest-s > 0.01 and --cpu-hogs >= 0')
    if not args.launcher.is_file():
        parser.error(f'--launcher {args.launcher}: no such file')
    signal.signal(signal.SIGTERM, _stop_on_sigterm)  # as Ctrl-C: the hogs are stopped, exit 0
    try:
        report = run(args.trials, args.parallel, args.latest_s, args.launcher.resolve(), args.seed, args.cpu_hogs)
    except KeyboardInterrupt:
        return 0
    print(json.dumps(report))
    return 0 if report['missed'] == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
