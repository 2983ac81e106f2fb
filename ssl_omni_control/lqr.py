"""
Discrete LQR with integral action on the coupled wheel model (21) (report §6, MIMO design).

The design model is the exact ZOH discretization of eq. (26) at the control rate, augmented
with one integrator of the speed error per wheel and the loop delay of ``delay_steps``
control periods (see :mod:`ssl_omni_control.loop`)::

    x = [omega - omega_ref; z; u_{k-1}; ...; u_{k-d}],   x_{k+1} = A_aug x_k + B_aug u_k
    u = -K x,   J = Σ xᵀ Q x + uᵀ R u,   Q = diag(q_speed I, q_integral I, 0),   R = r_current I

A design that knows the delay keeps the light modes (the wheels-fighting mode of MODEL_NOTES
P2 has only J_eq) from ringing when commands and feedback travel over a network.

K comes from the discrete algebraic Riccati equation (scipy's ``solve_discrete_are``).
"""

import numpy as np
from scipy.linalg import solve_discrete_are

from ssl_omni_control.dynamics import OmniModel
from ssl_omni_control.loop import augmented_model, LoopGains, poles_as_json
from ssl_omni_control.params import LqrParams


def lqr_weights(count: int, lqr: LqrParams):
    """Return (Q, R) of the design for ``count`` wheels (no weight on the delay states)."""
    weights = np.concatenate((np.full(count, lqr.q_speed), np.full(count, lqr.q_integral),
                              np.zeros(count * lqr.delay_steps)))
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
    a_aug, b_aug = augmented_model(model, period, lqr.delay_steps)
    q, r = lqr_weights(count, lqr)
    gain, _ = discrete_lqr_gain(a_aug, b_aug, q, r)
    poles = np.linalg.eigvals(a_aug - b_aug @ gain)
    poles = poles[np.argsort(-np.abs(poles))]
    if not np.all(np.abs(poles) < 1.0):
        raise ValueError('the LQR design is not stable (a closed-loop pole on or outside the '
                         'unit circle)')
    states = ([f'speed_error_{i + 1}' for i in range(count)]
              + [f'integral_{i + 1}' for i in range(count)]
              + [f'command_{i + 1}_k-{step}' for step in range(1, lqr.delay_steps + 1)
                 for i in range(count)])
    details = {
        'states': states,
        'sign_convention': 'u = -K x, x = [omega - omega_ref (rad/s); '
                           'z = sum of T (omega_ref - omega) (rad); the last d commands (A)]',
        'delay_steps': lqr.delay_steps,
        'rate_hz': rate_hz,
        'A': a_aug.tolist(),
        'B': b_aug.tolist(),
        'Q': q.tolist(),
        'R': r.tolist(),
        'K': gain.tolist(),
        'K_speed': gain[:, :count].tolist(),
        'K_integral': gain[:, count:2 * count].tolist(),
        'K_delay': gain[:, 2 * count:].tolist(),
        'closed_loop_poles': poles_as_json(poles, period),
    }
    return LoopGains(mode='lqr', proportional=gain[:, :count],
                     integral=-gain[:, count:2 * count], period=period, details=details,
                     delay=gain[:, 2 * count:])
