"""builtin_interfaces/Time <-> int nanoseconds.

Cores identify a frame by its stamp as a plain ``int`` of nanoseconds (ROS time, whatever clock the publisher used);
messages carry ``builtin_interfaces/Time`` (``sec`` int32, ``nanosec`` uint32 in [0, 1e9)).
"""
from __future__ import annotations

from typing import Union

from builtin_interfaces.msg import Time

from avplug_msgs_py.errors import MessageDecodeError

NS_PER_S = 1_000_000_000
_INT32_MIN, _INT32_MAX = -(2 ** 31), 2 ** 31 - 1

StampLike = Union[Time, int]


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> int nanoseconds (``sec * 1e9 + nanosec``), exact (no float rounding)."""
    sec = int(stamp.sec)
    nanosec = int(stamp.nanosec)
    if not 0 <= nanosec < NS_PER_S:
        raise MessageDecodeError(f'stamp.nanosec: expected 0 <= nanosec < 1000000000, got {nanosec}')
    return sec * NS_PER_S + nanosec


def ns_to_stamp(ns: int) -> Time:
    """int nanoseconds -> ``builtin_interfaces/Time``; ``sec`` must fit int32 (ValueError otherwise)."""
    if isinstance(ns, bool) or not isinstance(ns, (int,)) and not hasattr(ns, '__index__'):
        raise TypeError(f'ns_to_stamp: expected an int of nanoseconds, got {type(ns).__name__}')
    sec, nanosec = divmod(int(ns), NS_PER_S)  # floor division keeps nanosec in [0, 1e9) for negative times too
    if not _INT32_MIN <= sec <= _INT32_MAX:
        raise ValueError(f'ns_to_stamp: {ns} ns is outside the int32 seconds range of builtin_interfaces/Time')
    return Time(sec=sec, nanosec=nanosec)


def to_stamp(stamp: StampLike) -> Time:
    """Accept a ``Time`` (returned as is) or int nanoseconds (converted); what every encoder's ``stamp`` takes."""
    if isinstance(stamp, Time):
        return stamp
    return ns_to_stamp(stamp)
