"""Race-free SIGINT / SIGTERM handling for every AVPLUG executable (standard library only: importable first).

The rule (README "Stopping"): a process stopped at any moment — while importing, warming up, idle or mid-episode —
exits 0 and loses nothing it already recorded. One pattern gives that to every executable:

* ``install()`` puts one Python handler on SIGINT and SIGTERM as the very first thing a console script does
  (``avplug_nodes.entry_points`` imports this module, and nothing heavy, before the node module). ``rclpy.init``
  later installs rclpy's own handlers, which shut the ROS context down (waking every executor) and then chain to
  this one, so the two cooperate instead of racing.
* Outside ``deferred()`` (imports, argument parsing, ``rclpy.init``, building the node and its warm-up: phases that
  record nothing) the handler **ends the process at once**, exit code 0 (standard streams flushed, then
  ``os._exit``). It raises nothing into whatever library code the main thread is in. An earlier version raised an
  exception there, and library code swallowed it: trimesh guards its optional imports with ``except BaseException``,
  pybind11 turns it into an ``ImportError``. The process then ran on in a state nobody had planned, and one that
  raised again into numba's lazy imports crashed with a segmentation fault a few seconds later (seen in
  ``sim_bridge``, stopped 1–2 s into its start: 44 of 45 such stops were swallowed, one crashed).
* Inside ``deferred()`` (spinning, writing a bag, a result or a cache file) the handler only records the request.
  The code there polls ``requested()`` (rclpy has shut the context down too, so waits wake up) and winds down in
  order. A ROS call that fails because the context went away under it is expected then (``avplug_nodes.node_runner``
  maps it to a clean exit), never an error. Leaving the outermost block with a request pending ends the process
  there (exit 0), as a signal outside would have.
* Inside ``unwinding()`` (code that holds results in memory and must write them when stopped: the benchmark's
  rollout loop) the handler raises :class:`ShutdownRequested` instead, once, so the caller's ``except`` keeps what
  was done. It is a ``BaseException``: library code's ``except Exception`` does not swallow it. A raise that library
  code did swallow is repeated after 5 s, then every 2 s, until it gets through. ``unwinding()`` sits inside a
  ``deferred()`` block, so that what follows the ``except`` (the writing) is never cut short by a second signal.

``run_main(module)`` is what the console scripts call: it imports the node's module, runs its ``main()``, and ends
the process with its exit code (0 after a shutdown request) once its own clean-up and the ``atexit`` functions have
run, with ``os._exit(code)`` and without the interpreter's finalization: there Python puts SIGINT / SIGTERM back to
their default action (a signal in that window would kill the process), and the C++ static destructors of libraries
would get to decide the exit code (open3d's memory-leak check calls ``exit(1)`` when a stop interrupted one of its
allocations).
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
    """Raised (once) in the main thread when SIGINT / SIGTERM arrives inside ``unwinding()``."""

    def __init__(self, signum: int):
        super().__init__(f'shutdown requested by {signal.Signals(signum).name}')
        self.signum = signum


class _State:
    def __init__(self) -> None:
        self.signum: Optional[int] = None
        self.installed = False
        self.defer_depth = 0
        # the defer_depth at each open unwinding() block (innermost last): at that depth a signal raises
        self.unwind_at: list[int] = []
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

_EXIT, _RECORD, _RAISE = 'exit', 'record', 'raise'


def _mode() -> str:
    """What a signal does now: end the process, only record the request, or raise ShutdownRequested."""
    st = _STATE
    if st.unwind_at and st.defer_depth == st.unwind_at[-1]:
        return _RAISE
    return _RECORD if st.defer_depth > 0 else _EXIT


def _act_on_request() -> None:
    """Carry out a recorded request as the current mode says (the handler, and the end of a deferred block)."""
    st = _STATE
    mode = _mode()
    if mode == _EXIT:
        _exit_at_once()
    elif mode == _RAISE and not st.raised:
        st.raised = True
        _start_reraiser()
        raise ShutdownRequested(st.signum)


def _handler(signum: int, frame) -> None:
    st = _STATE
    if st.signum is None:
        st.signum = signum
        st.event.set()
        for cb in list(st.callbacks):
            try:
                cb()
            except Exception:  # noqa: BLE001 — a broken hook must not stop the shutdown
                pass
    _act_on_request()


def _exit_at_once() -> NoReturn:
    """End the process now with exit code 0: outside ``deferred()`` nothing is being recorded. No ``atexit``
    functions: they would run inside whatever library call the signal interrupted (multiprocessing's joins its
    children, and could wait)."""
    _flush_std_streams()
    os._exit(0)


def _flush_std_streams() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 — a closed pipe cannot be flushed; nothing is lost by skipping it
            pass


# Inside unwinding() a raised ShutdownRequested can be swallowed: a C extension's module init (pybind11) turns it into
# an ImportError, and libraries guard optional imports with ``except ImportError`` or even ``except BaseException``
# (trimesh does). The stop would then be lost and the loop run on. So while the program runs in raising mode after
# the raise, the signal is sent again ``RERAISE_AFTER_S`` later and then every ``RERAISE_PERIOD_S`` until the
# exception gets through (the catching ``except`` acknowledges it).
RERAISE_AFTER_S = 5.0  # first repeat: a normal stop has unwound long before (a repeat that lands in a library's
RERAISE_PERIOD_S = 2.0  # native finalizer, e.g. llvmlite's __del__ during the unwinding, can crash it)


def _start_reraiser() -> None:
    st = _STATE
    if st.reraiser_started:
        return
    st.reraiser_started = True

    def reraise() -> None:
        time.sleep(RERAISE_AFTER_S - RERAISE_PERIOD_S)
        while not st.acknowledged:
            time.sleep(RERAISE_PERIOD_S)
            if not st.acknowledged and _mode() == _RAISE and st.signum is not None:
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
    pending ends the process there (exit 0), or raises :class:`ShutdownRequested` inside ``unwinding()``."""
    st = _STATE
    st.defer_depth += 1
    try:
        yield
    finally:
        st.defer_depth -= 1
    if st.signum is not None:
        _act_on_request()


@contextlib.contextmanager
def unwinding() -> Iterator[None]:
    """Main thread only. Inside: a signal raises :class:`ShutdownRequested` (once; repeated if library code swallows
    it) for the caller to catch and keep what it holds. Use it inside a ``deferred()`` block, so that the code after
    the catch is never cut short: ``with deferred(): try: with unwinding(): work() except ShutdownRequested: ...``."""
    st = _STATE
    st.unwind_at.append(st.defer_depth)
    try:
        if st.signum is not None:  # the request came before the block: the work does not start
            _act_on_request()
        yield
    finally:
        st.unwind_at.pop()


def run_main(module: str, function: str = 'main', defer: bool = False) -> NoReturn:
    """Console-script body: install the handler, import ``module``, run ``module.function()`` and end the process
    with its exit code (None -> 0; a shutdown request at any point -> 0; an unexpected exception: Python's own
    traceback and exit 1). ``defer``: import and run entirely inside ``deferred()`` (for a program that must finish
    its own start, e.g. the bag recorder, which always leaves a readable bag)."""
    install()
    if requested() and not defer:  # it came while the interpreter started (pending until install unblocked it);
        _exit_at_once()            # a deferred program still finishes its own start (the recorder opens its bag)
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
        # a failure after a request (a ROS call on a context that went away under it) is the stop, not an error
        if not requested():
            raise
        code = 0
    finally:
        _STATE.acknowledged = True
        _STATE.defer_depth += 1  # from here on the handler only records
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
    _flush_std_streams()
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
           'unwinding', 'run_main', 'exit_code_for', 'write_text_atomic', 'HANDLED_SIGNALS']
