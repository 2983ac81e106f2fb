"""
Discrete LQR with integral action on the coupled wheel model (21) (report §6, MIMO design).

The design model is the exact ZOH discretization of eq. (26) at the control rate, augmented
with one integrator of the speed error per wheel (see :mod:`ssl_omni_control.loop`)::

    x = [omega - omega_ref; z],   x_{k+1} = A_aug x_k + B_aug u_k,   u = -K x
    J = Σ xᵀ Q x + uᵀ R u,   Q = diag(q_speed I, q_integral I),   R = r_current I

K comes from the discrete algebraic Riccati equation (scipy's ``solve_discrete_are``).
"""

import numpy as np
from scipy.linalg import solve_discrete_are

from ssl_omni_control.dynamics import OmniModel
from ssl_omni_control.loop import augmented_model, LoopGains, poles_as_json
from ssl_omni_control.params import LqrParams


def lqr_weights(count: int, lqr: LqrParams):
    """Return (Q, R) of the design for ``count`` wheels."""
    weights = np.concatenate((np.full(count, lqr.q_speed), np.full(count, lqr.q_integral)))
    return np.diag(weights), lqr.r_current * np.eye(count)


def discrete_lqr_gain(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray):
    """Return (K, P): the gain of u = -K x minimising Σ xᵀQx + uᵀRu, and the DARE solution."""
    riccati = solve_discrete_are(a, b, q, r)
    gain = np.linalg.solve(r + b.T @ riccati @ b, b.T @ riccati @ a)
    return gain, riccati


def design_lqr(model: OmniModel, lqr: LqrParams, rate_hz: float) -> LoopGains:
    """Return the LQR gains for ``model`` at ``rate_hz``, with the design's matrices."""
    count = model.wheel_count
    period = 1.0 / rate_hz
    a_aug, b_aug = augmented_model(model, period)
    q, r = lqr_weights(count, lqr)
    gain, _ = discrete_lqr_gain(a_aug, b_aug, q, r)
    poles = np.linalg.eigvals(a_aug - b_aug @ gain)
    poles = poles[np.argsort(-np.abs(poles))]
    if not np.all(np.abs(poles) < 1.0):
        raise ValueError('the LQR design is not stable (a closed-loop pole on or outside the '
                         'unit circle)')
    states = ([f'speed_error_{i + 1}' for i in range(count)]
              + [f'integral_{i + 1}' for i in range(count)])
    details = {
        'states': states,
        'sign_convention': 'u = -K x, x = [omega - omega_ref (rad/s); '
                           'z = sum of T (omega_ref - omega) (rad)]',
        'rate_hz': rate_hz,
        'A': a_aug.tolist(),
        'B': b_aug.tolist(),
        'Q': q.tolist(),
        'R': r.tolist(),
        'K': gain.tolist(),
        'K_speed': gain[:, :count].tolist(),
        'K_integral': gain[:, count:].tolist(),
        'closed_loop_poles': poles_as_json(poles, period),
    }
    return LoopGains(mode='lqr', proportional=gain[:, :count], integral=-gain[:, count:],
                     period=period, details=details)
