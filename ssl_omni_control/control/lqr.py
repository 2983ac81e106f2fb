"""
Discrete LQR with integral action on the coupled wheel model (21) (report §6, MIMO design).

The design model is the exact ZOH discretization of eq. (26) at the control rate, augmented
with one integrator of the speed error per wheel and the loop delay of ``delay_steps``
control periods (see :mod:`ssl_omni_control.control.loop`)::

    x = [omega - omega_ref; z; u_{k-1}; ...; u_{k-d}],   x_{k+1} = A_aug x_k + B_aug u_k
    u = -K x,   J = Σ xᵀ Q x + uᵀ R u,   Q = diag(q_speed I, q_integral I, 0),   R = r_current I

A design that knows the delay keeps the light modes (the wheels-fighting mode of MODEL_NOTES
P2 has only J_eq) from ringing when commands and feedback travel over a network. By default
(``controller.lqr.feedback: body_consistent``) the design leaves that mode out altogether and
acts on the body's three modes only (see :func:`design_lqr`): a loop whose delay grows beyond
the design (a starved CPU, a congested link) then still has no fast mode to ring in.

K comes from the discrete algebraic Riccati equation (scipy's ``solve_discrete_are``).
"""

import numpy as np
from scipy.linalg import solve_discrete_are

from ssl_omni_control.control.loop import augment, LoopGains, poles_as_json
from ssl_omni_control.control.schema import LqrParams
from ssl_omni_control.model.dynamics import OmniModel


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


def range_basis(model: OmniModel) -> np.ndarray:
    """
    Return an orthonormal basis U of range(M) in wheel space, shape (n, 3) (eq. 2).

    U Uᵀ = M M⁺ = I - P (MODEL_NOTES P2). H_j and C_j of eq. (21) map range(M) into itself
    and null(Mᵀ) into itself (H_r vanishes on null(Mᵀ)), so in the basis [U, U_null] the
    wheel dynamics, and their exact ZOH, are block diagonal: the body's modes and the
    wheels-fighting modes evolve apart.
    """
    left, _, _ = np.linalg.svd(model.M, full_matrices=False)
    return left


def design_lqr(model: OmniModel, lqr: LqrParams, rate_hz: float) -> LoopGains:
    """
    Return the LQR gains for ``model`` at ``rate_hz``, with the design's matrices.

    With ``lqr.feedback == 'full'`` the design is on all n wheel modes. With
    ``'body_consistent'`` (for n > 3 wheels) it is on the body's modes alone: the same
    weights on the model restricted to range(M), in the coordinates a = Uᵀ omega of
    :func:`range_basis`, lifted back as K = U K_a Uᵀ per block. Since the model is block
    diagonal in [U, U_null] and Q, R are multiples of the identity, K_a is exactly the
    range block of the full design; what is dropped is the feedback on the fighting modes,
    which keeps no current in them and leaves them to their own damping (B_eq, and the
    back-EMF under a voltage-limited driver).
    """
    count = model.wheel_count
    period = 1.0 / rate_hz
    state, inputs = model.discretized(rate_hz, input_kind='current')
    reduced = lqr.feedback == 'body_consistent' and count > 3
    basis = range_basis(model) if reduced else np.eye(count)
    size = basis.shape[1]
    a_aug, b_aug = augment(basis.T @ state @ basis, basis.T @ inputs @ basis, period,
                           lqr.delay_steps)
    q, r = lqr_weights(size, lqr)
    gain, _ = discrete_lqr_gain(a_aug, b_aug, q, r)
    poles = np.linalg.eigvals(a_aug - b_aug @ gain)
    poles = poles[np.argsort(-np.abs(poles))]
    if not np.all(np.abs(poles) < 1.0):
        raise ValueError('the LQR design is not stable (a closed-loop pole on or outside the '
                         'unit circle)')
    # Lift every (size x size) block back to wheel space: K = U K_a Uᵀ.
    blocks = [basis @ gain[:, i * size:(i + 1) * size] @ basis.T
              for i in range(gain.shape[1] // size)]
    lifted = np.hstack(blocks)
    states = ([f'speed_error_{i + 1}' for i in range(count)]
              + [f'integral_{i + 1}' for i in range(count)]
              + [f'command_{i + 1}_k-{step}' for step in range(1, lqr.delay_steps + 1)
                 for i in range(count)])
    details = {
        'states': states,
        'sign_convention': 'u = -K x, x = [omega - omega_ref (rad/s); '
                           'z = sum of T (omega_ref - omega) (rad); the last d commands (A)]',
        'feedback': lqr.feedback,
        'design_space': ('range(M): a = U^T omega, U an orthonormal basis of range(M); A, B, '
                         'Q, R and K_design are of that design, K = U K_design U^T per block'
                         if reduced else 'wheel speeds (U = I)'),
        'delay_steps': lqr.delay_steps,
        'rate_hz': rate_hz,
        'A': a_aug.tolist(),
        'B': b_aug.tolist(),
        'Q': q.tolist(),
        'R': r.tolist(),
        'U': basis.tolist(),
        'K_design': gain.tolist(),
        'K': lifted.tolist(),
        'K_speed': lifted[:, :count].tolist(),
        'K_integral': lifted[:, count:2 * count].tolist(),
        'K_delay': lifted[:, 2 * count:].tolist(),
        'closed_loop_poles': poles_as_json(poles, period),
    }
    return LoopGains(mode='lqr', proportional=lifted[:, :count],
                     integral=-lifted[:, count:2 * count], period=period, details=details,
                     delay=lifted[:, 2 * count:], error_map=basis @ basis.T)
