"""
Per-wheel PI loops corrected for the inertia the motor really accelerates (report §6, eq. 22).

Each wheel is taken alone: I ω' + B_eq ω = k_j j, with I = I'_d (``inertia: corrected``, the
diagonal of H_j, eq. 22) or I = J_eq (``motor_only``, what a loop that ignores the robot's mass
assumes). A PI law j = K_p e + K_i ∫e places the poles of that model at
s² + 2ζω_n s + ω_n² = 0, so (closed form)::

    K_p = (2 ζ ω_n I - B_eq) / k_j,    K_i = ω_n² I / k_j.

``feedback: body_consistent`` (the default) runs each loop on the wheel speed the body twist
implies, (M M⁺ ω)_i, instead of the raw one: the wheels-fighting mode of MODEL_NOTES P2 (only
J_eq of inertia, where these loops are 4x faster than designed and go unstable with two
periods of loop delay) is then left to its own damping and gets no feedback current.
``feedback: raw`` is the report's loop as printed.
"""

import cmath
import math
from typing import Tuple

import numpy as np

from ssl_omni_control.control.loop import closed_loop_poles, LoopGains, poles_as_json
from ssl_omni_control.control.schema import SisoParams
from ssl_omni_control.model.dynamics import OmniModel


def siso_design_inertia(model: OmniModel, inertia: str) -> np.ndarray:
    """Return the inertia [kg*m²] each wheel's loop is designed for: I'_d or J_eq."""
    if inertia == 'corrected':
        return np.array(model.I_d_prime)
    if inertia == 'motor_only':
        return np.full(model.wheel_count, model.J_eq)
    raise ValueError(f"inertia must be 'corrected' or 'motor_only', got {inertia!r}")


def inertia_corrected_pi_gains(inertia: np.ndarray, damping: float, gain: float,
                               bandwidth_hz: float,
                               damping_ratio: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (K_p, K_i) per wheel placing the poles of I ω' + B ω = k j under PI control.

    Parameters
    ----------
    inertia : ndarray, shape (n,)
        Inertia each loop is designed for [kg*m²].
    damping : float
        Viscous friction B_eq [N*m*s/rad].
    gain : float
        Torque per ampere k_j [N*m/A].
    bandwidth_hz, damping_ratio : float
        Natural frequency ω_n / 2π [Hz] and damping ratio ζ of the closed loop.

    """
    natural = 2.0 * math.pi * bandwidth_hz
    inertia = np.asarray(inertia, dtype=float)
    proportional = (2.0 * damping_ratio * natural * inertia - damping) / gain
    integral = natural ** 2 * inertia / gain
    if np.any(proportional < 0.0):
        raise ValueError('the bandwidth is too low for the friction: K_p would be negative')
    return proportional, integral


def design_siso(model: OmniModel, siso: SisoParams, rate_hz: float) -> LoopGains:
    """Return the per-wheel PI gains (designed, or hand-set when ``siso.kp`` is given)."""
    design_inertia = siso_design_inertia(model, siso.inertia)
    if siso.kp:
        proportional = np.array(siso.kp, dtype=float)
        integral = np.array(siso.ki, dtype=float)
        source = 'hand-set'
    else:
        proportional, integral = inertia_corrected_pi_gains(
            design_inertia, model.B_eq, model.k_j, siso.bandwidth_hz, siso.damping)
        source = 'designed'
    natural = 2.0 * math.pi * siso.bandwidth_hz
    # The roots of s² + 2 zeta w_n s + w_n²: a complex pair below critical damping, two real
    # poles above it.
    spread = natural * cmath.sqrt(siso.damping ** 2 - 1.0)
    roots = (-siso.damping * natural + spread, -siso.damping * natural - spread)
    # The error each loop sees: e = omega_ref - omega, or its part in range(M).
    seen = (np.eye(model.wheel_count) - model.null_projector
            if siso.feedback == 'body_consistent' else np.eye(model.wheel_count))
    gains = LoopGains(mode='siso', proportional=np.diag(proportional),
                      integral=np.diag(integral), period=1.0 / rate_hz, error_map=seen)
    details = {
        'source': source,
        'inertia': siso.inertia,
        'feedback': siso.feedback,
        'design_inertia': design_inertia.tolist(),
        'kp': proportional.tolist(),
        'ki': integral.tolist(),
        'bandwidth_hz': siso.bandwidth_hz,
        'damping': siso.damping,
        'design_poles_continuous': [[root.real, root.imag] for root in roots],
        'closed_loop_poles_coupled': poles_as_json(closed_loop_poles(model, gains),
                                                   gains.period),
    }
    return LoopGains(mode='siso', proportional=gains.proportional, integral=gains.integral,
                     period=gains.period, details=details, error_map=seen)
