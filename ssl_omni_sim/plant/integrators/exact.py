"""
The exact integrator: per-mode zero-order hold of a sum of effects linear in every mode.

Applies when every effect has a :class:`~ssl_omni_sim.plant.effects.base.LinearPart` in
every mode (the ``seed`` model). In a mode the step is the exact ZOH of ``[omega, theta]``
(Van Loan, cached per mode) and the energy books exact quadratic forms (Van Loan Gramians).

* Fast step: a rigorous bound, ``|omega(t) - omega(0)|∞ <= |omega'(0)|∞ h φ1(‖A‖∞ h)``,
  proves for almost every step that no wheel can change mode; the whole step is then one
  product of a precomputed readout matrix with ``z = [omega; theta; u; 1]``
  (:meth:`ExactIntegrator.fast_step`).
* Otherwise the step is split at the mode switches, located on the exact (modal) solution
  (:mod:`ssl_omni_sim.plant.events`), no cubic spanning more than 1 ms.

See ``docs/plant_numerics.md`` for the error analysis and the measured cost.
"""

import math
from typing import NamedTuple, Optional, Tuple

import numpy as np

from ssl_omni_sim.plant.events import CHECK_INTERVAL, first_crossing, TIME_TOLERANCE
from ssl_omni_sim.plant.integrators.common import MAX_SWITCHES_PER_STEP, Piece, StepResult
from ssl_omni_sim.plant.linear import gramians, LinearMode, phi_functions
from ssl_omni_sim.plant.system import BOOKS, EffectSum

_maximum = np.maximum.reduce


class ReadoutBlocks(NamedTuple):
    """
    Where the outputs of a fast step are in its buffer ``[pose; rows @ z]``.

    ``exported`` and ``scalars`` slice the buffer: a sample's arrays are views of one
    read-only copy of ``exported`` (the next nine fields slice that copy); ``scalars``
    (twist(h) to ``P omega(h)``) is read as floats, indexed by the last six fields.
    """

    exported: slice
    scalars: slice
    pose: slice
    speeds: slice
    angles: slice
    state: slice
    applied: slice
    voltages: slice
    commanded: slice
    twist: slice
    loads: slice
    twist_end: slice
    load_values: slice
    twist_integral: slice
    rates: slice
    violations: slice
    null: slice


def readout_blocks(n: int) -> ReadoutBlocks:
    """Return the blocks of the fast step of n wheels."""
    return ReadoutBlocks(
        exported=slice(0, 6 * n + 6), scalars=slice(5 * n + 3, 11 * n + 9), pose=slice(0, 3),
        speeds=slice(3, n + 3), angles=slice(n + 3, 2 * n + 3), state=slice(3, 2 * n + 3),
        applied=slice(2 * n + 3, 3 * n + 3), voltages=slice(3 * n + 3, 4 * n + 3),
        commanded=slice(4 * n + 3, 5 * n + 3), twist=slice(5 * n + 3, 5 * n + 6),
        loads=slice(5 * n + 6, 6 * n + 6), twist_end=slice(0, 3), load_values=slice(3, n + 3),
        twist_integral=slice(n + 3, n + 6), rates=slice(n + 6, 3 * n + 6),
        violations=slice(3 * n + 6, 5 * n + 6), null=slice(5 * n + 6, 6 * n + 6))


def exact_applies(system: EffectSum) -> Optional[str]:
    """Return why the exact integrator cannot integrate ``system``, or None if it can."""
    if not system.linear:
        names = ', '.join(effect.name for effect in system.nonlinear_effects)
        return f'these effects are not linear in every mode: {names}'
    layout = system.layout
    n = system.count
    if layout.dynamic.stop != 2 * n:
        return 'it integrates omega_w and theta only, and the effects add dynamic states'
    if system.integral_names != BOOKS:
        return (f'it integrates the energy books {", ".join(BOOKS)} only, and the effects '
                f'add {", ".join(system.integral_names[len(BOOKS):])}')
    return None


class ExactIntegrator:
    """
    Integrate a sum of effects linear in every mode exactly (see the module).

    Parameters
    ----------
    system : EffectSum
        The effects; :func:`exact_applies` must return None for it.
    period : float
        The plant's step h [s].
    twist_map : ndarray, shape (3, n)
        ``r M⁺`` (eq. 7): the body twist of the wheel speeds.
    projector : ndarray, shape (n, n)
        ``P`` onto null(Mᵀ) (MODEL_NOTES P2).
    load_map : tuple of ndarray, optional
        ``(N_0 (n,), dN/d omega_w' (n, n))``: the normal loads of the wheel accelerations at
        the end of the step (:class:`~ssl_omni_sim.plant.loads.RigidBodyLoads`); zero if
        None.

    Raises
    ------
    ValueError
        If the exact integrator does not apply to ``system``.

    """

    name = 'exact'

    def __init__(self, system: EffectSum, period: float, twist_map: np.ndarray,
                 projector: np.ndarray,
                 load_map: Optional[Tuple[np.ndarray, np.ndarray]] = None):
        """Prepare the readout of the usual mode and the fast step's buffers."""
        reason = exact_applies(system)
        if reason is not None:
            raise ValueError(f"integrator 'exact' does not apply: {reason}; use 'general' or "
                             "'auto'")
        self.system = system
        driver = system.driver
        self._count = n = system.count
        self._period = period
        self._ideal = not driver.modal
        self._resistance = driver.resistance
        self._emf = driver.back_emf
        self._mid_factor = driver.mid_factor
        self._inertia = system.base.inertia
        self._twist_map = twist_map
        self._projector = projector
        self._load_map = load_map if load_map is not None else (np.zeros(n), np.zeros((n, n)))
        self.all_current = system.linear_mode(system.initial_mode())
        # z = [omega; theta; u; 1] of the fast step (the 1 carries the ±V_s / R of
        # saturated wheels), loaded through two views.
        self.z = np.zeros(3 * n + 1)
        self.z[3 * n] = 1.0
        self.z_state, self.z_input = self.z[:2 * n], self.z[2 * n:3 * n]
        # The buffer of the fast step: [pose; rows @ z] (see ReadoutBlocks), and its views.
        self.blocks = blocks = readout_blocks(n)
        buffer = np.empty(3 + 11 * n + 6 + 4 * (3 * n + 1))
        self.buffer_pose, self._buffer_rows = buffer[:3], buffer[3:]
        self.buffer_exported = buffer[blocks.exported]
        self._buffer_scalars = buffer[blocks.scalars]
        self.buffer_quadratic = buffer[blocks.scalars.stop:].reshape(4, 3 * n + 1)
        self._rates, self._violations = blocks.rates, blocks.violations
        self.readout(self.all_current)        # the usual mode, ready for the first step

    # -- the fast step ---------------------------------------------------------------------

    def readout(self, mode: LinearMode) -> Tuple[np.ndarray, float]:
        """
        Return (rows, reach) of one full step in ``mode``: every output as rows @ z.

        ``z = [omega; theta; u; 1]``, shape (m,), m = 3n + 1, with u the command; the mode's
        effective input is ``u_p = keep u + offset``. Rows (exact), shape (11n + 6 + 4m, m),
        in the order of :class:`ReadoutBlocks`: omega(h), theta(h) = theta + Δtheta, mean
        current, mean voltage, u itself (the commanded currents the sample reports),
        twist(h), the normal loads of omega'(h) (``N_0 + dN/domega' omega'(h)``, before any
        clamping), ∫twist, ±omega'(0) (their max is ``|omega'(0)|∞``), each wheel's two
        guard violations (``-g``), ``P omega(h)``; then the quadratic forms Q_k of the
        electrical, copper and friction energy and the kinetic energy at h, m rows each
        (the energy is ``zᵀ Q_k z``). ``reach`` is :meth:`LinearMode.reach` of the step.
        """
        if mode.readout is not None:
            return mode.readout
        n, period = self._count, self._period
        size = 3 * n + 1
        identity = np.eye(n)
        # [omega; u_p] = effective @ z: entries 0 and 1 (and the offsets), so the rows of a
        # current-driven mode are those of the zoh exactly.
        effective = np.zeros((2 * n, size))
        effective[:n, :n] = identity
        effective[n:, 2 * n:3 * n] = np.diag(mode.keep)
        effective[n:, 3 * n] = mode.offset
        zoh = mode.zoh(period) @ effective
        speed, angle = zoh[:n], zoh[n:]
        current = -(mode.emf_current[:, np.newaxis] / period) * angle + effective[n:]
        voltage = self._resistance * current + (self._emf / period) * angle
        theta = angle.copy()
        theta[:, n:2 * n] += identity
        rate = mode.system[:n] @ effective
        violation = []
        if mode.guards is not None:
            deviation = np.zeros((n, size))
            deviation[:, :n] = identity
            deviation[:, 2 * n:3 * n] = mode.guards.input_factor * identity
            for row in (0, 1):
                rows = slice(row * n, (row + 1) * n)
                constant = np.zeros((n, size))
                constant[:, 3 * n] = -mode.guards.constant[rows]
                violation.append((-mode.guards.slope[rows])[:, np.newaxis] * deviation
                                 + constant)
        else:
            violation = [np.zeros((n, size)), np.zeros((n, size))]
        kinetic = 0.5 * speed.T @ self._inertia @ speed
        quadratic = [effective.T @ gramian @ effective for gramian in mode.gramians(period)]
        command = np.zeros((n, size))
        command[:, 2 * n:3 * n] = identity
        static_loads, load_rate = self._load_map
        loads = load_rate @ (mode.state @ speed + mode.input @ effective[n:])
        loads[:, 3 * n] += static_loads
        rows = np.vstack([speed, theta, current, voltage, command, self._twist_map @ speed,
                          loads, self._twist_map @ angle, rate, -rate] + violation
                         + [self._projector @ speed] + quadratic + [kinetic])
        rows.setflags(write=False)
        mode.readout = (rows, mode.reach(period))
        return mode.readout

    def _fast(self, mode: LinearMode) -> Optional[list]:
        """
        Return the scalars of a step in ``mode`` from the loaded z if no wheel can leave it.

        The step is exact when each wheel's distance to its mode boundary exceeds
        ``|omega'(0)|∞ h φ1(‖A‖∞ h)``, a bound on ``|omega(t) - omega(0)|∞`` over the step
        because ``omega'(t) = e^{A t} omega'(0)``. The ideal driver has one mode.
        """
        rows, reach = mode.readout if mode.readout is not None else self.readout(mode)
        # Every linear output of the step and the Q_k z at once (the ndarray method: no
        # __array_function__ dispatch), then the no-switch bound on the floats.
        rows.dot(self.z, out=self._buffer_rows)
        scalars = self._buffer_scalars.tolist()
        # -max(violations): the least distance of a wheel to its mode boundary [rad/s];
        # max(rates) = |omega'(0)|∞.
        if not self._ideal and not -max(scalars[self._violations]) > max(
                scalars[self._rates]) * reach:
            return None
        return scalars

    def fast_step(self, last: LinearMode, speeds: np.ndarray,
                  command: list) -> Optional[Tuple[LinearMode, list]]:
        """
        Try a fast step from the loaded ``z`` (:attr:`z_state`, :attr:`z_input`).

        Tries the mode of the last step, then all current-driven, then the mode the wheels
        are in now (modes are disjoint, so the order changes no result). Returns the mode
        and the readout's scalars (the buffer holds the rest), or None.
        """
        # The first try inline (:meth:`_fast`): it is the hot path.
        rows, reach = last.readout if last.readout is not None else self.readout(last)
        rows.dot(self.z, out=self._buffer_rows)
        scalars = self._buffer_scalars.tolist()
        if self._ideal or -max(scalars[self._violations]) > max(scalars[self._rates]) * reach:
            return last, scalars
        all_current = self.all_current
        if last is not all_current:
            scalars = self._fast(all_current)
            if scalars is not None:
                return all_current, scalars
        system = self.system
        mode = system.linear_mode(system.classify(speeds, np.array(command)))
        if mode is not all_current and mode is not last:
            scalars = self._fast(mode)
            if scalars is not None:
                return mode, scalars
        return None

    # -- a step with mode switches ---------------------------------------------------------

    def step(self, speeds: np.ndarray, command: np.ndarray) -> StepResult:
        """Integrate a step from omega_w ``speeds`` [rad/s], split at the mode switches."""
        system = self.system
        n = self._count
        key = system.classify(speeds, command)
        totals_angle, totals_current = np.zeros(n), np.zeros(n)
        limited = np.zeros(n, bool)
        pieces = []
        elapsed = 0.0
        switches = 0
        while True:
            mode = system.linear_mode(key)
            remaining = self._period - elapsed
            inputs = mode.effective_input(command)
            piece = self._propagate(mode, speeds, inputs, remaining, elapsed == 0.0)
            switch = None
            if not self._ideal and switches < MAX_SWITCHES_PER_STEP:
                switch = self._first_switch(mode, speeds, command, inputs, remaining, piece)
            if switch is not None:
                duration, guard = switch
                piece = self._propagate(mode, speeds, inputs, duration, False)
            else:
                duration = remaining
            end, angle = piece[0], piece[1]
            totals_angle += angle
            totals_current += inputs * duration - mode.emf_current * angle
            limited |= mode.saturated
            pieces.append(Piece(duration, angle, end, piece[4]))
            speeds = end
            if switch is None:
                return StepResult(speeds, totals_angle, totals_current, limited, switches,
                                  mode, pieces, np.zeros(0), piece[3])
            elapsed += duration
            switches += 1
            key = system.after_crossing(speeds, command, key, guard)

    def _propagate(self, mode: LinearMode, speeds: np.ndarray, inputs: np.ndarray,
                   period: float, cached: bool) -> tuple:
        """
        Integrate one mode over ``period`` [s] from ``speeds``; ``cached``: the full step.

        Returns (omega(h), Δtheta, omega'(0), omega'(h), energy increments).
        """
        stimulus = np.concatenate([speeds, inputs])
        if cached:
            zoh, weights = mode.zoh(period), mode.gramians(period)
        else:
            zoh = mode.flow(period)
            weights = gramians(mode.system, mode.power_weights, period)
        result = zoh @ stimulus
        n = self._count
        end = result[:n]
        forcing = mode.input @ inputs
        return (end, result[n:], mode.state @ speeds + forcing, mode.state @ end + forcing,
                (weights @ stimulus) @ stimulus)

    def _guard_values(self, mode: LinearMode, speeds: np.ndarray,
                      mids: np.ndarray) -> np.ndarray:
        """Return the guards, shape (2n, k), of speeds (n, k) with ``d = omega - mid``."""
        guards = mode.guards
        deviation = speeds - mids[:, np.newaxis]
        return (guards.slope[:, np.newaxis] * deviation[guards.wheel]
                + guards.constant[:, np.newaxis])

    def _first_switch(self, mode: LinearMode, speeds: np.ndarray, command: np.ndarray,
                      inputs: np.ndarray, period: float,
                      piece: tuple) -> Optional[Tuple[float, int]]:
        """
        Return (time, guard) of the first mode switch in the piece, or None.

        First the proven bound; then the exact solution on a grid of at most 1 ms
        intervals, screened and located by :func:`~ssl_omni_sim.plant.events.first_crossing`
        on the modal closed form.
        """
        mids = command * self._mid_factor
        start_rate = piece[2]
        guards = self._guard_values(mode, speeds[:, np.newaxis], mids)[:, 0]
        if guards.min() > _maximum(np.abs(start_rate)) * mode.reach(period):
            return None
        count = math.ceil(period / CHECK_INTERVAL - 1e-9)
        if count <= 1:
            times = np.array([0.0, period])
            values = np.column_stack([speeds, piece[0]])
            rates = np.column_stack([start_rate, piece[3]])
        else:
            times = np.linspace(0.0, period, count + 1)
            values, rates = mode.speeds(speeds, inputs, times)
            values[:, -1] = piece[0]
        guard_values = self._guard_values(mode, values, mids)
        guard_rates = mode.guards.slope[:, np.newaxis] * rates[mode.guards.wheel]
        right, left, decay, left_input = mode.modal()
        initial = left @ speeds
        forcing = left_input @ inputs
        guard_form = mode.guards

        def guard_at(time: float, guard: int) -> float:
            wheel = guard_form.wheel[guard]
            phi1, _ = phi_functions(decay * time)
            speed = float(right[wheel] @ (np.exp(decay * time) * initial
                                          + time * phi1 * forcing))
            return float(guard_form.slope[guard] * (speed - mids[wheel])
                         + guard_form.constant[guard])

        found = first_crossing(times, guard_values.T, guard_rates.T,
                               self.system.guard_tolerance, guard_at)
        if found is None or found[0] >= period * (1.0 - TIME_TOLERANCE):
            return None
        return found
