"""
The controller core: body twist in, wheel currents out (no ROS).

One :class:`OmniController` serves the ``omni_controller`` node, the headless lockstep runner
and the tests. Each control step:

1. picks the target twist: the last command, or zero once it is older than
   ``controller.cmd_vel_timeout`` (the reference then decelerates at the limits);
2. shapes it into a reference (:mod:`ssl_omni_control.reference`) and maps it through M;
3. adds to the feedback law of :mod:`ssl_omni_control.loop` the feedforward currents eq. (21)
   needs for the reference's speed and acceleration, j_ff = (H_j ω'_ref + C_j ω_ref) / k_j,
   which lie in range(M) like the reference itself (MODEL_NOTES P2);
4. limits the currents to ±motor.max_current by scaling the whole vector (the direction of
   the commanded acceleration is kept) and, while limited, stops integrating (anti-windup).

With no wheel feedback for ``controller.feedback_timeout`` the output is zero current; when
feedback returns, the reference restarts from the measured twist, with empty integrators.

Gains are designed by :func:`prepare_setup` (validation and Riccati solve, off the control
path) and swapped in whole by :meth:`OmniController.apply`.
"""

from dataclasses import dataclass
import math
from typing import NamedTuple, Optional, Tuple

import numpy as np

from ssl_omni_control.dynamics import OmniModel
from ssl_omni_control.loop import LoopGains
from ssl_omni_control.lqr import design_lqr
from ssl_omni_control.params import OmniParams
from ssl_omni_control.reference import (ReferenceLimits, ReferenceShaper, wheel_reference,
                                        WheelReference)
from ssl_omni_control.siso import design_siso


def design_loop(params: OmniParams, model: OmniModel) -> LoopGains:
    """Return the gains of ``params.controller.mode`` for ``model`` at the control rate."""
    controller = params.controller
    if controller.mode == 'siso':
        return design_siso(model, controller.siso, controller.rate_hz)
    if controller.mode == 'lqr':
        return design_lqr(model, controller.lqr, controller.rate_hz)
    raise ValueError(f"controller.mode must be 'lqr' or 'siso', got {controller.mode!r}")


@dataclass(frozen=True)
class ControllerSetup:
    """Everything a retune replaces at once: parameters, limits and gains."""

    params: OmniParams
    limits: ReferenceLimits
    gains: LoopGains


def prepare_setup(params: OmniParams, model: OmniModel) -> ControllerSetup:
    """
    Design the gains and limits of ``params`` for ``model`` (may take milliseconds).

    Raises
    ------
    ValueError
        If the design fails (for example an unstable LQR).

    """
    if params.robot != model.params.robot:
        raise ValueError('the wheel layout and the robot values are read-only at run time')
    return ControllerSetup(params=params,
                           limits=ReferenceLimits.from_params(params, model),
                           gains=design_loop(params, model))


_FLOAT64 = np.dtype(np.float64)


class ControlOutput(NamedTuple):
    """One control step's result (a named tuple: it is built every step)."""

    currents: np.ndarray
    reference: WheelReference
    saturated: bool
    feedback_ok: bool
    command_fresh: bool


def _finite_vector(name: str, value, length: int) -> np.ndarray:
    array = np.array(value, dtype=float)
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
        self._command_was_fresh = False

    def _install(self, setup: ControllerSetup) -> None:
        # j = K_p (omega_ref - omega) + K_i z - K_delay [u_{k-1}; ...] + j_ff,
        # j_ff = (C_j omega_ref + H_j omega_ref') / k_j            (feedforward of eq. 21)
        # as one row block per term of X = [omega_ref; omega_ref'; omega; z; history]. The
        # delay states are the past deviations u = j - j_ff: the LQR is designed on the
        # deviation from the reference, so the history must not hold (and cancel) j_ff.
        gains, model, count = setup.gains, self.model, self._count
        error_gain = gains.proportional @ gains.error_map   # K_p E
        reference_gain = np.array(error_gain)
        acceleration_gain = np.zeros_like(reference_gain)
        if setup.params.controller.feedforward:
            reference_gain = reference_gain + model.C_j / model.k_j
            acceleration_gain = model.H_j / model.k_j
        gain = np.hstack((reference_gain, acceleration_gain, -error_gain,
                          gains.integral, -gains.delay))
        # The rows below the gain give the integrator's increment T E (omega_ref - omega),
        # then the feedforward j_ff alone.
        increment = np.zeros_like(gain)
        increment[:, :count] = gains.period * gains.error_map
        increment[:, 2 * count:3 * count] = -gains.period * gains.error_map
        feedforward = np.zeros_like(gain)
        feedforward[:, :count] = reference_gain - error_gain
        feedforward[:, count:2 * count] = acceleration_gain
        self._gain = np.vstack((gain, increment, feedforward))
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

    def feedback_age(self, time: float) -> float:
        """Return how old the last wheel feedback is at ``time`` [s] (inf if none yet)."""
        return time - self._feedback_time

    def apply(self, setup: ControllerSetup) -> None:
        """Swap in a setup made by :func:`prepare_setup`, whole; the reference stays."""
        if setup.gains.period != self._setup.gains.period:
            raise ValueError('controller.rate_hz is read-only at run time')
        if setup.gains.mode != self._setup.gains.mode:
            self._integral[:] = 0.0
        self._shaper.limits = setup.limits
        self._install(setup)

    def set_command(self, twist, time: float) -> None:
        """Take a body twist [v, v_n, omega] commanded at ``time`` [s]; raise if not finite."""
        checked = _finite_vector('twist', twist, 3)
        self._command = (float(checked[0]), float(checked[1]), float(checked[2]))
        self._command_time = float(time)

    def set_feedback(self, wheel_speeds, time: float) -> None:
        """Take measured wheel speeds [rad/s] at ``time`` [s]; raise if malformed."""
        if type(wheel_speeds) is np.ndarray and wheel_speeds.dtype is _FLOAT64 \
                and wheel_speeds.shape == self._shape:
            # The common case (a plant's or an adapter's array): check the floats directly.
            if not all(map(math.isfinite, wheel_speeds.tolist())):
                raise ValueError(f'wheel speeds must be finite, got {wheel_speeds.tolist()}')
            self._feedback[:] = wheel_speeds
        else:
            self._feedback[:] = _finite_vector('wheel speeds', wheel_speeds, self._count)
        self._feedback_time = float(time)

    def reset(self) -> None:
        """Forget commands, feedback, reference, integrators and past outputs."""
        self._command = (0.0, 0.0, 0.0)
        self._command_time = -math.inf
        self._feedback_time = -math.inf
        self._feedback_lost = True
        self._state[:] = 0.0
        self._shaper.reset()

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
        product = self._gain @ self._state
        currents = product[:self._count]
        values = currents.tolist()
        largest = max(max(values), -min(values))
        saturated = largest > self._max_current
        if saturated:
            currents *= self._max_current / largest
            self.saturated_steps += 1
        else:
            self._integral += product[self._count:2 * self._count]
        history = self._history
        if history.shape[0]:
            # Shift in the newest command's deviation from the feedforward (delay states).
            history[self._count:] = history[:-self._count]
            np.subtract(currents, product[2 * self._count:], out=self._newest)
        return ControlOutput(currents, reference, saturated, True, fresh)

    def _reference(self, twist_and_rate) -> WheelReference:
        """Write [omega_ref; omega_ref'] (eq. 6) into the state; return the sample."""
        reference, wheels = wheel_reference(self._shaper.wheel_map, *twist_and_rate)
        self._references[:] = wheels
        return reference
