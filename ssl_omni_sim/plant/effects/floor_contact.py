"""
The floor under the wheels: slip, regularised Coulomb contact, normal loads (issue 10).

Wheel i touches the floor at ``p_i = l_i (cos alpha_i, sin alpha_i)`` in base_link. Along its
rolling direction ``e_i`` (the first two entries of row i of M, eq. 2) it slips at
``s_i = r omega_i - (M v_r)_i`` [m/s] (the residual of eq. 2); along its axle
``a_i = (cos(alpha_i + beta_i), sin(alpha_i + beta_i))`` the contact point slides at
``u_i = (A v_r)_i``, where the rollers turn. The floor pushes the robot with

    F_i  = mu N_i tanh(s_i / slip_velocity)                  along e_i,
    Fr_i = -mu_r N_i tanh(u_i / slip_velocity)                along a_i,

and the wheel back with ``-r F_i``. Row i of A is ``[a_x, a_y, p_x a_y - p_y a_x]`` =
``[cos(alpha_i + beta_i), sin(alpha_i + beta_i), l_i sin beta_i]``, the same construction as
M (whose third entry is ``p_x e_y - p_y e_x = l_i cos beta_i``): the wrench of the forces at
the reference point is ``Mᵀ F + Aᵀ Fr``.

Normal loads: :class:`~ssl_omni_control.model.floor.FloorModel`'s least-norm loads
``N = N_0 + T F_h`` (its ``static_loads`` and ``transfer``) of the horizontal force ``F_h`` =
``m a_cm`` the floor gives the body; ``F_h = Σ N_i (mu t_i e_i - mu_r tr_i a_i) = P(t) N`` is
itself linear in N, so both are solved together at every evaluation:
``F_h = (I - P T)⁻¹ P N_0`` (2 x 2), ``N = N_0 + T F_h``. A wheel whose load comes out
negative is lifting off: its load is clamped at zero (no redistribution) and it is counted.
See ``docs/plant_numerics.md``.
"""

from typing import NamedTuple

import numpy as np

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.floor import FloorModel
from ssl_omni_sim.plant.effects.base import Effect, Mode

#: Below this determinant of ``I - P T`` the load transfer runs away: the forces would tip the
#: rigid chassis over, which the model does not describe.
TIPPING_DETERMINANT = 1e-6


class ContactError(ArithmeticError):
    """The floor's forces would tip the robot over: ``I - P T`` is (nearly) singular."""


def tipping_error(determinant: float, mu: float) -> ContactError:
    """Return the :class:`ContactError` of a determinant of ``I - P T`` at or below the limit."""
    return ContactError(f'the floor forces would tip the robot over (det(I - P T) = '
                        f'{determinant:.3g}): floor.mu {mu:g} times floor.cm_height is too '
                        'large for this layout')


def horizontal_force(coefficients, mu: float) -> tuple:
    """
    Return the floor's horizontal force F_h [N] and (I - P T)⁻¹, both as float tuples.

    ``coefficients`` are ``[x00, x01, x10, x11, b0, b1]``: the 2 x 2 map P T of the loads'
    transfer through the contact forces and the force of the static loads, so that
    ``(I - P T) F_h = b`` (the loads solved with the acceleration they produce). A
    determinant at or below :data:`TIPPING_DETERMINANT` means the contact forces would tip
    the robot over: :class:`ContactError`, naming ``mu`` (floor.mu).
    """
    x00, x01, x10, x11, b0, b1 = coefficients
    a, b, c, d = 1.0 - x00, -x01, -x10, 1.0 - x11
    determinant = a * d - b * c
    if not determinant > TIPPING_DETERMINANT:
        raise tipping_error(determinant, mu)
    inverse = (d / determinant, -b / determinant, -c / determinant, a / determinant)
    return (inverse[0] * b0 + inverse[1] * b1, inverse[2] * b0 + inverse[3] * b1), inverse


class ContactState(NamedTuple):
    """
    The contact of every wheel at one state, n wheels, base_link axes.

    Attributes
    ----------
    slip : ndarray, shape (n,)
        ``s = r omega_w - M v_r`` [m/s].
    roller_speed : ndarray, shape (n,)
        ``u = A v_r`` [m/s], the contact points' sliding along the axles.
    loads : ndarray, shape (n,)
        Normal loads N [N], clamped at zero.
    lifted : ndarray of bool, shape (n,)
        Wheels whose load was clamped (lifting off).
    forces : ndarray, shape (n,)
        ``F`` [N] on the robot along the rolling directions.
    roller_forces : ndarray, shape (n,)
        ``Fr`` [N] on the robot along the axles.
    horizontal_force : ndarray, shape (2,)
        ``F_h = m a_cm`` [N] of the load equations (before any clamping).

    """

    slip: np.ndarray
    roller_speed: np.ndarray
    loads: np.ndarray
    lifted: np.ndarray
    forces: np.ndarray
    roller_forces: np.ndarray
    horizontal_force: np.ndarray


class FloorContact(Effect):
    """
    The floor's forces on wheels and body (see the module), ``plant.model: traction``.

    Adds ``-r F_i`` [N*m] to each wheel's row and ``Mᵀ F + Aᵀ Fr`` [N, N, N*m] to the body
    twist's rows; the dissipated power ``Σ F_i s_i - Fr_i u_i >= 0`` [W] goes to the
    ``friction_loss`` book. It gives its exact Jacobian (the loads' dependence included) to
    the Rosenbrock integrator. States are 1-D layout vectors (no column batches).

    Parameters
    ----------
    model : OmniModel
        M, r, the contact points and ``params.floor`` (``mu``, ``roller_mu``,
        ``slip_velocity``, ``cm_height``, ``gravity``).

    """

    name = 'floor contact'

    def __init__(self, model: OmniModel):
        """Build the constant maps of the contact law from ``model`` (see the class)."""
        super().__init__()
        floor_params = model.params.floor
        floor = FloorModel(model)
        robot = model.params.robot
        self.count = n = model.wheel_count
        self.mu, self.roller_mu = floor_params.mu, floor_params.roller_mu
        self.slip_velocity = floor_params.slip_velocity
        self.static_loads = np.array(floor.static_loads)
        self.transfer = np.array(floor.transfer)
        self.contacts = np.array(floor.contacts)
        self.wheel_radius = model.wheel_radius
        self.rolling_matrix = matrix = np.array(model.M)
        heading = np.asarray(robot.wheel_angles) + np.asarray(robot.wheel_betas)
        axle = np.column_stack((np.cos(heading), np.sin(heading)))
        #: A, shape (n, 3): u = A v_r, and the roller forces' wrench is Aᵀ Fr.
        self.axle_matrix = np.column_stack((axle, np.asarray(robot.wheel_distances)
                                            * np.sin(np.asarray(robot.wheel_betas))))
        directions = np.vstack((matrix[:, :2], axle))                    # (2n, 2)
        self._coefficients = np.concatenate((np.full(n, self.mu),
                                             np.full(n, -self.roller_mu)))
        self._signs = np.concatenate((np.ones(n), -np.ones(n)))
        wheel = np.tile(np.arange(n), 2)
        self._twice = wheel
        # X = P T (2 x 2, row-major) and b = P N_0 (2) as K q, q = [tanh(s/σ); tanh(u/σ)].
        weighted = self._coefficients[:, np.newaxis] * directions            # (2n, 2)
        cross = np.einsum('ka,kb->abk', weighted, self.transfer[wheel])      # (2, 2, 2n)
        self._load_map = np.vstack((cross.reshape(4, 2 * n),
                                    (weighted * self.static_loads[wheel, np.newaxis]).T))
        self._cross_by_force = (cross[:, 0, :].copy(), cross[:, 1, :].copy())
        self._static_force_map = self._load_map[4:].copy()
        #: ||P T|| over every slip for a bound on the load-transfer loop: >= 1 means the
        #: forces could tip the chassis (a floor far stickier than carpet, or a high CM).
        self.transfer_gain = float(np.sum(np.abs(self._coefficients)
                                          * np.linalg.norm(self.transfer[wheel], axis=1)))
        self._inverse_slip_velocity = 1.0 / self.slip_velocity

    def bind(self, layout) -> None:
        """Build ``[s; u] = G z`` and the wrench map over the layout's velocity block z."""
        super().bind(layout)
        n = self.count
        self._velocity = velocity = layout.velocity
        size = velocity.stop - velocity.start
        speeds = layout['wheel_speeds']
        twist = layout['body_twist']
        wheel_columns = np.arange(speeds.start, speeds.stop) - velocity.start
        twist_columns = np.arange(twist.start, twist.stop) - velocity.start
        # [s; u] = G z: s = r omega - M v, u = A v.
        slip_map = np.zeros((2 * n, size))
        slip_map[np.arange(n), wheel_columns] = self.wheel_radius
        slip_map[:n, twist_columns] = -self.rolling_matrix
        slip_map[n:, twist_columns] = self.axle_matrix
        self._slip_map = slip_map
        # Generalized forces on z of phi = [F; Fr]: -r F on the wheels, Mᵀ F + Aᵀ Fr on v.
        wrench_map = np.zeros((size, 2 * n))
        wrench_map[wheel_columns, np.arange(n)] = -self.wheel_radius
        wrench_map[twist_columns[:, np.newaxis], np.arange(n)] = self.rolling_matrix.T
        wrench_map[twist_columns[:, np.newaxis], np.arange(n, 2 * n)] = self.axle_matrix.T
        self._wrench_map = wrench_map
        self._friction = layout['friction_loss'].start

    # -- the contact law -------------------------------------------------------------------

    def _solve(self, velocity: np.ndarray):
        """Return ([s; u], q, N, lifted or None, F_h as floats, (I - P T)⁻¹ as floats)."""
        speeds = self._slip_map.dot(velocity)
        q = np.tanh(speeds * self._inverse_slip_velocity)
        force, inverse = horizontal_force(self._load_map.dot(q).tolist(), self.mu)
        loads = self.static_loads + self.transfer.dot(force)
        lifted = None
        if loads.min() < 0.0:
            lifted = loads < 0.0
            loads[lifted] = 0.0
        return speeds, q, loads, lifted, force, inverse

    def contact(self, state: np.ndarray) -> ContactState:
        """Return the :class:`ContactState` of ``state`` (a layout vector, shape (size,))."""
        n = self.count
        speeds, q, loads, lifted, force, _ = self._solve(state[self._velocity])
        forces = self._coefficients * loads[self._twice] * q
        return ContactState(speeds[:n], speeds[n:], loads,
                            np.zeros(n, bool) if lifted is None else lifted, forces[:n],
                            forces[n:], np.array(force))

    def add_force(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                  out: np.ndarray) -> None:
        """Add ``-r F`` [N*m] to the wheels' rows and ``Mᵀ F + Aᵀ Fr`` to the twist's."""
        _, q, loads, _, _, _ = self._solve(state[self._velocity])
        out[self._velocity] += self._wrench_map.dot(self._coefficients * loads[self._twice] * q)

    def add_force_and_jacobian(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                               force: np.ndarray, jacobian: np.ndarray) -> None:
        """
        Add the force and its exact Jacobian on the velocity block (one contact solve).

        ``d phi / d z = [diag(c N) + diag(c q) S dN/dq] diag(q' / σ) G`` with ``phi = [F; Fr]``,
        ``c = [mu; -mu_r]``, ``q' = 1 - q²``, ``S`` stacking the n loads twice and
        ``dN/dq = T (I - P T)⁻¹ [X_k F_h + P_k N_0]_k`` (zero rows for lifted wheels).
        """
        velocity = self._velocity
        _, q, loads, lifted, (force_x, force_y), inverse = self._solve(state[velocity])
        twice = self._twice
        weights = self._coefficients * loads[twice]
        force[velocity] += self._wrench_map.dot(weights * q)
        slope = (1.0 - q * q) * self._inverse_slip_velocity
        rate = slope[:, np.newaxis] * self._slip_map                        # dq/dz
        first, second = self._cross_by_force
        sensitivity = first * force_x + second * force_y + self._static_force_map
        solve = np.array(inverse).reshape(2, 2)
        load_rate = self.transfer.dot(solve.dot(sensitivity.dot(rate)))     # dN/dz, (n, nz)
        if lifted is not None:
            load_rate[lifted] = 0.0
        contact_rate = (weights[:, np.newaxis] * rate
                        + (self._coefficients * q)[:, np.newaxis] * load_rate[twice])
        jacobian[velocity, velocity] += self._wrench_map.dot(contact_rate)

    def add_jacobian(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                     out: np.ndarray) -> None:
        """Add the exact Jacobian of :meth:`add_force` (see :meth:`add_force_and_jacobian`)."""
        self.add_force_and_jacobian(state, command, mode, np.zeros(out.shape[0]), out)

    def add_integrands(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                       out: np.ndarray) -> None:
        """Add the dissipated power ``Σ F_i s_i - Fr_i u_i`` [W] to ``friction_loss``."""
        speeds, q, loads, _, _, _ = self._solve(state[self._velocity])
        out[self._friction] += float((self._coefficients * loads[self._twice] * q
                                      * self._signs).dot(speeds))
