"""One way to run an AVPLUG node: ``run_node`` (init, build, spin, clean shutdown) and parameters declared from the
cores' frozen dataclasses (``declare_params``), for every ``main()`` of the graph.

``run_node(make_node, args, name=...)``:

* ``rclpy.init`` (rclpy's signal handlers chain to ``avplug_nodes.shutdown``'s), then ``make_node()``: SIGINT /
  SIGTERM here end the process at once with exit code 0 (nothing is recorded yet, and a warm-up can take seconds).
* Then, inside ``shutdown.deferred()``, the node spins (``spin='single'`` / ``'multi'``, or a callable
  ``spin(node, executor)`` for a node with its own loop, e.g. the executive's episode or the bag recorder) until the
  context is shut down. A signal shuts the context down (rclpy) and only sets a flag here, so the spin returns or
  raises ``ExternalShutdownException`` and the node winds down in order.
* Exit codes: 0 after a shutdown request, whatever the ROS layer raised meanwhile (a timer or a client created on a
  context that went away under it: ``RCLError`` / ``InvalidHandle``; this race is the reason for the rule); 2 for a
  bad parameter (:class:`ParameterError`, one line ``<name>: parameter <p>: <reason>`` on stderr); the spin
  callable's return value otherwise (None -> 0); 1 with a traceback for anything unexpected.
* ``finally``: ``on_exit(node)`` (e.g. close a bag), ``destroy_node``, ``rclpy.try_shutdown`` — never interrupted
  by a second signal.

``declare_params(node, Cls, prefix='')`` declares one ROS parameter per field of the frozen dataclass ``Cls``
(``avplug_nodes.core.params.param`` metadata), each with a ``ParameterDescriptor`` (description, integer or
floating-point range, read-only unless the field is ``dynamic``), reads the values (overrides from ``--params-file``
/ ``-p``; an integer given for a double is accepted), builds ``Cls(**values)`` — the core's own validation — and
raises :class:`ParameterError` naming the parameter when a value is bad. Optional fields map ``None`` to their
``none_value``; ``pairs`` fields (a tuple of pairs) travel as one flat array. ``fields`` declares only the named
fields (the rest keep the dataclass's defaults): a node that reads part of another node's settings under the same
names (the view planner's graspability gain reads the grasp planner's cup, thresholds and sensor model), so that one
``-p`` or parameters-file entry reaches both.
"""
from __future__ import annotations

import dataclasses
import faulthandler
import math
import os
import select
import signal
import sys
import threading
import traceback
from typing import Any, Callable, Optional, Sequence, Union

from avplug_nodes import shutdown
from avplug_nodes.core.params import ParamError, range_text

_FLOAT_MAX = sys.float_info.max


class ParameterError(ValueError):
    """A bad node parameter: the process prints one line and exits 2."""


# ---------------------------------------------------------------------------------------------------- parameters
def _ros_default(value: Any, meta: dict) -> Any:
    """The value a field's default takes as a ROS parameter (None -> none_value, pairs flattened, tuples -> lists)."""
    if value is None:
        if meta.get('none_value') is None:
            raise TypeError('an Optional parameter field needs none_value')
        return meta['none_value']
    if meta.get('pairs'):
        return [v for pair in value for v in pair]
    if isinstance(value, tuple):
        return list(value)
    return value


def _descriptor(name: str, default: Any, meta: dict):
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    text = meta.get('description', '')
    rng = range_text(meta)
    if rng:
        text = f'{text} ({rng})' if text else rng
    if meta.get('none_value') is not None:
        text += f'; {meta["none_value"]!r} = not set'
    d = ParameterDescriptor(name=name, description=text, read_only=not meta.get('dynamic', False))
    lo, hi = meta.get('low'), meta.get('high')
    sample = default[0] if isinstance(default, list) and default else default
    if (lo is not None or hi is not None) and meta.get('none_value') is None and not isinstance(sample, bool):
        if isinstance(sample, int):
            d.integer_range = [IntegerRange(from_value=int(lo if lo is not None else -2 ** 63),
                                            to_value=int(hi if hi is not None else 2 ** 63 - 1), step=0)]
        elif isinstance(sample, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(lo if lo is not None else -_FLOAT_MAX),
                                                         to_value=float(hi if hi is not None else _FLOAT_MAX),
                                                         step=0.0)]
    return d


def _coerce_int_override(node, name: str, default: Any) -> None:
    """An integer override (``alpha: 1`` in YAML) for a double parameter becomes that double (rclpy would refuse)."""
    from rclpy.parameter import Parameter

    overrides = getattr(node, '_parameter_overrides', None)
    if not isinstance(overrides, dict) or name not in overrides:
        return
    value = overrides[name].value
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(value))
    elif isinstance(default, list) and default and isinstance(default[0], float) and value is not None \
            and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        overrides[name] = Parameter(name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in value])


def _is_none_value(value: Any, meta: dict) -> bool:
    nv = meta.get('none_value')
    if nv is None:
        return False
    if isinstance(nv, float) and math.isnan(nv):
        return isinstance(value, float) and math.isnan(value)
    return value == nv


def _from_ros(value: Any, default: Any, meta: dict) -> Any:
    if _is_none_value(value, meta):
        return None
    if meta.get('pairs'):
        flat = [int(v) if isinstance(default[0][0], int) else float(v) for v in value]
        if len(flat) == 0 or len(flat) % 2:
            raise ParamError('', f'needs pairs of values (lo0, hi0, lo1, hi1, ...), got {flat}')
        return tuple((flat[i], flat[i + 1]) for i in range(0, len(flat), 2))
    if isinstance(default, tuple):
        return tuple(value)
    return value


def declare_params(node, cls: type, prefix: str = '', defaults: Optional[dict] = None,
                   fields: Optional[Sequence[str]] = None) -> Any:
    """Declare ``cls``'s fields as parameters of ``node`` and return the validated instance (module docstring).

    defaults: field -> a node-specific default that replaces the dataclass's. fields: declare only these (the others
    keep the dataclass's defaults). Raises ParameterError."""
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    base = cls()
    init_fields = [f for f in dataclasses.fields(cls) if f.init]
    if fields is not None:
        wanted = set(fields)
        unknown = sorted(wanted - {f.name for f in init_fields})
        if unknown:
            raise ValueError(f'declare_params: {cls.__name__} has no field {", ".join(unknown)}')
        init_fields = [f for f in init_fields if f.name in wanted]
    values: dict[str, Any] = {}
    for f in init_fields:
        meta = dict(f.metadata)
        name = prefix + f.name
        default = (defaults or {}).get(f.name, getattr(base, f.name))
        ros_default = _ros_default(default, meta)
        _coerce_int_override(node, name, ros_default)
        try:
            value = node.declare_parameter(name, ros_default, _descriptor(name, ros_default, meta)).value
        except InvalidParameterTypeException as exc:
            raise ParameterError(f'parameter {name}: wrong type ({exc})') from None
        except InvalidParameterValueException:
            raise ParameterError(f'parameter {name}: must be {range_text(meta)}') from None
        try:
            values[f.name] = _from_ros(value, default, meta)
        except ParamError as exc:
            raise ParameterError(f'parameter {name}: {exc.reason}') from None
    try:
        return cls(**values)
    except ParamError as exc:
        raise ParameterError(f'parameter {prefix}{exc.name}: {exc.reason}') from None
    except ValueError as exc:  # a cross-field check of the core
        raise ParameterError(f'parameters of {cls.__name__}: {exc}') from None


# ---------------------------------------------------------------------------------------------------- running
SpinSpec = Union[str, Callable[[Any, Any], Optional[int]]]


def steady_timer(node, period_s: float, callback: Callable[[], None], callback_group=None):
    """A timer on the steady (wall) clock, whatever ``use_sim_time`` says: housekeeping (discovery, expiry of
    waits) must run while simulated time stands still or has not started (no /clock yet), where a timer on the
    node's ROS clock would never fire."""
    from rclpy.clock import Clock, ClockType

    return node.create_timer(period_s, callback, callback_group=callback_group,
                             clock=Clock(clock_type=ClockType.STEADY_TIME))


SPIN_POLL_S = 0.2  # the longest a recorded stop waits for the spin loop to notice it (run_node)
# a plain spinning node (spin='single' / 'multi', no on_exit: it records nothing) that has not reached its clean-up
# this long after a stop writes every thread's Python stack to stderr and exits 0: a fresh-clone suite run once had
# octree_mapper ignore the launcher's SIGINT for 15 s after an episode until SIGKILL, with no trace of where it was.
# Below run_graph.sh's default --grace (5 s), 20x what a stop takes (the spin loop's poll, a callback in progress)
STOP_LIMIT_S = 4.0


def run_node(make_node: Callable[[], Any], args=None, *, name: str, spin: SpinSpec = 'single',
             num_threads: int = 3, on_exit: Optional[Callable[[Any], None]] = None) -> int:
    """Init, build, spin and shut down one node; the process exit code (module docstring)."""
    shutdown.install()
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor

    node = None
    executor = None
    code: Optional[int] = 0
    stop_exceptions = (shutdown.ShutdownRequested, ExternalShutdownException, KeyboardInterrupt)
    try:  # a signal here ends the process at once (shutdown: nothing is recorded yet)
        rclpy.init(args=args)  # Jazzy: returns None, no `with` form
        node = make_node()
    except stop_exceptions:
        shutdown.STATE.acknowledged = True  # first, and no call (shutdown._State)
        code = 0
    except Exception as exc:  # noqa: BLE001
        code = _exit_code_after(exc, name)
    cleaning_up = threading.Event()
    if not callable(spin) and on_exit is None:
        _start_stop_watchdog(name, cleaning_up)
    with shutdown.deferred():  # spinning and the clean-up: a signal only records the request
        try:
            if node is not None and code == 0 and not shutdown.requested():
                executor = (MultiThreadedExecutor(num_threads=num_threads, context=node.context) if spin == 'multi'
                            else SingleThreadedExecutor(context=node.context))
                executor.add_node(node)
                if callable(spin):
                    code = spin(node, executor)
                else:
                    # not executor.spin(): that relies on rclpy's signal thread shutting the context down and
                    # waking the wait; a stop that landed as the executor was being set up once left a node
                    # waiting for good (a fresh-clone stress trial). Returning to Python every SPIN_POLL_S lets
                    # our own handler's record end the loop whatever rclpy's thread did
                    while not shutdown.requested() and rclpy.ok(context=node.context):
                        executor.spin_once(timeout_sec=SPIN_POLL_S)
        except stop_exceptions:
            shutdown.STATE.acknowledged = True
            code = 0
        except Exception as exc:  # noqa: BLE001
            code = _exit_code_after(exc, name)
        finally:
            cleaning_up.set()  # from here on the clean-up's own bound applies (TEARDOWN_LIMIT_S)
            _clean_up(node, executor, on_exit, code)
    return shutdown.exit_code_for(code)


def _exit_unless(event: threading.Event, limit_s: float, message: Callable[[], str], code: Callable[[], int],
                 stacks: bool = False) -> None:
    """(In a watchdog thread) wait ``limit_s`` for ``event``; if it does not come, print ``message()`` (and every
    thread's stack) to stderr and end the process with ``code()`` (both read when the time is up)."""
    if event.wait(limit_s):
        return
    print(message(), file=sys.stderr, flush=True)
    if stacks:
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
    sys.stdout.flush()
    os._exit(code())


def _start_stop_watchdog(name: str, cleaning_up: threading.Event) -> None:
    """After a stop, wait STOP_LIMIT_S for the clean-up to begin; if it has not, dump the stacks and exit 0 (a plain
    spinning node holds nothing to write).

    The stop is learnt from the signal itself, not only from our Python handler: that handler runs on the main
    thread between bytecodes, so a main thread blocked in a C call (an rcl / DDS wait that does not return to Python
    on EINTR) never runs it. ``signal.set_wakeup_fd``'s pipe is written by the interpreter's C-level handler (which
    rclpy's handler chains to) at the moment the signal arrives, whatever the main thread does; this thread reads it."""
    wakeup_fd = _signal_wakeup_pipe()

    def watch() -> None:
        if wakeup_fd is None:
            shutdown.stop_event().wait()
        else:
            _wait_for_stop_signal(wakeup_fd)
        _exit_unless(cleaning_up, STOP_LIMIT_S, lambda: f'{name}: still running {STOP_LIMIT_S:g} s after the stop; '
                     'its threads:', lambda: 0, stacks=True)

    threading.Thread(target=watch, name='stop-watchdog', daemon=True).start()


def _signal_wakeup_pipe() -> Optional[int]:
    """The read end of a pipe that the interpreter's C-level signal handler writes each signal's number to
    (``signal.set_wakeup_fd``; main thread only), or None where that cannot be set up (then the watchdog waits for
    the Python handler's record instead)."""
    try:
        read_fd, write_fd = os.pipe()
    except OSError:
        return None
    os.set_blocking(write_fd, False)  # set_wakeup_fd requires it: a signal handler must never block
    try:
        signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    except ValueError:  # not the main thread
        os.close(read_fd)
        os.close(write_fd)
        return None
    return read_fd


def _wait_for_stop_signal(read_fd: int) -> None:
    """Block until SIGINT or SIGTERM has arrived: its number on the wakeup pipe, or our handler's record (a signal
    that came before the pipe existed)."""
    wanted = {int(s) for s in shutdown.HANDLED_SIGNALS}
    while not shutdown.requested():
        ready, _, _ = select.select([read_fd], [], [], SPIN_POLL_S)
        if ready and wanted & set(os.read(read_fd, 64)):
            return


def _exit_code_after(exc: Exception, name: str) -> int:
    """The exit code for an exception out of building or spinning a node (module docstring)."""
    import rclpy

    if isinstance(exc, ParameterError):
        print(f'{name}: {exc}', file=sys.stderr, flush=True)
        return 2
    if shutdown.requested():
        return 0  # a ROS call raced the shutdown: expected, not an error
    if _is_bad_ros_arguments(exc):  # before rclpy.ok(): an init that failed on its arguments is not ok either
        print(f'{name}: bad --ros-args: {str(exc).splitlines()[0]}', file=sys.stderr, flush=True)
        return 2
    if not rclpy.ok():
        return 0  # the context went away under a ROS call: the stop, not an error
    traceback.print_exc()
    return 1


def _is_bad_ros_arguments(exc: Exception) -> bool:
    text = str(exc)
    return type(exc).__name__ in ('RCLError', '_rclpy.RCLError') and ('argument' in text or 'ros-args' in text)


# the middleware teardown (executor threads, node and context destruction) is bounded: what the node recorded is
# safe once ``on_exit`` has returned, and a stop that hangs in rcl / DDS after that (seen once in ~20 graph stops of
# view_planner's multi-threaded executor, cause not found) must not turn a clean SIGINT into a SIGKILL
TEARDOWN_LIMIT_S = 8.0


def _clean_up(node, executor, on_exit, code: Optional[int] = 0) -> None:
    import rclpy

    current = ['on_exit']
    done = threading.Event()

    def watchdog() -> None:
        _exit_unless(done, TEARDOWN_LIMIT_S, lambda: f'clean-up: {current[0]} did not return within '
                     f'{TEARDOWN_LIMIT_S:g} s; exiting without it', lambda: shutdown.exit_code_for(code))

    steps = (('on_exit', lambda: on_exit(node) if on_exit is not None and node is not None else None),
             ('executor shutdown', lambda: executor.shutdown(timeout_sec=2.0) if executor is not None else None),
             ('destroy_node', lambda: node.destroy_node() if node is not None else None),
             ('rclpy shutdown', rclpy.try_shutdown))
    for label, step in steps:
        current[0] = label
        if label == 'executor shutdown':  # on_exit (closing a bag, writing a result) may take what it needs
            threading.Thread(target=watchdog, name='teardown-watchdog', daemon=True).start()
        try:
            step()
        except Exception as exc:  # noqa: BLE001 — clean-up goes on; only report what is not shutdown noise
            if not (shutdown.requested() or not rclpy.ok()):
                print(f'clean-up: {type(exc).__name__}: {exc}', file=sys.stderr, flush=True)
    done.set()
