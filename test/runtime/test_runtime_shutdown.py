"""avplug_nodes.shutdown, in child processes (the handler replaces the interpreter's; pytest keeps its own): a
signal outside ``deferred()`` stops at once, inside it only when the block ends, a failure caused by the stop is
not an error, and every way out is exit code 0."""
from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

MODULE = '''
import os, signal, sys, time
from avplug_nodes import shutdown

OUT = sys.argv[1]

def note(text):
    with open(OUT, 'a') as f:
        f.write(text + '\\n')

def main():
    mode = sys.argv[2]
    if mode == 'raise':  # a long warm-up: the stop ends it at once
        note('start')
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(200):
            time.sleep(0.01)
        note('not stopped')
        return 1
    if mode == 'deferred':  # a write in progress finishes, then the stop is delivered
        with shutdown.deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            note('write finished, stop requested: %s' % shutdown.requested())
        note('not stopped')
        return 1
    if mode == 'converted':  # a C extension turns the stop into another exception (pybind11's ImportError)
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.5)
        except BaseException:
            raise ImportError('initialization failed')
        return 1
    if mode == 'swallowed':  # library code swallows the stop (an optional import's except ImportError/BaseException)
        note('start')
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.5)
        except BaseException:
            note('swallowed')
        for _ in range(3000):  # a 30 s warm-up goes on as if nothing had happened
            time.sleep(0.01)
        note('not stopped')
        return 1
    if mode == 'second_signal':  # a second signal never interrupts the clean-up
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.5)
        finally:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            note('clean-up done')
    if mode == 'atomic':
        shutdown.write_text_atomic(OUT, 'complete')
        return 3
    if mode == 'error':
        raise RuntimeError('a real bug')
'''


@pytest.fixture
def run(tmp_path):
    (tmp_path / 'stopmod.py').write_text(MODULE)

    def _run(mode: str):
        out = tmp_path / f'{mode}.txt'
        code = textwrap.dedent(f'''
            import sys
            sys.path.insert(0, {str(tmp_path)!r})
            sys.argv = ['stopmod', {str(out)!r}, {mode!r}]
            from avplug_nodes import shutdown
            shutdown.run_main('stopmod')
        ''')
        proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
        text = out.read_text() if out.exists() else ''
        return proc, text, tmp_path
    return _run


def test_runtime_a_signal_outside_deferred_stops_at_once_with_exit_0(run):
    proc, text, _ = run('raise')
    assert proc.returncode == 0, proc.stderr
    assert text == 'start\n' and 'Traceback' not in proc.stderr


def test_runtime_a_signal_inside_deferred_waits_for_the_block(run):
    proc, text, _ = run('deferred')
    assert proc.returncode == 0, proc.stderr
    assert text == 'write finished, stop requested: True\n'


def test_runtime_a_failure_caused_by_the_stop_is_not_an_error(run):
    proc, text, _ = run('converted')
    assert proc.returncode == 0 and 'Traceback' not in proc.stderr, proc.stderr


def test_runtime_a_swallowed_stop_is_raised_again_until_it_gets_through(run):
    """A ShutdownRequested that library code catches is raised again (after 5 s) until it reaches run_main: the
    process exits 0 soon, not after its 30 s warm-up (seen: sim_bridge stopped during a cold start's imports)."""
    t0 = time.monotonic()
    proc, text, _ = run('swallowed')
    assert proc.returncode == 0 and 'Traceback' not in proc.stderr, proc.stderr
    assert text == 'start\nswallowed\n'
    assert time.monotonic() - t0 < 20.0  # the warm-up alone is 30 s; the repeat comes 5 s after the first raise


def test_runtime_a_second_signal_does_not_interrupt_the_clean_up(run):
    proc, text, _ = run('second_signal')
    assert proc.returncode == 0, proc.stderr
    assert text == 'clean-up done\n'


def test_runtime_atomic_write_and_exit_code_without_a_signal(run):
    proc, text, tmp = run('atomic')
    assert proc.returncode == 3 and text == 'complete'
    assert not list(tmp.glob('.*.tmp'))


def test_runtime_a_real_error_still_fails_with_its_traceback(run):
    proc, _, _ = run('error')
    assert proc.returncode == 1 and 'RuntimeError: a real bug' in proc.stderr


def test_runtime_a_hanging_middleware_teardown_is_bounded(tmp_path):
    """run_node: once on_exit has returned, a teardown step that never returns (seen once: an executor stop) ends
    the process with its exit code after TEARDOWN_LIMIT_S instead of hanging until a supervisor's SIGKILL."""
    marker = tmp_path / 'on_exit_ran'
    script = textwrap.dedent(f'''
        import sys, time
        from avplug_nodes import node_runner
        node_runner.TEARDOWN_LIMIT_S = 1.0
        from rclpy.executors import SingleThreadedExecutor
        SingleThreadedExecutor.shutdown = lambda self, timeout_sec=None: time.sleep(3600)

        def make_node():
            import rclpy
            return rclpy.create_node('hang_test')

        def on_exit(node):
            open({str(marker)!r}, 'w').write('ok')

        sys.exit(node_runner.run_node(make_node, [], name='hang_test', spin=lambda n, e: 3, on_exit=on_exit))
    ''')
    proc = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3, proc.stderr
    assert marker.read_text() == 'ok'  # what the node records is done before the bound applies
    assert 'executor shutdown did not return within 1 s' in proc.stderr
