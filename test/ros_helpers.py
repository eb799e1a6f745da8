"""Helpers for rclpy tests: spinning with timeouts, and node processes started by console-script name."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterable, Optional

VENV_BIN = Path(sys.executable).resolve().parent if (Path(sys.prefix) / 'bin').exists() else None


def console_script(name: str) -> str:
    """Absolute path of a console script of this venv (``octree_mapper``, ``sim_bridge``, ...)."""
    candidate = Path(sys.prefix) / 'bin' / name
    if not candidate.exists():
        raise FileNotFoundError(f'console script {name!r} not found in {candidate.parent}')
    return str(candidate)


class RosTestContext:
    """A private rclpy context and one node for a test; ``spin_until`` bounds every wait."""

    def __init__(self, node_name: str = 'avplug_test'):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context)  # Jazzy: init() returns None, no `with` form
        self.node = rclpy.create_node(node_name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate: Callable[[], bool], timeout_s: float, step_s: float = 0.05) -> bool:
        """Spin until ``predicate()`` is true or ``timeout_s`` passes; returns the predicate's last value."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=step_s)
        return bool(predicate())

    def spin_for(self, duration_s: float) -> None:
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def call_service(self, client, request, timeout_s: float, wait_for_service_s: Optional[float] = None):
        """Call a service with bounded waits; raises TimeoutError naming what did not answer."""
        wait = timeout_s if wait_for_service_s is None else wait_for_service_s
        if not self.spin_until(lambda: client.service_is_ready(), wait):
            raise TimeoutError(f'service {client.srv_name} not available after {wait:.1f} s')
        future = client.call_async(request)
        if not self.spin_until(future.done, timeout_s):
            raise TimeoutError(f'service {client.srv_name} did not answer within {timeout_s:.1f} s')
        return future.result()

    def close(self) -> None:
        import rclpy

        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            if self.context.ok():
                rclpy.shutdown(context=self.context)


def default_signals() -> None:
    """preexec_fn: SIGINT and SIGTERM back to their defaults in the child. A process started in the background of a
    non-interactive shell (as CI may start the suite) inherits SIGINT ignored, and POSIX shells cannot trap a signal
    that was ignored on entry: a test that sends SIGINT must not depend on how pytest itself was started."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def deferred_signals() -> None:
    """preexec_fn of a supervisor that must never see a non-zero exit: ``default_signals``, and SIGINT / SIGTERM
    blocked across exec, so one that lands while the interpreter itself starts (before any of our code runs) stays
    pending until ``avplug_nodes.shutdown.install`` unblocks it and handles it (exit 0). Only for our Python
    executables: bash never unblocks, so the launcher is started with ``default_signals``."""
    default_signals()
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})


class NodeProcess:
    def __init__(self, name: str, argv: list[str], log_path: Path, env: dict):
        self.name = name
        self.log_path = log_path
        self._log = open(log_path, 'wb')
        self.proc = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     start_new_session=True, preexec_fn=default_signals)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_text(self) -> str:
        if not self._log.closed:  # a stopped process's log is closed and complete
            self._log.flush()
        try:
            return self.log_path.read_text(errors='replace')
        except OSError:
            return ''

    def wait_for_log(self, text: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.log_text():
                return True
            if not self.alive():
                return text in self.log_text()
            time.sleep(0.05)
        return False

    def stop(self, timeout_s: float = 10.0) -> Optional[int]:
        """SIGINT (rclpy shuts down cleanly), then SIGKILL to the process group if it does not exit in time."""
        if self.alive():
            try:
                os.kill(self.proc.pid, signal.SIGINT)
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)
            except ProcessLookupError:
                pass
        self._log.close()
        return self.proc.returncode


class NodeProcessLauncher:
    """Starts console scripts as processes with the test session's ROS environment; stops them all by PID."""

    def __init__(self, log_dir: Path):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.processes: list[NodeProcess] = []

    def start(self, executable: str, args: Iterable[str] = (), ros_args: Iterable[str] = (),
              env: Optional[dict] = None, name: Optional[str] = None) -> NodeProcess:
        argv = [console_script(executable), *args]
        ros_args = list(ros_args)
        if ros_args:
            argv += ['--ros-args', *ros_args]
        full_env = dict(os.environ)
        full_env.update(env or {})
        label = name or f'{executable}-{len(self.processes)}'
        proc = NodeProcess(label, argv, self.log_dir / f'{label}.log', full_env)
        self.processes.append(proc)
        return proc

    def logs(self) -> dict[str, str]:
        return {p.name: p.log_text() for p in self.processes}

    def stop_all(self) -> None:
        for p in reversed(self.processes):
            p.stop()
