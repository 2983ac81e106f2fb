"""
Planar rigid motions (SE(2)) for integrating the pose of the robot in ``odom``.

The pose is ``[x, y, psi]`` in ``odom`` (REP-105); the twist ``[v, v_n, omega]`` is in
``base_link`` (REP-103). With ``g' = g xi^`` (a body twist), a twist held constant over a step
moves the robot on a circular arc: ``g(t + h) = g(t) exp(h xi^)``, the exact solution; a
varying twist gets the second Magnus term as well.
"""

import math
from typing import Tuple

#: Below this |angle| [rad] the arc functions use their Taylor series (error < 1e-17).
_SERIES_ANGLE = 1e-3


def wrap_angle(angle: float) -> float:
    """Return ``angle`` [rad] wrapped to [-pi, pi]."""
    return math.remainder(angle, 2.0 * math.pi)


def arc_coefficients(angle: float) -> Tuple[float, float]:
    """
    Return ``(sin(a) / a, (1 - cos(a)) / a)`` for the turned angle ``a`` [rad].

    These are the entries of the left Jacobian of SO(2) that maps the integrated body twist to
    the displacement in the start frame. Series near ``a = 0``.
    """
    if abs(angle) < _SERIES_ANGLE:
        square = angle * angle
        return 1.0 - square / 6.0 + square * square / 120.0, angle / 2.0 - angle * square / 24.0
    return math.sin(angle) / angle, (1.0 - math.cos(angle)) / angle


def advance_pose(pose: Tuple[float, float, float], forward: float, left: float, angle: float,
                 start_twist: Tuple[float, float, float], end_twist: Tuple[float, float, float],
                 period: float) -> Tuple[float, float, float]:
    """
    Return the pose after a step of ``g' = g xi^``, given the twist integrated over it.

    ``g(h) = g(0) exp(Ω)`` with the Magnus expansion ``Ω = ∫ xi dt + (h² / 12) [xi_0, xi_1]``
    (the second term is exact for a twist linear in time; higher terms are O(h⁵)). The
    bracket of se(2) has no rotation part; its translation part is ``w_0 J v_1 - w_1 J v_0``
    (``J`` turns by +90 degrees). For a constant twist the bracket is zero and the result is
    the exact circular arc; otherwise the update is fourth order.

    Parameters
    ----------
    pose : tuple of float, shape (3,)
        ``[x, y, psi]`` [m, m, rad] in ``odom`` at the start of the step.
    forward, left, angle : float
        ``∫ [v, v_n, omega] dt`` over the step [m, m, rad] (body frame).
    start_twist, end_twist : tuple of float, shape (3,)
        Body twists ``[v, v_n, omega]`` [m/s, m/s, rad/s] at the start and the end.
    period : float
        Step length h [s].

    Returns
    -------
    tuple of float, shape (3,)
        The new ``[x, y, psi]``; psi wrapped to [-pi, pi].

    """
    v0, n0, w0 = start_twist
    v1, n1, w1 = end_twist
    factor = period * period / 12.0
    forward += factor * (w1 * n0 - w0 * n1)
    left += factor * (w0 * v1 - w1 * v0)
    sine_term, cosine_term = arc_coefficients(angle)
    step_x = sine_term * forward - cosine_term * left
    step_y = cosine_term * forward + sine_term * left
    x, y, heading = pose
    cos_h, sin_h = math.cos(heading), math.sin(heading)
    return (x + cos_h * step_x - sin_h * step_y, y + sin_h * step_x + cos_h * step_y,
            math.remainder(heading + angle, 2.0 * math.pi))
