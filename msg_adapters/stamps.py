"""
Stamps: ``builtin_interfaces/Time`` to and from seconds.

Every ``stamp`` argument of :mod:`msg_adapters` is either a ``builtin_interfaces/Time`` or a
real number of seconds (simulated or ROS time, never negative). Seconds convert as
``sec = floor(t)`` and ``nanosec = round((t - sec) * 1e9)``, carrying into ``sec`` when the
rounding reaches 1e9 ns: 1.9999999999 s is 2 s and 0 ns.
"""

import math
from typing import Tuple, Union

from builtin_interfaces.msg import Time

from msg_adapters._checks import real
from msg_adapters.errors import MessageError

#: Nanoseconds per second, the exclusive upper bound of ``Time.nanosec``.
NANOSEC_PER_SEC = 1_000_000_000
#: Largest ``Time.sec`` (an int32).
SEC_MAX = 2**31 - 1

#: A stamp argument: a ``builtin_interfaces/Time`` or seconds.
Stamp = Union[Time, float]


def seconds_to_time(t: float) -> Time:
    """
    Return the ``builtin_interfaces/Time`` of ``t`` seconds.

    Parameters
    ----------
    t : float
        Seconds, finite, in [0, 2**31 - 1]. Rounded to the nearest nanosecond.

    Raises
    ------
    MessageError
        If ``t`` is not a real number, not finite, negative or too large for ``Time.sec``.

    """
    msg = Time()
    _set_seconds(msg, t, 'Time')
    return msg


def time_to_seconds(stamp: Stamp) -> float:
    """
    Return a stamp in seconds, ``sec + nanosec / 1e9``.

    Parameters
    ----------
    stamp : builtin_interfaces.msg.Time or float
        A checked ``Time`` (``sec`` >= 0, ``nanosec`` < 1e9), or seconds (returned checked).

    Raises
    ------
    MessageError
        If the stamp is malformed, negative or not finite.

    """
    if isinstance(stamp, Time):
        sec, nanosec = _checked_time(stamp, 'Time')
        return sec + nanosec / NANOSEC_PER_SEC
    t = real(stamp, 'Time')
    if t < 0.0:
        raise MessageError('Time', f'negative time ({t!r} s)')
    return t


def write_stamp(target: Time, stamp: Stamp, where: str) -> None:
    """
    Write ``stamp`` into the ``Time`` message ``target`` (fields copied, never aliased).

    ``where`` names the target in errors, e.g. ``'Odometry.header.stamp'``.
    """
    if isinstance(stamp, Time):
        target.sec, target.nanosec = _checked_time(stamp, where)
    else:
        _set_seconds(target, stamp, where)


def _set_seconds(target: Time, t: object, where: str) -> None:
    t = real(t, where)
    if t < 0.0:
        raise MessageError(where, f'negative time ({t!r} s)')
    sec = math.floor(t)
    nanosec = round((t - sec) * 1e9)
    if nanosec >= NANOSEC_PER_SEC:
        sec += 1
        nanosec -= NANOSEC_PER_SEC
    if sec > SEC_MAX:
        raise MessageError(where, f'beyond the largest Time.sec, {SEC_MAX} ({t!r} s)')
    target.sec = sec
    target.nanosec = nanosec


def _checked_time(stamp: Time, where: str) -> Tuple[int, int]:
    sec = stamp.sec
    nanosec = stamp.nanosec
    if not isinstance(sec, int) or isinstance(sec, bool) or not 0 <= sec <= SEC_MAX:
        raise MessageError(f'{where}.sec', f'expected an integer in [0, {SEC_MAX}], got {sec!r}')
    if (not isinstance(nanosec, int) or isinstance(nanosec, bool)
            or not 0 <= nanosec < NANOSEC_PER_SEC):
        raise MessageError(f'{where}.nanosec',
                           f'expected an integer in [0, {NANOSEC_PER_SEC - 1}], got {nanosec!r}')
    return sec, nanosec
