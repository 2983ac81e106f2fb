"""
The ``traction`` plant of N robots at once: the single plant's Rosenbrock step, vectorised.

The single plant integrates ``traction`` (wheel speeds and the body twist
``z = [omega_w; v_r]`` coupled by the floor's regularised Coulomb forces, the normal loads
solved with the accelerations, roller friction, the lift-off clamp, E3's ``c(v_r)`` on the
body, dry friction) with ROS2 (:mod:`ssl_omni_sim.plant.integrators.rosenbrock`) on the
fused right-hand side :class:`~ssl_omni_sim.plant.integrators.traction_rates.TractionRates`.
:class:`BatchTraction` is the same law and the same integrator for the whole batch, one
array operation per term, every constant per robot (taken from each robot's own
``TractionRates``, so that the two cannot drift apart):

* the right-hand side ``z' = L_p z + b_p(u) + Q phi(z) - D⁻¹ c(v_r) - d(omega_w)`` and its
  Jacobian, the contact's 2 x 2 load solve and the tipping test for every robot at once;
* ROS2 with each robot's own adaptive sub-steps: every pass of the loop tries one sub-step
  of every robot still inside the plant step (accepted or rejected by its own error test,
  its own step-size controller, ending on the plant step as the single one does);
* the Jacobian kept and reused under the single evaluator's rule (same driver mode, at most
  :data:`~ssl_omni_sim.plant.integrators.traction_rates.JACOBIAN_AGE` requests old, its
  ``tanh`` moved by less than
  :data:`~ssl_omni_sim.plant.integrators.traction_rates.JACOBIAN_DRIFT`, dropped after a
  rejection).

The decisions are the single plant's, so the batch follows it to round-off; a decision taken
at its threshold (an error estimate at 1, a drift at the limit) may go the other way under
other round-off, which moves the result by at most the integrator's own local tolerance
(``test/test_batch_traction.py`` states what it allows).
"""

from typing import NamedTuple, Sequence

import numpy as np

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.plant.effects import plant_effects
from ssl_omni_sim.plant.effects.floor_contact import ContactError, TIPPING_DETERMINANT
from ssl_omni_sim.plant.integrators.rosenbrock import (GAMMA, GROWTH_LIMIT, MAX_SUBSTEPS,
                                                       SAFETY, SHRINK_LIMIT)
from ssl_omni_sim.plant.integrators.traction_rates import (JACOBIAN_AGE, JACOBIAN_DRIFT,
                                                           TractionRates)
from ssl_omni_sim.plant.system import EffectSum


def _apply(matrices: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Return ``matrices[i] @ vectors[i]`` for every robot: (k, a, b) by (k, b)."""
    return np.einsum('kij,kj->ki', matrices, vectors)


class Contact(NamedTuple):
    """The floor of k robots at their states (see :meth:`BatchTraction.contact`)."""

    #: ``[s; u] / slip_velocity``, shape (k, 2n).
    scaled: np.ndarray
    #: ``tanh`` of it, shape (k, 2n).
    q: np.ndarray
    #: The normal loads twice (for F and Fr), clamped at zero [N], shape (k, 2n).
    loads: np.ndarray
    #: The horizontal force F_h [N], shape (k, 2).
    force: np.ndarray
    #: ``(I - P T)⁻¹``, shape (k, 2, 2).
    inverse: np.ndarray
    #: Loads clamped at zero (lifting off), shape (k, 2n).
    lifted: np.ndarray
    #: Robots whose contact would tip them over (``det(I - P T)`` too small), shape (k,).
    tipping: np.ndarray


class Evaluation(NamedTuple):
    """The right-hand side of k robots (as the single evaluator's)."""

    rate: np.ndarray
    #: [electrical, copper, friction] powers [W] and the applied currents [A], (k, 3 + n).
    quadrature: np.ndarray
    saturated: np.ndarray
    code: np.ndarray
    watched: np.ndarray
    tipping: np.ndarray


def _stack(values) -> np.ndarray:
    return np.array([np.asarray(value, dtype=float) for value in values])


class BatchTraction:
    """
    ROS2 on the traction law for the batch (see the module).

    Parameters
    ----------
    models : sequence of OmniModel, length N
        Robots of ``plant.model: traction``.
    period : float
        The plant step [s].
    max_substep : float
        Longest sub-step [s] (the single plant's ``max_substep``).
    tolerance : float
        Local error tolerance as a fraction of ``floor.slip_velocity`` (the single plant's).

    """

    def __init__(self, models: Sequence[OmniModel], period: float, max_substep: float,
                 tolerance: float):
        """Take each robot's constants from its own TractionRates (see the module)."""
        built = {}
        for model in models:           # robots of equal parameters share their model
            if id(model) not in built:
                built[id(model)] = TractionRates(EffectSum(*plant_effects(model)))
        rates = [built[id(model)] for model in models]
        self.count = len(models)
        self.wheel_count = n = models[0].wheel_count
        self.size = size = n + 3
        self.period = period
        self.max_substep = min(max_substep, period)
        self.min_substep = period / MAX_SUBSTEPS
        drivers = [r._driver for r in rates]
        self._inverse_wheel = np.array([r._inverse_wheel for r in rates])
        self._inverse_body = _stack(r._inverse_body for r in rates)
        self._damping = np.array([r._damping for r in rates])
        self._gain = np.array([r._gain for r in rates])
        self._resistance = np.array([r._resistance for r in rates])
        self._emf = np.array([r._back_emf for r in rates])
        self._mid_factor = np.array([d.mid_factor for d in drivers])
        self._band = np.array([d.half_band for d in drivers])
        self._supply_current = np.array([d.supply / d.resistance for d in drivers])
        self.modal = np.array([d.modal for d in drivers])
        self._mass = np.array([r._mass for r in rates])
        self._com = _stack(r._com for r in rates)
        #: floor.slip_velocity of each robot [m/s].
        self.slip_velocity = np.array([r._sigma for r in rates])
        self._slip_map = _stack(r._scaled_slip_map for r in rates)
        self._accelerations = _stack(r._accelerations for r in rates)
        self._coefficients = _stack(r._coefficients for r in rates)
        self._scaled_accelerations = _stack(r._scaled_accelerations for r in rates)
        self._dissipation = _stack(r._dissipation_weights for r in rates)
        self._load_map = _stack(r._load_map for r in rates)
        self._mu = np.array([r._mu for r in rates])
        self._first = _stack(r._first for r in rates)
        self._second = _stack(r._second for r in rates)
        self._static_force_map = _stack(r._static_force_map for r in rates)
        self._loads_map = _stack(r._loads_map for r in rates)
        self._transfer_twice = _stack(r._transfer_twice for r in rates)
        if any(len(r._coulomb_torques) > 1 for r in rates):
            raise ValueError('the batch takes one dry friction effect per robot')
        self._coulomb = _stack(r._coulomb_torques[0] if r._coulomb_torques else np.zeros(n)
                               for r in rates)
        self._inverse_coulomb_speed = np.array([1.0 / r._coulomb_speeds[0]
                                                if r._coulomb_speeds else 1.0 for r in rates])
        self._has_dry = np.any(self._coulomb > 0.0, axis=1)
        self._dry = bool(self._has_dry.any())
        # The error weights 1 / (tolerance sqrt(v)) of the single plant's tolerances.
        scale = np.empty((self.count, size))
        for index, model in enumerate(models):
            robot = model.params.robot
            slip = model.params.floor.slip_velocity * tolerance
            scale[index, n:] = (slip, slip, slip / float(np.mean(robot.wheel_distances)))
            scale[index, :n] = slip / robot.wheel_radius
        self._weights = 1.0 / (scale * np.sqrt(size))
        self._identity = np.eye(size)
        self._rows = np.arange(n)
        #: Sub-steps accepted and rejected since the integrator was built.
        self.accepted = self.rejected = 0
        self.reset()

    def reset(self) -> None:
        """Forget the proposed sub-steps and the kept Jacobians (a fresh plant)."""
        count, size = self.count, self.size
        self.substep = np.full(count, self.max_substep)
        self._jacobian = np.zeros((count, size, size))
        self._has_jacobian = np.zeros(count, bool)
        self._jacobian_code = np.zeros((count, self.wheel_count), int)
        self._jacobian_at = np.zeros((count, 3 * self.wheel_count))
        self._jacobian_age = np.zeros(count, int)
        # (I - gamma h J)⁻¹ of each robot's kept Jacobian at the sub-step ``_factored_at``
        # (the single integrator keeps its LU factors the same way).
        self._inverse = np.zeros((count, size, size))
        self._factored = np.zeros(count, bool)
        self._factored_at = np.zeros(count)

    # -- the law ---------------------------------------------------------------------------

    def contact(self, z: np.ndarray, robots) -> Contact:
        """Return the :class:`Contact` of the robots ``robots`` (indices) at ``z`` (k, v)."""
        scaled = _apply(self._slip_map[robots], z)
        q = np.tanh(scaled)
        x00, x01, x10, x11, b0, b1 = _apply(self._load_map[robots], q).T
        a, b, c, d = 1.0 - x00, -x01, -x10, 1.0 - x11
        determinant = a * d - b * c
        tipping = ~(determinant > TIPPING_DETERMINANT)
        safe = np.where(tipping, 1.0, determinant)
        inverse = np.stack((d, -b, -c, a), axis=1) / safe[:, None]
        force = np.stack((inverse[:, 0] * b0 + inverse[:, 1] * b1,
                          inverse[:, 2] * b0 + inverse[:, 3] * b1), axis=1)
        loads = (self._loads_map[robots, :, 0] + self._loads_map[robots, :, 1] * force[:, :1]
                 + self._loads_map[robots, :, 2] * force[:, 1:])
        lifted = loads < 0.0
        loads = np.where(lifted, 0.0, loads)
        return Contact(scaled, q, loads, force, inverse.reshape(-1, 2, 2), lifted, tipping)

    def evaluate(self, z: np.ndarray, command: np.ndarray, robots,
                 jacobian: bool = False) -> Evaluation:
        """
        Return the right-hand side of the robots ``robots`` at ``z`` (k, v) under ``command``.

        With ``jacobian``, each robot's Jacobian is kept anew or reused (see the module) in
        the integrator's store.
        """
        n = self.wheel_count
        speeds = z[:, :n]
        if self.modal.any():
            deviation = speeds - command * self._mid_factor[robots, None]
            band = self._band[robots, None]
            code = (deviation > band).astype(int) - (deviation < -band)
            code[~self.modal[robots]] = 0
        else:
            code = np.zeros(speeds.shape, int)
        saturated = code != 0
        slope = saturated * (self._emf / self._resistance)[robots, None]          # K N / R
        inverse_wheel = self._inverse_wheel[robots, None]
        gain = self._gain[robots, None]
        current = (np.where(saturated, 0.0, command)
                   + code * self._supply_current[robots, None] - slope * speeds)
        floor = self.contact(z, robots)
        loaded = floor.loads * floor.q
        rate = _apply(self._scaled_accelerations[robots], loaded)
        rate[:, :n] += (gain * current - self._damping[robots, None] * speeds) * inverse_wheel
        velocity_product = self._velocity_product(z[:, n:], robots)
        rate[:, n:] -= _apply(self._inverse_body[robots], velocity_product)
        friction = (self._damping[robots] * np.einsum('ki,ki->k', speeds, speeds)
                    + np.einsum('ki,ki->k', loaded, self._dissipation[robots] * floor.scaled))
        dry = np.zeros_like(speeds)
        if self._dry:
            dry = np.where(self._has_dry[robots, None],
                           np.tanh(speeds * self._inverse_coulomb_speed[robots, None]), 0.0)
            torque = self._coulomb[robots] * dry
            rate[:, :n] -= inverse_wheel * torque
            friction += np.einsum('ki,ki->k', speeds, torque)
        copper = self._resistance[robots] * np.einsum('ki,ki->k', current, current)
        electrical = copper + self._emf[robots] * np.einsum('ki,ki->k', current, speeds)
        quadrature = np.concatenate((np.stack((electrical, copper, friction), axis=1),
                                     current), axis=1)
        watched = np.concatenate((floor.q, dry), axis=1)
        evaluation = Evaluation(rate, quadrature, saturated, code, watched, floor.tipping)
        if jacobian:
            self._keep_jacobian(evaluation, floor, z, robots, slope)
        return evaluation

    def _velocity_product(self, twist: np.ndarray, robots) -> np.ndarray:
        """Return c(v_r) of MODEL_NOTES E3 [N, N, N*m], shape (k, 3)."""
        v, v_n, w = twist.T
        x_cm, y_cm = self._com[robots].T
        m = self._mass[robots]
        return np.stack((-m * w * (v_n + w * x_cm), m * w * (v - w * y_cm),
                         m * w * (x_cm * v + y_cm * v_n)), axis=1)

    def _keep_jacobian(self, evaluation: Evaluation, floor: Contact, z: np.ndarray, robots,
                       slope: np.ndarray) -> None:
        """Reuse or compute each robot's Jacobian under the single evaluator's rule."""
        self._jacobian_age[robots] += 1
        drift = evaluation.watched - self._jacobian_at[robots]
        reuse = (self._has_jacobian[robots]
                 & (evaluation.code == self._jacobian_code[robots]).all(axis=1)
                 & (self._jacobian_age[robots] <= JACOBIAN_AGE)
                 & (np.einsum('ki,ki->k', drift, drift) < JACOBIAN_DRIFT * JACOBIAN_DRIFT))
        fresh = np.flatnonzero(~reuse)
        if not fresh.size:
            return
        chosen = np.arange(self.count)[robots][fresh]
        matrix = self._jacobian_of(z[fresh], chosen, slope[fresh], floor, fresh,
                                   evaluation.watched[fresh])
        self._jacobian[chosen] = matrix
        self._has_jacobian[chosen] = True
        self._jacobian_code[chosen] = evaluation.code[fresh]
        self._jacobian_at[chosen] = evaluation.watched[fresh]
        self._jacobian_age[chosen] = 1
        self._factored[chosen] = False

    def _jacobian_of(self, z, robots, slope, floor: Contact, rows, watched) -> np.ndarray:
        """Return dz'/dz (k, v, v) of the robots ``robots`` (TractionRates._jacobian)."""
        n = self.wheel_count
        q, loads = floor.q[rows], floor.loads[rows]
        rate = (1.0 - q * q)[:, :, None] * self._slip_map[robots]               # dq/dz
        force = floor.force[rows]
        sensitivity = (self._first[robots] * force[:, :1, None]
                       + self._second[robots] * force[:, 1:, None]
                       + self._static_force_map[robots])
        load_rate = self._transfer_twice[robots] @ (floor.inverse[rows]
                                                    @ (sensitivity @ rate))
        load_rate[floor.lifted[rows]] = 0.0
        coefficients = self._coefficients[robots]
        contact_rate = ((coefficients * loads)[:, :, None] * rate
                        + (coefficients * q)[:, :, None] * load_rate)
        matrix = self._accelerations[robots] @ contact_rate
        wheels = self._rows
        matrix[:, wheels, wheels] -= ((self._damping[robots, None]
                                       + self._gain[robots, None] * slope)
                                      * self._inverse_wheel[robots, None])
        v, v_n, w = z[:, n:].T
        x_cm, y_cm = self._com[robots].T
        m = self._mass[robots]
        zero = np.zeros_like(m)
        product = np.stack((
            np.stack((zero, -m * w, -m * (v_n + 2.0 * w * x_cm)), axis=1),
            np.stack((m * w, zero, m * (v - 2.0 * w * y_cm)), axis=1),
            np.stack((m * w * x_cm, m * w * y_cm, m * (x_cm * v + y_cm * v_n)), axis=1)),
            axis=1)
        matrix[:, n:, n:] -= self._inverse_body[robots] @ product
        if self._dry:
            dry = watched[:, 2 * n:]
            matrix[:, wheels, wheels] -= (self._inverse_wheel[robots, None]
                                          * self._coulomb[robots] * (1.0 - dry * dry)
                                          * self._inverse_coulomb_speed[robots, None])
        return matrix

    # -- the integrator ----------------------------------------------------------------------

    def step(self, z: np.ndarray, command: np.ndarray) -> 'TractionStep':
        """
        Integrate one plant step of every robot from ``z`` (N, v) under ``command`` (N, n).

        Raises
        ------
        ContactError
            If a robot's contact would tip it over at a state it must start from, or at a
            prediction of the shortest sub-step.

        """
        count, n, period = self.count, self.wheel_count, self.period
        everyone = np.arange(count)
        travel = np.zeros_like(z)
        quadrature = np.zeros((count, 3 + n))
        limited = np.zeros((count, n), bool)
        elapsed = np.zeros(count)
        wanted = self.substep.copy()
        z = z.copy()
        start = self.evaluate(z, command, everyone, True)
        self._refuse(start.tipping, everyone)
        rate = start.rate
        start_quadrature, start_saturated = start.quadrature, start.saturated
        length = np.zeros(count)
        retry = np.zeros(count, bool)
        active = everyone
        while active.size:
            # Every robot at once where all are still stepping: views, not copies.
            chosen = slice(None) if active.size == count else active
            remaining = period - elapsed[chosen]
            proposal = wanted[chosen]
            fresh = np.where(proposal >= remaining * (1.0 - 1e-9), remaining,
                             np.where(2.0 * proposal > remaining, 0.5 * remaining, proposal))
            h = np.where(retry[chosen], length[chosen], fresh)
            inverse = self._factor(active, h)
            state, command_now = z[chosen], command[chosen]
            k1 = _apply(inverse, rate[chosen])
            predicted = state + h[:, None] * k1
            stage = self.evaluate(predicted, command_now, chosen)
            k2 = _apply(inverse, stage.rate - (k1 + k1))
            difference = (0.5 * h)[:, None] * (k1 + k2)
            end = predicted + difference
            scaled = _apply(inverse, difference) * self._weights[chosen]
            error = np.sqrt(np.einsum('ki,ki->k', scaled, scaled))
            shortest = h <= self.min_substep * (1.0 + 1e-9)
            self._refuse(stage.tipping & shortest, chosen)
            error = np.where(stage.tipping, np.inf, error)
            with np.errstate(divide='ignore'):
                factor = np.where(error == 0.0, GROWTH_LIMIT, np.minimum(
                    GROWTH_LIMIT, np.maximum(SHRINK_LIMIT, SAFETY / np.sqrt(error))))
            accepted = (error <= 1.0) | shortest
            taken, again = active[accepted], active[~accepted]
            self.accepted += taken.size
            self.rejected += again.size
            # Rejected: shorter, from a Jacobian of this very state.
            length[again] = np.maximum(self.min_substep, h[~accepted] * factor[~accepted])
            retry[again] = True
            # Accepted: the stage quadratures, the trapezoidal travel, the next proposal.
            h_taken = h[accepted]
            half = (0.5 * h_taken)[:, None]
            quadrature[taken] += half * (start_quadrature[taken]
                                         + stage.quadrature[accepted])
            limited[taken] |= start_saturated[taken] | stage.saturated[accepted]
            travel[taken] += half * (z[taken] + end[accepted])
            z[taken] = end[accepted]
            elapsed[taken] += h_taken
            wanted[taken] = np.minimum(self.max_substep, h_taken * factor[accepted])
            retry[taken] = False
            going = taken[period - elapsed[taken] > 1e-12 * period]
            self._has_jacobian[again] = False
            restart = np.concatenate((going, again))
            if restart.size:
                restart.sort()
                chosen = slice(None) if restart.size == count else restart
                start = self.evaluate(z[chosen], command[chosen], chosen, True)
                self._refuse(start.tipping, chosen)
                rate[restart] = start.rate
                start_quadrature[restart] = start.quadrature
                start_saturated[restart] = start.saturated
            active = restart
        self.substep = wanted
        return TractionStep(z, travel, quadrature[:, :3], quadrature[:, 3:], limited)

    def _factor(self, robots: np.ndarray, length: np.ndarray) -> np.ndarray:
        """
        Return ``(I - gamma h J)⁻¹`` (k, v, v) of the robots ``robots`` at sub-steps ``length``.

        Inverted anew only where the kept Jacobian or the sub-step changed.
        """
        stale = ~self._factored[robots] | (self._factored_at[robots] != length)
        if stale.any():
            update = robots[stale]
            matrix = (self._identity
                      - (GAMMA * length[stale])[:, None, None] * self._jacobian[update])
            self._inverse[update] = np.linalg.inv(matrix)
            self._factored[update] = True
            self._factored_at[update] = length[stale]
        return self._inverse[robots]

    def _refuse(self, tipping: np.ndarray, robots) -> None:
        """Raise ContactError for the first robot of ``robots`` whose contact tips it over."""
        if tipping.any():
            index = int(np.arange(self.count)[robots][np.flatnonzero(tipping)[0]])
            raise ContactError(f'robot {index}: the floor forces would tip the robot over: '
                               f'floor.mu {self._mu[index]:g} times floor.cm_height is too '
                               'large for this layout')


class TractionStep(NamedTuple):
    """
    One plant step of the batch on :class:`BatchTraction`.

    Attributes
    ----------
    velocity, travel : ndarray, shape (N, n + 3)
        ``z = [omega_w; v_r]`` at the end and ``∫ z dt`` over the step (trapezoidal rule on
        the sub-steps).
    integrals : ndarray, shape (N, 3)
        Electrical energy, copper loss and friction loss of the step [J].
    current_integral : ndarray, shape (N, n)
        ``∫ j dt`` [A*s].
    limited : ndarray of bool, shape (N, n)
        Wheels voltage-saturated at any evaluation of the step.

    """

    velocity: np.ndarray
    travel: np.ndarray
    integrals: np.ndarray
    current_integral: np.ndarray
    limited: np.ndarray
