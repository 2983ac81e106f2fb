"""
The wheel-speed law of the controller, in the form the firmware runs it.

The law is that of :class:`~ssl_omni_control.control.controller.OmniController`.

The controller's step is (see :mod:`ssl_omni_control.control.loop`)::

    j = j_ff + K_p E (omega_ref - omega) + K_i z - K_delay [u_{k-1}; ...; u_{k-d}]
    j_ff = (C_j omega_ref + H_j omega_ref') / k_j                         (eq. 21)
    if max_i |j_i| > I_max: j <- j I_max / max_i |j_i|                   (no integration)
    else:                   z <- z + T E (omega_ref - omega)
    u_k = j - j_ff

with C_j = B_eq I (eq. 20). The integrators start at zero and only ever add vectors of
range(E). With E the identity (``raw`` SISO, ``full`` LQR, any 3-wheel robot) the firmware
keeps them as they are. With E = U Uᵀ the projector onto range(M) (``body_consistent``
feedback of a robot with more than 3 wheels; U is
:func:`~ssl_omni_control.control.lqr.range_basis`), it keeps their coordinates
a = Uᵀ z in that basis instead: z = U a exactly, so

    K_p E (omega_ref - omega) = (K_p U) e,   e = Uᵀ (omega_ref - omega),
    K_i z = (K_i U) a,   a <- a + T e,

which is the same law with 3 integrators instead of n, and no rounding error of the
firmware's can ever move them out of range(E) into the wheels-fighting mode (MODEL_NOTES
P2). :func:`firmware_law` checks both identities on the design before it returns.
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np

from ssl_omni_control.control.controller import ControllerSetup
from ssl_omni_control.control.lqr import range_basis
from ssl_omni_control.model.dynamics import coulomb_torque, OmniModel

#: Entries of E - I (or E - U Uᵀ) below this are rounding of the design (float64).
STRUCTURE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class FirmwareLaw:
    """
    One design's law, as tables in SI units, ready to be written as C.

    Attributes
    ----------
    mode : str
        ``'siso'`` or ``'lqr'``.
    wheel_count : int
        n.
    period : float
        Control period T [s].
    max_current : float
        I_max [A] of the current limit.
    feedforward : bool
        Whether j_ff is added (``controller.feedforward``).
    error_basis : ndarray, shape (3, n), or None
        Uᵀ when the integrators live in range(M) (E = U Uᵀ), None when E is the identity.
    proportional : ndarray, shape (n, m)
        K_p U, or K_p (m = n) [A*s/rad].
    integral : ndarray, shape (n, m)
        K_i U, or K_i [A/rad].
    delay : ndarray, shape (n, d n)
        [K_1, ..., K_d] on the last d deviations u [1].
    speed_feedforward : float
        B_eq / k_j [A*s/rad]: C_j / k_j = (B_eq / k_j) I.
    acceleration_feedforward : ndarray, shape (n, n)
        H_j / k_j [A*s²/rad].
    wheel_map : ndarray, shape (n, 3)
        (1/r) M [1/m, 1/m, 1] (eq. 6): body twist to wheel speeds.
    top_speed : float
        The no-load wheel speed the supply allows [rad/s]
        (:meth:`~ssl_omni_control.model.dynamics.OmniModel.free_speed_limit`).
    max_wheel_speed, max_linear_velocity, max_angular_velocity : float
        The reference limits [rad/s, m/s, rad/s].
    max_linear_acceleration, max_angular_acceleration : float
        The reference limits [m/s², rad/s²].

    """

    mode: str
    wheel_count: int
    period: float
    max_current: float
    feedforward: bool
    error_basis: Optional[np.ndarray]
    proportional: np.ndarray
    integral: np.ndarray
    delay: np.ndarray
    speed_feedforward: float
    acceleration_feedforward: np.ndarray
    wheel_map: np.ndarray
    top_speed: float
    max_wheel_speed: float
    max_linear_velocity: float
    max_angular_velocity: float
    max_linear_acceleration: float
    max_angular_acceleration: float

    @property
    def delay_steps(self) -> int:
        """Return d, the number of past deviations the law uses."""
        return self.delay.shape[1] // self.wheel_count

    @property
    def integrator_count(self) -> int:
        """Return the number of integrators the firmware keeps (3 in range(M), or n)."""
        return self.proportional.shape[1]

    @property
    def reduced(self) -> bool:
        """Return True if the integrators are kept as coordinates of range(M)."""
        return self.error_basis is not None

    def coordinates(self, wheel_vector: np.ndarray) -> np.ndarray:
        """
        Return a wheel-space vector (shape (..., n)) in the integrators' coordinates.

        Uᵀ x when the integrators live in range(M), else x: the firmware's integrators for
        the controller's z, or its speed error e for omega_ref - omega.
        """
        wheel_vector = np.asarray(wheel_vector, dtype=float)
        return wheel_vector @ self.error_basis.T if self.reduced else wheel_vector.copy()

    def wheel_rate_bound(self) -> float:
        """
        Return the largest |omega_ref'_i| [rad/s²] the reference shaper can produce.

        A reference step changes the twist by d with |[d_v, d_vn]| <= a T and
        |d_omega| <= alpha T, so wheel i's speed by at most
        D_i = T (|M_i,xy| a + |M_i3| alpha) / r (|M_i,xy| = 1 for eq. 1's rows). When the
        wheel-speed limit W then scales the twist by f < 1, 1 - f <= max_j D_j / W and
        |f (omega_old + delta) - omega_old|_i <= D_i + (1 - f) W <= 2 max_j D_j. Divided by T:
        2 max_j (|M_j,xy| a + |M_j3| alpha) / r.
        """
        return 2.0 * float(np.max(self._wheel_steps()))

    def twist_rate_bounds(self) -> Tuple[float, float]:
        """
        Return the largest linear and angular reference rates [m/s², rad/s²] of the shaper.

        From the step of :meth:`wheel_rate_bound`: rate = (f d - (1 - f) v_old) / T, so the
        linear part is at most a + v_max max_j D_j / (W T), the angular alpha +
        omega_max max_j D_j / (W T).
        """
        ratio = float(np.max(self._wheel_steps())) / self.max_wheel_speed
        return (self.max_linear_acceleration + self.max_linear_velocity * ratio,
                self.max_angular_acceleration + self.max_angular_velocity * ratio)

    def _wheel_steps(self) -> np.ndarray:
        planar = np.hypot(self.wheel_map[:, 0], self.wheel_map[:, 1])
        return (planar * self.max_linear_acceleration
                + np.abs(self.wheel_map[:, 2]) * self.max_angular_acceleration)


def _is_identity(matrix: np.ndarray) -> bool:
    return bool(np.max(np.abs(matrix - np.eye(matrix.shape[0]))) <= STRUCTURE_TOLERANCE)


def _frozen(value) -> np.ndarray:
    array = np.array(value, dtype=float)
    array.setflags(write=False)
    return array


def firmware_law(setup: ControllerSetup, model: OmniModel) -> FirmwareLaw:
    """
    Return the law of ``setup`` (from :func:`~ssl_omni_control.control.controller.prepare_setup`).

    Raises
    ------
    ValueError
        If the error map is neither the identity nor U Uᵀ, or the reduced form does not
        reproduce the controller's K_p E and K_i on range(E) (a design this export does not
        know), or the feedforward has dry friction, torque vectoring or the velocity
        product (not exported).

    """
    gains, params = setup.gains, setup.params
    controller = params.controller
    if controller.feedforward and coulomb_torque(params.motor, params.wheel) > 0.0:
        raise ValueError('motor.coulomb_friction, wheel.coulomb_friction: the firmware export '
                         'has no dry-friction feedforward yet; set both to 0 (or '
                         'controller.feedforward: false) to export')
    if controller.feedforward and controller.traction_allocation and model.wheel_count > 3:
        raise ValueError('controller.traction_allocation: the firmware export has no torque '
                         'vectoring (its feedforward needs the loads, a step of the floor '
                         'model); set it to false to export')
    if controller.feedforward and controller.feedforward_velocity_product:
        raise ValueError('controller.feedforward_velocity_product: the firmware export has no '
                         'velocity-product feedforward yet; set it to false to export')
    count = model.wheel_count
    error_map = np.asarray(gains.error_map)
    if _is_identity(error_map):
        basis = None
        proportional = np.array(gains.proportional)
        integral = np.array(gains.integral)
    else:
        left = range_basis(model)
        if np.max(np.abs(error_map - left @ left.T)) > STRUCTURE_TOLERANCE:
            raise ValueError(f'the {gains.mode} error map is neither I nor U U^T: the '
                             'firmware export does not know this design')
        basis = left.T
        proportional = gains.proportional @ left
        integral = gains.integral @ left
        scale = max(float(np.max(np.abs(gains.proportional))), 1.0)
        if np.max(np.abs(proportional @ basis - gains.proportional @ error_map)) > \
                STRUCTURE_TOLERANCE * scale:
            raise ValueError('K_p U U^T differs from K_p E: the reduced law would not be '
                             "the controller's")
    limits = setup.limits
    return FirmwareLaw(
        mode=gains.mode, wheel_count=count, period=gains.period,
        max_current=params.motor.max_current, feedforward=params.controller.feedforward,
        error_basis=None if basis is None else _frozen(basis),
        proportional=_frozen(proportional), integral=_frozen(integral),
        delay=_frozen(gains.delay), speed_feedforward=model.B_eq / model.k_j,
        acceleration_feedforward=_frozen(model.H_j / model.k_j),
        wheel_map=_frozen(model.M / model.wheel_radius),
        top_speed=model.free_speed_limit(params.motor.supply_voltage),
        max_wheel_speed=limits.max_wheel_speed,
        max_linear_velocity=limits.max_linear_velocity,
        max_angular_velocity=limits.max_angular_velocity,
        max_linear_acceleration=limits.max_linear_acceleration,
        max_angular_acceleration=limits.max_angular_acceleration)


def describe_design(setup: ControllerSetup, model: OmniModel) -> Tuple[str, ...]:
    """Return the lines of the design's parameters for the generated file's comment."""
    params = setup.params
    robot, motor, controller = params.robot, params.motor, params.controller
    angles = ', '.join(f'{math.degrees(a):g}' for a in robot.wheel_angles)
    lines = [
        f'robot: {robot.wheel_count} wheels at alpha = [{angles}] deg, '
        f'r = {robot.wheel_radius:g} m, m = {robot.mass:g} kg, I_cm = {robot.inertia:g} kg*m^2',
        f'motor: K = {motor.torque_constant:g} N*m/A, R = {motor.resistance:g} ohm, '
        f'N = {motor.gear_ratio:g}, eta = {motor.gear_efficiency:g}, '
        f'I_max = {motor.max_current:g} A, supply {motor.supply_voltage:g} V',
        f'model: J_eq = {model.J_eq:.6g} kg*m^2, B_eq = {model.B_eq:.6g} N*m*s/rad, '
        f'k_j = {model.k_j:.6g} N*m/A',
        f'controller: mode {controller.mode}, {controller.rate_hz:g} Hz, feedforward '
        f'{"on" if controller.feedforward else "off"}',
    ]
    if setup.gains.mode == 'siso':
        siso = controller.siso
        source = 'hand-set' if siso.kp else 'designed'
        lines.append(f'siso: {source}, {siso.bandwidth_hz:g} Hz, damping {siso.damping:g}, '
                     f'inertia {siso.inertia}, feedback {siso.feedback}')
    else:
        lqr = controller.lqr
        lines.append(f'lqr: q_speed {lqr.q_speed:g}, q_integral {lqr.q_integral:g}, '
                     f'r_current {lqr.r_current:g}, delay_steps {lqr.delay_steps}, '
                     f'feedback {lqr.feedback}')
    return tuple(lines)
