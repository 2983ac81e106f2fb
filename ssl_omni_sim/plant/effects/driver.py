"""
The motor driver: current command, current clamp, supply voltage limit (eqs. 21, 25; E2).

``plant.driver: voltage_limited`` is a real driver with a current loop: the command is
clamped to ``±motor.max_current``; the terminal voltage it needs, ``V = R j + K N omega``
(back-EMF of the geared motor, MODEL_NOTES E2), is clamped to ``±motor.supply_voltage``. A
wheel whose voltage is clamped gets ``j = (±V_s - K N omega) / R``: it follows eq. (25).
``ideal_current`` applies the clamped command with no voltage limit (eq. 21).
"""

import enum
from typing import Dict, NamedTuple, Sequence, Tuple

import numpy as np

from ssl_omni_control.model.dynamics import back_emf_damping
from ssl_omni_sim.plant.effects.base import AffineGuards, Effect, LinearPart, Mode
from ssl_omni_sim.plant.layout import StateBlock, StateKind

#: A wheel must cross its mode boundary by this fraction of V_s / (K N) to count as a switch
#: (absorbs rounding when several wheels switch at the same instant).
BOUNDARY_TOLERANCE = 1e-12


class DriverMode(enum.IntEnum):
    """The driver's mode of one wheel."""

    #: The current loop holds the command: ``j = u`` (eq. 21).
    CURRENT = 0
    #: The terminal voltage is clamped at ``+V_s``: ``j = (V_s - K N omega) / R`` (eq. 25).
    VOLTAGE_HIGH = 1
    #: The terminal voltage is clamped at ``-V_s``: ``j = (-V_s - K N omega) / R``.
    VOLTAGE_LOW = -1


#: The mode a wheel enters when it crosses guard row 0 (upward, d rising) or row 1
#: (downward) of each mode; see :meth:`MotorDriver.guards`.
_TARGETS = {
    DriverMode.CURRENT: (DriverMode.VOLTAGE_HIGH, DriverMode.VOLTAGE_LOW),
    DriverMode.VOLTAGE_HIGH: (DriverMode.CURRENT, DriverMode.CURRENT),
    DriverMode.VOLTAGE_LOW: (DriverMode.CURRENT, DriverMode.CURRENT),
}


class _Pattern(NamedTuple):
    """Everything the driver derives from one mode code (one per wheel)."""

    saturated: np.ndarray
    keep: np.ndarray
    offset: np.ndarray
    emf_current: np.ndarray
    linear: LinearPart
    guards: AffineGuards
    targets: Tuple[DriverMode, ...]


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


class MotorDriver(Effect):
    """
    The torque ``k_j j`` [N*m] of each wheel's motor, with j the current the driver applies.

    In each wheel's :class:`DriverMode`, ``j = u_p - s (K N / R) omega`` with the effective
    input ``u_p = (1 - s) u ± s V_s / R`` [A] (``s`` = 1 if saturated), so the torque is
    linear per mode. The effect owns the books ``electrical_energy`` (``Σ V_i j_i`` [W]) and
    ``copper_loss`` (``Σ R j_i²``). A wheel leaves its mode where ``|d| = V_s / (K N)``, with
    ``d = omega + (R / K N) u`` (``V = K N d``).

    Parameters
    ----------
    motor : MotorParams
        ``resistance`` R, ``torque_constant`` K, ``gear_ratio`` N, ``gear_efficiency``,
        ``supply_voltage`` V_s.
    current_gain : float
        ``k_j = N eta K`` [N*m/A] (eq. 20).
    count : int
        Number of wheels n.
    voltage_limited : bool
        The supply limit applies (``plant.driver: voltage_limited``); else ``ideal_current``.

    """

    name = 'motor driver'

    def __init__(self, motor, current_gain: float, count: int, voltage_limited: bool):
        """Derive the driver's constants from ``motor`` (see the class)."""
        super().__init__()
        self.count = count
        self.modal = voltage_limited
        self.gain = current_gain
        self.resistance = motor.resistance
        self.back_emf = motor.torque_constant * motor.gear_ratio        # K N [V*s/rad]
        self.emf_damping = back_emf_damping(motor)                      # N² eta K² / R
        self.supply = motor.supply_voltage
        self.half_band = motor.supply_voltage / self.back_emf          # V_s / (K N) [rad/s]
        self.mid_factor = -motor.resistance / self.back_emf
        self._patterns: Dict[Tuple[int, ...], _Pattern] = {}
        self._current_code = (DriverMode.CURRENT,) * count

    def state_blocks(self) -> Sequence[StateBlock]:
        """Return the books ``electrical_energy`` and ``copper_loss`` [J]."""
        return (StateBlock('electrical_energy', 1, StateKind.INTEGRAL, 'J'),
                StateBlock('copper_loss', 1, StateKind.INTEGRAL, 'J'))

    def bind(self, layout) -> None:
        """Keep the slices of the wheel speeds and the two books."""
        super().bind(layout)
        self._speeds = layout['wheel_speeds']
        self._rows = np.arange(self._speeds.start, self._speeds.stop)
        self._electrical = layout['electrical_energy'].start
        self._copper = layout['copper_loss'].start

    # -- the law in one mode ---------------------------------------------------------------

    def pattern(self, mode: Mode) -> _Pattern:
        """Return the constants of ``mode`` (a code per wheel; None: all current-driven)."""
        code = self._current_code if mode is None else mode
        pattern = self._patterns.get(code)
        if pattern is None:
            pattern = self._patterns[code] = self._build(code)
        return pattern

    def _build(self, code: Tuple[int, ...]) -> _Pattern:
        n = self.count
        signs = np.array(code, dtype=float)
        saturated = _read_only(signs != 0.0)
        keep = (~saturated).astype(float)
        offset = signs * self.supply / self.resistance
        emf_current = saturated * (self.back_emf / self.resistance)
        # Powers as zᵀ Q z, z = [omega; u_p]: j = u_p - S (K N / R) omega, V = R j + K N omega.
        current = np.hstack([-np.diag(emf_current), np.eye(n)])
        voltage = self.resistance * current + np.hstack([self.back_emf * np.eye(n),
                                                         np.zeros((n, n))])
        electrical = 0.5 * (voltage.T @ current + current.T @ voltage)
        copper = self.resistance * current.T @ current
        linear = LinearPart(damping=self.emf_damping * saturated, gain=self.gain, scale=keep,
                            offset=offset, powers=(('electrical_energy', electrical),
                                                   ('copper_loss', copper)))
        # Guard rows 0 and 1 of each wheel (g > 0 inside): current hw - d and hw + d; high
        # d - hw (twice); low -hw - d (twice).
        linear_term, absolute_term = -signs, keep
        slope = np.concatenate([-(linear_term + absolute_term), -(linear_term - absolute_term)])
        constant = np.tile(-np.where(saturated, 1.0, -1.0) * self.half_band, 2)
        guards = AffineGuards(slope=slope, wheel=np.tile(np.arange(n), 2), constant=constant,
                              input_factor=self.resistance / self.back_emf)
        targets = tuple(_TARGETS[DriverMode(state)][row] for row in (0, 1) for state in code)
        return _Pattern(saturated, keep, offset, emf_current, linear, guards, targets)

    def applied_current(self, speeds: np.ndarray, command: np.ndarray,
                        mode: Mode) -> np.ndarray:
        """Return j [A] in ``mode``, shape (n,) or (n, k) like ``speeds``."""
        pattern = self.pattern(mode)
        if speeds.ndim == 2:
            return ((pattern.keep * command + pattern.offset)[:, np.newaxis]
                    - pattern.emf_current[:, np.newaxis] * speeds)
        return pattern.keep * command + pattern.offset - pattern.emf_current * speeds

    def add_force(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                  out: np.ndarray) -> None:
        """Add ``k_j j`` [N*m] to the wheel speeds' rows."""
        out[self._speeds] += self.gain * self.applied_current(state[self._speeds], command,
                                                              mode)

    def add_jacobian(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                     out: np.ndarray) -> None:
        """Add ``-k_j K N / R`` [N*m*s/rad] on the diagonal of the saturated wheels."""
        rows = self._rows
        out[rows, rows] -= self.gain * self.pattern(mode).emf_current

    def add_integrands(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                       out: np.ndarray) -> None:
        """Add ``Σ V_i j_i`` and ``Σ R j_i²`` [W] to the two books."""
        speeds = state[self._speeds]
        current = self.applied_current(speeds, command, mode)
        voltage = self.resistance * current + self.back_emf * speeds
        out[self._electrical] += (voltage * current).sum(axis=0)
        out[self._copper] += self.resistance * (current * current).sum(axis=0)

    def linear_part(self, mode: Mode) -> LinearPart:
        """Return ``damping = s N² eta K² / R``, ``gain = k_j``, ``u_p``, the two powers."""
        return self.pattern(mode).linear

    def saturated(self, mode: Mode) -> np.ndarray:
        """Return which wheels are voltage-saturated in ``mode``, shape (n,), read-only."""
        return self.pattern(mode).saturated

    def law(self, speeds: np.ndarray,
            command: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (j [A], V [V], voltage-limited) that the driver applies at ``speeds``."""
        back_emf = self.back_emf * speeds
        request = self.resistance * command + back_emf
        if self.modal:
            voltages = np.clip(request, -self.supply, self.supply)
            limited = np.abs(request) > self.supply
        else:
            voltages, limited = request, np.zeros(self.count, dtype=bool)
        return (voltages - back_emf) / self.resistance, voltages, limited

    # -- modes -----------------------------------------------------------------------------

    def initial_mode(self) -> Mode:
        """Return all wheels current-driven (None for the ideal driver, which has one mode)."""
        return self._current_code if self.modal else None

    def classify(self, state: np.ndarray, command: np.ndarray) -> Mode:
        """Return each wheel's mode by the band ``|d| <= V_s / (K N)``."""
        if not self.modal:
            return None
        deviation = state[self._speeds] - command * self.mid_factor
        return tuple(((deviation > self.half_band).astype(int)
                      - (deviation < -self.half_band)).tolist())

    def guards(self, state: np.ndarray, command: np.ndarray, mode: Mode) -> np.ndarray:
        """
        Return the 2n guards [rad/s] of ``mode``: row 0 (wheels 1..n), then row 1.

        Row 0 is crossed by a rising d, row 1 by a falling d: current-driven ``V_s/(K N) - d``
        and ``V_s/(K N) + d``; saturated high ``d - V_s/(K N)`` twice; low ``-V_s/(K N) - d``
        twice.
        """
        guards = self.pattern(mode).guards
        deviation = state[self._speeds] - command * self.mid_factor
        return guards.slope * deviation[guards.wheel] + guards.constant

    def guard_rates(self, rate: np.ndarray, command: np.ndarray, mode: Mode) -> np.ndarray:
        """Return d/dt of the guards [rad/s²]: their slope times omega'."""
        guards = self.pattern(mode).guards
        return guards.slope * rate[self._speeds][guards.wheel]

    def guard_tolerance(self) -> float:
        """Return :data:`BOUNDARY_TOLERANCE` times ``V_s / (K N)`` [rad/s]."""
        return BOUNDARY_TOLERANCE * self.half_band

    def after_crossing(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                       guard: int) -> Mode:
        """Return the modes by the band at ``state``, with the crossing wheel's target."""
        code = list(self.classify(state, command))
        code[guard % self.count] = self.pattern(mode).targets[guard]
        return tuple(code)

    def affine_guards(self, mode: Mode) -> AffineGuards:
        """Return the guards as ``slope d_wheel + constant``, ``d = omega + (R / K N) u``."""
        return self.pattern(mode).guards
