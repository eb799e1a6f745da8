"""avplug_nodes.shutdown, in child processes (the handler replaces the interpreter's; pytest keeps its own): a
signal outside ``deferred()`` ends the process at once, inside it only when the block ends, inside ``unwinding()``
it raises for the caller to keep what it holds (a failure caused by the stop is not an error), and every way out is
exit code 0."""
from __future__ import annotations

import signal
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

def library_call_that_swallows_the_stop():  # an optional import's except BaseException (trimesh)
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.5)
    except BaseException:
        note('swallowed')

def main():
    mode = sys.argv[2]
    if mode == 'exit':  # a long warm-up: the stop ends it at once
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
    if mode == 'swallowed':  # library code that would swallow a raise (an optional import's except BaseException)
        note('start')
        library_call_that_swallows_the_stop()
        note('not stopped')
        return 1
    if mode == 'unwinding_converted':  # a C extension turns the raised stop into another exception (pybind11)
        with shutdown.deferred():
            try:
                with shutdown.unwinding():
                    try:
                        os.kill(os.getpid(), signal.SIGTERM)
                        time.sleep(0.5)
                    except BaseException:
                        raise ImportError('initialization failed')
            except ImportError:
                note('kept what was done')
        note('not stopped')
        return 1
    if mode == 'unwinding_swallowed':  # inside unwinding(), a swallowed raise is repeated until it gets through
        with shutdown.deferred():
            try:
                with shutdown.unwinding():
                    note('start')
                    library_call_that_swallows_the_stop()
                    for _ in range(3000):  # a 30 s loop goes on as if nothing had happened
                        time.sleep(0.01)
                    note('not stopped')
            except shutdown.ShutdownRequested:
                shutdown.STATE.acknowledged = True
                note('kept what was done')
        note('not stopped after the block')
        return 1
    if mode == 'second_signal':  # a second signal never interrupts what follows the catch
        with shutdown.deferred():
            try:
                with shutdown.unwinding():
                    os.kill(os.getpid(), signal.SIGTERM)
                    time.sleep(0.5)
            except shutdown.ShutdownRequested:
                shutdown.STATE.acknowledged = True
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
    proc, text, _ = run('exit')
    assert proc.returncode == 0, proc.stderr
    assert text == 'start\n' and 'Traceback' not in proc.stderr


def test_runtime_a_signal_inside_deferred_waits_for_the_block_then_stops(run):
    proc, text, _ = run('deferred')
    assert proc.returncode == 0, proc.stderr
    assert text == 'write finished, stop requested: True\n'  # and the code after the block never ran


def test_runtime_a_stop_outside_deferred_raises_nothing_library_code_could_swallow(run):
    """Outside deferred() the process ends at once: no exception goes into library code, which could swallow it
    and run on in a state nobody planned (seen: trimesh's ``except BaseException`` during sim_bridge's imports,
    then a segmentation fault in numba)."""
    proc, text, _ = run('swallowed')
    assert proc.returncode == 0 and 'Traceback' not in proc.stderr, proc.stderr
    assert text == 'start\n'


def test_runtime_inside_unwinding_a_converted_stop_is_not_an_error(run):
    proc, text, _ = run('unwinding_converted')
    assert proc.returncode == 0 and 'Traceback' not in proc.stderr, proc.stderr
    assert text == 'kept what was done\n'


def test_runtime_inside_unwinding_a_swallowed_stop_is_raised_again_until_it_gets_through(run):
    """Inside unwinding() (the benchmark's rollout loop) a ShutdownRequested that library code catches is raised
    again (after 5 s) until the caller's except gets it: the process keeps what it held and exits 0 soon, not after
    its 30 s loop."""
    t0 = time.monotonic()
    proc, text, _ = run('unwinding_swallowed')
    assert proc.returncode == 0 and 'Traceback' not in proc.stderr, proc.stderr
    assert text == 'start\nswallowed\nkept what was done\n'
    assert time.monotonic() - t0 < 20.0  # the loop alone is 30 s; the repeat comes 5 s after the first raise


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


def test_runtime_a_spinning_node_stuck_after_a_stop_dumps_its_stacks_and_exits_0(tmp_path):
    """run_node: a plain spinning node whose callback never returns after SIGTERM (seen once: octree_mapper ignored
    a launcher's SIGINT for 15 s) writes every thread's stack to stderr and exits 0 after STOP_LIMIT_S, instead of
    waiting for a supervisor's SIGKILL."""
    script = textwrap.dedent('''
        import os, signal, sys, time
        from avplug_nodes import node_runner, shutdown
        node_runner.STOP_LIMIT_S = 1.0

        def make_node():
            import rclpy
            node = rclpy.create_node('stuck_test')

            def stuck_callback():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(3600)  # the handler records the stop; the sleep resumes (PEP 475)

            node.create_timer(0.05, stuck_callback)
            return node

        sys.exit(node_runner.run_node(make_node, [], name='stuck_test'))
    ''')
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert 'stuck_test: still running 1 s after the stop' in proc.stderr
    assert 'stuck_callback' in proc.stderr  # where it was stuck
    assert time.monotonic() - t0 < 30.0


def test_runtime_a_node_blocked_in_a_c_call_when_stopped_still_exits_0(tmp_path):
    """run_node: a plain spinning node whose main thread is blocked in a C call that never returns to Python (here a
    pthread mutex locked twice through ctypes, which releases the GIL) never runs its Python signal handler; the stop
    watchdog learns of the SIGTERM from the interpreter's C-level wakeup pipe and exits 0 after STOP_LIMIT_S with
    every thread's stack, instead of waiting for a supervisor's SIGKILL."""
    ready = tmp_path / 'blocked'
    script = textwrap.dedent(f'''
        import ctypes, sys
        from avplug_nodes import node_runner
        node_runner.STOP_LIMIT_S = 1.0
        libc = ctypes.CDLL(None, use_errno=True)
        mutex = ctypes.create_string_buffer(64)  # >= sizeof(pthread_mutex_t); zeroed = a default (normal) mutex

        def make_node():
            import rclpy
            node = rclpy.create_node('c_blocked_test')

            def blocked_callback():
                libc.pthread_mutex_lock(mutex)
                open({str(ready)!r}, 'w').write('ok')
                libc.pthread_mutex_lock(mutex)  # a normal mutex locked again by its owner: blocks for good, in C

            node.create_timer(0.05, blocked_callback)
            return node

        sys.exit(node_runner.run_node(make_node, [], name='c_blocked_test'))
    ''')
    proc = subprocess.Popen([sys.executable, '-c', script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60.0
        while not ready.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ready.exists(), proc.communicate(timeout=10)
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert 'c_blocked_test: still running 1 s after the stop' in err
    assert 'blocked_callback' in err  # faulthandler's dump names where the main thread was
    assert time.monotonic() - t0 < 20.0
