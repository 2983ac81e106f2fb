"""
The wheel-speed feedback law both designs share, and its closed-loop analysis.

Both the per-wheel PI loops and the LQR come down to one discrete law at period T::

    e_k = omega_ref,k - omega_k
    j_k = j_ff,k + K_p e_k + K_i z_k,     z_{k+1} = z_k + T e_k

with K_p [A per rad/s] and K_i [A per rad] n-by-n matrices (diagonal for SISO). The plant in
error coordinates is the exact ZOH model of eq. (21), so the closed loop on the coupled model is
``x_{k+1} = (A_aug - B_aug K) x_k`` with x = [omega - omega_ref; z] and K = [K_p, -K_i].
"""

from dataclasses import dataclass, field
from typing import Dict, Tuple

import numpy as np

from ssl_omni_control.dynamics import OmniModel


@dataclass(frozen=True)
class LoopGains:
    """
    Gains of one design, ready to run.

    Attributes
    ----------
    mode : str
        ``'siso'`` or ``'lqr'``.
    proportional, integral : ndarray, shape (n, n)
        K_p [A*s/rad] and K_i [A/rad] of the module's law.
    period : float
        Control period T [s] the gains were designed for.
    details : dict
        Design-specific figures for reports (JSON-ready).

    """

    mode: str
    proportional: np.ndarray
    integral: np.ndarray
    period: float
    details: Dict[str, object] = field(default_factory=dict, compare=False)

    def __post_init__(self):
        for name in ('proportional', 'integral'):
            value = np.array(getattr(self, name), dtype=float)
            if value.ndim != 2 or value.shape[0] != value.shape[1]:
                raise ValueError(f'{name} gain must be a square matrix, got {value.shape}')
            if not np.all(np.isfinite(value)):
                raise ValueError(f'{name} gain must be finite')
            value.setflags(write=False)
            object.__setattr__(self, name, value)


def augmented_model(model: OmniModel, period: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (A_aug, B_aug) of the error dynamics with integral states, at ``period``.

    State [omega - omega_ref (n); z (n)], input the feedback current (n): A_aug =
    [[A_d, 0], [-T I, I]], B_aug = [[B_d], [0]], with (A_d, B_d) the exact ZOH of eq. (26).
    """
    count = model.wheel_count
    state, inputs = model.discretized(1.0 / period, input_kind='current')
    a_aug = np.block([[state, np.zeros((count, count))],
                      [-period * np.eye(count), np.eye(count)]])
    b_aug = np.vstack((inputs, np.zeros((count, count))))
    return a_aug, b_aug


def closed_loop_poles(model: OmniModel, gains: LoopGains) -> np.ndarray:
    """Return the 2n discrete closed-loop poles of ``gains`` on the coupled model (21)."""
    a_aug, b_aug = augmented_model(model, gains.period)
    feedback = np.hstack((gains.proportional, -gains.integral))
    poles = np.linalg.eigvals(a_aug - b_aug @ feedback)
    return poles[np.argsort(-np.abs(poles))]


def poles_as_json(poles: np.ndarray, period: float) -> Dict[str, object]:
    """Return discrete poles with their magnitude and equivalent continuous frequency."""
    continuous = np.log(poles.astype(complex)) / period
    return {
        'discrete_real': np.real(poles).tolist(),
        'discrete_imag': np.imag(poles).tolist(),
        'magnitude': np.abs(poles).tolist(),
        'natural_frequency_hz': (np.abs(continuous) / (2.0 * np.pi)).tolist(),
    }
