"""
The controller core: body twist in, wheel currents out (no ROS).

One :class:`OmniController` serves the ``omni_controller`` node, the headless lockstep runner
and the tests. Each control step:

1. picks the target twist: the last command, or zero once it is older than
   ``controller.cmd_vel_timeout`` (the reference then decelerates at the limits);
2. shapes it into a reference (:mod:`ssl_omni_control.control.reference`) and maps it through M;
3. adds to the feedback law of :mod:`ssl_omni_control.control.loop` the feedforward currents
   eq. (21) needs for the reference's speed and acceleration,
   j_ff = (H_j ω'_ref + C_j ω_ref) / k_j, which lie in range(M) like the reference itself
   (MODEL_NOTES P2), with ``controller.feedforward_velocity_product`` plus the currents of
   the velocity product r (M⁺)ᵀ c(v_ref) that eq. (21) leaves out (MODEL_NOTES E3); with
   ``controller.traction_allocation`` and four or more wheels, the
   feedforward's floor forces are then shifted in null(Mᵀ) toward the loaded wheels
   (:meth:`~ssl_omni_control.model.floor.FloorModel.free_shift`): the same motion with every
   wheel's force as far within mu N_i as the split allows ("torque vectoring"). Only a plant
   whose floor resists the null-space forces (``traction``, a real robot) keeps the wheels
   still in that direction; on ``seed`` and ``rigid_body`` they spin in it;
4. limits the currents to ±motor.max_current by scaling the whole vector (the direction of
   the commanded acceleration is kept) and, while limited, stops integrating (anti-windup).

With no wheel feedback for ``controller.feedback_timeout`` the output is zero current; when
feedback returns, the reference restarts from the measured twist, with empty integrators.

What the core accepts is bounded, so that no input can make it produce a non-finite number: a
measured wheel speed beyond :data:`FEEDBACK_SPEED_FACTOR` times the no-load speed the supply
allows is refused as a bad measurement, and a design is refused before it is installed unless
its law stays finite for every input within those bounds. Should a step still produce a
non-finite current, it is a fault: zero current, the loop's memory cleared, counted in
:attr:`OmniController.faults`.

Gains are designed by :func:`prepare_setup` (validation and Riccati solve, off the control
path) and swapped in whole by :meth:`OmniController.apply`, bumplessly: the integrators are
re-set so that the new law gives the current the old one gave in the same state.
"""

from dataclasses import dataclass, replace
import math
from typing import List, NamedTuple, Optional, Tuple

import numpy as np

from ssl_omni_control.control.loop import LoopGains
from ssl_omni_control.control.lqr import design_lqr
from ssl_omni_control.control.reference import (ReferenceLimits, ReferenceShaper, wheel_reference,
                                                WheelReference)
from ssl_omni_control.control.siso import design_siso
from ssl_omni_control.model.dynamics import coulomb_torque, OmniModel
from ssl_omni_control.model.floor import FloorModel
from ssl_omni_control.model.schema import OmniParams


#: A measured wheel speed beyond this many times the no-load speed at the supply voltage
#: (:meth:`~ssl_omni_control.model.dynamics.OmniModel.free_speed_limit`) is no measurement.
FEEDBACK_SPEED_FACTOR = 4.0
#: Wheel speeds off range(M) (MODEL_NOTES P2) by more than this many floor.slip_velocity / r
#: mean the wheels slip (n > 3 wheels; which wheel is not observable from P omega alone).
SLIP_FLAG_FACTOR = 5.0
#: A wheel accelerating faster than this many times what the reference limits let the body
#: ask of it is spinning up on its own (slipping, or off the floor).
SPIN_UP_FACTOR = 1.5
#: Wheel speed [rad/s] over which the feedforward's dry friction T_c tanh(omega / this)
#: builds up (the plant's plant.coulomb_speed default).
COULOMB_FEEDFORWARD_SPEED = 0.1
#: Two wheel_states further apart than this [s] give no wheel acceleration (a gap, a restart).
MAX_SPIN_UP_INTERVAL = 0.02
#: The time [s] of the largest speed error the integrators may hold when a design's output is
#: checked for finiteness (:func:`prepare_setup`).
INTEGRATOR_CHECK_SECONDS = 10.0
#: A law whose output can exceed this many amperes for bounded inputs is refused.
MAX_LAW_OUTPUT = 1e150

MODES = ('lqr', 'siso')


def design_loop(params: OmniParams, model: OmniModel) -> LoopGains:
    """
    Return the gains of ``params.controller.mode`` for ``model`` at the control rate.

    Raises
    ------
    ValueError
        If the design fails, for any reason (an overflow, a Riccati equation with no
        stabilising solution, an unstable closed loop), with the reason.

    """
    controller = params.controller
    if controller.mode not in MODES:
        raise ValueError(f"controller.mode must be 'lqr' or 'siso', got {controller.mode!r}")
    try:
        if controller.mode == 'siso':
            return design_siso(model, controller.siso, controller.rate_hz)
        return design_lqr(model, controller.lqr, controller.rate_hz)
    except ArithmeticError as error:
        raise ValueError(f'the {controller.mode} design fails: {error.__class__.__name__} '
                         '(a value too large or too small for the design)') from None
    except (ValueError, np.linalg.LinAlgError) as error:
        text = str(error) or error.__class__.__name__
        raise ValueError(f'the {controller.mode} design fails: {text}') from None


@dataclass(frozen=True)
class ControllerSetup:
    """Everything a retune replaces at once: parameters, limits and gains."""

    params: OmniParams
    limits: ReferenceLimits
    gains: LoopGains


def prepare_setup(params: OmniParams, model: OmniModel) -> ControllerSetup:
    """
    Design the gains and limits of ``params`` for ``model`` (may take milliseconds).

    Both modes are designed, the one in force and the other, so that a value only the other
    mode uses is refused now rather than when the mode is switched.

    Raises
    ------
    ValueError
        If a design fails (for example an unstable LQR or an overflow), or if the law could
        give a non-finite or absurd current for inputs within the bounds the controller
        accepts (see :func:`check_law_bounded`).

    """
    if params.robot != model.params.robot:
        raise ValueError('the wheel layout and the robot values are read-only at run time')
    limits = ReferenceLimits.from_params(params, model)
    other = MODES[1 - MODES.index(params.controller.mode)]
    other_params = params.replace(controller=replace(params.controller, mode=other))
    setup = ControllerSetup(params=params, limits=limits, gains=design_loop(params, model))
    check_law_bounded(setup, model)
    check_law_bounded(ControllerSetup(params=other_params, limits=limits,
                                      gains=design_loop(other_params, model)), model)
    return setup


def max_feedback_speed(params: OmniParams, model: OmniModel) -> float:
    """Return the largest wheel speed [rad/s] the controller accepts as a measurement."""
    return FEEDBACK_SPEED_FACTOR * model.free_speed_limit(params.motor.supply_voltage)


def check_law_bounded(setup: ControllerSetup, model: OmniModel) -> None:
    """
    Refuse a setup whose law could output a non-finite or absurd current.

    The law is linear in [omega_ref; omega_ref'; omega; z; j_{k-1..k-d}] (see
    :class:`OmniController`); each input is bounded: the reference by the limits (the wheel
    speeds by ``max_wheel_speed``, their rates by the acceleration limits through (1/r) M),
    the measured speeds by :func:`max_feedback_speed`, the integrators by
    :data:`INTEGRATOR_CHECK_SECONDS` of the largest speed error, the delay states by twice the
    current limit. The largest output is then sum_j |G_ij| bound_j.

    Raises
    ------
    ValueError
        If that bound exceeds :data:`MAX_LAW_OUTPUT` amperes or is not finite.

    """
    gains, limits = setup.gains, setup.limits
    count = model.wheel_count
    rows = np.abs(model.M) / model.wheel_radius
    rate = rows @ np.array([limits.max_linear_acceleration, limits.max_linear_acceleration,
                            limits.max_angular_acceleration])
    speed = max_feedback_speed(setup.params, model)
    error = speed + limits.max_wheel_speed
    bounds = np.concatenate((np.full(count, limits.max_wheel_speed), rate,
                             np.full(count, speed),
                             np.full(count, INTEGRATOR_CHECK_SECONDS * error),
                             np.full(gains.delay.shape[1], 2.0 * setup.params.motor.max_current)))
    law = _law_matrix(setup, model)
    with np.errstate(over='ignore', invalid='ignore'):
        largest = float(np.max(np.abs(law) @ bounds))
    if not largest <= MAX_LAW_OUTPUT:
        raise ValueError(f'the {gains.mode} gains could command {largest:.3g} A for inputs '
                         f'within bounds (limit {MAX_LAW_OUTPUT:g} A): refused')


def _law_matrix(setup: ControllerSetup, model: OmniModel) -> np.ndarray:
    """
    Return the gain G of j = G X, X = [omega_ref; omega_ref'; omega; z; j_{k-1..k-d}].

    j = K_p E (omega_ref - omega) + K_i z - K_delay [u_{k-1}; ...] + j_ff, with the feedforward
    of eq. (21), j_ff = (C_j omega_ref + H_j omega_ref') / k_j, when it is on.
    """
    gains = setup.gains
    error_gain = gains.proportional @ gains.error_map   # K_p E
    reference_gain = np.array(error_gain)
    acceleration_gain = np.zeros_like(reference_gain)
    if setup.params.controller.feedforward:
        reference_gain = reference_gain + model.C_j / model.k_j
        acceleration_gain = model.H_j / model.k_j
    return np.hstack((reference_gain, acceleration_gain, -error_gain, gains.integral,
                      -gains.delay))


def step_matrix(setup: ControllerSetup, model: OmniModel) -> np.ndarray:
    """
    Return the matrix of one control step, shape (3n, 4n + d n), acting on X.

    X = [omega_ref; omega_ref'; omega; z; u_{k-1..k-d}] of :class:`OmniController`.

    Its rows give: the currents
    j = K_p (omega_ref - omega) + K_i z - K_delay u + j_ff; the integrator's increment
    T E (omega_ref - omega); the feedforward j_ff = (C_j omega_ref + H_j omega_ref') / k_j of
    eq. (21) alone. The delay states are the past deviations u = j - j_ff: the LQR is designed
    on the deviation from the reference, so the history must not hold (and cancel) j_ff. The
    single controller and the batch (:mod:`ssl_omni_sim.batch`) both step with it.
    """
    gains, count = setup.gains, model.wheel_count
    gain = _law_matrix(setup, model)
    error_gain = -gain[:, 2 * count:3 * count]   # K_p E
    reference_gain = gain[:, :count]
    acceleration_gain = gain[:, count:2 * count]
    increment = np.zeros_like(gain)
    increment[:, :count] = gains.period * gains.error_map
    increment[:, 2 * count:3 * count] = -gains.period * gains.error_map
    feedforward = np.zeros_like(gain)
    feedforward[:, :count] = reference_gain - error_gain
    feedforward[:, count:2 * count] = acceleration_gain
    return np.vstack((gain, increment, feedforward))


_FLOAT64 = np.dtype(np.float64)


class ControlOutput(NamedTuple):
    """One control step's result (a named tuple: it is built every step)."""

    currents: np.ndarray
    reference: WheelReference
    saturated: bool
    feedback_ok: bool
    command_fresh: bool
    #: The law gave a non-finite current: the output is zero and the loop's memory cleared.
    fault: bool = False


def _finite_vector(name: str, value, length: int) -> np.ndarray:
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{name} must be {length} real numbers ({error})') from None
    if array.dtype.kind not in 'fiu':  # no bools, complex numbers, strings or objects
        raise ValueError(f'{name} must be {length} real numbers, got an array of '
                         f'{array.dtype}')
    with np.errstate(over='ignore'):
        array = array.astype(float)
    if array.shape != (length,):
        raise ValueError(f'{name} must have {length} values, got shape {array.shape}')
    if not np.isfinite(array).all():
        raise ValueError(f'{name} must be finite, got {array.tolist()}')
    return array


class OmniController:
    """
    Twist to wheel currents through M, with a SISO or LQR wheel-speed loop.

    The loop's inputs live in one vector, X = [omega_ref; omega_ref'; omega; z; j_{k-1..k-d}],
    so that a control step is one product with one gain matrix (see :meth:`_install`).
    """

    def __init__(self, params: OmniParams, *, model: Optional[OmniModel] = None):
        self.model = model if model is not None else OmniModel(params)
        count = self._count = self.model.wheel_count
        self._shape = (count,)
        # Slip is observable with n > 3: a rigid robot that does not slip has its wheel
        # speeds in range(M) (MODEL_NOTES P2), so P omega is what slips.
        self._slip_projector = self.model.null_projector if count > 3 else None
        # The peaks and the last speeds as floats: set_feedback updates them every step.
        self._slip_peak = [0.0] * count
        #: max_i |(P omega)_i| [rad/s] beyond which the wheels are reported as slipping.
        self.slip_threshold = (SLIP_FLAG_FACTOR * params.floor.slip_velocity
                               / self.model.wheel_radius)
        self._spin_up_peak = [0.0] * count
        self._last_speeds = [0.0] * count
        self._last_speeds_time = -math.inf
        setup = prepare_setup(params, self.model)
        self._shaper = ReferenceShaper(self.model, setup.limits)
        self._state = np.zeros(4 * count + setup.gains.delay.shape[1])
        self._install(setup)
        self._command: Tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._command_time = -math.inf
        self._feedback_time = -math.inf
        self._feedback_lost = True
        self._zero_output = np.zeros(count)
        self.steps = 0
        self.saturated_steps = 0
        self.command_timeouts = 0
        self.feedback_timeouts = 0
        #: Steps whose law gave a non-finite current (zero current was sent instead).
        self.faults = 0
        self._command_was_fresh = False

    def _install(self, setup: ControllerSetup) -> None:
        # j = K_p (omega_ref - omega) + K_i z - K_delay [u_{k-1}; ...] + j_ff,
        # j_ff = (C_j omega_ref + H_j omega_ref') / k_j            (feedforward of eq. 21)
        # as one row block per term of X = [omega_ref; omega_ref'; omega; z; history]. The
        # delay states are the past deviations u = j - j_ff: the LQR is designed on the
        # deviation from the reference, so the history must not hold (and cancel) j_ff.
        gains, count = setup.gains, self._count
        self._gain = step_matrix(setup, self.model)
        size = 4 * count + gains.delay.shape[1]
        if self._state.shape[0] != size:
            state = np.zeros(size)
            state[:4 * count] = self._state[:4 * count]
            self._state = state
        state = self._state
        self._references = state[:2 * count]
        self._feedback = state[2 * count:3 * count]
        self._integral = state[3 * count:4 * count]
        self._history = state[4 * count:]
        self._newest = self._history[:count]
        self._period = gains.period
        controller = setup.params.controller
        self._cmd_vel_timeout = controller.cmd_vel_timeout
        self._feedback_timeout = controller.feedback_timeout
        self._max_current = setup.params.motor.max_current
        self._max_feedback_speed = max_feedback_speed(setup.params, self.model)
        # Dry friction in the feedforward, when the config gives it: T_c tanh(w_ref / w_c) /
        # k_j, nonlinear, so added after the law's product (and kept out of the delay states).
        torque = coulomb_torque(setup.params.motor, setup.params.wheel)
        self._coulomb_gain = (torque / self.model.k_j
                              if controller.feedforward and torque > 0.0 else 0.0)
        # Torque vectoring (controller.traction_allocation, n > 3): the feedforward's floor
        # forces are shifted in null(Mᵀ) toward the loaded wheels, r / k_j A per N.
        self._vectoring = None
        if controller.feedforward and controller.traction_allocation and self._count > 3:
            floor = setup.limits.floor or FloorModel(self.model)
            self._vectoring = (floor, self.model.wheel_radius / self.model.k_j)
        # The velocity product c(v_ref) of MODEL_NOTES E3 (controller.feedforward_velocity_
        # product): wheel torques r (M+)ᵀ c, in amperes (k_j, eq. 21).
        self._product_gain = None
        if controller.feedforward and controller.feedforward_velocity_product:
            self._product_gain = (self.model.wheel_radius / self.model.k_j
                                  * np.asarray(self.model.M_pinv).T)
        self._setup = setup

    @property
    def setup(self) -> ControllerSetup:
        """Return the parameters, limits and gains in force."""
        return self._setup

    @property
    def params(self) -> OmniParams:
        """Return the parameters in force."""
        return self._setup.params

    @property
    def period(self) -> float:
        """Return the control period [s]."""
        return self._period

    @property
    def command(self) -> np.ndarray:
        """Return the last accepted command [v, v_n, omega]."""
        return np.array(self._command)

    @property
    def command_time(self) -> float:
        """Return when the last accepted command came [s] (-inf if none)."""
        return self._command_time

    @property
    def feedback(self) -> np.ndarray:
        """Return a copy of the last accepted wheel speeds [rad/s]."""
        return self._feedback.copy()

    @property
    def integral(self) -> np.ndarray:
        """Return a copy of the integral states z [rad]."""
        return self._integral.copy()

    @property
    def history(self) -> np.ndarray:
        """Return a copy of the delay states [u_{k-1}; ...; u_{k-d}] [A], newest first."""
        return self._history.copy()

    @property
    def max_feedback_speed(self) -> float:
        """Return the largest |wheel speed| [rad/s] :meth:`set_feedback` accepts."""
        return self._max_feedback_speed

    def feedback_age(self, time: float) -> float:
        """Return how old the last wheel feedback is at ``time`` [s] (inf if none yet)."""
        return time - self._feedback_time

    def apply(self, setup: ControllerSetup) -> None:
        """
        Swap in a setup made by :func:`prepare_setup`, whole; the reference stays.

        Bumpless: the integrators are re-set so that, in the state the loop is in, the new law
        gives the current the old one gave (least squares where K_i is singular). With SISO's
        ``body_consistent`` feedback the integral current is kept in range(M): those loops
        never see the wheels-fighting mode, so a fighting current the integrators held (under
        ``raw`` feedback, or an LQR) would stand for ever; it is dropped at the switch.
        """
        if setup.gains.period != self._setup.gains.period:
            raise ValueError('controller.rate_hz is read-only at run time')
        count = self._count
        previous = self._gain[:count] @ self._state
        self._shaper.limits = setup.limits
        self._install(setup)
        self._integral[:] = 0.0
        target = previous - self._gain[:count] @ self._state
        if setup.gains.mode == 'siso' and setup.params.controller.siso.feedback == \
                'body_consistent':
            target -= self.model.null_projector @ target
        if np.all(np.isfinite(target)):
            integral = np.linalg.lstsq(setup.gains.integral, target, rcond=None)[0]
            self._integral[:] = integral

    def set_command(self, twist, time: float) -> None:
        """Take a body twist [v, v_n, omega] commanded at ``time`` [s]; raise if not finite."""
        checked = _finite_vector('twist', twist, 3)
        self._command = (float(checked[0]), float(checked[1]), float(checked[2]))
        self._command_time = float(time)

    def set_feedback(self, wheel_speeds, time: float) -> None:
        """
        Take measured wheel speeds [rad/s] at ``time`` [s].

        Raises
        ------
        ValueError
            If the speeds are not n finite numbers, or one is beyond
            :attr:`max_feedback_speed` (no motor turns that fast: a broken measurement); the
            last good feedback stays, and its age keeps growing.

        """
        if type(wheel_speeds) is np.ndarray and wheel_speeds.dtype is _FLOAT64 \
                and wheel_speeds.shape == self._shape:
            # The common case (a plant's or an adapter's array): check the floats directly.
            values = wheel_speeds.tolist()
            if not all(map(math.isfinite, values)):
                raise ValueError(f'wheel speeds must be finite, got {values}')
        else:
            wheel_speeds = _finite_vector('wheel speeds', wheel_speeds, self._count)
            values = wheel_speeds.tolist()
        limit = self._max_feedback_speed
        if max(values) > limit or min(values) < -limit:
            raise ValueError(f'wheel speeds must be within +-{limit:.6g} rad/s '
                             f'({FEEDBACK_SPEED_FACTOR:g} times the no-load speed), got {values}')
        self._feedback[:] = wheel_speeds
        time = float(time)
        self._feedback_time = time
        if self._slip_projector is not None:
            self._slip_peak = [max(peak, abs(slip)) for peak, slip in zip(
                self._slip_peak, self._slip_projector.dot(self._feedback).tolist())]
        interval = time - self._last_speeds_time
        if 0.0 < interval <= MAX_SPIN_UP_INTERVAL:
            self._spin_up_peak = [max(peak, abs(speed - last) / interval) for peak, speed, last
                                  in zip(self._spin_up_peak, values, self._last_speeds)]
        self._last_speeds = values
        self._last_speeds_time = time

    def spin_up_bound(self) -> np.ndarray:
        """
        Return, per wheel, the fastest wheel acceleration [rad/s²] the body's motion may need.

        r omega_i' = (M v_r')_i with v_r' within the reference limits: at most
        ``(|M_i,xy| 2 a_max + |M_i3| alpha_max) / r`` (the ground acceleration plus the
        centripetal term, itself within a_max), times :data:`SPIN_UP_FACTOR`.
        """
        limits = self.setup.limits
        rows = np.abs(self.model.M)
        return SPIN_UP_FACTOR * (np.hypot(rows[:, 0], rows[:, 1])
                                 * 2.0 * limits.max_linear_acceleration
                                 + rows[:, 2] * limits.max_angular_acceleration
                                 ) / self.model.wheel_radius

    def take_spinning_wheels(self) -> List[int]:
        """Return the wheels (from 0) that spun up past :meth:`spin_up_bound` since last asked."""
        spinning = np.flatnonzero(np.array(self._spin_up_peak) > self.spin_up_bound()).tolist()
        self._spin_up_peak = [0.0] * self._count
        return spinning

    def take_slip_peak(self) -> np.ndarray:
        """
        Return the largest |(P omega)_i| [rad/s] per wheel since the last call, and restart.

        P = I - M M⁺ (MODEL_NOTES P2): the part of the measured wheel speeds no rigid motion
        of the body explains, a slip indicator (zero for n = 3, where slip is not observable
        from the wheels). A wheel beyond :attr:`slip_threshold` spins up (or is held) apart
        from the body: it slips.
        """
        peak = np.array(self._slip_peak)
        self._slip_peak = [0.0] * self._count
        return peak

    def reset(self) -> None:
        """Forget commands, feedback, reference, integrators and past outputs."""
        self._command = (0.0, 0.0, 0.0)
        self._command_time = -math.inf
        self._feedback_time = -math.inf
        self._feedback_lost = True
        self._state[:] = 0.0
        self._shaper.reset()
        self._last_speeds_time = -math.inf
        self._slip_peak = [0.0] * self._count
        self._spin_up_peak = [0.0] * self._count

    def _command_is_fresh(self, time: float) -> bool:
        if self._command_time == -math.inf:
            return False
        timeout = self._cmd_vel_timeout
        return timeout == 0.0 or time - self._command_time <= timeout

    def step(self, time: float) -> ControlOutput:
        """Run one control step at ``time`` [s]; return the currents [A] and the reference."""
        self.steps += 1
        fresh = self._command_is_fresh(time)
        if self._command_was_fresh and not fresh:
            self.command_timeouts += 1
        self._command_was_fresh = fresh
        target = self._command if fresh else (0.0, 0.0, 0.0)
        if time - self._feedback_time > self._feedback_timeout:
            if not self._feedback_lost:
                self.feedback_timeouts += 1
            self._feedback_lost = True
            # No command goes out, and the delay states are cleared when feedback returns.
            reference = self._reference(self._shaper.step_twist((0.0, 0.0, 0.0),
                                                                self._period))
            return ControlOutput(self._zero_output.copy(), reference, False, False, fresh)
        if self._feedback_lost:
            self._feedback_lost = False
            self._integral[:] = 0.0
            self._history[:] = 0.0
            self._shaper.reset(self.model.body_twist(self._feedback))
        reference = self._reference(self._shaper.step_twist(target, self._period))
        product = self._gain.dot(self._state)
        if self._coulomb_gain:
            dry = self._coulomb_gain * np.tanh(self._references[:self._count]
                                               / COULOMB_FEEDFORWARD_SPEED)
            product[:self._count] += dry
            product[2 * self._count:] += dry
        if self._product_gain is not None:
            product_currents = self._product_gain @ np.array(
                self._shaper.velocity_product(tuple(reference.twist.tolist())))
            product[:self._count] += product_currents
            product[2 * self._count:] += product_currents
        if self._vectoring is not None:
            floor, amperes_per_newton = self._vectoring
            shift = amperes_per_newton * floor.free_shift(
                self._shaper.wrench(tuple(reference.twist.tolist()),
                                    tuple(reference.twist_rate.tolist())))
            product[:self._count] += shift
            product[2 * self._count:] += shift
        currents = product[:self._count]
        values = currents.tolist()
        largest = max(max(values), -min(values))
        if not largest < math.inf:  # inf, or nan (comparisons with nan are false)
            return self._fault(reference, fresh)
        saturated = largest > self._max_current
        if saturated:
            currents *= self._max_current / largest
            # The product can round a hair past the limit (5.000000000000001 A).
            np.clip(currents, -self._max_current, self._max_current, out=currents)
            self.saturated_steps += 1
        else:
            self._integral += product[self._count:2 * self._count]
        history = self._history
        if history.shape[0]:
            # Shift in the newest command's deviation from the feedforward (delay states).
            history[self._count:] = history[:-self._count]
            np.subtract(currents, product[2 * self._count:], out=self._newest)
        return ControlOutput(currents, reference, saturated, True, fresh)

    def _fault(self, reference: WheelReference, fresh: bool) -> ControlOutput:
        """Zero current for a non-finite law output; clear what the loop remembers."""
        self.faults += 1
        self._integral[:] = 0.0
        self._history[:] = 0.0
        return ControlOutput(self._zero_output.copy(), reference, False, True, fresh, True)

    def _reference(self, twist_and_rate) -> WheelReference:
        """Write [omega_ref; omega_ref'] (eq. 6) into the state; return the sample."""
        reference, wheels = wheel_reference(self._shaper.wheel_map, *twist_and_rate)
        self._references[:] = wheels
        return reference
