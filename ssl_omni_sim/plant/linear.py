"""
The linear part of the plant in one mode and its exact flows (no ROS; numpy and scipy).

In a mode the linear effects sum to ``H omega' = -C_p omega + g u_p`` with ``C_p`` diagonal
(:class:`~ssl_omni_sim.plant.effects.base.LinearPart`), i.e. eq. (26)
``omega' = A_p omega + B u_p``, ``A_p = -H⁻¹ C_p``, ``B = g H⁻¹``, and ``theta' = omega``.
:class:`LinearMode` holds it with its exact discretizations (Van Loan), cached per step
size, and its modal closed form for any other duration. See ``docs/plant_numerics.md``.
"""

import math
from typing import Dict, Hashable, Optional, Sequence, Tuple

import numpy as np
from scipy.linalg import expm

from ssl_omni_sim.plant.effects.base import AffineGuards, LinearPart


def _phi_series(order: int) -> np.ndarray:
    """Coefficients of phi_order(x) = sum x^k / (k + order)!, highest power first."""
    return np.array([1.0 / math.factorial(k + order) for k in range(12)])[::-1]


_PHI1_SERIES, _PHI2_SERIES = _phi_series(1), _phi_series(2)


def phi_functions(x: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return phi1 = (e^x - 1)/x and phi2 = (e^x - 1 - x)/x², to full precision at any x."""
    small = np.abs(x) < 0.1
    safe = np.where(small, 1.0, x)
    phi1 = np.where(small, np.polyval(_PHI1_SERIES, x), np.expm1(safe) / safe)
    phi2 = np.where(small, np.polyval(_PHI2_SERIES, x), (np.expm1(safe) - safe) / safe ** 2)
    return phi1, phi2


def augmented_zoh(state: np.ndarray, inputs: np.ndarray, period: float) -> np.ndarray:
    """Return G, shape (2n, 2n): ``[omega(h); Δtheta] = G @ [omega(0); u]`` (Van Loan)."""
    n = state.shape[0]
    augmented = np.zeros((3 * n, 3 * n))
    augmented[:n, :n] = state
    augmented[:n, 2 * n:] = inputs
    augmented[n:2 * n, :n] = np.eye(n)
    exponential = expm(augmented * period)
    return np.block([[exponential[:n, :n], exponential[:n, 2 * n:]],
                     [exponential[n:2 * n, :n], exponential[n:2 * n, 2 * n:]]])


def gramians(system: np.ndarray, weights: np.ndarray, period: float) -> np.ndarray:
    """
    Return ``W_k = ∫₀ʰ exp(Fᵀt) Q_k exp(Ft) dt`` for each of ``weights`` (k, m, m).

    One matrix exponential of ``[[-Fᵀ, Q_1 .. Q_k], [0, diag(F, .., F)]] h`` (Van Loan 1978):
    ``W_k = exp(Fh)ᵀ X_k`` with ``X_k`` the k-th block of the upper right corner.
    """
    count, size, _ = weights.shape
    big = np.zeros(((count + 1) * size, (count + 1) * size))
    big[:size, :size] = -system.T
    for k in range(count):
        big[:size, (k + 1) * size:(k + 2) * size] = weights[k]
        big[(k + 1) * size:(k + 2) * size, (k + 1) * size:(k + 2) * size] = system
    exponential = expm(big * period)
    transition = exponential[size:2 * size, size:2 * size]
    return np.stack([transition.T @ exponential[:size, (k + 1) * size:(k + 2) * size]
                     for k in range(count)])


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def sum_linear_parts(parts: Sequence[LinearPart], names: Sequence[str],
                     count: int) -> Tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (damping, gain, scale, offset, powers) of a sum of linear parts.

    ``damping`` (n,) adds up in the order given; one part at most has an input (gain != 0);
    ``powers`` (len(names), 2n, 2n) holds each integral block's form (zero if none adds to it).

    Raises
    ------
    ValueError
        If two parts take the command, or a part adds a power to a block not in ``names``.

    """
    damping = parts[0].damping
    for part in parts[1:]:
        damping = damping + part.damping
    driven = [part for part in parts if part.gain != 0.0]
    if len(driven) > 1:
        raise ValueError('at most one effect may take the command in its linear part (the '
                         f'motor driver); {len(driven)} do')
    gain, scale, offset = ((driven[0].gain, driven[0].scale, driven[0].offset) if driven
                           else (0.0, np.zeros(count), np.zeros(count)))
    forms: Dict[str, np.ndarray] = {}
    for part in parts:
        for name, form in part.powers:
            if name not in names:
                raise ValueError(f'a linear part adds power to {name!r}, which is not an '
                                 f'integral block of the layout ({", ".join(names)})')
            forms[name] = form if name not in forms else forms[name] + form
    powers = np.stack([forms.get(name, np.zeros((2 * count, 2 * count))) for name in names])
    return damping, gain, scale, offset, powers


class LinearMode:
    """
    The linear part of one mode: ``omega' = A_p omega + B u_p``, ``theta' = omega``.

    Parameters
    ----------
    key : hashable
        The mode (one mode per modal effect).
    inertia : ndarray, shape (n, n)
        ``H`` of the base dynamics (symmetric positive definite).
    inertia_inv : ndarray, shape (n, n)
        ``H⁻¹``.
    parts : sequence of LinearPart
        The linear effects' parts in this mode (the base dynamics first).
    integral_names : sequence of str
        The layout's integral blocks, in order (the rows of :attr:`power_weights`).
    saturated : ndarray of bool, shape (n,)
        The driver's voltage-saturated wheels in this mode.
    emf_current : ndarray, shape (n,)
        ``s K N / R`` [A*s/rad]: the applied current is ``j = u_p - emf_current omega``.
    guards : AffineGuards, optional
        The modal effect's guards in affine form (the exact path needs them).

    """

    def __init__(self, key: Hashable, inertia: np.ndarray, inertia_inv: np.ndarray,
                 parts: Sequence[LinearPart], integral_names: Sequence[str],
                 saturated: np.ndarray, emf_current: np.ndarray,
                 guards: Optional[AffineGuards] = None):
        """Sum the parts and derive the mode's matrices (see the class)."""
        n = inertia.shape[0]
        self.code = key
        self.count = n
        damping, gain, scale, offset, self.power_weights = sum_linear_parts(
            parts, integral_names, n)
        self.damping = damping
        self.saturated = saturated
        self.any_saturated = bool(np.any(scale != 1.0) or np.any(offset != 0.0))
        self.keep = scale
        self.offset = offset
        self.emf_current = emf_current
        self.state = -inertia_inv * damping[np.newaxis, :]
        self.input = gain * inertia_inv
        # F of z' = F z, z = [omega; u]: the mode's eq. (26) with a constant input.
        self.system = np.zeros((2 * n, 2 * n))
        self.system[:n, :n] = self.state
        self.system[:n, n:] = self.input
        self.norm_state = float(np.abs(self.state).sum(axis=1).max())
        self.guards = guards
        self._inertia = inertia
        self._zoh: Dict[float, np.ndarray] = {}
        self._gramians: Dict[float, np.ndarray] = {}
        self._modal: Optional[Tuple[np.ndarray, ...]] = None
        #: The exact integrator's readout of a full step (rows, reach), built on first use.
        self.readout: Optional[Tuple[np.ndarray, float]] = None

    def effective_input(self, currents: np.ndarray) -> np.ndarray:
        """Return u_p [A]: the command on current-driven wheels, ±V_s / R on saturated ones."""
        if not self.any_saturated:
            return currents
        return self.keep * currents + self.offset

    def zoh(self, period: float) -> np.ndarray:
        """Return the cached :func:`augmented_zoh` of this mode at ``period`` [s]."""
        zoh = self._zoh.get(period)
        if zoh is None:
            zoh = self._zoh[period] = augmented_zoh(self.state, self.input, period)
        return zoh

    def gramians(self, period: float) -> np.ndarray:
        """Return the cached Gramians (k, 2n, 2n) of :attr:`power_weights` at ``period``."""
        result = self._gramians.get(period)
        if result is None:
            result = self._gramians[period] = gramians(self.system, self.power_weights, period)
        return result

    def reach(self, period: float) -> float:
        """
        Return ``h φ1(‖A‖∞ h)`` [s]: ``|omega(t) - omega(0)|∞ <= |omega'(0)|∞ h φ1``.

        For ``t <= h``, since ``omega'(t) = e^{A t} omega'(0)`` and
        ``‖e^{A t}‖∞ <= e^{‖A‖∞ t}``.
        """
        growth = self.norm_state * period
        return period * (math.expm1(growth) / growth if growth > 0.0 else 1.0)

    def modal(self) -> Tuple[np.ndarray, ...]:
        """
        Return (V, V⁻¹, lambda, V⁻¹B): ``A = V diag(lambda) V⁻¹``, real lambda <= 0.

        ``A = -H⁻¹ C`` with H symmetric positive definite and C diagonal >= 0 is similar to
        the symmetric ``-H^-½ C H^-½``, so the decomposition is real and well conditioned.
        """
        if self._modal is None:
            values, vectors = np.linalg.eigh(self._inertia)
            root = vectors @ np.diag(np.sqrt(values)) @ vectors.T
            root_inv = vectors @ np.diag(1.0 / np.sqrt(values)) @ vectors.T
            rates, basis = np.linalg.eigh(root_inv @ np.diag(self.damping) @ root_inv)
            right = root_inv @ basis
            left = basis.T @ root
            self._modal = (right, left, -rates, left @ self.input)
        return self._modal

    def flow(self, period: float) -> np.ndarray:
        """Return :meth:`zoh` for any ``period`` [s] (modal closed form, not cached)."""
        right, left, rates, left_input = self.modal()
        phi1, phi2 = phi_functions(rates * period)
        decay = np.exp(rates * period)
        one = period * phi1
        two = period * period * phi2
        n = self.count
        zoh = np.empty((2 * n, 2 * n))
        zoh[:n, :n] = (right * decay) @ left
        zoh[:n, n:] = (right * one) @ left_input
        zoh[n:, :n] = (right * one) @ left
        zoh[n:, n:] = (right * two) @ left_input
        return zoh

    def speeds(self, speeds: np.ndarray, inputs: np.ndarray,
               times: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return omega(t) and omega'(t), shape (n, len(times)), from ``speeds`` (exact)."""
        right, left, rates, left_input = self.modal()
        exponents = np.outer(rates, times)
        phi1, _ = phi_functions(exponents)
        modal = (np.exp(exponents) * (left @ speeds)[:, np.newaxis]
                 + times * phi1 * (left_input @ inputs)[:, np.newaxis])
        values = right @ modal
        return values, self.state @ values + (self.input @ inputs)[:, np.newaxis]
