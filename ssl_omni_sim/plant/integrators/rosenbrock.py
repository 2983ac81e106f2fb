"""
The Rosenbrock integrator: any sum of effects, stiff ones included (the floor contact).

ROS2 (Verwer, Spee, Blom and Hundsdorfer 1999, SIAM J. Sci. Comput. 20(4)), a two-stage
linearly implicit Rosenbrock-W method, L-stable with ``gamma = 1 + 1/sqrt(2)``, on the
VELOCITY states z::

    W = I - gamma h J,   W k1 = f(z),   W k2 = f(z + h k1) - 2 k1,
    z(t + h) = z + h (3/2 k1 + 1/2 k2).

Second order for any matrix J (a W-method: an effect without a Jacobian costs stability, not
order); with the exact Jacobian, stiff components (a contact time constant far below the
step) are damped as the exact solution damps them (``R(-inf) = 0``). The embedded first-order
solution ``z + h k1`` gives the local error estimate ``h (k1 + k2) / 2``, filtered by ``W⁻¹``
(so that a stiff component the method damps correctly does not shorten the step; Hairer and
Wanner, *Solving ODEs II*, IV.8), measured in the RMS norm against an absolute tolerance per
velocity state (the plant derives them from ``floor.slip_velocity``). The sub-steps adapt
(``h <- h min(4, max(0.2, 0.9 err^(-1/2)))``) and end on each plant step.

The driver mode is classified at every evaluation, so the right-hand side is the true
piecewise law (it is continuous: no switch needs locating; a kink inside a sub-step raises the
error estimate, which shortens it). The travel ``∫ z dt`` (the wheel angles' increments, and
the body's ``∫ v_r dt`` for its pose) is the trapezoidal rule on the sub-steps. Integral
states (the energy books) and the mean applied current are quadratures on the two stages,
``h (g(z) + g(z + h k1)) / 2`` (the method's own weights with a zero Jacobian row: second
order).

The right-hand side comes from an evaluator: :class:`EffectRates` sums the effects of any
:class:`~ssl_omni_sim.plant.system.EffectSum`. The traction model's sum does not come here:
:class:`~ssl_omni_sim.plant.integrators.traction_kernel.TractionKernel` runs this method on
its fused law, compiled (tests prove the two equal). See ``docs/plant_numerics.md`` for the
accuracy measured against stiff ODE solvers.
"""

import math
from typing import List, NamedTuple, Optional, Tuple

import numpy as np
from scipy.linalg import lapack

from ssl_omni_sim.plant.effects.base import Effect
from ssl_omni_sim.plant.system import EffectSum

#: ROS2's gamma: L-stable.
GAMMA = 1.0 + 1.0 / math.sqrt(2.0)
#: Step-size controller: safety factor, and the bounds of the change per step.
SAFETY, GROWTH_LIMIT, SHRINK_LIMIT = 0.9, 4.0, 0.2
#: At most this many sub-steps per plant step: the shortest sub-step is the step over it.
MAX_SUBSTEPS = 4096


class Evaluation(NamedTuple):
    """The right-hand side at one state (what an evaluator returns)."""

    #: z' of the VELOCITY states, shape (v,).
    rate: np.ndarray
    #: What the step integrates by quadrature, i + n floats: the rates of the integral
    #: blocks (the books' powers [W]), then the current the driver applies [A].
    quadrature: List[float]
    #: Wheels voltage-saturated, shape (n,), bool.
    saturated: np.ndarray
    #: The sum's mode (one entry per modal effect).
    mode: tuple
    #: dz'/dz, shape (v, v), when asked for.
    jacobian: Optional[np.ndarray]


class EffectRates:
    """
    The right-hand side of any :class:`EffectSum` on its velocity states, effect by effect.

    Parameters
    ----------
    system : EffectSum
        Its effects give their forces, Jacobians (:meth:`Effect.add_force_and_jacobian`) and
        integrands on 1-D layout vectors.

    """

    def __init__(self, system: EffectSum):
        """Prepare the inverse mass and the effects' calls."""
        self.system = system
        layout = system.layout
        self._size = layout.dynamic.stop
        self._layout_size = layout.size
        self._velocity = velocity = layout.velocity
        self._inverse = system.base.inverse_inertia
        self._integral = layout.integral
        self._speeds = layout['wheel_speeds']
        self._state = layout.zeros()
        self._effects = tuple(system.effects)
        self._integrand_effects = tuple(
            effect for effect in system.effects
            if type(effect).add_integrands is not Effect.add_integrands)
        self._command = None
        #: The number of velocity states.
        self.size = velocity.stop - velocity.start

    def set_command(self, command: np.ndarray) -> None:
        """Take the command [A] of the next evaluations (one plant step)."""
        self._command = command

    def mark_stale(self) -> None:
        """Do nothing: every evaluation that asks for a Jacobian computes it anew."""

    def evaluate(self, velocity: np.ndarray, jacobian: bool = False) -> Evaluation:
        """Return the :class:`Evaluation` at the velocity states ``velocity``, shape (v,)."""
        system, command = self.system, self._command
        state = self._state
        state[self._velocity] = velocity
        mode = system.classify(state, command)
        forces = np.zeros(self._size)
        rows = self._velocity
        if jacobian:
            matrix = np.zeros((self._size, self._size))
            for effect in self._effects:
                effect.add_force_and_jacobian(state, command, system.effect_mode(effect, mode),
                                              forces, matrix)
            matrix = self._inverse.dot(matrix[rows, rows])
        else:
            matrix = None
            for effect in self._effects:
                effect.add_force(state, command, system.effect_mode(effect, mode), forces)
        integrands = np.zeros(self._layout_size)
        for effect in self._integrand_effects:
            effect.add_integrands(state, command, system.effect_mode(effect, mode), integrands)
        driver = system.driver
        driver_mode = system.effect_mode(driver, mode)
        current = driver.applied_current(velocity[self._speeds], command, driver_mode)
        return Evaluation(self._inverse.dot(forces[rows]),
                          integrands[self._integral].tolist() + current.tolist(),
                          driver.saturated(driver_mode), mode, matrix)


class RosenbrockStep(NamedTuple):
    """
    One plant step of the Rosenbrock integrator.

    Attributes
    ----------
    velocity : ndarray, shape (v,)
        The VELOCITY states at the end.
    travel : ndarray, shape (v,)
        ``∫ z dt`` over the step (trapezoidal rule on the sub-steps): the wheel angles'
        increments on the wheel speeds' rows.
    integrals : list of float, length i
        Increments of the integral blocks over the step.
    current_integral : list of float, length n
        ``∫ j dt`` of the applied currents [A*s].
    limited : ndarray of bool, shape (n,)
        Wheels voltage-saturated at any evaluation of the step.
    switches : int
        Driver mode changes between sub-steps.
    pieces : list of (float, ndarray)
        ``(duration [s], velocity states at its end)`` of every sub-step, in order.
    rejected : int
        Sub-steps rejected by the error test in this step.
    forced : int
        Sub-steps accepted at the shortest length although the error test failed.

    """

    velocity: np.ndarray
    travel: np.ndarray
    integrals: List[float]
    current_integral: List[float]
    limited: np.ndarray
    switches: int
    pieces: List[Tuple[float, np.ndarray]]
    rejected: int
    forced: int


class RosenbrockIntegrator:
    """
    Integrate a sum of effects with adaptive ROS2 sub-steps (see the module).

    Parameters
    ----------
    rates : EffectRates
        The right-hand side of the ``size`` velocity states.
    period : float
        The plant's step [s]; every step ends on it.
    max_substep : float
        Longest sub-step [s].
    tolerance : ndarray, shape (v,)
        Error allowed per sub-step on each VELOCITY state (its unit): the RMS of the scaled
        estimates must not exceed 1.

    Raises
    ------
    ValueError
        If a tolerance is not > 0, or there is not one per velocity state.

    """

    name = 'rosenbrock'

    def __init__(self, rates, period: float, max_substep: float, tolerance: np.ndarray):
        """Prepare the step control (see the class)."""
        self.rates = rates
        size = rates.size
        scales = np.array(tolerance, dtype=float)
        if scales.shape != (size,) or not np.all(scales > 0.0):
            raise ValueError(f'tolerance must be {size} numbers > 0 (one per velocity state), '
                             f'got {tolerance!r}')
        #: The tolerance per velocity state.
        self.tolerance = scales
        # The estimate's weights: 1 / (tolerance sqrt(v)), so that its norm is the RMS.
        self._weights = 1.0 / (scales * math.sqrt(size))
        self._identity = np.eye(size)
        self._size = size
        self._period = period
        self.max_substep = min(max_substep, period)
        self.min_substep = period / MAX_SUBSTEPS
        #: The sub-step the controller proposes for the next step [s].
        self.substep = self.max_substep
        #: Sub-steps accepted, rejected and forced since the integrator was built.
        self.accepted = self.rejected = self.forced = 0
        # The last factorization of W: (its Jacobian, h, LU factors, pivots).
        self._factored: tuple = (None, 0.0, None, None)

    def reset(self) -> None:
        """Forget the proposed sub-step (the state was set anew)."""
        self.substep = self.max_substep

    def step(self, velocity: np.ndarray, command: np.ndarray) -> RosenbrockStep:
        """Integrate one plant step from the VELOCITY states ``velocity`` under ``command``."""
        period = self._period
        rates = self.rates
        rates.set_command(command)
        evaluate = rates.evaluate
        getrf, getrs = lapack.dgetrf, lapack.dgetrs
        weights = self._weights
        identity = self._identity
        z = velocity
        travel = None
        quadrature = None
        limited = None
        pieces: List[Tuple[float, np.ndarray]] = []
        elapsed, switches, rejected, forced = 0.0, 0, 0, 0
        wanted = self.substep
        last_mode = None
        start = evaluate(z, True)
        while True:
            remaining = period - elapsed
            # End on the plant step, and never leave a sliver for the last sub-step.
            h = (remaining if wanted >= remaining * (1.0 - 1e-9)
                 else 0.5 * remaining if 2.0 * wanted > remaining else wanted)
            if last_mode is not None and start.mode != last_mode:
                switches += 1
            last_mode = start.mode
            while True:
                rate, jacobian = start.rate, start.jacobian
                matrix, length, factors, pivots = self._factored
                if matrix is not jacobian or length != h:
                    factors, pivots, info = getrf(identity - (GAMMA * h) * jacobian)
                    if info != 0:
                        raise ArithmeticError(f'ROS2: I - gamma h J is singular (info {info})')
                    self._factored = (jacobian, h, factors, pivots)
                k1 = getrs(factors, pivots, rate)[0]
                predicted = z + h * k1
                try:
                    stage = evaluate(predicted)
                except ArithmeticError:
                    # The prediction left the law's domain (the contact's loads run away):
                    # not the state's fault, the sub-step's.
                    if h <= self.min_substep * (1.0 + 1e-9):
                        raise
                    error, factor = math.inf, SHRINK_LIMIT
                else:
                    k2 = getrs(factors, pivots, stage.rate - (k1 + k1))[0]
                    # z + h (3/2 k1 + 1/2 k2) = predicted + the estimate h (k1 + k2) / 2.
                    difference = (0.5 * h) * (k1 + k2)
                    end = predicted + difference
                    scaled = getrs(factors, pivots, difference)[0] * weights
                    error = math.sqrt(scaled.dot(scaled))
                    factor = (GROWTH_LIMIT if error == 0.0 else
                              min(GROWTH_LIMIT, max(SHRINK_LIMIT, SAFETY / math.sqrt(error))))
                    if error <= 1.0 or h <= self.min_substep * (1.0 + 1e-9):
                        forced += error > 1.0
                        break
                rejected += 1
                h = max(self.min_substep, h * factor)
                # Shorter, and with a Jacobian of this very state.
                rates.mark_stale()
                start = evaluate(z, True)
            half = 0.5 * h
            # The modes' saturation patterns are shared arrays: the same mode, the same one.
            saturated = (start.saturated if start.saturated is stage.saturated
                         else start.saturated | stage.saturated)
            if quadrature is None:
                quadrature = [half * (a + b) for a, b in zip(start.quadrature,
                                                             stage.quadrature)]
                limited = saturated
                travel = half * (z + end)
            else:
                quadrature = [total + half * (a + b) for total, a, b in zip(
                    quadrature, start.quadrature, stage.quadrature)]
                limited = limited | saturated
                travel += half * (z + end)
            pieces.append((h, end))
            elapsed += h
            z = end
            wanted = min(self.max_substep, h * factor)
            if period - elapsed <= 1e-12 * period:
                break
            start = evaluate(z, True)
        self.substep = wanted
        self.accepted += len(pieces)
        self.rejected += rejected
        self.forced += forced
        count = len(quadrature) - limited.shape[0]
        return RosenbrockStep(z, travel, quadrature[:count], quadrature[count:], limited,
                              switches, pieces, rejected, forced)
