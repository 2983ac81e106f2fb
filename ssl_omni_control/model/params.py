"""
The robot's parameters: the ``robot``, ``motor``, ``wheel`` and ``floor`` sections.

:data:`ROBOT_SECTIONS` is the part of the configuration every node and tool reads (see
:mod:`ssl_omni_control.model.schema` for the format and the loader); :data:`MODEL_SCHEMA`
validates it alone. Angles are given in degrees and held in radians.
"""

from dataclasses import dataclass
import math
from typing import Any, Mapping, Tuple

import numpy as np
from ssl_omni_control.model.kinematics import wheel_matrix
from ssl_omni_control.model.schema import (ConfigError, DOUBLE, DOUBLE_ARRAY, EFFICIENCY,
                                           NON_NEGATIVE, ParamSpec, POSITIVE, Rule, Schema,
                                           Section, section_values, spec)

#: robot.wheel_distance: 0 (its default) means "not given: robot.wheel_distances holds l_i".
DISTANCE_OR_UNSET = Rule(lambda x: x >= 0.0,
                         'must be > 0, or 0 (the default) when robot.wheel_distances is given',
                         (0.0, math.inf))

#: The parameters of the robot, motor and wheel sections (report §§3-5, MODEL_NOTES).
ROBOT_SPECS: Tuple[ParamSpec, ...] = (
    spec('robot.mass', DOUBLE, None, 'kg', 'Robot mass m (eq. 10).', POSITIVE),
    spec('robot.inertia', DOUBLE, None, 'kg*m^2',
         'Moment of inertia I_cm about the centre of mass (eq. 10).', POSITIVE),
    spec('robot.com_offset', DOUBLE_ARRAY, [0.0, 0.0], 'm',
         'Centre of mass [x_cm, y_cm] in base_link, from the reference point (eq. 11).',
         length=2),
    spec('robot.wheel_angles_deg', DOUBLE_ARRAY, None, 'deg',
         'Wheel position angles alpha_i, counter-clockwise from the front (eq. 1).'),
    spec('robot.wheel_betas_deg', DOUBLE_ARRAY, [], 'deg',
         'Wheel axis offsets beta_i (eq. 1); empty means zero for every wheel.'),
    spec('robot.wheel_distance', DOUBLE, 0.0, 'm',
         'Common distance l from the reference point to every wheel (eq. 1); '
         'give this or robot.wheel_distances (0: not given).', DISTANCE_OR_UNSET),
    spec('robot.wheel_distances', DOUBLE_ARRAY, [], 'm',
         'Per-wheel distances l_i (eq. 1); give this or robot.wheel_distance.'),
    spec('robot.wheel_radius', DOUBLE, None, 'm', 'Wheel radius r (eq. 1).', POSITIVE),
    spec('motor.torque_constant', DOUBLE, None, 'N*m/A', 'Torque constant K (eq. 19).',
         POSITIVE),
    spec('motor.resistance', DOUBLE, None, 'ohm', 'Terminal resistance R (eq. 23).', POSITIVE),
    spec('motor.rotor_inertia', DOUBLE, None, 'kg*m^2', 'Rotor inertia J_m (eq. 19).',
         NON_NEGATIVE),
    spec('motor.viscous_friction', DOUBLE, None, 'N*m*s/rad',
         'Motor viscous friction B_m (eq. 19).', NON_NEGATIVE),
    spec('motor.gear_ratio', DOUBLE, None, '1',
         'Reduction N: the motor turns N times per wheel turn (eq. 18).', POSITIVE),
    spec('motor.gear_efficiency', DOUBLE, None, '1', 'Gear efficiency eta (eq. 18).',
         EFFICIENCY),
    spec('motor.max_current', DOUBLE, None, 'A', 'Current limit of the motor driver.',
         POSITIVE),
    spec('motor.supply_voltage', DOUBLE, None, 'V', 'Supply (battery) voltage.', POSITIVE),
    spec('motor.coulomb_friction', DOUBLE, 0.0, 'N*m',
         'Dry (Coulomb) friction torque at the motor shaft; the wheel sees N eta times it. '
         "0 (the default) leaves the report's viscous-only model.", NON_NEGATIVE),
    spec('wheel.inertia', DOUBLE, None, 'kg*m^2', 'Wheel spin inertia J_w (eq. 17).',
         NON_NEGATIVE),
    spec('wheel.viscous_friction', DOUBLE, None, 'N*m*s/rad',
         'Wheel viscous friction B_w (eq. 17).', NON_NEGATIVE),
    spec('wheel.coulomb_friction', DOUBLE, 0.0, 'N*m',
         'Dry (Coulomb) friction torque at the wheel axle; 0 (the default) leaves the '
         "report's viscous-only model.", NON_NEGATIVE),
    spec('floor.mu', DOUBLE, 0.8, '1',
         'Friction coefficient of wheel on floor along the rolling direction. An estimate: '
         'no SSL team publishes a measured carpet value; 0.8 is what grSim uses for its '
         'wheel contact.', POSITIVE),
    spec('floor.roller_mu', DOUBLE, 0.05, '1',
         'Friction of the rollers against sliding along the wheel axle (0: ideal rollers); '
         '0.05 as grSim has it, an estimate.', NON_NEGATIVE),
    spec('floor.slip_velocity', DOUBLE, 0.01, 'm/s',
         'Slip speed at which the regularised contact force F = mu N tanh(s / this) '
         'reaches 76 % of mu N; smaller is closer to ideal Coulomb contact and stiffer.',
         POSITIVE),
    spec('floor.cm_height', DOUBLE, 0.049, 'm',
         'Height of the centre of mass above the floor, for load transfer; 0.049 m is what '
         'one open-source SSL robot design states, an estimate for others.', NON_NEGATIVE),
    spec('floor.gravity', DOUBLE, 9.81, 'm/s^2', 'Gravitational acceleration g.', POSITIVE),
)


@dataclass(frozen=True)
class RobotParams:
    """Rigid-body and layout parameters (report §§2-4). Angles in radians."""

    mass: float
    inertia: float
    com_offset: Tuple[float, float]
    wheel_angles: Tuple[float, ...]
    wheel_betas: Tuple[float, ...]
    wheel_distances: Tuple[float, ...]
    wheel_radius: float

    @property
    def wheel_count(self) -> int:
        """Return the number of wheels n."""
        return len(self.wheel_angles)


@dataclass(frozen=True)
class MotorParams:
    """DC motor, gear and driver parameters (report §5)."""

    torque_constant: float
    resistance: float
    rotor_inertia: float
    viscous_friction: float
    gear_ratio: float
    gear_efficiency: float
    max_current: float
    supply_voltage: float
    coulomb_friction: float = 0.0


@dataclass(frozen=True)
class WheelParams:
    """Wheel spin inertia and friction (report §5)."""

    inertia: float
    viscous_friction: float
    coulomb_friction: float = 0.0


@dataclass(frozen=True)
class FloorParams:
    """The floor under the wheels: friction, the contact's regularisation, load transfer."""

    mu: float
    roller_mu: float
    slip_velocity: float
    cm_height: float
    gravity: float


def _robot_params(values: Mapping[str, Any], built: Mapping[str, Any]) -> RobotParams:
    angles = [math.radians(a) for a in values['robot.wheel_angles_deg']]
    count = len(angles)
    if count < 3:
        raise ConfigError('robot.wheel_angles_deg', 'must list at least 3 wheels',
                          values['robot.wheel_angles_deg'])
    betas_deg = values['robot.wheel_betas_deg'] or [0.0] * count
    if len(betas_deg) != count:
        raise ConfigError('robot.wheel_betas_deg',
                          f'must have one value per wheel ({count}, as robot.wheel_angles_deg)',
                          betas_deg)
    distance = values['robot.wheel_distance']
    distances = values['robot.wheel_distances']
    if distances and distance:
        raise ConfigError('robot.wheel_distances',
                          'and robot.wheel_distance must not both be given')
    if not distances:
        if not distance:
            raise ConfigError('robot.wheel_distance',
                              'is required (or robot.wheel_distances, one per wheel), > 0')
        distances = [distance] * count
    if len(distances) != count:
        raise ConfigError('robot.wheel_distances',
                          f'must have one value per wheel ({count}, as robot.wheel_angles_deg)',
                          distances)
    if any(d <= 0.0 for d in distances):
        raise ConfigError('robot.wheel_distances', 'must be > 0 for every wheel', distances)
    com = values['robot.com_offset']
    robot = RobotParams(
        mass=values['robot.mass'], inertia=values['robot.inertia'],
        com_offset=(com[0], com[1]), wheel_angles=tuple(angles),
        wheel_betas=tuple(math.radians(b) for b in betas_deg),
        wheel_distances=tuple(distances), wheel_radius=values['robot.wheel_radius'])
    matrix = wheel_matrix(robot.wheel_angles, robot.wheel_betas, robot.wheel_distances)
    if np.linalg.matrix_rank(matrix) < 3:
        raise ConfigError('robot.wheel_angles_deg',
                          'must give a layout with rank(M) = 3 (the robot cannot move in '
                          'every direction: wheels parallel or all on one line)',
                          values['robot.wheel_angles_deg'])
    condition = layout_condition(matrix)
    if not condition <= MAX_LAYOUT_CONDITION:
        raise ConfigError('robot.wheel_angles_deg',
                          f'must give a layout with cond(M, rotation column / mean l) <= '
                          f'{MAX_LAYOUT_CONDITION:g} (got {condition:.4g}: some direction needs '
                          f'that many times the wheel speed of another; wheels nearly '
                          f'parallel)', values['robot.wheel_angles_deg'])
    return robot


#: The largest :func:`layout_condition` a wheel layout may have. The usual SSL layouts have
#: 1.41 (symmetric, 3 to 5 wheels) to 1.7 (front wheels at +-60 deg); 100 is a layout in which
#: one direction of motion needs 100 times the wheel speed of another (wheels 1 deg from
#: parallel give 115).
MAX_LAYOUT_CONDITION = 100.0


def layout_condition(matrix: np.ndarray) -> float:
    """
    Return the 2-norm condition number of M (eq. 2) with its rotation column made unitless.

    The third column of M is in metres (l_i cos beta_i); dividing it by its mean magnitude
    makes the figure independent of the robot's size, so it measures the layout alone.
    """
    scaled = np.array(matrix, dtype=float)
    scaled[:, 2] /= max(float(np.mean(np.abs(scaled[:, 2]))), np.finfo(float).tiny)
    return float(np.linalg.cond(scaled))


def _motor_params(values: Mapping[str, Any], built: Mapping[str, Any]) -> MotorParams:
    return MotorParams(**section_values(values, 'motor.'))


def _wheel_params(values: Mapping[str, Any], built: Mapping[str, Any]) -> WheelParams:
    wheel = WheelParams(**section_values(values, 'wheel.'))
    motor = built['motor']
    equivalent_inertia = (motor.gear_ratio ** 2 * motor.gear_efficiency * motor.rotor_inertia
                          + wheel.inertia)
    if equivalent_inertia <= 0.0:
        raise ConfigError('motor.rotor_inertia', 'and wheel.inertia must not both be 0: '
                          'J_eq = N^2 eta J_m + J_w = 0 makes H_j singular (MODEL_NOTES P1)')
    return wheel


def _floor_params(values: Mapping[str, Any], built: Mapping[str, Any]) -> FloorParams:
    return FloorParams(**section_values(values, 'floor.'))


def _specs_of(section: str) -> Tuple[ParamSpec, ...]:
    return tuple(item for item in ROBOT_SPECS if item.name.startswith(section + '.'))


#: The robot's sections, in build order: every schema starts with them.
ROBOT_SECTIONS: Tuple[Section, ...] = (
    Section('robot', _specs_of('robot'), _robot_params),
    Section('motor', _specs_of('motor'), _motor_params),
    Section('wheel', _specs_of('wheel'), _wheel_params, needs=('motor',)),
    Section('floor', _specs_of('floor'), _floor_params),
)
#: The model's own schema: the robot alone (``ssl_omni model``, the envelope).
MODEL_SCHEMA = Schema(*ROBOT_SECTIONS)
