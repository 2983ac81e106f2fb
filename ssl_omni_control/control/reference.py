"""
Shaping of the commanded body twist into a reference the wheels can follow.

The command [v, v_n, omega] (REP-103, base_link) passes, in order:

1. velocity limits: |[v, v_n]| <= max_linear_velocity (scaled, so the direction of travel is
   kept) and |omega| <= max_angular_velocity;
2. the wheel-speed limit the supply voltage allows: if any wheel would turn faster than
   ``max_wheel_speed``, the whole twist is scaled down, so its direction never bends;
3. the centripetal limit: a steady arc needs the ground acceleration |omega| |[v, v_n]|, so a
   twist that would need more than :data:`CENTRIPETAL_SHARE` of max_linear_acceleration, or
   of what the floor carries in that direction (with a floor), is scaled down as a whole
   (the rest of the budget steers the reference onto the arc);
4. acceleration limits: the ground acceleration of base_link's origin, ``[v', v_n'] +
   omega x [v, v_n]`` (the centripetal term included, in base_link axes), by magnitude within
   max_linear_acceleration, and |omega'| <= max_angular_acceleration;
5. with a floor (:class:`~ssl_omni_control.model.floor.FloorModel`), what the wheels can
   carry: the acceleration [a, omega'] is scaled as a whole (its direction kept) until every
   wheel's force is within mu times its load, load transfer included, with the forces of
   eq. (21) or, with ``vectoring``, the best split over null(Mᵀ).

The result and its rate map to wheel space through eq. (6): omega_ref = (1/r) M v_ref, which
keeps the reference in range(M) (no wheel-fighting component, MODEL_NOTES P2).

The shaper runs at the control rate, so it works on plain floats: a twist is a 3-tuple.
"""

from dataclasses import dataclass, field
import math
from typing import NamedTuple, Optional, Sequence, Tuple

import numpy as np
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.floor import FloorModel
from ssl_omni_control.model.schema import OmniParams

Twist = Tuple[float, float, float]

#: The share of max_linear_acceleration a steady arc may take as centripetal acceleration. At
#: the whole of it nothing is left to steer with: a reference on its way to a fast arc then
#: settled off the arc (0.48 m/s off, on a spin at 3 rad/s), as the fuzzed cores found.
CENTRIPETAL_SHARE = 0.8


@dataclass(frozen=True)
class ReferenceLimits:
    """Velocity, acceleration and wheel-speed limits of the reference, SI units."""

    max_linear_velocity: float
    max_angular_velocity: float
    max_linear_acceleration: float
    max_angular_acceleration: float
    max_wheel_speed: float
    #: The floor whose traction limits the acceleration (None: no traction limit).
    floor: Optional[FloorModel] = field(default=None, compare=False, repr=False)
    #: Whether the traction limit counts on the best split of forces (torque vectoring).
    vectoring: bool = False

    @classmethod
    def from_params(cls, params: OmniParams, model: OmniModel) -> 'ReferenceLimits':
        """
        Return the limits of ``params.controller``, the wheel-speed limit from the supply.

        With ``controller.traction_limit`` the floor of ``params.floor`` limits the
        acceleration too (:class:`~ssl_omni_control.model.floor.FloorModel`), at
        ``controller.traction_margin`` of its mu. The wheel-speed limit is
        ``voltage_margin`` times the steady speed eq. (25) gives at
        ``params.motor.supply_voltage`` (which may differ from the model's after a retune);
        the margin leaves voltage for the current that accelerates.
        """
        controller = params.controller
        top_speed = model.free_speed_limit(params.motor.supply_voltage)
        floor = (FloorModel(model, mu=controller.traction_margin * params.floor.mu)
                 if controller.traction_limit else None)
        return cls(controller.max_linear_velocity, controller.max_angular_velocity,
                   controller.max_linear_acceleration, controller.max_angular_acceleration,
                   controller.voltage_margin * top_speed, floor,
                   controller.traction_allocation)


class WheelReference(NamedTuple):
    """One sample of the reference: body twist and its rate, wheel speeds and their rates."""

    twist: np.ndarray
    twist_rate: np.ndarray
    wheel_speeds: np.ndarray
    wheel_accelerations: np.ndarray


def wheel_reference(wheel_map: np.ndarray, twist: Twist,
                    rate: Twist) -> Tuple[WheelReference, np.ndarray]:
    """
    Return the sample of a twist and its rate, and its wheel terms [omega_ref; omega_ref'].

    ``wheel_map`` is blockdiag((1/r) M, (1/r) M), so both wheel terms come from eq. (6) in one
    product; the sample's wheel arrays are views of the returned vector.
    """
    both = np.array(twist + rate)
    wheels = wheel_map.dot(both)
    count = wheels.shape[0] // 2
    return WheelReference(both[:3], both[3:], wheels[:count], wheels[count:]), wheels


class _WheelRows:
    """The rows of (1/r) M as tuples, for the wheel-speed limit on plain floats."""

    def __init__(self, model: OmniModel):
        scaled = model.M / model.wheel_radius
        self.rows = tuple(tuple(float(x) for x in row) for row in scaled)
        #: max_i |row_i|: no wheel turns faster than this times |twist| (Cauchy-Schwarz).
        self.bound = float(np.max(np.linalg.norm(scaled, axis=1)))

    def fastest(self, twist: Twist) -> float:
        """Return max_i |omega_i| [rad/s] for ``twist`` (eq. 6)."""
        v, v_n, omega = twist
        return max(abs(a * v + b * v_n + c * omega) for a, b, c in self.rows)


def _scale(twist: Twist, max_wheel_speed: float, rows: _WheelRows) -> Twist:
    v, v_n, omega = twist
    if rows.bound * math.sqrt(v * v + v_n * v_n + omega * omega) <= max_wheel_speed:
        return twist  # far from the limit: no wheel can be too fast
    fastest = rows.fastest(twist)
    if fastest > max_wheel_speed:
        factor = max_wheel_speed / fastest
        return (twist[0] * factor, twist[1] * factor, twist[2] * factor)
    return twist


def _limit_velocity(twist: Twist, limits: ReferenceLimits, rows: _WheelRows) -> Twist:
    v, v_n, omega = twist
    speed = math.hypot(v, v_n)
    if speed > limits.max_linear_velocity:
        if speed == math.inf:
            # |[v, v_n]| overflows for huge finite components: the direction comes from the
            # components scaled by the larger one (a factor of 0 would stop the robot).
            largest = max(abs(v), abs(v_n))
            v, v_n = v / largest, v_n / largest
            speed = math.hypot(v, v_n)
        factor = limits.max_linear_velocity / speed
        v, v_n = v * factor, v_n * factor
    omega = min(max(omega, -limits.max_angular_velocity), limits.max_angular_velocity)
    v, v_n, omega = _scale((v, v_n, omega), limits.max_wheel_speed, rows)
    centripetal = abs(omega) * math.hypot(v, v_n)
    allowed = CENTRIPETAL_SHARE * limits.max_linear_acceleration
    if centripetal > 0.0 and limits.floor is not None:
        # The floor carries less in some directions: the arc's ground acceleration, omega x
        # [v, v_n] (fixed in base_link on a steady arc), within what it carries that way.
        turn = math.copysign(1.0, omega)  # |omega| may underflow a product
        allowed = CENTRIPETAL_SHARE * limits.floor.translation_limit(
            (-turn * v_n, turn * v), limits.max_linear_acceleration,
            vectoring=limits.vectoring)
    if centripetal > allowed:
        factor = math.sqrt(allowed / centripetal)
        v, v_n, omega = v * factor, v_n * factor, omega * factor
    return (v, v_n, omega)


def limit_velocity(twist: Sequence[float], limits: ReferenceLimits,
                   model: OmniModel) -> np.ndarray:
    """Return ``twist`` within the velocity, wheel-speed and centripetal limits (steps 1-3)."""
    twist = tuple(float(x) for x in twist)
    return np.array(_limit_velocity(twist, limits, _WheelRows(model)))


class ReferenceShaper:
    """Rate-limits the commanded twist; holds the current reference twist."""

    def __init__(self, model: OmniModel, limits: ReferenceLimits):
        self._rows = _WheelRows(model)
        robot = model.params.robot
        self._inertia = model.D
        self._inertia_rows = tuple(tuple(float(x) for x in row) for row in model.D)
        self._mass, self._com_offset = robot.mass, robot.com_offset
        #: blockdiag((1/r) M, (1/r) M): [twist; rate] to [omega_ref; omega_ref'] (eq. 6).
        self.wheel_map = np.kron(np.eye(2), model.M / model.wheel_radius)
        self._limits = limits
        self._twist: Twist = (0.0, 0.0, 0.0)
        self._last_command = None
        self._last_target: Twist = (0.0, 0.0, 0.0)

    @property
    def limits(self) -> ReferenceLimits:
        """Return the limits in force."""
        return self._limits

    @limits.setter
    def limits(self, limits: ReferenceLimits) -> None:
        self._limits = limits
        self._last_command = None
        self._twist = _scale(self._twist, limits.max_wheel_speed, self._rows)

    @property
    def twist(self) -> np.ndarray:
        """Return the current reference twist [m/s, m/s, rad/s]."""
        return np.array(self._twist)

    def reset(self, twist: Sequence[float] = None) -> None:
        """Restart the reference from ``twist`` (default: at rest), within the limits."""
        start = (0.0, 0.0, 0.0) if twist is None else tuple(float(x) for x in twist)
        self._twist = _limit_velocity(start, self._limits, self._rows)

    def step_twist(self, command: Twist, period: float) -> Tuple[Twist, Twist]:
        """Advance by ``period`` [s] towards ``command``; return (twist, rate) as tuples."""
        limits = self._limits
        if command != self._last_command:
            self._last_target = _limit_velocity(command, limits, self._rows)
            self._last_command = command
        target = self._last_target
        old = self._twist
        d_v, d_vn, d_omega = target[0] - old[0], target[1] - old[1], target[2] - old[2]
        # Ground-frame change of the velocity over the step: the body-frame change plus the
        # turning of the velocity, omega x [v, v_n] T (zero when either is zero).
        turn_v, turn_vn = -old[2] * old[1] * period, old[2] * old[0] * period
        ground_v, ground_vn = d_v + turn_v, d_vn + turn_vn
        linear_step = limits.max_linear_acceleration * period
        linear_change = math.hypot(ground_v, ground_vn)
        if linear_change > linear_step:
            factor = linear_step / linear_change
            ground_v, ground_vn = ground_v * factor, ground_vn * factor
        angular_step = limits.max_angular_acceleration * period
        d_omega = min(max(d_omega, -angular_step), angular_step)
        if limits.floor is not None:
            share = self._traction_share(old, (ground_v, ground_vn, d_omega),
                                         (turn_v, turn_vn), period)
            if share < 1.0:
                ground_v, ground_vn, d_omega = ground_v * share, ground_vn * share, \
                    d_omega * share
        d_v, d_vn = ground_v - turn_v, ground_vn - turn_vn
        # Separate linear and angular steps can leave the convex wheel-speed set by a little.
        twist = _scale((old[0] + d_v, old[1] + d_vn, old[2] + d_omega),
                       limits.max_wheel_speed, self._rows)
        self._twist = twist
        rate = ((twist[0] - old[0]) / period, (twist[1] - old[1]) / period,
                (twist[2] - old[2]) / period)
        return twist, rate

    def _traction_share(self, twist: Twist, ground: Twist, turn: Tuple[float, float],
                        period: float) -> float:
        """Return the share of the acceleration ``ground`` / period the floor carries."""
        # W = D v_r' + c(v_r) with v_r' = wanted - turning, i.e. s D wanted + (c - D turning);
        # first, in floats, whether the floor carries all of it (the common case).
        wanted = (ground[0] / period, ground[1] / period, ground[2] / period)
        rate = (wanted[0] - turn[0] / period, wanted[1] - turn[1] / period, wanted[2])
        whole = self.wrench(twist, rate)
        floor = self._limits.floor
        if floor.carries(whole):
            return 1.0
        per_unit = self._inertia.dot(np.array(wanted))
        if not self._limits.vectoring:
            values = per_unit.tolist()
            return floor.plain_traction_scale(
                values, [total - part for total, part in zip(whole, values)])
        return floor.traction_scale(per_unit, np.array(whole) - per_unit, vectoring=True)

    def wrench(self, twist: Twist, rate: Twist) -> Tuple[float, float, float]:
        """
        Return W = D v_r' + c(v_r) [N, N, N*m], what the floor must give for (twist, rate).

        The generalized force of Newton-Euler in base_link (eqs. 10-11 with the velocity
        product of MODEL_NOTES E3) that the wheel forces Mᵀ f must supply.
        """
        return tuple(a * rate[0] + b * rate[1] + c * rate[2] + product
                     for (a, b, c), product in zip(self._inertia_rows,
                                                   self.velocity_product(twist)))

    def velocity_product(self, twist: Twist) -> Tuple[float, float, float]:
        """Return c(v_r) of MODEL_NOTES E3 in floats (as ``velocity_product_body``)."""
        v, v_n, omega = twist
        x_cm, y_cm = self._com_offset
        mass = self._mass
        return (-mass * omega * (v_n + omega * x_cm), mass * omega * (v - omega * y_cm),
                mass * omega * (x_cm * v + y_cm * v_n))

    def step(self, command: Sequence[float], period: float) -> WheelReference:
        """Advance by ``period`` [s] towards ``command``; return the sample with wheel terms."""
        twist, rate = self.step_twist(tuple(float(x) for x in command), period)
        return wheel_reference(self.wheel_map, twist, rate)[0]
