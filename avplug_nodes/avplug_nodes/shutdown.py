"""Race-free SIGINT / SIGTERM handling for every AVPLUG executable (standard library only: importable first).

The rule (README "Stopping"): a process stopped at any moment — while importing, warming up, idle or mid-episode —
exits 0 and loses nothing it already recorded. One pattern gives that to every executable:

* ``install()`` puts one Python handler on SIGINT and SIGTERM as the very first thing a console script does
  (``avplug_nodes.entry_points`` imports this module, and nothing heavy, before the node module). ``rclpy.init``
  later installs rclpy's own handlers, which shut the ROS context down (waking every executor) and then chain to
  this one, so the two cooperate instead of racing.
* Before the ROS phase (imports, argument parsing, ``rclpy.init``, building the node and its warm-up, which record
  nothing), the handler raises :class:`ShutdownRequested` at once, so a long warm-up does not delay the exit.
  It is a ``BaseException``: library code's ``except Exception`` does not swallow it.
* Inside ``deferred()`` (spinning, writing a bag or a result file) the handler only records the request; the code
  there polls ``requested()`` (rclpy has shut the context down too, so waits wake up) and winds down in order. A
  ROS call that fails because the context went away under it is expected then (``avplug_nodes.node_runner`` maps
  it to a clean exit), never an error.
* The handler raises once per signal and never inside ``deferred()``, so later signals (a launcher's SIGINT then
  SIGTERM) never interrupt the clean-up. A raise that library code swallowed (an ``except ImportError`` around a C
  extension's import, which pybind11 turns the exception into) is repeated after 5 s, then every 2 s, until it
  gets through.

``run_main(module)`` is what the console scripts call: it imports the node's module (interruptible), runs its
``main()``, and turns a shutdown request into exit code 0. The process then ends with ``os._exit(code)`` once its own
clean-up and the ``atexit`` functions have run, without the interpreter's finalization: there Python puts SIGINT /
SIGTERM back to their default action (a signal in that window would kill the process), and the C++ static
destructors of libraries would get to decide the exit code (open3d's memory-leak check calls ``exit(1)`` when a stop
interrupted one of its allocations).
"""
from __future__ import annotations

import atexit
import contextlib
import importlib
import os
import signal
import sys
import threading
import time
from typing import Callable, Iterator, NoReturn, Optional

HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class ShutdownRequested(BaseException):
    """Raised (once) in the main thread when SIGINT / SIGTERM arrives outside ``deferred()``."""

    def __init__(self, signum: int):
        super().__init__(f'shutdown requested by {signal.Signals(signum).name}')
        self.signum = signum


class _State:
    def __init__(self) -> None:
        self.signum: Optional[int] = None
        self.installed = False
        self.defer_depth = 0
        self.raised = False
        self.event = threading.Event()  # set at the first signal: threads may wait on it
        self.callbacks: list[Callable[[], None]] = []
        self.reraiser_started = False
        # set by the code that catches ShutdownRequested (run_main, node_runner.run_node, the bench), as the first
        # statement of its except clause and as a plain attribute store: no call, so no signal handler can run
        # between the catch and the store (CPython runs them at calls and backward jumps); ends the re-raising
        self.acknowledged = False


_STATE = _State()
STATE = _STATE  # for ``STATE.acknowledged = True`` in the except clauses that catch ShutdownRequested


def _handler(signum: int, frame) -> None:
    st = _STATE
    first = st.signum is None
    if first:
        st.signum = signum
        st.event.set()
        for cb in list(st.callbacks):
            try:
                cb()
            except Exception:  # noqa: BLE001 — a broken hook must not stop the shutdown
                pass
    if st.defer_depth == 0 and not st.raised:
        st.raised = True
        _start_reraiser()
        raise ShutdownRequested(signum)


# A raised ShutdownRequested can be swallowed: a C extension's module init (pybind11) turns it into an ImportError,
# and libraries guard optional imports with ``except ImportError`` or even ``except BaseException`` (trimesh does).
# The stop would then be lost and the process run on (seen: sim_bridge, stopped 1.3 s into a cold start, still
# building its node 20 s later). So while the program runs outside ``deferred()`` after the raise, the signal is
# sent again ``RERAISE_AFTER_S`` later and then every ``RERAISE_PERIOD_S`` until the exception gets through
# (``run_main`` then enters its exit path,
# which is deferred for good; deferred code polls ``requested()`` and is not interrupted).
RERAISE_AFTER_S = 5.0  # first repeat: a normal stop has unwound and exited long before (a repeat that lands in a
RERAISE_PERIOD_S = 2.0  # library's native finalizer, e.g. llvmlite's __del__ during the unwinding, can crash it)


def _start_reraiser() -> None:
    st = _STATE
    if st.reraiser_started:
        return
    st.reraiser_started = True

    def reraise() -> None:
        time.sleep(RERAISE_AFTER_S - RERAISE_PERIOD_S)
        while not st.acknowledged:
            time.sleep(RERAISE_PERIOD_S)
            if not st.acknowledged and st.defer_depth == 0 and st.signum is not None:
                st.raised = False  # the last one was swallowed: raise again at the main thread's next bytecode
                os.kill(os.getpid(), st.signum)

    threading.Thread(target=reraise, name='shutdown-reraise', daemon=True).start()


def install() -> None:
    """Install the handler on SIGINT and SIGTERM (idempotent; main thread only), then unblock both.

    A signal that arrives before the interpreter runs its first line of ours (its own start-up and ``site`` take
    ~0.1 s here) cannot be handled by any Python code. A supervisor that must never see a non-zero exit therefore
    starts the process with SIGINT / SIGTERM *blocked* (the mask survives exec); such a signal then stays pending
    and is delivered to this handler the moment it is unblocked here, and the process exits 0."""
    if _STATE.installed or threading.current_thread() is not threading.main_thread():
        return
    for sig in HANDLED_SIGNALS:
        signal.signal(sig, _handler)
    _STATE.installed = True
    # a pending signal runs its handler at the next Python call: still deferred, it only records the request
    # (callers check ``requested()``), it does not raise out of whatever import called install()
    _STATE.defer_depth += 1
    try:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, HANDLED_SIGNALS)
        _run_pending_handlers()
    finally:
        _STATE.defer_depth -= 1


def _run_pending_handlers() -> None:
    """A Python-level call: the interpreter runs the handlers of signals that became deliverable before it."""


def requested() -> bool:
    """True once SIGINT or SIGTERM has arrived."""
    return _STATE.signum is not None


def signal_name() -> Optional[str]:
    """'SIGINT' / 'SIGTERM' of the first signal, or None."""
    return None if _STATE.signum is None else signal.Signals(_STATE.signum).name


def stop_event() -> threading.Event:
    """An Event set at the first signal (for worker threads that sleep or wait)."""
    return _STATE.event


def on_request(callback: Callable[[], None]) -> None:
    """Call ``callback()`` (main thread, inside the signal handler: keep it short) at the first signal; at once if
    one already came."""
    if requested():
        callback()
    else:
        _STATE.callbacks.append(callback)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Inside: a signal only records the request (poll ``requested()``). Leaving the outermost block with a request
    pending raises :class:`ShutdownRequested` there, unless it was delivered already."""
    st = _STATE
    st.defer_depth += 1
    try:
        yield
    finally:
        st.defer_depth -= 1
    if st.defer_depth == 0 and st.signum is not None and not st.raised:
        st.raised = True
        raise ShutdownRequested(st.signum)


def run_main(module: str, function: str = 'main', defer: bool = False) -> NoReturn:
    """Console-script body: install the handler, import ``module``, run ``module.function()`` and end the process
    with its exit code (None -> 0; a shutdown request at any point -> 0; an unexpected exception: Python's own
    traceback and exit 1). ``defer``: import and run entirely inside ``deferred()`` (for a program that must finish
    its own start, e.g. the bag recorder, which always leaves a readable bag)."""
    install()
    if requested() and not defer:  # it came while the interpreter started (pending until install unblocked it);
        _exit_now(0)                # a deferred program still finishes its own start (the recorder opens its bag)
    try:
        ctx = deferred() if defer else contextlib.nullcontext()
        with ctx:
            fn = getattr(importlib.import_module(module), function)
            code = fn()
    except (ShutdownRequested, KeyboardInterrupt):
        _STATE.acknowledged = True  # first, and no call (see _State)
        code = 0
    except BaseException:
        _STATE.acknowledged = True
        # a C extension's module init (pybind11) turns the ShutdownRequested raised inside it into
        # "ImportError: initialization failed": after a request, any failure is the stop, not an error
        if not requested():
            raise
        code = 0
    finally:
        _STATE.acknowledged = True
        _STATE.defer_depth += 1  # from here on the handler never raises
    if requested() or code is None:
        code = 0
    _exit_now(int(code) if isinstance(code, int) else 1)


def write_text_atomic(path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and ``os.replace`` inside ``deferred()``: a reader, or a
    stop at any moment, sees the old file or the complete new one, never half a file."""
    from pathlib import Path

    path = Path(path)
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    with deferred():
        try:
            tmp.write_text(text, encoding='utf-8')
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()


def _exit_now(code: int) -> NoReturn:
    """End the process with ``code`` (module docstring): flush, run the ``atexit`` functions, ``os._exit``."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 — a closed pipe cannot be flushed; nothing is lost by skipping it
            pass
    try:
        atexit._run_exitfuncs()
    except Exception:  # noqa: BLE001 — an atexit function's failure must not change the exit code
        pass
    os._exit(code)


def exit_code_for(code: Optional[int]) -> int:
    """The exit code after a run: 0 whenever a shutdown was requested, else ``code`` (None -> 0)."""
    if requested():
        return 0
    return 0 if code is None else int(code)


def _reset_for_tests() -> None:
    """Forget any recorded signal (unit tests only)."""
    global _STATE
    installed = _STATE.installed
    _STATE = _State()
    _STATE.installed = installed


__all__ = ['ShutdownRequested', 'install', 'requested', 'signal_name', 'stop_event', 'on_request', 'deferred',
           'run_main', 'exit_code_for', 'write_text_atomic', 'HANDLED_SIGNALS']
