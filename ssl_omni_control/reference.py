"""
Shaping of the commanded body twist into a reference the wheels can follow.

The command [v, v_n, omega] (REP-103, base_link) passes, in order:

1. velocity limits: |[v, v_n]| <= max_linear_velocity (scaled, so the direction of travel is
   kept) and |omega| <= max_angular_velocity;
2. the wheel-speed limit the supply voltage allows: if any wheel would turn faster than
   ``max_wheel_speed``, the whole twist is scaled down, so its direction never bends;
3. acceleration limits on the change of the reference: |[v', v_n']| <= max_linear_acceleration
   (again by magnitude) and |omega'| <= max_angular_acceleration.

The result and its rate are mapped to wheel space through eq. (6): omega_ref = (1/r) M v_ref,
which keeps the reference in range(M) (no wheel-fighting component, MODEL_NOTES P2).
"""

from dataclasses import dataclass

import numpy as np

from ssl_omni_control.dynamics import OmniModel
from ssl_omni_control.params import ControllerParams


@dataclass(frozen=True)
class ReferenceLimits:
    """Velocity, acceleration and wheel-speed limits of the reference, SI units."""

    max_linear_velocity: float
    max_angular_velocity: float
    max_linear_acceleration: float
    max_angular_acceleration: float
    max_wheel_speed: float

    @classmethod
    def from_params(cls, controller: ControllerParams, model: OmniModel) -> 'ReferenceLimits':
        """
        Return the limits of ``controller``, the wheel-speed limit from the supply.

        The wheel-speed limit is ``voltage_margin`` times the steady speed eq. (25) gives at
        the supply voltage; the margin leaves voltage for the current that accelerates.
        """
        return cls(controller.max_linear_velocity, controller.max_angular_velocity,
                   controller.max_linear_acceleration, controller.max_angular_acceleration,
                   controller.voltage_margin * model.free_speed_limit())


@dataclass(frozen=True)
class WheelReference:
    """One sample of the reference: body twist and its rate, and the wheel speeds and rates."""

    twist: np.ndarray
    twist_rate: np.ndarray
    wheel_speeds: np.ndarray
    wheel_accelerations: np.ndarray


def limit_velocity(twist: np.ndarray, limits: ReferenceLimits, model: OmniModel) -> np.ndarray:
    """Return ``twist`` within the velocity limits and the wheel-speed limit (steps 1, 2)."""
    limited = np.array(twist, dtype=float)
    speed = float(np.hypot(limited[0], limited[1]))
    if speed > limits.max_linear_velocity:
        limited[:2] *= limits.max_linear_velocity / speed
    limited[2] = float(np.clip(limited[2], -limits.max_angular_velocity,
                               limits.max_angular_velocity))
    return scale_to_wheel_limit(limited, limits.max_wheel_speed, model)


def scale_to_wheel_limit(twist: np.ndarray, max_wheel_speed: float,
                         model: OmniModel) -> np.ndarray:
    """Scale the whole twist so no wheel turns faster than ``max_wheel_speed`` [rad/s]."""
    fastest = float(np.max(np.abs(model.wheel_speeds(twist))))
    if fastest > max_wheel_speed:
        return twist * (max_wheel_speed / fastest)
    return twist


class ReferenceShaper:
    """Rate-limits the commanded twist; holds the current reference twist."""

    def __init__(self, model: OmniModel, limits: ReferenceLimits):
        self._model = model
        self.limits = limits
        self._twist = np.zeros(3)

    @property
    def twist(self) -> np.ndarray:
        """Return a copy of the current reference twist [m/s, m/s, rad/s]."""
        return self._twist.copy()

    def reset(self, twist: np.ndarray = None) -> None:
        """Restart the reference from ``twist`` (default: at rest), within the limits."""
        start = np.zeros(3) if twist is None else np.asarray(twist, dtype=float)
        self._twist = limit_velocity(start, self.limits, self._model)

    def step(self, command: np.ndarray, period: float) -> WheelReference:
        """Advance the reference by ``period`` [s] towards ``command``; return the sample."""
        limits = self.limits
        target = limit_velocity(command, limits, self._model)
        change = target - self._twist
        linear_step = limits.max_linear_acceleration * period
        linear_change = float(np.hypot(change[0], change[1]))
        if linear_change > linear_step:
            change[:2] *= linear_step / linear_change
        angular_step = limits.max_angular_acceleration * period
        change[2] = float(np.clip(change[2], -angular_step, angular_step))
        # Separate linear and angular steps can leave the convex wheel-speed set by a little.
        twist = scale_to_wheel_limit(self._twist + change, limits.max_wheel_speed, self._model)
        rate = (twist - self._twist) / period
        self._twist = twist
        return WheelReference(twist=twist.copy(), twist_rate=rate,
                              wheel_speeds=self._model.wheel_speeds(twist),
                              wheel_accelerations=self._model.wheel_speeds(rate))
