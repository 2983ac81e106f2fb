"""
The wheel-speed feedback law both designs share, and its closed-loop analysis.

Both the per-wheel PI loops and the LQR come down to one discrete law at period T::

    e_k = E (omega_ref,k - omega_k)
    j_k = j_ff,k + K_p e_k + K_i z_k - Σ_m K_m j_{k-m},     z_{k+1} = z_k + T e_k

with K_p [A per rad/s], K_i [A per rad] and K_m [1] n-by-n matrices (diagonal for SISO, which
has no K_m). E is the error map: the identity, or for SISO's ``body_consistent`` feedback the
projector M M⁺ onto range(M), so the loops never see the wheels-fighting mode (P2). The
last sum is the LQR's compensation of a loop delay of d control periods
(``controller.lqr.delay_steps``): the commands still on their way to the motors, j_{k-1} ..
j_{k-d}. The plant in error coordinates is the exact ZOH model of eq. (21) behind that delay,
so the closed loop on the coupled model is ``x_{k+1} = (A_aug - B_aug K) x_k`` with
x = [omega - omega_ref; z; j_{k-1}; ...; j_{k-d}] and K = [K_p E, -K_i, K_1, ..., K_d].
"""

from dataclasses import dataclass, field
from typing import Dict, Tuple

import numpy as np

from ssl_omni_control.model.dynamics import OmniModel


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
    delay : ndarray, shape (n, d n)
        [K_1, ..., K_d] on the last d commands; shape (n, 0) for a design without delay.
    error_map : ndarray, shape (n, n)
        E of the module's law (default: the identity).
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
    delay: np.ndarray = None
    error_map: np.ndarray = None

    def __post_init__(self):
        count = np.shape(self.proportional)[0]
        if self.delay is None:
            object.__setattr__(self, 'delay', np.zeros((count, 0)))
        if self.error_map is None:
            object.__setattr__(self, 'error_map', np.eye(count))
        for name in ('proportional', 'integral', 'delay', 'error_map'):
            value = np.array(getattr(self, name), dtype=float)
            columns = value.shape[1] if value.ndim == 2 else -1
            if value.ndim != 2 or value.shape[0] != count or \
                    (name != 'delay' and columns != count) or columns % count:
                raise ValueError(f'{name} gain has the wrong shape {value.shape}')
            if not np.all(np.isfinite(value)):
                raise ValueError(f'{name} gain must be finite')
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def delay_steps(self) -> int:
        """Return d, the loop delay in control periods the design compensates."""
        return self.delay.shape[1] // self.delay.shape[0]


def augmented_model(model: OmniModel, period: float,
                    delay_steps: int = 0) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (A_aug, B_aug) of the error dynamics with integral and delay states, at ``period``.

    State [omega - omega_ref (n); z (n); j_{k-1}; ...; j_{k-d}], input the command j_k (n),
    which reaches the motors d periods later. For d = 0: A_aug = [[A_d, 0], [-T I, I]],
    B_aug = [[B_d], [0]], with (A_d, B_d) the exact ZOH of eq. (26); for d > 0, B_d acts on
    the oldest command and the newest enters a shift register.
    """
    state, inputs = model.discretized(1.0 / period, input_kind='current')
    return augment(state, inputs, period, delay_steps)


def augment(state: np.ndarray, inputs: np.ndarray, period: float,
            delay_steps: int = 0) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (A_aug, B_aug) of :func:`augmented_model` for a discrete model (A_d, B_d).

    ``state`` and ``inputs`` are square, of one size (n wheels, or the coordinates of a
    subspace of wheel speeds such as range(M)).
    """
    count = state.shape[0]
    size = (2 + delay_steps) * count
    a_aug = np.zeros((size, size))
    b_aug = np.zeros((size, count))
    a_aug[:count, :count] = state
    a_aug[count:2 * count, :count] = -period * np.eye(count)
    a_aug[count:2 * count, count:2 * count] = np.eye(count)
    if delay_steps == 0:
        b_aug[:count] = inputs
    else:
        a_aug[:count, size - count:] = inputs
        b_aug[2 * count:3 * count] = np.eye(count)
        for step in range(1, delay_steps):
            rows = slice((2 + step) * count, (3 + step) * count)
            a_aug[rows, (1 + step) * count:(2 + step) * count] = np.eye(count)
    return a_aug, b_aug


def closed_loop_poles(model: OmniModel, gains: LoopGains,
                      plant_delay: int = None) -> np.ndarray:
    """
    Return the discrete closed-loop poles of ``gains`` on the coupled model (21).

    ``plant_delay`` is the loop delay of the plant in control periods (default: the one the
    design assumed), so the robustness of a design to another delay can be checked.
    """
    count = model.wheel_count
    design = gains.delay_steps
    actual = design if plant_delay is None else plant_delay
    a_aug, b_aug = augmented_model(model, gains.period, max(design, actual))
    if actual != max(design, actual) or (actual == 0 and design > 0):
        a_aug, b_aug = _redirect_input(model, gains.period, a_aug, b_aug, actual, count)
    a_aug[count:2 * count, :count] = -gains.period * gains.error_map
    feedback = np.zeros((count, a_aug.shape[0]))
    feedback[:, :count] = gains.proportional @ gains.error_map
    feedback[:, count:2 * count] = -gains.integral
    feedback[:, 2 * count:2 * count + gains.delay.shape[1]] = gains.delay
    closed = a_aug - b_aug @ feedback
    # With E a projector, the integrators only ever hold range(E): restrict them to it (the
    # rest would be poles at 1 that no input reaches and no output sees).
    values, vectors = np.linalg.eigh((gains.error_map + gains.error_map.T) / 2.0)
    kept = vectors[:, values > 0.5]
    if kept.shape[1] < count:
        size = closed.shape[0]
        basis = np.zeros((size, size - count + kept.shape[1]))
        basis[:count, :count] = np.eye(count)
        basis[count:2 * count, count:count + kept.shape[1]] = kept
        rest = size - 2 * count
        basis[2 * count:, count + kept.shape[1]:] = np.eye(rest)
        closed = basis.T @ closed @ basis
    poles = np.linalg.eigvals(closed)
    return poles[np.argsort(-np.abs(poles))]


def _redirect_input(model, period, a_aug, b_aug, actual, count):
    """Make the plant take the command of ``actual`` periods ago from the shift register."""
    _, inputs = model.discretized(1.0 / period, input_kind='current')
    a_aug = a_aug.copy()
    b_aug = b_aug.copy()
    a_aug[:count, 2 * count:] = 0.0
    if actual == 0:
        b_aug[:count] = inputs
        b_aug[2 * count:3 * count] = np.eye(count)
    else:
        columns = slice((1 + actual) * count, (2 + actual) * count)
        a_aug[:count, columns] = inputs
    return a_aug, b_aug


def poles_as_json(poles: np.ndarray, period: float) -> Dict[str, object]:
    """Return discrete poles with their magnitude and equivalent continuous frequency."""
    continuous = np.log(poles.astype(complex)) / period
    return {
        'discrete_real': np.real(poles).tolist(),
        'discrete_imag': np.imag(poles).tolist(),
        'magnitude': np.abs(poles).tolist(),
        'natural_frequency_hz': (np.abs(continuous) / (2.0 * np.pi)).tolist(),
    }
