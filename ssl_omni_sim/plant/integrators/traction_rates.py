"""
The traction model's right-hand side, fused: the sum of its effects in few array operations.

The same law as :class:`~ssl_omni_sim.plant.integrators.rosenbrock.EffectRates` over the
effects :class:`~ssl_omni_sim.plant.effects.TractionDynamics`,
:class:`~ssl_omni_sim.plant.effects.MotorDriver`,
:class:`~ssl_omni_sim.plant.effects.BodyVelocityProduct`,
:class:`~ssl_omni_sim.plant.effects.FloorContact` and optionally
:class:`~ssl_omni_sim.plant.effects.DryFriction`, built from their constants: on the velocity
states ``z = [omega_w; v_r]``, ``z' = L_p z + b_p(u) + Q phi(z) - D⁻¹ c(v_r) - d(omega_w)``
with ``L_p``, ``b_p`` the linear effects of driver mode p (cached), ``phi = [F; Fr]`` the
contact forces mapped by ``Q = M⁻¹ [[-r I, 0], [Mᵀ, Aᵀ]]``, c the velocity product and d the
dry friction. The contact part, which does not depend on the command, is kept for the state
it was last computed at, so the first evaluation of a plant step reuses the last one's.

The Jacobian is kept and handed out again while it is still a good linearization: the
contact's ``q = tanh(slip / slip_velocity)`` and the dry friction's ``tanh`` have moved by at
most :data:`JACOBIAN_DRIFT` since it was computed, the driver mode is the same, it is at most
:data:`JACOBIAN_AGE` evaluations old and the integrator asked for no refresh
(:meth:`TractionRates.mark_stale`, after a rejected sub-step). ROS2 is a W-method, second
order with any matrix, so this costs no order; the error test guards the rest. A test proves
the fused sum equal to the effect-by-effect one (``test/test_traction.py``).
"""

from typing import Dict, Optional, Tuple

import numpy as np

from ssl_omni_sim.plant.effects.driver import MotorDriver
from ssl_omni_sim.plant.effects.dry_friction import DryFriction
from ssl_omni_sim.plant.effects.floor_contact import FloorContact, horizontal_force
from ssl_omni_sim.plant.effects.traction_dynamics import TractionDynamics
from ssl_omni_sim.plant.effects.velocity_product import BodyVelocityProduct
from ssl_omni_sim.plant.integrators.rosenbrock import Evaluation
from ssl_omni_sim.plant.system import EffectSum

#: Largest change (2-norm) of q = tanh(slip / slip_velocity), with the dry friction's tanh,
#: over which a Jacobian is reused: its contact slopes 1 - q² are then within 2 * this of
#: the state's.
JACOBIAN_DRIFT = 0.2
#: A Jacobian is recomputed after at most this many evaluations asking for one (the
#: velocity product's part, not stiff, is not watched otherwise).
JACOBIAN_AGE = 20


def fusable(system: EffectSum) -> bool:
    """Return whether ``system`` is the traction model's sum that :class:`TractionRates` knows."""
    kinds = [type(effect) for effect in system.effects]
    expected = [TractionDynamics, MotorDriver, BodyVelocityProduct, FloorContact]
    if kinds[:4] != expected or any(kind is not DryFriction for kind in kinds[4:]):
        return False
    layout = system.layout
    n = system.count
    return (layout['wheel_speeds'], layout['body_twist']) == (slice(0, n), slice(n, n + 3))


class TractionRates:
    """
    The traction sum's right-hand side on ``z = [omega_w; v_r]`` (see the module).

    Parameters
    ----------
    system : EffectSum
        A sum for which :func:`fusable` holds.

    Raises
    ------
    ValueError
        If the sum is not the traction model's.

    """

    def __init__(self, system: EffectSum):
        """Take every constant from the effects (see the class)."""
        if not fusable(system):
            raise ValueError('TractionRates needs the traction sum (traction dynamics, motor '
                             'driver, body velocity product, floor contact, dry friction)')
        self.system = system
        base, driver = system.base, system.driver
        product, contact = system.effects[2], system.effects[3]
        dry = system.effects[4:]
        self.count = n = system.count
        self._size = size = n + 3
        inverse = base.inverse_inertia
        self._inverse_wheel = 1.0 / base.wheel_inertia
        self._inverse_body = inverse[n:, n:].copy()
        self._inverse_body_rows = tuple(map(tuple, self._inverse_body.tolist()))
        self._damping = base.damping
        self._driver = driver
        self._gain = driver.gain
        self._resistance = driver.resistance
        self._back_emf = driver.back_emf
        self._mass, self._com = product.mass, product.com_offset
        # The contact: G scaled by 1/σ, so q = tanh(G' z); the wrench map with M⁻¹.
        sigma = contact.slip_velocity
        self._sigma = sigma
        self._scaled_slip_map = contact._slip_map / sigma
        self._accelerations = inverse.dot(contact._wrench_map)
        self._coefficients = contact._coefficients
        # phi = c ∘ N ∘ q: the coefficients c = [mu; -mu_r] folded into the maps of N ∘ q.
        self._scaled_accelerations = self._accelerations * contact._coefficients
        self._dissipation_weights = contact._coefficients * contact._signs * sigma
        self._load_map = contact._load_map
        self._mu = contact.mu
        self._first, self._second = contact._cross_by_force
        self._static_force_map = contact._static_force_map
        twice = contact._twice
        self._loads_map = np.column_stack((contact.static_loads, contact.transfer))[twice]
        self._transfer_twice = contact.transfer[twice]
        # [1, F_x, F_y], rewritten in place by every contact solve.
        self._pulled = np.ones(3)
        # Dry friction, per effect that gives it.
        self._coulomb_torques = [np.broadcast_to(effect.torque, (n,)).astype(float)
                                 for effect in dry]
        self._coulomb_speeds = [effect.coulomb_speed for effect in dry]
        #: The number of velocity states.
        self.size = size
        self._modes: Dict[Tuple, tuple] = {}
        self._inputs: Dict[Tuple, tuple] = {}
        self._command = None
        #: [u; 1] of the command in force.
        self._augmented = np.ones(n + 1)
        # The driver's mode per wheel by the band |omega - mid(u)| <= V_s / (K N): the sum's
        # mode is (code,) for the voltage-limited driver, () for the ideal one (not modal).
        self._modal, self._band = driver.modal, driver.half_band
        self._contact_key: Optional[np.ndarray] = None
        self._contact = None
        self._jacobian_matrix: Optional[np.ndarray] = None
        self._jacobian_code = None
        self._jacobian_at: Optional[np.ndarray] = None
        self._jacobian_age = 0
        #: Jacobians computed (not reused) since the evaluator was built.
        self.jacobians = 0
        #: The reuse threshold (:data:`JACOBIAN_DRIFT`); 0 computes every Jacobian anew.
        self.jacobian_drift = JACOBIAN_DRIFT
        self._identity_rows = np.arange(n)

    # -- per mode and command --------------------------------------------------------------

    def set_command(self, command: np.ndarray) -> None:
        """Take the command [A] of the next evaluations; the per-mode inputs are redone."""
        self._command = values = command.tolist()
        self._augmented[:self.count] = command
        self._inputs = {}
        factor = self._driver.mid_factor
        self._mids = [value * factor for value in values]

    def _mode_constants(self, code) -> tuple:
        """Return (L, b, j_0 as floats, j slope as floats or None, saturated) of ``code``."""
        inputs = self._inputs.get(code)
        if inputs is not None:
            return inputs
        constants = self._modes.get(code)
        if constants is None:
            n = self.count
            pattern = self._driver.pattern(code)
            slope = pattern.emf_current
            linear = np.zeros((self._size, self._size))
            linear[self._identity_rows, self._identity_rows] = -(
                self._damping + self._gain * slope) * self._inverse_wheel
            # b = k_j / J_eq (keep u + offset) on the wheels' rows, of [u; 1].
            input_map = np.zeros((self._size, n + 1))
            gain = self._gain * self._inverse_wheel
            input_map[self._identity_rows, self._identity_rows] = gain * pattern.keep
            input_map[:n, n] = gain * pattern.offset
            constants = (linear, input_map, pattern.keep.tolist(), pattern.offset.tolist(),
                         slope.tolist() if pattern.saturated.any() else None,
                         pattern.saturated)
            self._modes[code] = constants
        linear, input_map, keep, offset, slope, saturated = constants
        base_current = [k * u + o for k, u, o in zip(keep, self._command, offset)]
        inputs = self._inputs[code] = (linear, input_map.dot(self._augmented), base_current,
                                       slope, saturated)
        return inputs

    # -- the contact -----------------------------------------------------------------------

    def _contact_at(self, z: np.ndarray) -> tuple:
        """
        Return what the rates take from the state alone, kept for the last state asked.

        ``([s; u] / σ, q, loads twice, F_h, (I - P T)⁻¹ as floats, lifted, the
        accelerations M⁻¹ Q phi - D⁻¹ c(v_r) on z's rows, the contact's dissipated power)``:
        none depends on the command, so a plant step's first evaluation takes them from the
        last one's sample.
        """
        if z is self._contact_key:
            return self._contact
        scaled = self._scaled_slip_map.dot(z)
        q = np.tanh(scaled)
        force, inverse = horizontal_force(self._load_map.dot(q).tolist(), self._mu)
        pulled = self._pulled                                # [1, F_x, F_y]
        pulled[1], pulled[2] = force
        loads = self._loads_map.dot(pulled)
        lifted = None
        if min(loads.tolist()) < 0.0:
            lifted = loads < 0.0
            loads[lifted] = 0.0
        loaded = loads * q                                   # phi = c ∘ loaded
        accelerations = self._scaled_accelerations.dot(loaded)
        # The velocity product, -D⁻¹ c(v_r), on the body's rows (in floats).
        n = self.count
        v, v_n, w = z[n:].tolist()
        x_cm, y_cm = self._com
        m = self._mass
        c0, c1, c2 = (-m * w * (v_n + w * x_cm), m * w * (v - w * y_cm),
                      m * w * (x_cm * v + y_cm * v_n))
        (d00, d01, d02), (d10, d11, d12), (d20, d21, d22) = self._inverse_body_rows
        accelerations[n] -= d00 * c0 + d01 * c1 + d02 * c2
        accelerations[n + 1] -= d10 * c0 + d11 * c1 + d12 * c2
        accelerations[n + 2] -= d20 * c0 + d21 * c1 + d22 * c2
        self._contact_key = z
        self._contact = (scaled, q, loads, force, inverse, lifted, accelerations,
                         float(loaded.dot(self._dissipation_weights * scaled)))
        return self._contact

    def contact(self, z: np.ndarray) -> Tuple[np.ndarray, np.ndarray, int]:
        """Return (slip s [m/s], loads N [N], lifted wheels) at z, arrays read-only (n,)."""
        n = self.count
        scaled, _, loads, _, _, lifted, _, _ = self._contact_at(z)
        slip = scaled[:n] * self._sigma
        # A view of the kept loads (never written once computed).
        wheel_loads = loads[:n]
        slip.setflags(write=False)
        wheel_loads.setflags(write=False)
        return slip, wheel_loads, 0 if lifted is None else int(np.count_nonzero(lifted[:n]))

    # -- the evaluation --------------------------------------------------------------------

    def evaluate(self, z: np.ndarray, jacobian: bool = False) -> Evaluation:
        """Return the :class:`Evaluation` at ``z = [omega_w; v_r]``, shape (n + 3,)."""
        n = self.count
        speeds = z[:n].tolist()
        if self._modal:
            band = self._band
            code = tuple([1 if speed - mid > band else -1 if speed - mid < -band else 0
                          for speed, mid in zip(speeds, self._mids)])
        else:
            code = None
        inputs = self._inputs.get(code)
        linear, drive, base_current, slope, saturated = (
            inputs if inputs is not None else self._mode_constants(code))
        scaled, q, loads, force, inverse, lifted, accelerations, dissipated = (
            self._contact_at(z))
        # L_p z + b_p(u) is zero on the body's rows: there the sum is the accelerations'.
        rate = linear.dot(z) + drive
        rate += accelerations
        current = (base_current if slope is None
                   else [j - k * speed for j, k, speed in zip(base_current, slope, speeds)])
        squares = cross = viscous = 0.0
        for j, speed in zip(current, speeds):
            squares += j * j
            cross += j * speed
            viscous += speed * speed
        friction = self._damping * viscous + dissipated
        slopes = []
        watched = q
        if self._coulomb_torques:
            wheel_speeds = z[:n]
            for torque, speed in zip(self._coulomb_torques, self._coulomb_speeds):
                dry = np.tanh(wheel_speeds / speed)
                rate[:n] -= self._inverse_wheel * torque * dry
                friction += float(wheel_speeds.dot(torque * dry))
                slopes.append((torque, speed, dry))
                watched = np.concatenate((watched, dry))
        copper = self._resistance * squares
        quadrature = [copper + self._back_emf * cross, copper, friction, *current]
        matrix = None
        if jacobian:
            matrix = self._jacobian_matrix
            self._jacobian_age += 1
            if matrix is not None and code == self._jacobian_code and (
                    self._jacobian_age <= JACOBIAN_AGE):
                drift = watched - self._jacobian_at
                if not drift.dot(drift) < self.jacobian_drift * self.jacobian_drift:
                    matrix = None
            else:
                matrix = None
            if matrix is None:
                matrix = self._jacobian(linear, q, self._coefficients * loads, force, inverse,
                                        lifted, z[n:].tolist(), slopes)
                self._jacobian_matrix, self._jacobian_code = matrix, code
                self._jacobian_at, self._jacobian_age = watched, 1
                self.jacobians += 1
        return Evaluation(rate, quadrature, saturated, (code,) if self._modal else (), matrix)

    def mark_stale(self) -> None:
        """Compute the Jacobian anew at the next evaluation that asks for one."""
        self._jacobian_matrix = None

    def _jacobian(self, linear, q, weights, force, inverse, lifted, twist, slopes):
        n = self.count
        rate = ((1.0 - q * q)[:, np.newaxis]) * self._scaled_slip_map         # dq/dz
        sensitivity = (self._first * force[0] + self._second * force[1]
                       + self._static_force_map)
        solve = np.array(inverse).reshape(2, 2)
        load_rate = self._transfer_twice.dot(solve.dot(sensitivity.dot(rate)))
        if lifted is not None:
            load_rate[lifted] = 0.0
        contact_rate = (weights[:, np.newaxis] * rate
                        + (self._coefficients * q)[:, np.newaxis] * load_rate)
        matrix = linear + self._accelerations.dot(contact_rate)
        v, v_n, w = twist
        x_cm, y_cm = self._com
        m = self._mass
        matrix[n:, n:] -= self._inverse_body.dot(np.array((
            (0.0, -m * w, -m * (v_n + 2.0 * w * x_cm)),
            (m * w, 0.0, m * (v - 2.0 * w * y_cm)),
            (m * w * x_cm, m * w * y_cm, m * (x_cm * v + y_cm * v_n)))))
        rows = self._identity_rows
        for torque, speed, dry in slopes:
            matrix[rows, rows] -= self._inverse_wheel * torque * (1.0 - dry * dry) / speed
        return matrix
