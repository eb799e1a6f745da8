"""ros_ws/run_graph.sh --mode ros2 without a ROS install: a stand-in `ros2` on PATH.

The stand-in implements the two verbs the launcher uses, as Jazzy's ros2cli does them: `ros2 pkg prefix <pkg>` (a
prefix per package, colcon's isolated install layout; exit 1 and 'Package not found' for others) and `ros2 run <pkg>
<exe> args...` (<prefix>/lib/<pkg>/<exe> started as a CHILD; a SIGINT is caught and not forwarded, the wrapper waits
for the child, as ros2run's run_executable does). Each prefix holds what setup.py installs there: share/ with the
parameters file and the Fast DDS profile copied from the source tree, lib/<pkg>/ with the package's console scripts
(links to .venv/bin). A `python3` on PATH is the venv's (ros2 mode runs the launcher's helpers with `python3`).
"""
from __future__ import annotations

import ast
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from graph_helpers import LAUNCHER, ROOT, pid_alive, wait_until
from ros_helpers import default_signals

VENV_BIN = Path(sys.prefix) / 'bin'
PACKAGES = ('avplug_msgs_py', 'avplug_nodes', 'sim_bridge')
GRAPH = {('sim_bridge', 'sim_bridge'), ('avplug_nodes', 'octree_mapper'), ('avplug_nodes', 'target_detector'),
         ('avplug_nodes', 'suction_grasp_planner'), ('avplug_nodes', 'view_planner'), ('avplug_nodes', 'arm_executive')}

FAKE_ROS2 = '''\
#!{python}
"""Stand-in for ros2cli: `ros2 pkg prefix PKG` and `ros2 run PKG EXE ARGS...` (Jazzy ros2run semantics)."""
import os, signal, subprocess, sys

PREFIXES = {prefixes!r}
LOG = {log!r}


def main(argv):
    if len(argv) == 3 and argv[:2] == ['pkg', 'prefix']:
        if argv[2] not in PREFIXES:
            print('Package not found', file=sys.stderr)
            return 1
        print(PREFIXES[argv[2]])
        return 0
    if len(argv) >= 3 and argv[0] == 'run':
        pkg, exe, args = argv[1], argv[2], argv[3:]
        if pkg not in PREFIXES:
            print('Package not found', file=sys.stderr)
            return 1
        path = os.path.join(PREFIXES[pkg], 'lib', pkg, exe)
        if not os.access(path, os.X_OK):
            print('No executable found', file=sys.stderr)
            return 1
        # ros2run catches KeyboardInterrupt and keeps waiting: SIGINT is not forwarded. A handler (not SIG_IGN),
        # so the child starts with SIGINT's default action, as under the real ros2run.
        signal.signal(signal.SIGINT, lambda *_: None)
        proc = subprocess.Popen([path, *args])
        with open(LOG, 'a') as f:
            f.write(' '.join(['run', str(os.getpid()), str(proc.pid), pkg, exe, *args]) + '\\n')
        return proc.wait()
    print('fake ros2: unsupported: ' + ' '.join(argv), file=sys.stderr)
    return 2


sys.exit(main(sys.argv[1:]))
'''


def _console_scripts(package: str) -> list[str]:
    tree = ast.parse((ROOT / package / 'setup.py').read_text())
    return [n.value.split('=')[0].strip() for n in ast.walk(tree) if isinstance(n, ast.Constant)
            and isinstance(n.value, str) and re.fullmatch(r'[\w.-]+ = [\w.]+:\w+', n.value)]


def make_fake_ros2(root: Path, packages=PACKAGES, omit: tuple[str, ...] = ()) -> tuple[dict, Path, Path]:
    """Lay out a colcon-like install under root/install (packages only) and a bin/ with `ros2` and `python3`.
    Returns (environment for the launcher, install folder, the stand-in's log of `ros2 run` calls)."""
    install, bin_dir, log = root / 'install', root / 'bin', root / 'ros2_run.log'
    prefixes = {}
    for pkg in packages:
        prefix = install / pkg
        (prefix / 'share' / pkg).mkdir(parents=True)
        shutil.copy(ROOT / pkg / 'package.xml', prefix / 'share' / pkg / 'package.xml')
        lib = prefix / 'lib' / pkg
        lib.mkdir(parents=True)
        for exe in _console_scripts(pkg):
            if exe not in omit and (VENV_BIN / exe).exists():
                os.symlink(VENV_BIN / exe, lib / exe)
        prefixes[pkg] = str(prefix)
    if 'avplug_nodes' in packages:
        (install / 'avplug_nodes/share/avplug_nodes/config').mkdir()
        shutil.copy(ROOT / 'avplug_nodes/avplug_nodes/config/avplug.yaml',
                    install / 'avplug_nodes/share/avplug_nodes/config/avplug.yaml')
    if 'avplug_msgs_py' in packages:
        (install / 'avplug_msgs_py/share/avplug_msgs_py/config').mkdir()
        shutil.copy(ROOT / 'avplug_msgs_py/avplug_msgs_py/config/fastdds_large_data.xml',
                    install / 'avplug_msgs_py/share/avplug_msgs_py/config/fastdds_large_data.xml')
    bin_dir.mkdir()
    (bin_dir / 'ros2').write_text(FAKE_ROS2.format(python=VENV_BIN / 'python', prefixes=prefixes, log=str(log)))
    # a shim, not a link: the venv's python finds its pyvenv.cfg next to the path it is started as
    (bin_dir / 'python3').write_text(f'#!/bin/sh\nexec {VENV_BIN / "python3"} "$@"\n')
    for f in ('ros2', 'python3'):
        (bin_dir / f).chmod(0o755)
    env = dict(os.environ, PATH=f'{bin_dir}{os.pathsep}{os.environ["PATH"]}')
    env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)  # the launcher must find the installed profile itself
    return env, install, log


def _cmdline(pid: int) -> str:
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes().decode(errors='replace').replace('\0', ' ')
    except OSError:
        return ''


def still_running(pid: int, exe: str) -> bool:
    """pid is alive and still the process that ran exe (a finished pid may be reused on a busy machine)."""
    return pid_alive(pid) and exe in _cmdline(pid)


def ros2_runs(log: Path) -> list[dict]:
    runs = []
    for line in log.read_text().splitlines() if log.exists() else []:
        _, wrapper, child, pkg, exe, *args = line.split(' ')
        runs.append({'wrapper': int(wrapper), 'child': int(child), 'pkg': pkg, 'exe': exe, 'args': args})
    return runs


def test_fake_ros2_run_does_not_forward_sigint(tmp_path):
    """The stand-in behaves as ros2run: SIGINT to the wrapper alone leaves the node running; the process group's
    SIGINT (what the launcher sends) stops both."""
    env, install, log = make_fake_ros2(tmp_path)
    sleeper = install / 'avplug_nodes/lib/avplug_nodes/sleeper'
    sleeper.write_text('#!/bin/sh\nexec sleep 60\n')
    sleeper.chmod(0o755)
    proc = subprocess.Popen(['ros2', 'run', 'avplug_nodes', 'sleeper'], env=env, start_new_session=True,
                            preexec_fn=default_signals)
    try:
        assert wait_until(lambda: ros2_runs(log), 20), 'the stand-in never started its child'
        (run,) = ros2_runs(log)
        assert run['wrapper'] == proc.pid
        time.sleep(0.3)  # the wrapper's handler is in before it starts the child (the log line comes after)
        os.kill(proc.pid, signal.SIGINT)
        time.sleep(0.5)
        assert proc.poll() is None and pid_alive(run['child']), 'SIGINT to the wrapper stopped something'
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=10) != 0  # the child died of SIGINT (sleep has no handler)
        assert wait_until(lambda: not pid_alive(run['child']), 5)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.mark.parametrize('missing', ['avplug_nodes', 'sim_bridge'])
def test_half_sourced_workspace_is_refused(tmp_path, missing):
    """`ros2` on PATH but `ros2 pkg prefix <avplug package>` fails: exit 2, one line, nothing started or created."""
    env, _install, log = make_fake_ros2(tmp_path, packages=tuple(p for p in PACKAGES if p != missing))
    proc = subprocess.run(['bash', str(LAUNCHER), '--mode', 'ros2', '--out', str(tmp_path / 'out')], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert '--mode ros2: ROS 2 is sourced but the avplug packages are not' in lines[0], proc.stderr
    assert 'source ros_ws/install/setup.bash' in lines[0], proc.stderr
    assert proc.stdout == ''
    assert not (tmp_path / 'out').exists() and not log.exists()


def test_ros2_mode_live_without_the_live_executable_is_refused(tmp_path):
    env, install, log = make_fake_ros2(tmp_path, omit=('avplug_live',))
    proc = subprocess.run(['bash', str(LAUNCHER), '--mode', 'ros2', '--live', '--out', str(tmp_path / 'out')],
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and '--live' in lines[0] and 'avplug_live' in lines[0], proc.stderr
    assert str(install / 'avplug_nodes/lib/avplug_nodes/avplug_live') in lines[0]
    assert not (tmp_path / 'out').exists() and not log.exists()


@pytest.mark.parametrize('port', ['0', '65536', 'http'])
def test_live_port_must_be_a_port(tmp_path, port):
    proc = subprocess.run(['bash', str(LAUNCHER), '--live', '--live-port', port, '--out', str(tmp_path / 'out')],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and '--live-port must be a port number' in lines[0], proc.stderr
    assert not (tmp_path / 'out').exists()


@pytest.mark.integration
def test_ros2_mode_runs_an_episode_through_ros2_run(tmp_path):
    """One whole episode with every node behind a non-forwarding `ros2 run`: the result JSON, the bag and the report,
    the installed params file and Fast DDS profile used, and a clean stop through the process groups (no node needed
    SIGKILL, none left behind)."""
    env, install, log = make_fake_ros2(tmp_path)
    out = tmp_path / 'out'
    try:
        proc = subprocess.run(['bash', str(LAUNCHER), '--mode', 'ros2', '--scene', 'tabletop', '--tier', '1',
                               '--seed', '0', '--out', str(out), '--timeout', '240',
                               # a node that never got the SIGINT never stops: a long grace only spares a loaded
                               # machine's slow but clean stop from being counted as one
                               '--grace', '15'], env=env, capture_output=True, text=True, timeout=330,
                              preexec_fn=default_signals)
        _check_episode(proc, out, install, log)
    finally:  # a node the launcher failed to stop must not outlive the test
        for r in ros2_runs(log):
            for pid in (r['child'], r['wrapper']):
                if still_running(pid, r['exe']):
                    os.kill(pid, signal.SIGKILL)


def _check_episode(proc, out: Path, install: Path, log: Path) -> None:
    logs = '\n'.join(f'===== {p.name}\n{p.read_text(errors="replace")[-4000:]}'
                     for p in sorted((out / 'logs').glob('*.log'))) + '\n===== stderr\n' + proc.stderr[-4000:]
    assert proc.returncode == 0, logs
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    line = json.loads(lines[-1])
    assert line['success'] is True, (line, logs)
    assert (line['scene'], line['tier'], line['seed'], line['policy']) == ('tabletop', 1, 0, 'avplug')
    assert line['bag'] and Path(line['bag']).is_dir(), line
    assert line['report'] and Path(line['report']).is_file(), line
    assert 'ignored SIGINT' not in proc.stderr, logs  # the process-group SIGINT reached every node
    assert 'mode=ros2' in proc.stderr
    profile = install / 'avplug_msgs_py/share/avplug_msgs_py/config/fastdds_large_data.xml'
    assert f'FASTRTPS_DEFAULT_PROFILES_FILE={profile} ' in proc.stderr, proc.stderr
    # every node, the recorder and the report went through `ros2 run`, each node with the installed params file
    runs = ros2_runs(log)
    started = {(r['pkg'], r['exe']) for r in runs}
    assert GRAPH <= started and {('avplug_nodes', 'avplug-bag'), ('avplug_nodes', 'avplug-report')} <= started, runs
    params = str(install / 'avplug_nodes/share/avplug_nodes/config/avplug.yaml')
    for r in runs:
        if (r['pkg'], r['exe']) in GRAPH:
            assert r['args'][:3] == ['--ros-args', '--params-file', params], r
    # nothing outlives the launcher: neither a wrapper nor the node it did not forward the SIGINT to
    leftovers = [(r, _cmdline(pid)) for r in runs for pid in (r['wrapper'], r['child']) if still_running(pid, r['exe'])]
    assert not leftovers, leftovers
