"""
The controller's section of the configuration: ``controller.*``.

The format and the loader are :mod:`ssl_omni_control.model.schema`'s.
:data:`CONTROLLER_SCHEMA` is what the controller node validates and declares: the robot's
sections and this one.
"""

from dataclasses import dataclass
from typing import Any, Mapping, Tuple

from ssl_omni_control.model.params import ROBOT_SECTIONS
from ssl_omni_control.model.schema import (BOOL, ConfigError, DOUBLE, DOUBLE_ARRAY, EFFICIENCY,
                                           INTEGER, NON_NEGATIVE, ParamSpec, POSITIVE, Schema,
                                           Section, section_values, spec, STRING)

#: The parameters of the controller (reference limits, loop design, safety timeouts).
CONTROLLER_SPECS: Tuple[ParamSpec, ...] = (
    spec('controller.mode', STRING, 'lqr', '',
         "'lqr': discrete LQR with integral action on the coupled model (21); 'siso': one "
         'PI loop per wheel on the model (22).', choices=('lqr', 'siso')),
    spec('controller.rate_hz', DOUBLE, 1000.0, 'Hz', 'Control rate.', POSITIVE),
    spec('controller.max_linear_velocity', DOUBLE, 3.0, 'm/s',
         'Limit on the magnitude of [v, v_n].', POSITIVE),
    spec('controller.max_angular_velocity', DOUBLE, 10.0, 'rad/s', 'Limit on |omega|.',
         POSITIVE),
    spec('controller.max_linear_acceleration', DOUBLE, 4.0, 'm/s^2',
         'Limit on the magnitude of the reference acceleration [v, v_n].', POSITIVE),
    spec('controller.max_angular_acceleration', DOUBLE, 40.0, 'rad/s^2',
         'Limit on the reference angular acceleration.', POSITIVE),
    spec('controller.voltage_margin', DOUBLE, 0.9, '1',
         'Fraction of the supply voltage the wheel-speed limit may use.', EFFICIENCY),
    spec('controller.feedforward', BOOL, True, '',
         'Add the currents that eq. (21) needs for the reference.'),
    spec('controller.feedforward_velocity_product', BOOL, False, '',
         'Add to the feedforward the currents of the velocity-product term c(v_ref) '
         '(MODEL_NOTES E3), which eq. (21) leaves out: a robot that drives while it spins '
         'needs them (rigid_body and traction plants, a real robot); the seed plant, which '
         'is eq. (21), does not.'),
    spec('controller.traction_limit', BOOL, True, '',
         'Keep the reference acceleration within what the floor carries (floor.mu, load '
         'transfer with floor.cm_height), scaled as a whole so its direction is kept.'),
    spec('controller.traction_margin', DOUBLE, 0.9, '1',
         'Fraction of floor.mu the traction limit counts on: the rest is for the feedback '
         "and the rollers' drag. At 1 the reference asks the whole of mu N_i and the wheels "
         'slide (the contact force only tends to mu N as the slip grows).', EFFICIENCY),
    spec('controller.traction_allocation', BOOL, False, '',
         'With 4 or more wheels, count the traction limit on the best split of wheel forces '
         '(forces in null(M^T) shifted toward the loaded wheels, "torque vectoring") '
         'instead of the least-norm split of eq. (21).'),
    spec('controller.siso.bandwidth_hz', DOUBLE, 15.0, 'Hz',
         'Natural frequency of each wheel speed loop.', POSITIVE),
    spec('controller.siso.damping', DOUBLE, 1.0, '1', 'Damping ratio of each wheel loop.',
         POSITIVE),
    spec('controller.siso.inertia', STRING, 'corrected', '',
         "'corrected': design on I'_d of eq. (22); 'motor_only': on J_eq alone.",
         choices=('corrected', 'motor_only')),
    spec('controller.siso.feedback', STRING, 'body_consistent', '',
         "'body_consistent': each loop on the wheel speed the body twist implies (M M+ w), "
         "so the wheels-fighting mode gets no feedback; 'raw': on the measured wheel speed, "
         'as the report has it (delay-fragile).', choices=('body_consistent', 'raw')),
    spec('controller.siso.kp', DOUBLE_ARRAY, [], 'A*s/rad',
         'Hand-set proportional gains: empty (designed), one value, or one per wheel.',
         NON_NEGATIVE),
    spec('controller.siso.ki', DOUBLE_ARRAY, [], 'A/rad',
         'Hand-set integral gains: empty (designed), one value, or one per wheel.',
         NON_NEGATIVE),
    spec('controller.lqr.q_speed', DOUBLE, 0.01, '1/(rad/s)^2',
         'LQR weight on the wheel speed error.', NON_NEGATIVE),
    spec('controller.lqr.q_integral', DOUBLE, 500.0, '1/rad^2',
         'LQR weight on the integral of the wheel speed error.', POSITIVE),
    spec('controller.lqr.r_current', DOUBLE, 0.05, '1/A^2', 'LQR weight on the current.',
         POSITIVE),
    spec('controller.lqr.delay_steps', INTEGER, 2, 'control periods',
         'Loop delay (command out to feedback in, beyond the sample itself) the LQR design '
         'compensates: 0 for a loop closed in one step, 2 or more over a network.',
         NON_NEGATIVE),
    spec('controller.lqr.feedback', STRING, 'body_consistent', '',
         "'body_consistent': the LQR acts on range(M) only (the body's three modes) and leaves "
         "the wheels-fighting mode of n > 3 wheels to its own damping, as SISO's "
         "body_consistent does; 'full': on every wheel mode (that light mode then rings at "
         'the current limit when the loop delay exceeds the design).',
         choices=('body_consistent', 'full')),
    spec('controller.cmd_vel_timeout', DOUBLE, 0.5, 's',
         'A cmd_vel older than this brings the reference to zero; 0 disables.', NON_NEGATIVE),
    spec('controller.feedback_timeout', DOUBLE, 0.05, 's',
         'wheel_states older than this means zero current.', POSITIVE),
    spec('controller.use_stamped_cmd_vel', BOOL, False, '',
         'Subscribe geometry_msgs/TwistStamped instead of Twist.'),
    spec('controller.trigger', STRING, 'timer', '',
         "'timer': a control step every 1/rate_hz; 'feedback': one control step for each "
         'wheel_states message (half the wake-ups when the plant or robot streams at the '
         'control rate).', choices=('timer', 'feedback')),
    spec('controller.publish_reference', BOOL, False, '',
         'Publish the limited reference twist on reference_twist every control step (costs '
         'about a fifth of the control callback; ssl_omni run turns it on).'),
    spec('controller.lockstep', BOOL, False, '',
         'Answer each wheel_states message once, with the cmd_vel stamped at its time, '
         'instead of running on a timer (deterministic closed-loop runs; needs '
         'use_stamped_cmd_vel and message stamps in simulated time).'),
)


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
    traction_limit: bool = True
    feedforward_velocity_product: bool = False
    traction_margin: float = 0.9
    traction_allocation: bool = False


def _controller_params(values: Mapping[str, Any], built: Mapping[str, Any]) -> ControllerParams:
    wheel_count = built['robot'].wheel_count
    siso = section_values(values, 'controller.siso.')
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
    top = section_values(values, 'controller.')
    if top['lockstep'] and not top['use_stamped_cmd_vel']:
        raise ConfigError('controller.lockstep', 'needs controller.use_stamped_cmd_vel: true '
                          '(each state is answered with the cmd_vel stamped at its time)')
    return ControllerParams(siso=SisoParams(**siso),
                            lqr=LqrParams(**section_values(values, 'controller.lqr.')), **top)


#: The controller's section; it reads the wheel count from ``robot``.
CONTROLLER_SECTION = Section('controller', CONTROLLER_SPECS, _controller_params,
                             needs=('robot',))
#: The controller's parameters fixed at start-up (they shape its topics and timers).
STARTUP_ONLY = ('controller.rate_hz', 'controller.use_stamped_cmd_vel', 'controller.trigger',
                'controller.publish_reference', 'controller.lockstep')
#: The robot parameters the controller applies while running (it redesigns its gains).
RUNTIME_ROBOT = ('motor.max_current', 'motor.supply_voltage')
#: What the controller node validates and declares.
CONTROLLER_SCHEMA = Schema(*ROBOT_SECTIONS, CONTROLLER_SECTION, runtime=RUNTIME_ROBOT + tuple(
    item.name for item in CONTROLLER_SPECS if item.name not in STARTUP_ONLY))
