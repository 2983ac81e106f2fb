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
from typing import Optional

import numpy as np

from ssl_omni_control.dynamics import OmniModel
from ssl_omni_control.loop import LoopGains
from ssl_omni_control.lqr import design_lqr
from ssl_omni_control.params import OmniParams
from ssl_omni_control.reference import ReferenceLimits, ReferenceShaper, WheelReference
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
                           limits=ReferenceLimits.from_params(params.controller, model),
                           gains=design_loop(params, model))


@dataclass(frozen=True)
class ControlOutput:
    """One control step's result."""

    currents: np.ndarray
    reference: WheelReference
    saturated: bool
    feedback_ok: bool
    command_fresh: bool


def _finite_vector(name: str, value, length: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (length,):
        raise ValueError(f'{name} must have {length} values, got shape {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{name} must be finite, got {array.tolist()}')
    return array


class OmniController:
    """Twist to wheel currents through M, with a SISO or LQR wheel-speed loop."""

    def __init__(self, params: OmniParams, *, model: Optional[OmniModel] = None):
        self.model = model if model is not None else OmniModel(params)
        self._count = self.model.wheel_count
        self._ff_inertia = self.model.H_j / self.model.k_j
        self._ff_damping = self.model.C_j / self.model.k_j
        setup = prepare_setup(params, self.model)
        self._shaper = ReferenceShaper(self.model, setup.limits)
        self._setup = setup
        self._command = np.zeros(3)
        self._command_time = -math.inf
        self._feedback = np.zeros(self._count)
        self._feedback_time = -math.inf
        self._feedback_lost = True
        self._integral = np.zeros(self._count)
        self.steps = 0
        self.saturated_steps = 0
        self.command_timeouts = 0
        self.feedback_timeouts = 0
        self._command_was_fresh = False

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
        return self._setup.gains.period

    def feedback_age(self, time: float) -> float:
        """Return how old the last wheel feedback is at ``time`` [s] (inf if none yet)."""
        return time - self._feedback_time

    def apply(self, setup: ControllerSetup) -> None:
        """Swap in a setup made by :func:`prepare_setup`, whole; the reference stays."""
        if setup.gains.period != self._setup.gains.period:
            raise ValueError('controller.rate_hz is read-only at run time')
        if setup.gains.mode != self._setup.gains.mode:
            self._integral = np.zeros(self._count)
        self._shaper.limits = setup.limits
        self._setup = setup

    def set_command(self, twist, time: float) -> None:
        """Take a body twist [v, v_n, omega] commanded at ``time`` [s]; raise if not finite."""
        self._command = _finite_vector('twist', twist, 3)
        self._command_time = float(time)

    def set_feedback(self, wheel_speeds, time: float) -> None:
        """Take measured wheel speeds [rad/s] at ``time`` [s]; raise if malformed."""
        self._feedback = _finite_vector('wheel speeds', wheel_speeds, self._count)
        self._feedback_time = float(time)

    def reset(self) -> None:
        """Forget commands, feedback, reference and integrators."""
        self._command = np.zeros(3)
        self._command_time = -math.inf
        self._feedback_time = -math.inf
        self._feedback_lost = True
        self._integral = np.zeros(self._count)
        self._shaper.reset()

    def _command_is_fresh(self, time: float) -> bool:
        if self._command_time == -math.inf:
            return False
        timeout = self._setup.params.controller.cmd_vel_timeout
        return timeout == 0.0 or time - self._command_time <= timeout

    def step(self, time: float) -> ControlOutput:
        """Run one control step at ``time`` [s]; return the currents [A] and the reference."""
        setup = self._setup
        controller = setup.params.controller
        self.steps += 1
        fresh = self._command_is_fresh(time)
        if self._command_was_fresh and not fresh:
            self.command_timeouts += 1
        self._command_was_fresh = fresh
        target = self._command if fresh else np.zeros(3)
        feedback_ok = time - self._feedback_time <= controller.feedback_timeout
        if not feedback_ok:
            if not self._feedback_lost:
                self.feedback_timeouts += 1
            self._feedback_lost = True
            reference = self._shaper.step(np.zeros(3), setup.gains.period)
            return ControlOutput(np.zeros(self._count), reference, False, False, fresh)
        if self._feedback_lost:
            self._feedback_lost = False
            self._integral = np.zeros(self._count)
            self._shaper.reset(self.model.body_twist(self._feedback))
        reference = self._shaper.step(target, setup.gains.period)
        error = reference.wheel_speeds - self._feedback
        currents = setup.gains.proportional @ error + setup.gains.integral @ self._integral
        if controller.feedforward:
            currents += (self._ff_inertia @ reference.wheel_accelerations
                         + self._ff_damping @ reference.wheel_speeds)
        limit = setup.params.motor.max_current
        largest = float(np.max(np.abs(currents)))
        saturated = largest > limit
        if saturated:
            currents *= limit / largest
            self.saturated_steps += 1
        else:
            self._integral += setup.gains.period * error
        return ControlOutput(currents, reference, saturated, True, fresh)
