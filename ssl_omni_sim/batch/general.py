"""
The general integrator of the wheel-state models for N robots at once (numpy).

The single plant integrates ``seed`` with dry friction and ``rigid_body`` with
:class:`~ssl_omni_sim.plant.integrators.general.GeneralIntegrator`: integrating-factor RK4
(Lawson) on fixed sub-steps, the linear part of eq. (21) behind the current-driven motor
driver (eq. 26) exact and only the nonlinear remainder

    N(omega) = H_j⁻¹ [-T_c tanh(omega / coulomb_speed) + (spin · omega) K omega]

approximated (dry friction, ``T_c tanh(omega / plant.coulomb_speed)``; the velocity-product
term of MODEL_NOTES E3, ``-r (M⁺)ᵀ c(r M⁺ omega)`` = ``w K omega``,
:class:`~ssl_omni_sim.plant.effects.VelocityProduct`). :class:`BatchGeneral` is that scheme
with the same stages, the same sub-step rule and the same energy quadrature, one array
operation per term for the whole batch, every constant per robot (``K = 0`` for ``seed``,
``T_c = 0`` without dry friction).

It covers the current-driven mode only. Like the single integrator, it screens each
voltage-limited robot's sub-step for a driver mode switch with the cubic Hermite bound of
the guards at its two ends (:mod:`ssl_omni_sim.plant.events`); a robot whose step may switch
is flagged, and the plant steps it alone on its own single-robot integrator.
"""

import math
from typing import NamedTuple, Sequence

import numpy as np

from ssl_omni_control.model.dynamics import coulomb_torque, OmniModel
from ssl_omni_sim.plant.effects.driver import BOUNDARY_TOLERANCE
from ssl_omni_sim.plant.integrators.general import STIFF_STEP_LIMIT

#: The bound of a cubic Hermite interpolant's excursion between its ends, per unit of step
#: and slope (the single integrator's ``_HERMITE_BOUND``).
HERMITE_BOUND = 4.0 / 27.0
#: RK4's weights of stages 2 to 4 (times h/6): the energy quadrature's.
_LATER_WEIGHTS = np.array([2.0, 2.0, 1.0])


def _apply(matrices: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Return ``matrices[i] @ vectors[i]`` for every robot: (N, a, b) by (N, b)."""
    return np.einsum('nij,nj->ni', matrices, vectors)


def velocity_product_matrices(models: Sequence[OmniModel]):
    """
    Return (spin, K), shapes (N, n) and (N, n, n): the E3 torque is ``(spin · w) K w``.

    ``spin`` is the third row of ``r M⁺`` and ``K = -m (r M⁺)ᵀ S (r M⁺)`` with
    ``S = [[0, -1, -x_cm], [1, 0, -y_cm], [x_cm, y_cm, 0]]`` (as
    :class:`~ssl_omni_sim.plant.effects.VelocityProduct`); ``K = 0`` for robots whose
    ``plant.model`` is not ``rigid_body``.
    """
    spins, products = [], []
    for model in models:
        twist_map = model.wheel_radius * np.asarray(model.M_pinv)
        robot = model.params.robot
        x_cm, y_cm = robot.com_offset
        skew = np.array([[0.0, -1.0, -x_cm], [1.0, 0.0, -y_cm], [x_cm, y_cm, 0.0]])
        product = -robot.mass * twist_map.T @ skew @ twist_map
        if model.params.plant.model != 'rigid_body':
            product = np.zeros_like(product)
        spins.append(twist_map[2])
        products.append(product)
    return np.array(spins), np.array(products)


def substep_counts(models: Sequence[OmniModel], inverse_inertia: np.ndarray, period: float,
                   max_substep: float) -> np.ndarray:
    """
    Return each robot's sub-steps per plant step, shape (N,), as the single integrator's.

    The sub-step is at most ``max_substep`` and keeps ``stiffness rate * sub-step <=``
    :data:`~ssl_omni_sim.plant.integrators.general.STIFF_STEP_LIMIT`, the stiffness rate
    being ``T_c / coulomb_speed`` times the largest eigenvalue of ``H_j⁻¹`` [1/s].
    """
    counts = []
    for model, inverse in zip(models, inverse_inertia):
        torque = coulomb_torque(model.params.motor, model.params.wheel)
        stiffness = torque / model.params.plant.coulomb_speed if torque > 0.0 else 0.0
        rate = stiffness * float(np.linalg.eigvalsh(inverse).max())
        longest = max_substep
        if rate > 0.0:
            longest = min(longest, STIFF_STEP_LIMIT / rate)
        counts.append(max(1, math.ceil(period / longest - 1e-9)))
    return np.array(counts)


class GeneralStep(NamedTuple):
    """
    One plant step of the batch on :class:`BatchGeneral`.

    Attributes
    ----------
    pieces : list of (ndarray (N,), ndarray (N, n), ndarray (N, n))
        Per sub-step: its length [s] (0 for a robot with fewer sub-steps), Δtheta [rad] and
        omega_w at its end [rad/s].
    speeds, travel : ndarray, shape (N, n)
        omega_w at the end [rad/s] and Δtheta over the step [rad].
    electrical, copper : ndarray, shape (N,)
        The step's electrical energy and copper loss [J].
    located : ndarray of bool, shape (N,)
        Robots whose step may switch a driver mode (to be stepped alone).

    """

    pieces: list
    speeds: np.ndarray
    travel: np.ndarray
    electrical: np.ndarray
    copper: np.ndarray
    located: np.ndarray


class BatchGeneral:
    """
    Integrating-factor RK4 of the wheel-state models for the batch (see the module).

    Parameters
    ----------
    models : sequence of OmniModel, length N
        The robots (``seed`` or ``rigid_body``, dry friction or not).
    state, inputs : ndarray, shape (N, n, n)
        A and B of eq. (26) in the current-driven mode (``wheel_state_space``).
    inverse_inertia : ndarray, shape (N, n, n)
        ``H_j⁻¹``.
    period : float
        The plant step [s].
    max_substep : float
        Longest sub-step [s] (the single plant's ``max_substep``).
    zoh : callable
        ``zoh(state, inputs, periods)`` -> G (N, 2n, 2n) of :func:`batched_augmented_zoh`.

    """

    def __init__(self, models: Sequence[OmniModel], state: np.ndarray, inputs: np.ndarray,
                 inverse_inertia: np.ndarray, period: float, max_substep: float, zoh):
        """Derive the sub-steps, the flows and the remainder's constants per robot."""
        self.count = len(models)
        self.wheel_count = n = state.shape[1]
        self._state, self._inputs = state, inputs
        self._inverse = inverse_inertia
        self.substeps = substep_counts(models, inverse_inertia, period, max_substep)
        self._most = int(self.substeps.max())
        self.period = period
        self._length = period / self.substeps                          # h per robot [s]
        self._full = zoh(state, inputs, self._length)
        self._half = zoh(state, inputs, 0.5 * self._length)
        # The transport of a remainder on the speeds' rows: [e^{At}; ∫ e^{As} ds] k.
        self._carry_full = self._full[:, :, :n].copy()
        self._carry_half = self._half[:, :, :n].copy()
        self._torque = np.array([coulomb_torque(m.params.motor, m.params.wheel)
                                 for m in models])
        self._dry = self._torque > 0.0
        self._inverse_speed = 1.0 / np.array([m.params.plant.coulomb_speed for m in models])
        self._spin, self._product = velocity_product_matrices(models)
        self._rigid = np.array([m.params.plant.model == 'rigid_body' for m in models])

    def remainder(self, speeds: np.ndarray) -> np.ndarray:
        """Return N(omega) [rad/s²], shape (N, n): the nonlinear effects through H_j⁻¹."""
        torque = np.zeros_like(speeds)
        if self._dry.any():
            torque -= self._torque[:, None] * np.tanh(speeds * self._inverse_speed[:, None])
        if self._rigid.any():
            spin = np.einsum('ni,ni->n', self._spin, speeds)
            torque += spin[:, None] * _apply(self._product, speeds)
        return _apply(self._inverse, torque)

    def step(self, speeds: np.ndarray, command: np.ndarray, modal: np.ndarray,
             half_band: np.ndarray, input_factor: np.ndarray, emf: np.ndarray,
             resistance: np.ndarray) -> GeneralStep:
        """
        Integrate one plant step of every robot from ``speeds`` under ``command`` [A].

        ``modal`` flags the voltage-limited robots, ``half_band`` their ``V_s / (K N)``,
        ``input_factor`` ``R / (K N)``, ``emf`` ``K N`` and ``resistance`` R, shapes (N,).
        """
        n = self.wheel_count
        stimulus = np.concatenate((speeds, command), axis=1)
        travel = np.zeros_like(speeds)
        electrical = np.zeros(self.count)
        squares = np.einsum('ni,ni->n', command, command)
        located = np.zeros(self.count, bool)
        pieces = []
        screen = bool(modal.any())
        if screen:
            deviation = speeds + input_factor[:, None] * command
            located |= modal & (np.abs(deviation) > half_band[:, None]).any(axis=1)
        start_k = self.remainder(speeds)
        for index in range(self._most):
            active = index < self.substeps
            length = np.where(active, self._length, 0.0)
            end, stages, end_k = self._lawson(stimulus, start_k)
            if screen:
                located |= modal & active & self._may_switch(stimulus, end, start_k, end_k,
                                                             command, half_band,
                                                             input_factor)
            angle = np.where(active[:, None], end[:, n:], 0.0)
            new_speeds = np.where(active[:, None], end[:, :n], stimulus[:, :n])
            # The electrical book: the exact integral on the free response plus the RK4
            # quadrature of the remainder's change, as the single integrator's _book.
            free, changed = stages
            quadrature = (changed - free)[:, :n] @ _LATER_WEIGHTS
            speed_integral = free[:, n:, 2] + (length / 6.0)[:, None] * quadrature
            electrical += np.where(active, emf * np.einsum('ni,ni->n', command,
                                                           speed_integral), 0.0)
            travel += angle
            pieces.append((length, angle, new_speeds))
            stimulus = np.concatenate((new_speeds, command), axis=1)
            start_k = np.where(active[:, None], end_k, start_k)
        copper = resistance * squares * self.period
        electrical += copper
        return GeneralStep(pieces, stimulus[:, :n], travel, electrical, copper, located)

    def _lawson(self, stimulus: np.ndarray, k1: np.ndarray):
        """
        One Lawson RK4 sub-step of every robot from ``[omega; u]`` with N(omega) = ``k1``.

        Returns the end ``[omega; Δtheta]`` (N, 2n); (free, stages), each (N, 2n, 3): the
        free response at h/2, h/2, h and the stages 2 to 4 (the quadrature's points); and
        N at the end.
        """
        n = self.wheel_count
        h = self._length[:, None]
        full = _apply(self._full, stimulus)
        half = _apply(self._half, stimulus)
        stage2 = half + (0.5 * h) * _apply(self._carry_half, k1)
        k2 = self.remainder(stage2[:, :n])
        stage3 = half.copy()
        stage3[:, :n] += (0.5 * h) * k2
        k3 = self.remainder(stage3[:, :n])
        stage4 = full + h * _apply(self._carry_half, k3)
        k4 = self.remainder(stage4[:, :n])
        end = full + (h / 6.0) * (_apply(self._carry_full, k1)
                                  + _apply(self._carry_half, 2.0 * (k2 + k3))
                                  + np.concatenate((k4, np.zeros_like(k4)), axis=1))
        free = np.stack((half, half, full), axis=2)
        changed = np.stack((stage2, stage3, stage4), axis=2)
        return end, (free, changed), self.remainder(end[:, :n])

    def _may_switch(self, stimulus: np.ndarray, end: np.ndarray, start_k: np.ndarray,
                    end_k: np.ndarray, command: np.ndarray, half_band: np.ndarray,
                    input_factor: np.ndarray) -> np.ndarray:
        """
        Return the robots whose sub-step the Hermite screen cannot prove free of a switch.

        The current-driven guards ``V_s/(K N) ∓ d`` (d = omega + (R / K N) u) and their
        rates ``∓ omega'`` at both ends: a switch is possible where
        ``max(-g(0), -g(h)) + 4/27 h (|g'(0)| + |g'(h)|)`` exceeds the guard tolerance.
        """
        n = self.wheel_count
        speeds, end_speeds = stimulus[:, :n], end[:, :n]
        end_stimulus = np.concatenate((end_speeds, command), axis=1)
        start_rate = self._linear_rate(stimulus) + start_k
        end_rate = self._linear_rate(end_stimulus) + end_k
        offset = input_factor[:, None] * command
        band = half_band[:, None]
        start_d, end_d = speeds + offset, end_speeds + offset
        slack = np.maximum(np.maximum(start_d - band, end_d - band),
                           np.maximum(-band - start_d, -band - end_d))
        reach = (HERMITE_BOUND * self._length)[:, None]
        bound = slack + reach * (np.abs(start_rate) + np.abs(end_rate))
        return (bound > BOUNDARY_TOLERANCE * band).any(axis=1)

    def _linear_rate(self, stimulus: np.ndarray) -> np.ndarray:
        """Return ``A omega + B u`` [rad/s²], shape (N, n) (eq. 26)."""
        n = self.wheel_count
        return _apply(self._state, stimulus[:, :n]) + _apply(self._inputs, stimulus[:, n:])
