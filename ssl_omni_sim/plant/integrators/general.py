"""
The general integrator: any sum of effects, integrating-factor RK4 on fixed sub-steps.

Within a sub-step of at most ``max_substep`` and in one mode, ``y' = A_p y + B u_p + N(y)``
with ``A_p y + B u_p`` the linear effects' part (exact flow of :class:`LinearMode`) and N
the other effects' sum; RK4 is applied to ``w = Φ_{-t}(y)`` (Lawson), so only N is
approximated, O(h⁵) locally. The integral states (the energy books): the linear effects'
powers exactly on the free response (Van Loan Gramians) plus the RK4 quadrature of their
change by N; the other effects' powers by RK4 quadrature on the stages. Mode switches are
located on the scheme's own solution (:mod:`ssl_omni_sim.plant.events`). See
``docs/plant_numerics.md``.

The wheel angles are integrated as increments from zero over each piece: no effect may
depend on them.
"""

import math
from typing import Dict, Hashable, List, Optional, Tuple

import numpy as np

from ssl_omni_sim.plant.effects.base import Effect
from ssl_omni_sim.plant.events import first_crossing, TIME_TOLERANCE
from ssl_omni_sim.plant.integrators.common import MAX_SWITCHES_PER_STEP, Piece, StepResult
from ssl_omni_sim.plant.linear import gramians, LinearMode
from ssl_omni_sim.plant.system import EffectSum

#: Largest product of the nonlinear effects' stiffness rate [1/s] and the sub-step [s]: RK4
#: is stable to 2.78 on the negative real axis; 0.5 keeps its local error below ~3e-4 of a
#: stiff transient (docs/plant_numerics.md).
STIFF_STEP_LIMIT = 0.5
#: The RK4 weights of the four stages (times h/6), and of stages 2 to 4.
_WEIGHTS = np.array([1.0, 2.0, 2.0, 1.0])
_LATER_WEIGHTS = _WEIGHTS[1:].copy()
_HERMITE_BOUND = 4.0 / 27.0

#: (free response of [omega; u_p; extra] at h, at h/2; transport of a rate at h, at h/2).
_Matrices = Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _adds_integrands(effect: Effect) -> bool:
    return type(effect).add_integrands is not Effect.add_integrands


class GeneralIntegrator:
    """
    Integrate a sum of effects over fixed sub-steps (see the module).

    Parameters
    ----------
    system : EffectSum
        The effects, their layout and modes.
    period : float
        The plant's step [s].
    max_substep : float
        Longest sub-step [s]; shortened further so that ``stiffness rate * sub-step <=``
        :data:`STIFF_STEP_LIMIT`, the stiffness rate being the nonlinear effects'
        :attr:`~ssl_omni_sim.plant.effects.base.Effect.stiffness` times the largest
        eigenvalue of ``H⁻¹`` [1/s].

    Raises
    ------
    ValueError
        If the layout does not start with ``wheel_speeds`` and ``wheel_angles``.

    """

    name = 'general'

    def __init__(self, system: EffectSum, period: float, max_substep: float):
        """Choose the sub-step and prepare the nonlinear remainder (see the class)."""
        self.system = system
        layout = system.layout
        n = self._count = system.count
        self._size = size = layout.dynamic.stop
        if (layout['wheel_speeds'], layout['wheel_angles']) != (slice(0, n), slice(n, 2 * n)):
            raise ValueError('the general integrator needs wheel_speeds and wheel_angles as '
                             f'the first dynamic states, got {layout!r}')
        self._extra = size - 2 * n
        #: ``stiffness * λ_max(H⁻¹)`` [1/s] of the nonlinear effects.
        self.stiffness_rate = system.stiffness * float(
            np.linalg.eigvalsh(system.base.inverse_inertia).max())
        longest = max_substep
        if self.stiffness_rate > 0.0:
            longest = min(longest, STIFF_STEP_LIMIT / self.stiffness_rate)
        self.substeps = max(1, math.ceil(period / longest - 1e-9))
        self.substep = period / self.substeps
        # M⁻¹ on the dynamic rows: H⁻¹ on the velocity block, identity on the others.
        self._inverse_mass = np.eye(size)
        velocity = layout.velocity
        self._inverse_mass[velocity, velocity] = system.base.inverse_inertia
        self._modal = bool(system.modal_effects)
        self._nonlinear = system.nonlinear_effects
        self._integrand_effects = tuple(effect for effect in system.nonlinear_effects
                                        if _adds_integrands(effect))
        self._integral = layout.integral
        self._layout_size = layout.size
        self._tolerance = system.guard_tolerance
        self._cache: Dict[Hashable, _Matrices] = {}
        self._terms: Dict[Hashable, List] = {}
        self._rates: Dict[Hashable, np.ndarray] = {}
        # The end of the last step (speeds, extra, command, mode, carry), so that a step
        # from that state under the same command starts from its rates (first same as last).
        self._last: Optional[tuple] = None

    def step(self, speeds: np.ndarray, extra: np.ndarray, command: np.ndarray) -> StepResult:
        """
        Integrate one plant step from omega_w ``speeds`` [rad/s] under ``command`` [A].

        ``extra`` holds the dynamic states beyond omega_w and theta, shape (e,).
        """
        n = self._count
        state = np.concatenate([speeds, np.zeros(n), extra])
        totals = [np.zeros(n), np.zeros(n), np.zeros(n, bool), 0, []]
        commanded = command.tolist()
        last = self._last
        if (last is not None and last[2] == commanded and last[0] == state[:n].tolist()
                and last[1] == state[2 * n:].tolist()):
            key, carried = last[3], last[4]
        else:
            key, carried = self.system.classify(state, command), None
        for _ in range(self.substeps):
            state, key, carried = self._advance(state, key, command, self.substep, totals,
                                                carried)
        self._last = (state[:n].tolist(), state[2 * n:].tolist(), commanded, key, carried)
        angle, current, limited, switches, pieces = totals
        mode = self.system.linear_mode(key)
        rate = self._linear_rate(mode).dot(self._stimulus(state, mode.effective_input(command)))
        if carried[0] is not None:
            rate += carried[0]
        return StepResult(state[:n], angle, current, limited, switches, mode, pieces,
                          state[2 * n:], rate[:n])

    # -- one sub-step, split at mode switches ----------------------------------------------

    def _advance(self, state: np.ndarray, key: Tuple, command: np.ndarray, span: float,
                 totals: list, carried: Optional[tuple]) -> Tuple[np.ndarray, Tuple, tuple]:
        """
        Integrate ``span`` [s] from ``state`` in mode ``key``, split at its switches.

        ``carried``: (k, rate, guards, guard rates) at ``state`` from the piece before in the
        same mode, or None. Returns the end state (theta rows zero), its mode and carry.
        """
        system = self.system
        n = self._count
        elapsed = 0.0
        switches = 0
        while True:
            mode = system.linear_mode(key)
            forces = self._remainder_terms(key)
            remaining = span - elapsed
            cached = elapsed == 0.0
            inputs = mode.effective_input(command)
            stimulus = self._stimulus(state, inputs)
            matrices = self._matrices(mode, remaining, cached)
            start_k = carried[0] if carried is not None else None
            end, stages, start_k = self._lawson(matrices, forces, state, stimulus, command,
                                                remaining, start_k)
            duration_cached = cached
            end_k = self._remainder(forces, end, command) if self._nonlinear else None
            switch = None
            if self._modal:
                start = carried[1:] if carried is not None else self._guarded(
                    key, mode, state, stimulus, start_k, command)
                finish = self._guarded(key, mode, end, self._stimulus(end, inputs), end_k,
                                       command)
                if switches < MAX_SWITCHES_PER_STEP:
                    switch = self._first_switch(key, mode, forces, state, stimulus, command,
                                                remaining, start, finish)
            if switch is not None:
                duration, guard = switch
                end, stages, _ = self._lawson(self._matrices(mode, duration, False), forces,
                                              state, stimulus, command, duration, start_k)
                duration_cached = False
            else:
                duration = remaining
            self._book(totals, mode, inputs, duration, end, stages, stimulus, duration_cached,
                       command, key)
            state = end.copy()
            state[n:2 * n] = 0.0
            if switch is None:
                carried = (end_k,) + finish if self._modal else (end_k,)
                return state, key, carried
            elapsed += duration
            switches += 1
            totals[3] += 1
            key = system.after_crossing(end, command, key, guard)
            carried = None

    def _book(self, totals: list, mode: LinearMode, inputs: np.ndarray, duration: float,
              end: np.ndarray, stages: Optional[np.ndarray], stimulus: np.ndarray,
              cached: bool, command: np.ndarray, key: Tuple) -> None:
        """
        Add a piece to the step's totals: angle, current, saturation and its integrals.

        The linear effects' integrands are quadratic forms of ``z = [omega; u_p]``: exact on
        the free response (Van Loan Gramians, :meth:`LinearMode.gramians`), plus the RK4
        quadrature of their change by the nonlinear remainder; the nonlinear effects'
        integrands by RK4 quadrature on the stages.
        """
        n = self._count
        angle = end[n:2 * n]
        totals[0] += angle
        totals[1] += inputs * duration - mode.emf_current * angle
        totals[2] |= mode.saturated
        weights = (mode.gramians(duration) if cached
                   else gramians(mode.system, mode.power_weights, duration))
        start = stimulus[:2 * n]
        integrals = (weights @ start) @ start
        if stages is not None:
            # zᵀ Q z at stages 2-4 and at the free response there (rows 4-6 of stages).
            z = np.empty((2 * n, 6))
            z[:n] = stages[1:, :n].T
            z[n:] = inputs[:, np.newaxis]
            powers = np.einsum('kij,is,js->ks', mode.power_weights, z, z)
            quadrature = (powers[:, :3] - powers[:, 3:]).dot(_LATER_WEIGHTS)
            if self._integrand_effects:
                out = np.zeros((self._layout_size, 4))
                columns = stages[:4].T
                for effect in self._integrand_effects:
                    effect.add_integrands(columns, command,
                                          self.system.effect_mode(effect, key), out)
                quadrature += out[self._integral].dot(_WEIGHTS)
            integrals += quadrature * (duration / 6.0)
        totals[4].append(Piece(duration, angle, end[:n], integrals))

    # -- the integrating-factor RK4 step ---------------------------------------------------

    def _stimulus(self, state: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """Return ``[omega; u_p; extra]``, what the free response of the linear part maps."""
        n = self._count
        if self._extra:
            return np.concatenate([state[:n], inputs, state[2 * n:]])
        return np.concatenate([state[:n], inputs])

    def _matrices(self, mode: LinearMode, period: float, cached: bool) -> _Matrices:
        """Return the free-response and transport matrices of ``mode`` over ``period``."""
        if cached:
            matrices = self._cache.get(mode.code)
            if matrices is not None:
                return matrices
            full, half = mode.zoh(period), mode.zoh(0.5 * period)
        else:
            full, half = mode.flow(period), mode.flow(0.5 * period)
        matrices = (self._free(full), self._free(half), self._transport(full),
                    self._transport(half))
        if cached:
            self._cache[mode.code] = matrices
        return matrices

    def _free(self, zoh: np.ndarray) -> np.ndarray:
        """Return F, shape (m, 2n + e): ``y(t)`` = F ``[omega; u_p; extra]`` (theta from 0)."""
        if not self._extra:
            return zoh
        free = np.zeros((self._size, 2 * self._count + self._extra))
        free[:2 * self._count, :2 * self._count] = zoh
        free[2 * self._count:, 2 * self._count:] = np.eye(self._extra)
        return free

    def _linear_rate(self, mode: LinearMode) -> np.ndarray:
        """Return L, shape (m, 2n + e): the linear part's rate is L ``[omega; u_p; extra]``."""
        rate = self._rates.get(mode.code)
        if rate is None:
            n = self._count
            rate = self._rates[mode.code] = np.zeros((self._size, 2 * n + self._extra))
            rate[:n, :2 * n] = mode.system[:n]
            rate[n:2 * n, :n] = np.eye(n)
        return rate

    def _transport(self, zoh: np.ndarray) -> np.ndarray:
        """Return T, shape (m, m): a rate perturbation ``[k_omega; k_theta; k_e]`` after t."""
        n = self._count
        transport = np.eye(self._size)
        transport[:2 * n, :n] = zoh[:, :n]
        return transport

    def _remainder_terms(self, key: Tuple) -> List:
        """Return (add_force, mode) of each nonlinear effect in the sum's mode ``key``."""
        terms = self._terms.get(key)
        if terms is None:
            system = self.system
            terms = self._terms[key] = [(effect.add_force, system.effect_mode(effect, key))
                                        for effect in self._nonlinear]
        return terms

    def _remainder(self, forces: List, state: np.ndarray, command: np.ndarray) -> np.ndarray:
        """Return N(y): the nonlinear effects' rates on the dynamic rows, shape (m,)."""
        out = np.zeros(self._size)
        for add_force, mode in forces:
            add_force(state, command, mode, out)
        return self._inverse_mass.dot(out)

    def _lawson(self, matrices: _Matrices, forces: List, state: np.ndarray,
                stimulus: np.ndarray, command: np.ndarray, period: float,
                start_k: Optional[np.ndarray]) -> Tuple[np.ndarray, np.ndarray,
                                                        Optional[np.ndarray]]:
        """
        One integrating-factor RK4 step of length ``period`` [s] from ``state`` (theta 0).

        Returns the end state; the four stage states and, after them, the free response of
        stages 2 to 4 as rows (7, m) (None without a nonlinear effect: the stages are the
        free response); and N at the start.
        """
        free_full, free_half, carry_full, carry_half = matrices
        full = free_full.dot(stimulus)
        half = free_half.dot(stimulus)
        if not self._nonlinear:
            return full, None, None
        k1 = self._remainder(forces, state, command) if start_k is None else start_k
        stage2 = half + (0.5 * period) * carry_half.dot(k1)
        k2 = self._remainder(forces, stage2, command)
        stage3 = half + (0.5 * period) * k2
        k3 = self._remainder(forces, stage3, command)
        stage4 = full + period * carry_half.dot(k3)
        k4 = self._remainder(forces, stage4, command)
        end = full + (period / 6.0) * (carry_full.dot(k1) + carry_half.dot(2.0 * (k2 + k3)) + k4)
        return end, np.array([state, stage2, stage3, stage4, half, half, full]), k1

    # -- mode switches ---------------------------------------------------------------------

    def _guarded(self, key: Tuple, mode: LinearMode, state: np.ndarray, stimulus: np.ndarray,
                 k: Optional[np.ndarray], command: np.ndarray) -> tuple:
        """Return (guards, guard rates) at ``state``, its rate being linear part plus k."""
        rate = self._linear_rate(mode).dot(stimulus)
        if k is not None:
            rate += k
        system = self.system
        return system.guards(state, command, key), system.guard_rates(rate, command, key)

    def _first_switch(self, key: Tuple, mode: LinearMode, forces: List, state: np.ndarray,
                      stimulus: np.ndarray, command: np.ndarray, period: float,
                      start: tuple, finish: tuple) -> Optional[Tuple[float, int]]:
        """Return (time, guard) of the first mode switch in the piece, or None."""
        (start_guards, start_rates), (end_guards, end_rates) = start, finish
        bound = np.maximum(-start_guards, -end_guards) + (_HERMITE_BOUND * period) * (
            np.abs(start_rates) + np.abs(end_rates))
        if not (bound > self._tolerance).any():
            return None
        system = self.system

        def guard_at(time: float, guard: int) -> float:
            if time <= 0.0:
                return float(start_guards[guard])
            end, _, _ = self._lawson(self._matrices(mode, time, False), forces, state,
                                     stimulus, command, time, None)
            return float(system.guards(end, command, key)[guard])

        found = first_crossing(np.array([0.0, period]), np.vstack([start_guards, end_guards]),
                               np.vstack([start_rates, end_rates]), self._tolerance,
                               guard_at)
        if found is None or found[0] >= period * (1.0 - TIME_TOLERANCE):
            return None
        return found
