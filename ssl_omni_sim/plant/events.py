"""
Event location: the first time a guard crosses zero on a piece of the solution (scipy).

Between samples of the solution (values and time derivatives of the guards), each guard is
screened with a rigorous bound of its cubic Hermite interpolant; a guard that may cross is
interpolated (:class:`scipy.interpolate.CubicHermiteSpline`), the interpolant's extrema and
end beyond the boundary are checked on the solution itself, and the crossing is located on
the solution with :func:`scipy.optimize.brentq`. See ``docs/plant_numerics.md`` for what a
missed crossing and return within one interval can cost.
"""

from typing import Callable, Optional, Tuple

import numpy as np
from scipy.interpolate import CubicHermiteSpline
from scipy.optimize import brentq

#: Relative width of the bracket that ends the switch-time search.
TIME_TOLERANCE = 4.0 * np.finfo(float).eps
#: Longest interval [s] that one cubic Hermite screen may span.
CHECK_INTERVAL = 1e-3


def first_crossing(times: np.ndarray, values: np.ndarray, rates: np.ndarray,
                   tolerance: np.ndarray,
                   guard_at: Callable[[float, int], float]) -> Optional[Tuple[float, int]]:
    """
    Return (time [s], guard) of the first crossing ``g < -tolerance``, or None.

    Parameters
    ----------
    times : ndarray, shape (k + 1,)
        Sample times of the piece, ascending, from its start.
    values, rates : ndarray, shape (k + 1, g)
        The guards and their time derivatives at ``times``.
    tolerance : ndarray, shape (g,)
        How far past zero a guard must be to count as crossed.
    guard_at : callable
        ``guard_at(t, i)``: guard ``i`` on the solution at time t (within the piece).

    Returns
    -------
    tuple of (float, int) or None
        The crossing time (within ``TIME_TOLERANCE`` of the piece length) and the guard.

    """
    lengths = np.diff(times)[:, np.newaxis]
    start_slopes, end_slopes = rates[:-1] * lengths, rates[1:] * lengths
    # The cubic is the chord plus at most (4/27)(|m0| + |m1|): a bound on each interval.
    bound = (np.maximum(-values[:-1], -values[1:])
             + (4.0 / 27.0) * (np.abs(start_slopes) + np.abs(end_slopes)))
    flagged = bound > tolerance
    for interval in np.flatnonzero(flagged.any(axis=1)).tolist():
        guards = np.flatnonzero(flagged[interval])
        found = _crossing_in_interval(times[interval:interval + 2],
                                      values[interval:interval + 2, guards],
                                      rates[interval:interval + 2, guards],
                                      tolerance[guards], guards, float(times[-1]), guard_at)
        if found is not None:
            return found
    return None


def _crossing_in_interval(times: np.ndarray, values: np.ndarray, rates: np.ndarray,
                          tolerance: np.ndarray, guards: np.ndarray, span: float,
                          guard_at: Callable[[float, int],
                                             float]) -> Optional[Tuple[float, int]]:
    """Return the first crossing of ``guards`` inside one interval (see first_crossing)."""
    start, end = float(times[0]), float(times[1])
    spline = CubicHermiteSpline(times, values, rates)
    extrema = spline.derivative().roots(extrapolate=False)     # one array per column
    width = TIME_TOLERANCE * max(span, CHECK_INTERVAL)
    best = None
    for column, guard in enumerate(guards.tolist()):
        level = -float(tolerance[column])
        points = sorted(float(point) for point in extrema[column] if start < point < end)
        points = [point for point in points if spline(point)[column] < level]
        if values[1, column] < level:
            points.append(end)
        for point in points:
            value = float(values[1, column]) if point == end else guard_at(point, guard)
            if not value < level:
                continue            # the cubic's false alarm: try the next point
            if values[0, column] < level:
                time = start
            else:
                time = brentq(lambda t: guard_at(t, guard) - level, start, point, xtol=width,
                              rtol=TIME_TOLERANCE)
            if best is None or time < best[0]:
                best = (time, guard)
            break
    return best
