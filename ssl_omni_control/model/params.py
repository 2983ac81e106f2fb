"""
Typed, validated parameters of the robot, its motors and wheels: the one loader.

Every node and every command-line tool reads its configuration through this module, so a
parameter has one name, one unit, one default and one rule everywhere. The file format is a
ROS 2 params file::

    /**:
      ros__parameters:
        robot:
          mass: 2.5
          ...

Nested keys flatten to dotted names (``robot.mass``), exactly as ROS 2 does. The schema below
(:data:`PARAMETER_SPECS`) is also what the nodes declare as ROS parameters.

Errors are :class:`ConfigError`: one line that names the parameter, the rule and the value.
"""

from dataclasses import dataclass
import difflib
import math
from typing import Any, Callable, Dict, Iterable, Mapping, Optional, Tuple

import numpy as np
import yaml

#: Parameter sections this package owns; an unknown name inside one of them is an error.
OWNED_SECTIONS = ('robot', 'motor', 'wheel', 'plant', 'controller')

DOUBLE = 'double'
DOUBLE_ARRAY = 'double_array'
STRING = 'string'
BOOL = 'bool'
INTEGER = 'integer'


class ConfigError(ValueError):
    """An invalid configuration: names the parameter and the rule it breaks."""

    def __init__(self, parameter: str, rule: str, value: Any = None, *, source: str = ''):
        self.parameter = parameter
        self.rule = rule
        self.value = value
        self.source = source
        super().__init__(str(self))

    def __str__(self) -> str:
        where = f'{self.source}: ' if self.source else ''
        got = '' if self.value is None else f' (got {_short(self.value)})'
        return f"{where}parameter '{self.parameter}' {self.rule}{got}"

    def with_source(self, source: str) -> 'ConfigError':
        """Return the same error, prefixed with the file it came from."""
        return ConfigError(self.parameter, self.rule, self.value, source=source)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + '...'


@dataclass(frozen=True)
class Rule:
    """A check on one number, with the words that describe it."""

    test: Callable[[float], bool]
    text: str


POSITIVE = Rule(lambda x: x > 0.0, 'must be > 0')
NON_NEGATIVE = Rule(lambda x: x >= 0.0, 'must be >= 0')
EFFICIENCY = Rule(lambda x: 0.0 < x <= 1.0, 'must be in (0, 1]')
ANY = Rule(lambda x: True, 'must be a finite number')
#: plant.encoder_noise_std: beyond this the noisy speeds mean nothing (and can overflow).
ENCODER_NOISE = Rule(lambda x: 0.0 <= x <= 1000.0, 'must be in [0, 1000] rad/s')
#: robot.wheel_distance: 0 (its default) means "not given: robot.wheel_distances holds l_i".
DISTANCE_OR_UNSET = Rule(lambda x: x >= 0.0,
                         'must be > 0, or 0 (the default) when robot.wheel_distances is given')


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, type, default (None: required), unit, rule and description."""

    name: str
    kind: str
    default: Any
    unit: str
    description: str
    rule: Rule = ANY
    choices: Tuple[str, ...] = ()
    read_only: bool = True
    length: Optional[int] = None

    @property
    def required(self) -> bool:
        """Whether the parameter has no default and must be given."""
        return self.default is None


def _spec(name, kind, default, unit, description, rule=ANY, **kwargs) -> ParamSpec:
    return ParamSpec(name, kind, default, unit, description, rule, **kwargs)


#: The schema of the robot, motor and wheel sections (report §§3-5, MODEL_NOTES).
PARAMETER_SPECS: Tuple[ParamSpec, ...] = (
    _spec('robot.mass', DOUBLE, None, 'kg', 'Robot mass m (eq. 10).', POSITIVE),
    _spec('robot.inertia', DOUBLE, None, 'kg*m^2',
          'Moment of inertia I_cm about the centre of mass (eq. 10).', POSITIVE),
    _spec('robot.com_offset', DOUBLE_ARRAY, [0.0, 0.0], 'm',
          'Centre of mass [x_cm, y_cm] in base_link, from the reference point (eq. 11).',
          length=2),
    _spec('robot.wheel_angles_deg', DOUBLE_ARRAY, None, 'deg',
          'Wheel position angles alpha_i, counter-clockwise from the front (eq. 1).'),
    _spec('robot.wheel_betas_deg', DOUBLE_ARRAY, [], 'deg',
          'Wheel axis offsets beta_i (eq. 1); empty means zero for every wheel.'),
    _spec('robot.wheel_distance', DOUBLE, 0.0, 'm',
          'Common distance l from the reference point to every wheel (eq. 1); '
          'give this or robot.wheel_distances (0: not given).', DISTANCE_OR_UNSET),
    _spec('robot.wheel_distances', DOUBLE_ARRAY, [], 'm',
          'Per-wheel distances l_i (eq. 1); give this or robot.wheel_distance.'),
    _spec('robot.wheel_radius', DOUBLE, None, 'm', 'Wheel radius r (eq. 1).', POSITIVE),
    _spec('motor.torque_constant', DOUBLE, None, 'N*m/A', 'Torque constant K (eq. 19).',
          POSITIVE),
    _spec('motor.resistance', DOUBLE, None, 'ohm', 'Terminal resistance R (eq. 23).', POSITIVE),
    _spec('motor.rotor_inertia', DOUBLE, None, 'kg*m^2', 'Rotor inertia J_m (eq. 19).',
          NON_NEGATIVE),
    _spec('motor.viscous_friction', DOUBLE, None, 'N*m*s/rad',
          'Motor viscous friction B_m (eq. 19).', NON_NEGATIVE),
    _spec('motor.gear_ratio', DOUBLE, None, '1',
          'Reduction N: the motor turns N times per wheel turn (eq. 18).', POSITIVE),
    _spec('motor.gear_efficiency', DOUBLE, None, '1', 'Gear efficiency eta (eq. 18).',
          EFFICIENCY),
    _spec('motor.max_current', DOUBLE, None, 'A', 'Current limit of the motor driver.',
          POSITIVE, read_only=False),
    _spec('motor.supply_voltage', DOUBLE, None, 'V', 'Supply (battery) voltage.', POSITIVE,
          read_only=False),
    _spec('wheel.inertia', DOUBLE, None, 'kg*m^2', 'Wheel spin inertia J_w (eq. 17).',
          NON_NEGATIVE),
    _spec('wheel.viscous_friction', DOUBLE, None, 'N*m*s/rad',
          'Wheel viscous friction B_w (eq. 17).', NON_NEGATIVE),
    # The simulated plant (ssl_omni_sim).
    _spec('plant.model', STRING, 'seed', '',
          "'seed': eq. (25) as the report has it (with E2's back-EMF); 'rigid_body': adds the "
          'velocity-product term of MODEL_NOTES E3.', choices=('seed', 'rigid_body')),
    _spec('plant.driver', STRING, 'voltage_limited', '',
          "'voltage_limited': a current-loop driver clamped by the supply voltage; "
          "'ideal_current': eq. (21) with the clamped currents and no voltage limit.",
          choices=('voltage_limited', 'ideal_current')),
    _spec('plant.rate_hz', DOUBLE, 1000.0, 'Hz', 'Fixed integration rate of the plant.',
          POSITIVE),
    _spec('plant.odom_rate_hz', DOUBLE, 100.0, 'Hz', 'Rate of the odom messages.', POSITIVE),
    _spec('plant.real_time_factor', DOUBLE, 1.0, '1',
          'Simulated seconds per wall-clock second; 0 runs as fast as it can.', NON_NEGATIVE),
    _spec('plant.encoder_noise_std', DOUBLE, 0.0, 'rad/s',
          'Standard deviation of the white noise on the measured wheel speeds.', ENCODER_NOISE,
          read_only=False),
    _spec('plant.noise_seed', INTEGER, 0, '', 'Seed of the encoder noise generator.',
          NON_NEGATIVE),
    _spec('plant.lockstep', BOOL, False, '',
          'Step only when a current command answers the last published state (for '
          'deterministic closed-loop runs); the node then ignores real_time_factor.'),
    _spec('plant.command_timeout', DOUBLE, 0.1, 's',
          'No valid current command for this long means zero current (watchdog).', POSITIVE,
          read_only=False),
    # The controller (ssl_omni_control).
    _spec('controller.mode', STRING, 'lqr', '',
          "'lqr': discrete LQR with integral action on the coupled model (21); 'siso': one "
          'PI loop per wheel on the model (22).', choices=('lqr', 'siso'), read_only=False),
    _spec('controller.rate_hz', DOUBLE, 1000.0, 'Hz', 'Control rate.', POSITIVE),
    _spec('controller.max_linear_velocity', DOUBLE, 3.0, 'm/s',
          'Limit on the magnitude of [v, v_n].', POSITIVE, read_only=False),
    _spec('controller.max_angular_velocity', DOUBLE, 10.0, 'rad/s', 'Limit on |omega|.',
          POSITIVE, read_only=False),
    _spec('controller.max_linear_acceleration', DOUBLE, 4.0, 'm/s^2',
          'Limit on the magnitude of the reference acceleration [v, v_n].', POSITIVE,
          read_only=False),
    _spec('controller.max_angular_acceleration', DOUBLE, 40.0, 'rad/s^2',
          'Limit on the reference angular acceleration.', POSITIVE, read_only=False),
    _spec('controller.voltage_margin', DOUBLE, 0.9, '1',
          'Fraction of the supply voltage the wheel-speed limit may use.', EFFICIENCY,
          read_only=False),
    _spec('controller.feedforward', BOOL, True, '',
          'Add the currents that eq. (21) needs for the reference.', read_only=False),
    _spec('controller.siso.bandwidth_hz', DOUBLE, 15.0, 'Hz',
          'Natural frequency of each wheel speed loop.', POSITIVE, read_only=False),
    _spec('controller.siso.damping', DOUBLE, 1.0, '1', 'Damping ratio of each wheel loop.',
          POSITIVE, read_only=False),
    _spec('controller.siso.inertia', STRING, 'corrected', '',
          "'corrected': design on I'_d of eq. (22); 'motor_only': on J_eq alone.",
          choices=('corrected', 'motor_only'), read_only=False),
    _spec('controller.siso.feedback', STRING, 'body_consistent', '',
          "'body_consistent': each loop on the wheel speed the body twist implies (M M+ w), "
          "so the wheels-fighting mode gets no feedback; 'raw': on the measured wheel speed, "
          'as the report has it (delay-fragile).', choices=('body_consistent', 'raw'),
          read_only=False),
    _spec('controller.siso.kp', DOUBLE_ARRAY, [], 'A*s/rad',
          'Hand-set proportional gains: empty (designed), one value, or one per wheel.',
          NON_NEGATIVE, read_only=False),
    _spec('controller.siso.ki', DOUBLE_ARRAY, [], 'A/rad',
          'Hand-set integral gains: empty (designed), one value, or one per wheel.',
          NON_NEGATIVE, read_only=False),
    _spec('controller.lqr.q_speed', DOUBLE, 0.01, '1/(rad/s)^2',
          'LQR weight on the wheel speed error.', NON_NEGATIVE, read_only=False),
    _spec('controller.lqr.q_integral', DOUBLE, 500.0, '1/rad^2',
          'LQR weight on the integral of the wheel speed error.', POSITIVE, read_only=False),
    _spec('controller.lqr.r_current', DOUBLE, 0.05, '1/A^2', 'LQR weight on the current.',
          POSITIVE, read_only=False),
    _spec('controller.lqr.delay_steps', INTEGER, 2, 'control periods',
          'Loop delay (command out to feedback in, beyond the sample itself) the LQR design '
          'compensates: 0 for a loop closed in one step, 2 or more over a network.',
          NON_NEGATIVE, read_only=False),
    _spec('controller.lqr.feedback', STRING, 'body_consistent', '',
          "'body_consistent': the LQR acts on range(M) only (the body's three modes) and leaves "
          "the wheels-fighting mode of n > 3 wheels to its own damping, as SISO's "
          "body_consistent does; 'full': on every wheel mode (that light mode then rings at "
          'the current limit when the loop delay exceeds the design).',
          choices=('body_consistent', 'full'), read_only=False),
    _spec('controller.cmd_vel_timeout', DOUBLE, 0.5, 's',
          'A cmd_vel older than this brings the reference to zero; 0 disables.', NON_NEGATIVE,
          read_only=False),
    _spec('controller.feedback_timeout', DOUBLE, 0.05, 's',
          'wheel_states older than this means zero current.', POSITIVE, read_only=False),
    _spec('controller.use_stamped_cmd_vel', BOOL, False, '',
          'Subscribe geometry_msgs/TwistStamped instead of Twist.'),
    _spec('controller.trigger', STRING, 'timer', '',
          "'timer': a control step every 1/rate_hz; 'feedback': one control step for each "
          'wheel_states message (half the wake-ups when the plant or robot streams at the '
          'control rate).', choices=('timer', 'feedback')),
    _spec('controller.publish_reference', BOOL, False, '',
          'Publish the limited reference twist on reference_twist every control step (costs '
          'about a fifth of the control callback; ssl_omni run turns it on).'),
    _spec('controller.lockstep', BOOL, False, '',
          'Answer each wheel_states message once, with the cmd_vel stamped at its time, '
          'instead of running on a timer (deterministic closed-loop runs; needs '
          'use_stamped_cmd_vel and message stamps in simulated time).'),
)

SPECS_BY_NAME: Dict[str, ParamSpec] = {spec.name: spec for spec in PARAMETER_SPECS}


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


@dataclass(frozen=True)
class WheelParams:
    """Wheel spin inertia and friction (report §5)."""

    inertia: float
    viscous_friction: float


@dataclass(frozen=True)
class PlantParams:
    """Options of the simulated plant (ssl_omni_sim)."""

    model: str
    driver: str
    rate_hz: float
    odom_rate_hz: float
    real_time_factor: float
    encoder_noise_std: float
    noise_seed: int
    lockstep: bool
    command_timeout: float


@dataclass(frozen=True)
class SisoParams:
    """Per-wheel PI design (report eq. 22); empty gain tuples mean designed gains."""

    bandwidth_hz: float
    damping: float
    inertia: str
    feedback: str
    kp: Tuple[float, ...]
    ki: Tuple[float, ...]


@dataclass(frozen=True)
class LqrParams:
    """Weights of the discrete LQR with integral action."""

    q_speed: float
    q_integral: float
    r_current: float
    delay_steps: int
    feedback: str = 'body_consistent'


@dataclass(frozen=True)
class ControllerParams:
    """Reference limits, loop design and safety timeouts of the controller."""

    mode: str
    rate_hz: float
    max_linear_velocity: float
    max_angular_velocity: float
    max_linear_acceleration: float
    max_angular_acceleration: float
    voltage_margin: float
    feedforward: bool
    siso: SisoParams
    lqr: LqrParams
    cmd_vel_timeout: float
    feedback_timeout: float
    use_stamped_cmd_vel: bool
    trigger: str
    publish_reference: bool
    lockstep: bool


@dataclass(frozen=True)
class OmniParams:
    """The whole validated configuration."""

    robot: RobotParams
    motor: MotorParams
    wheel: WheelParams
    plant: PlantParams
    controller: ControllerParams


def _coerce(spec: ParamSpec, value: Any) -> Any:
    """Check the type of one value; integers are accepted where a double is meant."""
    if spec.kind == DOUBLE:
        return _as_double(spec, value)
    if spec.kind == DOUBLE_ARRAY:
        if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
            raise ConfigError(spec.name, 'must be a list of numbers', value)
        numbers = [_as_double(spec, item) for item in value]
        if spec.length is not None and len(numbers) != spec.length:
            raise ConfigError(spec.name, f'must have {spec.length} elements', value)
        return numbers
    if spec.kind == STRING:
        if not isinstance(value, str):
            raise ConfigError(spec.name, 'must be a string', value)
        if spec.choices and value not in spec.choices:
            raise ConfigError(spec.name, 'must be one of ' + ', '.join(spec.choices), value)
        return value
    if spec.kind == BOOL:
        if not isinstance(value, bool):
            raise ConfigError(spec.name, 'must be true or false', value)
        return value
    if spec.kind == INTEGER:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(spec.name, 'must be an integer', value)
        if not spec.rule.test(value):
            raise ConfigError(spec.name, spec.rule.text, value)
        return value
    raise AssertionError(f'unknown kind {spec.kind}')


def _as_double(spec: ParamSpec, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(spec.name, 'must be a number', value)
    number = float(value)
    if not math.isfinite(number):
        raise ConfigError(spec.name, 'must be finite', value)
    if not spec.rule.test(number):
        raise ConfigError(spec.name, spec.rule.text + ' for every element'
                          if spec.kind == DOUBLE_ARRAY else spec.rule.text, value)
    return number


def check_names(flat: Mapping[str, Any],
                specs: Mapping[str, ParamSpec] = SPECS_BY_NAME,
                sections: Iterable[str] = OWNED_SECTIONS) -> None:
    """Reject a name inside an owned section that the schema does not know (a typo)."""
    prefixes = tuple(section + '.' for section in sections)
    for name in flat:
        if name.startswith(prefixes) and name not in specs:
            close = difflib.get_close_matches(name, list(specs), n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ''
            raise ConfigError(name, 'is not a known parameter' + hint)


def resolve_values(flat: Mapping[str, Any],
                   specs: Iterable[ParamSpec] = PARAMETER_SPECS) -> Dict[str, Any]:
    """
    Return every parameter of ``specs``, type-checked, with defaults filled in.

    A default passes the same checks as a given value: a node, which declares every default,
    and a tool, which reads only what the file gives, then validate the same values alike.
    """
    values = {}
    for spec in specs:
        if spec.name in flat and flat[spec.name] is not None:
            values[spec.name] = _coerce(spec, flat[spec.name])
        elif spec.required:
            raise ConfigError(spec.name, 'is required')
        else:
            values[spec.name] = _coerce(spec, spec.default)
    return values


def params_from_flat(flat: Mapping[str, Any]) -> OmniParams:
    """
    Validate a flat ``{'robot.mass': 2.5, ...}`` mapping into :class:`OmniParams`.

    Raises
    ------
    ConfigError
        For the first parameter that is missing, mistyped, unknown or out of range, or for a
        layout that cannot move in every direction or gives a singular H_j.

    """
    check_names(flat)
    values = resolve_values(flat)
    robot = _robot_params(values)
    motor = MotorParams(**_section(values, 'motor.'))
    wheel = WheelParams(**_section(values, 'wheel.'))
    plant = PlantParams(**_section(values, 'plant.'))
    if plant.odom_rate_hz > plant.rate_hz:
        raise ConfigError('plant.odom_rate_hz', f'must be <= plant.rate_hz ({plant.rate_hz:g})',
                          plant.odom_rate_hz)
    controller = _controller_params(values, robot.wheel_count)
    equivalent_inertia = (motor.gear_ratio ** 2 * motor.gear_efficiency * motor.rotor_inertia
                          + wheel.inertia)
    if equivalent_inertia <= 0.0:
        raise ConfigError('motor.rotor_inertia', 'and wheel.inertia must not both be 0: '
                          'J_eq = N^2 eta J_m + J_w = 0 makes H_j singular (MODEL_NOTES P1)')
    return OmniParams(robot=robot, motor=motor, wheel=wheel, plant=plant, controller=controller)


def _section(values: Mapping[str, Any], prefix: str) -> Dict[str, Any]:
    """Return the values under ``prefix`` (one level), keyed by their last name."""
    return {name[len(prefix):]: value for name, value in values.items()
            if name.startswith(prefix) and '.' not in name[len(prefix):]}


def _controller_params(values: Mapping[str, Any], wheel_count: int) -> ControllerParams:
    siso = _section(values, 'controller.siso.')
    for gain in ('kp', 'ki'):
        given = siso[gain]
        if len(given) not in (0, 1, wheel_count):
            raise ConfigError(f'controller.siso.{gain}',
                              f'must be empty, one value or one per wheel ({wheel_count})',
                              given)
        siso[gain] = tuple(given * wheel_count if len(given) == 1 else given)
    if bool(siso['kp']) != bool(siso['ki']):
        raise ConfigError('controller.siso.ki', 'must be given together with controller.siso.kp')
    if values['controller.lqr.delay_steps'] > 20:
        raise ConfigError('controller.lqr.delay_steps', 'must be <= 20',
                          values['controller.lqr.delay_steps'])
    top = _section(values, 'controller.')
    if top['lockstep'] and not top['use_stamped_cmd_vel']:
        raise ConfigError('controller.lockstep', 'needs controller.use_stamped_cmd_vel: true '
                          '(each state is answered with the cmd_vel stamped at its time)')
    return ControllerParams(siso=SisoParams(**siso),
                            lqr=LqrParams(**_section(values, 'controller.lqr.')), **top)


def _robot_params(values: Mapping[str, Any]) -> RobotParams:
    # Imported here: kinematics is pure numpy, but params must stay importable on its own.
    from ssl_omni_control.model.kinematics import wheel_matrix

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


def flatten(tree: Mapping[str, Any], prefix: str = '') -> Dict[str, Any]:
    """Flatten nested mappings to dotted names, as ROS 2 does with a params file."""
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def read_params_file(path: str, node_name: str = '') -> Dict[str, Any]:
    """
    Read a ROS 2 params file into a flat mapping of dotted names.

    The ``/**`` block applies to every node; a block named ``node_name`` (with or without a
    leading slash) is merged over it, as ``--params-file`` does for that node.

    Raises
    ------
    ConfigError
        If the file is missing, does not parse, or has no ``ros__parameters`` block.

    """
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except FileNotFoundError:
        raise ConfigError('--config', 'must name an existing file', path) from None
    except OSError as error:
        raise ConfigError('--config', f'must be readable ({error.strerror})', path) from None
    except yaml.YAMLError as error:
        mark = getattr(error, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        raise ConfigError('--config', f'must be valid YAML ({error.__class__.__name__}{where})',
                          path) from None
    if not isinstance(document, Mapping):
        raise ConfigError('--config', "must hold a '/**: ros__parameters:' block", path)
    flat: Dict[str, Any] = {}
    wanted = ['/**'] + ([node_name, '/' + node_name] if node_name else [])
    found = False
    for block_name in wanted:
        block = document.get(block_name)
        if block is None:
            continue
        if not isinstance(block, Mapping) or not isinstance(block.get('ros__parameters'),
                                                            Mapping):
            raise ConfigError(block_name, "must hold a 'ros__parameters:' mapping", path)
        flat.update(flatten(block['ros__parameters']))
        found = True
    if not found:
        raise ConfigError('--config', "must hold a '/**: ros__parameters:' block", path)
    return flat


def load_params(path: str, node_name: str = '') -> OmniParams:
    """Read and validate a params file; errors carry the file name."""
    flat = read_params_file(path, node_name)
    try:
        return params_from_flat(flat)
    except ConfigError as error:
        raise error.with_source(path) from None
