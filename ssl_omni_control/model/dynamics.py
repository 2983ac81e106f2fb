"""
Wheel-space dynamics of the robot with motors and wheels (report §§4-5, eqs. 10-26).

All matrices are in SI units with wheel speeds omega_w [rad/s] as the state. :class:`OmniModel`
computes every quantity once from validated parameters; the functions below are the equations
themselves and can be used alone.
"""

from dataclasses import dataclass, field
from typing import Optional, Tuple

import numpy as np
from scipy.linalg import expm

from ssl_omni_control.model.kinematics import (body_twist, null_space_projector, wheel_matrix,
                                               wheel_matrix_pinv, wheel_speeds)
from ssl_omni_control.model.params import MotorParams, WheelParams
from ssl_omni_control.model.schema import OmniParams


def body_inertia_matrix(mass: float, inertia: float,
                        com_offset: Tuple[float, float]) -> np.ndarray:
    """
    Return D, the kinetic-energy matrix of the body twist: T = ½ v_rᵀ D v_r (eqs. 10, 11).

    With the centre of mass at [x_cm, y_cm] from the reference point,
    ``v_cm = [v - omega y_cm, v_n + omega x_cm]``, hence
    ``D = [[m, 0, -m y_cm], [0, m, m x_cm], [-m y_cm, m x_cm, I_cm + m (x_cm² + y_cm²)]]``.
    Units: [kg, kg, kg*m; ...; kg*m, kg*m, kg*m²].
    """
    x_cm, y_cm = com_offset
    return np.array([
        [mass, 0.0, -mass * y_cm],
        [0.0, mass, mass * x_cm],
        [-mass * y_cm, mass * x_cm, inertia + mass * (x_cm ** 2 + y_cm ** 2)],
    ])


def robot_inertia_matrix(matrix_pinv: np.ndarray, wheel_radius: float,
                         body_inertia: np.ndarray) -> np.ndarray:
    """
    Return H_r = r² (M⁺)ᵀ D M⁺ [kg*m²], the body's inertia seen by the wheels (eqs. 12-16).

    The Hessian of T(omega_w) with v_r = r M⁺ omega_w substituted (eq. 12). For x_cm = y_cm = 0
    and the report's layout it has I_d, I_wc and I_sc of eqs. (14)-(16). Rank 3 for any n
    (MODEL_NOTES P1). Shape (n, n).
    """
    return wheel_radius ** 2 * matrix_pinv.T @ body_inertia @ matrix_pinv


def equivalent_inertia(motor: MotorParams, wheel: WheelParams) -> float:
    """Return J_eq = N² eta J_m + J_w [kg*m²], motor and wheel seen at the wheel (eq. 20)."""
    return motor.gear_ratio ** 2 * motor.gear_efficiency * motor.rotor_inertia + wheel.inertia


def equivalent_damping(motor: MotorParams, wheel: WheelParams) -> float:
    """Return B_eq = N² eta B_m + B_w [N*m*s/rad], viscous friction at the wheel (eq. 20)."""
    return (motor.gear_ratio ** 2 * motor.gear_efficiency * motor.viscous_friction
            + wheel.viscous_friction)


def coulomb_torque(motor: MotorParams, wheel: WheelParams) -> float:
    """
    Return T_c = N eta T_m + T_w [N*m], the dry friction torque at the wheel.

    The motor's Coulomb torque T_m (``motor.coulomb_friction``, at its shaft) reaches the wheel
    through the gear as the viscous one does (eq. 20), the axle's T_w
    (``wheel.coulomb_friction``) as it is. Beyond the report (its future work).
    """
    return (motor.gear_ratio * motor.gear_efficiency * motor.coulomb_friction
            + wheel.coulomb_friction)


def current_gain(motor: MotorParams) -> float:
    """Return k_j = N eta K [N*m/A], wheel torque per ampere (eqs. 20, 21)."""
    return motor.gear_ratio * motor.gear_efficiency * motor.torque_constant


def back_emf_damping(motor: MotorParams) -> float:
    """
    Return N² eta K² / R [N*m*s/rad], the damping of the back-EMF (eq. 25 with E2).

    The motor turns at N omega_w, so its back-EMF is K N omega_w (MODEL_NOTES E2; the report's
    eq. 23 prints K omega_w, which is right only for N = 1).
    """
    return (motor.gear_ratio ** 2 * motor.gear_efficiency * motor.torque_constant ** 2
            / motor.resistance)


def voltage_gain(motor: MotorParams) -> float:
    """Return k_v = N eta K / R [N*m/V], wheel torque per volt at stall (eq. 25)."""
    return motor.gear_ratio * motor.gear_efficiency * motor.torque_constant / motor.resistance


def state_space(inertia: np.ndarray, damping: np.ndarray,
                gain: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return A = -H⁻¹C and B = k H⁻¹ of omega_w' = A omega_w + B u (eq. 26).

    ``inertia`` is H_j (or H_v = H_j), ``damping`` C_j (or C_v), ``gain`` k_j (or k_v).
    """
    inverse = np.linalg.inv(inertia)
    return -inverse @ damping, gain * inverse


def discretize_zoh(state_matrix: np.ndarray, input_matrix: np.ndarray,
                   period: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the exact zero-order-hold discretization (A_d, B_d) of (A, B) at ``period`` [s].

    ``A_d = exp(A T)`` and ``B_d = ∫₀ᵀ exp(A s) ds B``, both from one matrix exponential of
    the augmented matrix ``[[A, B], [0, 0]] T`` (Van Loan), so it holds for singular A too.
    """
    if not period > 0.0:
        raise ValueError(f'period must be > 0 s, got {period}')
    states, inputs = input_matrix.shape
    augmented = np.zeros((states + inputs, states + inputs))
    augmented[:states, :states] = state_matrix
    augmented[:states, states:] = input_matrix
    exponential = expm(augmented * period)
    return exponential[:states, :states], exponential[:states, states:]


def velocity_product_body(twist: np.ndarray, mass: float,
                          com_offset: Tuple[float, float]) -> np.ndarray:
    """
    Return c(v_r) [N, N, N*m], the velocity-product term of a rotating body (MODEL_NOTES E3).

    Newton-Euler in base_link: ``D v_r' + c(v_r) = F_r`` with
    ``c = [-m omega (v_n + omega x_cm), m omega (v - omega y_cm), m omega (x_cm v + y_cm v_n)]``.
    ``v_rᵀ c = 0``: the term does no work. ``twist`` may be shape (3,) or (3, k).
    """
    v, v_n, omega = np.asarray(twist, dtype=float)
    x_cm, y_cm = com_offset
    return np.array([
        -mass * omega * (v_n + omega * x_cm),
        mass * omega * (v - omega * y_cm),
        mass * omega * (x_cm * v + y_cm * v_n),
    ])


def velocity_product_wheel(speeds: np.ndarray, matrix_pinv: np.ndarray, wheel_radius: float,
                           mass: float, com_offset: Tuple[float, float]) -> np.ndarray:
    """Return r (M⁺)ᵀ c(r M⁺ omega_w) [N*m], the term E3 adds to the left side of eq. (21)."""
    twist = body_twist(matrix_pinv, wheel_radius, speeds)
    return wheel_radius * matrix_pinv.T @ velocity_product_body(twist, mass, com_offset)


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class OmniModel:
    """
    Every matrix of the report for one validated configuration, computed once.

    Attributes follow the report's names: ``M`` (n, 3) and ``M_pinv`` (3, n) of eqs. (2), (5);
    ``D`` (3, 3) and ``H_r`` (n, n) of eqs. (10)-(16); ``J_eq``, ``B_eq``, ``k_j`` and
    ``H_j``, ``C_j`` of eqs. (20), (21); ``I_d_prime`` (n,) of eq. (22); ``H_v``, ``C_v``,
    ``k_v`` of eq. (25) with MODEL_NOTES E2; ``A_current``, ``B_current``, ``A_voltage``,
    ``B_voltage`` of eq. (26); ``null_projector`` of MODEL_NOTES P2.
    """

    params: OmniParams
    M: np.ndarray = field(init=False, repr=False)
    M_pinv: np.ndarray = field(init=False, repr=False)
    D: np.ndarray = field(init=False, repr=False)
    H_r: np.ndarray = field(init=False, repr=False)
    J_eq: float = field(init=False)
    B_eq: float = field(init=False)
    k_j: float = field(init=False)
    H_j: np.ndarray = field(init=False, repr=False)
    C_j: np.ndarray = field(init=False, repr=False)
    I_d_prime: np.ndarray = field(init=False, repr=False)
    H_v: np.ndarray = field(init=False, repr=False)
    C_v: np.ndarray = field(init=False, repr=False)
    k_v: float = field(init=False)
    A_current: np.ndarray = field(init=False, repr=False)
    B_current: np.ndarray = field(init=False, repr=False)
    A_voltage: np.ndarray = field(init=False, repr=False)
    B_voltage: np.ndarray = field(init=False, repr=False)
    null_projector: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        robot, motor, wheel = self.params.robot, self.params.motor, self.params.wheel
        count = robot.wheel_count
        matrix = wheel_matrix(robot.wheel_angles, robot.wheel_betas, robot.wheel_distances)
        pinv = wheel_matrix_pinv(matrix)
        body = body_inertia_matrix(robot.mass, robot.inertia, robot.com_offset)
        robot_inertia = robot_inertia_matrix(pinv, robot.wheel_radius, body)
        j_eq = equivalent_inertia(motor, wheel)
        b_eq = equivalent_damping(motor, wheel)
        h_j = robot_inertia + j_eq * np.eye(count)
        c_j = b_eq * np.eye(count)
        c_v = (b_eq + back_emf_damping(motor)) * np.eye(count)
        a_current, b_current = state_space(h_j, c_j, current_gain(motor))
        a_voltage, b_voltage = state_space(h_j, c_v, voltage_gain(motor))
        values = {
            'M': matrix, 'M_pinv': pinv, 'D': body, 'H_r': robot_inertia,
            'H_j': h_j, 'C_j': c_j, 'I_d_prime': np.diag(h_j), 'H_v': h_j, 'C_v': c_v,
            'A_current': a_current, 'B_current': b_current,
            'A_voltage': a_voltage, 'B_voltage': b_voltage,
            'null_projector': null_space_projector(matrix),
        }
        for name, value in values.items():
            object.__setattr__(self, name, _frozen(value))
        for name, value in (('J_eq', j_eq), ('B_eq', b_eq), ('k_j', current_gain(motor)),
                            ('k_v', voltage_gain(motor))):
            object.__setattr__(self, name, float(value))

    @property
    def wheel_count(self) -> int:
        """Return the number of wheels n."""
        return self.params.robot.wheel_count

    @property
    def wheel_radius(self) -> float:
        """Wheel radius r [m]."""
        return self.params.robot.wheel_radius

    def wheel_speeds(self, twist: np.ndarray) -> np.ndarray:
        """Return omega_w = (1/r) M v_r [rad/s] (eq. 6)."""
        return wheel_speeds(self.M, self.wheel_radius, twist)

    def body_twist(self, speeds: np.ndarray) -> np.ndarray:
        """Return v_r = r M⁺ omega_w [m/s, m/s, rad/s] (eq. 7)."""
        return body_twist(self.M_pinv, self.wheel_radius, speeds)

    def null_space_speed(self, speeds: np.ndarray) -> float:
        """Return |P omega_w| [rad/s], the wheel speed the no-slip constraint forbids (P2)."""
        return float(np.linalg.norm(self.null_projector @ np.asarray(speeds, dtype=float)))

    def velocity_product(self, speeds: np.ndarray) -> np.ndarray:
        """Return r (M⁺)ᵀ c(r M⁺ omega_w) [N*m], MODEL_NOTES E3 mapped to wheel space."""
        robot = self.params.robot
        return velocity_product_wheel(speeds, self.M_pinv, robot.wheel_radius, robot.mass,
                                      robot.com_offset)

    def discretized(self, rate_hz: float, *,
                    input_kind: str = 'current') -> Tuple[np.ndarray, np.ndarray]:
        """
        Return (A_d, B_d), the exact ZOH discretization of eq. (26) at ``rate_hz``.

        ``input_kind`` is ``'current'`` (eq. 21, u = j [A]) or ``'voltage'`` (eq. 25, u = V).
        """
        if input_kind == 'current':
            pair = (self.A_current, self.B_current)
        elif input_kind == 'voltage':
            pair = (self.A_voltage, self.B_voltage)
        else:
            raise ValueError(f"input_kind must be 'current' or 'voltage', got {input_kind!r}")
        if not rate_hz > 0.0:
            raise ValueError(f'rate_hz must be > 0, got {rate_hz}')
        return discretize_zoh(*pair, 1.0 / rate_hz)

    def free_speed_limit(self, supply_voltage: Optional[float] = None) -> float:
        """
        Return the largest steady wheel speed the supply allows at no load [rad/s].

        From eq. (25) at steady state with one wheel alone: (B_eq + N² eta K²/R) omega = k_v V,
        for ``supply_voltage`` (default: the model's ``motor.supply_voltage``; the supply may
        change at run time, the motor constants may not).
        """
        motor = self.params.motor
        voltage = motor.supply_voltage if supply_voltage is None else supply_voltage
        return self.k_v * voltage / (self.B_eq + back_emf_damping(motor))
