"""
The simulated plant: motor drivers, wheels and body of the robot (no ROS; numpy and scipy).

================ ========================================================== =============
state            wheel speeds omega_w, wheel angles theta (not wrapped);    rad/s, rad
                 for ``traction`` the body twist ``v_r`` of ``base_link``    m/s, rad/s
                 (its own states); the pose ``[x, y, psi]`` of              m, m, rad
                 ``base_link`` in ``odom`` (REP-103/105); the energy
                 books; simulated time                                      J, s
input            one current command per wheel, held for ``1 / rate_hz``    A
                 (zero-order hold); zero after ``plant.command_timeout``
output           :class:`PlantSample` after each step
================ ========================================================== =============

The right-hand side is a sum of effects (:mod:`ssl_omni_sim.plant.effects`): the base
dynamics of eq. (21) (``traction``: wheels and body with their own inertias, coupled by the
floor contact), the motor driver (``plant.driver``), for ``plant.model: rigid_body`` the
velocity-product term of MODEL_NOTES E3, dry friction when the configuration gives it, and
any effect given to the plant. Three integrators (:mod:`ssl_omni_sim.plant.integrators`):
``'exact'``, the per-mode exact zero-order hold with its proven fast step, when every effect
is linear per mode (``seed``); ``'general'``, integrating-factor RK4 on sub-steps of at most
``max_substep``, for any sum on the wheel states; ``'rosenbrock'``, adaptive linearly
implicit sub-steps for stiff sums (``traction``'s contact, its step compiled with numba), for
any sum. Without slip the pose follows the body twist ``v_r = r M⁺ omega_w`` (eq. 7) on the
SE(2) arc of each piece; with ``traction`` that is the wheel odometry
(:attr:`PlantSample.pose`), and the true pose (:attr:`PlantSample.true_pose`) follows the
body's own twist. Numerics, error bounds and cost: ``docs/plant_numerics.md``.

A command with the wrong length or a non-finite value raises :class:`PlantInputError` and
changes nothing. :meth:`OmniPlant.reset` resets the physical state only (the simulated time
stays monotonic); :meth:`OmniPlant.update_params` applies the run-time parameters without
touching the state.
"""

from dataclasses import replace
import math
from typing import List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from ssl_omni_control.model import se2
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.plant.effects import Effect, FloorContact, plant_effects
from ssl_omni_sim.plant.integrators.common import StepResult
from ssl_omni_sim.plant.integrators.exact import exact_applies, ExactIntegrator
from ssl_omni_sim.plant.integrators.general import GeneralIntegrator
from ssl_omni_sim.plant.integrators.rosenbrock import (EffectRates, RosenbrockIntegrator,
                                                       RosenbrockStep)
from ssl_omni_sim.plant.integrators.traction_rates import fusable, TractionRates
from ssl_omni_sim.plant.layout import StateLayout
from ssl_omni_sim.plant.loads import clamp_loads, RigidBodyLoads
from ssl_omni_sim.plant.schema import PLANT_SCHEMA
from ssl_omni_sim.plant.system import EffectSum

#: Default longest sub-step of the general and Rosenbrock integrators [s].
DEFAULT_MAX_SUBSTEP = 1e-3
#: Default local error tolerance of the Rosenbrock integrator, as a fraction of
#: ``floor.slip_velocity`` (see :class:`OmniPlant`).
DEFAULT_TOLERANCE = 0.01
#: The integrators :class:`OmniPlant` offers.
INTEGRATORS = ('auto', 'general', 'exact', 'rosenbrock')

_FLOAT64 = np.dtype(np.float64)
_all = np.logical_and.reduce


class PlantInputError(ValueError):
    """A command or state the plant refuses; the plant is left unchanged."""


class PlantSample(NamedTuple):
    """
    What the plant reports after one step: immutable, arrays read-only, n wheels.

    A typed named tuple rather than a frozen dataclass: it is built every step, and a frozen
    dataclass costs seven times as long to construct.

    Attributes
    ----------
    time : float
        Simulated time at the end of the step [s].
    wheel_speeds : ndarray, shape (n,)
        True wheel speeds omega_w [rad/s].
    measured_wheel_speeds : ndarray, shape (n,)
        ``wheel_speeds`` plus the encoder noise (``plant.encoder_noise_std``) [rad/s].
    wheel_angles : ndarray, shape (n,)
        Wheel angles theta [rad], not wrapped (what an encoder counts).
    commanded_currents : ndarray, shape (n,)
        The command in force over the step, clamped to ``±motor.max_current`` (zero when the
        watchdog tripped) [A].
    applied_currents : ndarray, shape (n,)
        Mean over the step of the current the driver actually applied [A].
    terminal_voltages : ndarray, shape (n,)
        Mean over the step of the terminal voltage ``R j + K N omega`` [V].
    voltage_limited : ndarray of bool, shape (n,)
        Whether the wheel was voltage-saturated at any time in the step.
    body_twist : ndarray, shape (3,)
        ``r M⁺ omega_w`` [m/s, m/s, rad/s] in ``base_link`` at the end of the step (eq. 7):
        the wheel odometry's twist. The body's own twist without slip (``seed``,
        ``rigid_body``); with ``traction`` it is what the wheels say (see ``true_twist``).
    pose : ndarray, shape (3,)
        ``[x, y, psi]`` of ``base_link`` in ``odom`` [m, m, rad], psi in [-pi, pi]: the
        wheel odometry, ``r M⁺ Δtheta`` of the wheel angles on the SE(2) arc of each piece
        (the true pose without slip; with ``traction`` it drifts as the wheels slip).
    null_space_speed : float
        ``|P omega_w|`` [rad/s]: wheel speed outside range(M) (MODEL_NOTES P2).
    watchdog_tripped : bool
        No valid command within ``plant.command_timeout``: the driver applied zero current.
    mode_switches : int
        Driver mode switches located inside the step.
    electrical_energy, copper_loss, friction_loss, gear_loss : float
        Energy [J] since the last reset: drawn from the supply ``∫ Σ V_i j_i dt``, lost in the
        windings ``∫ Σ R j_i² dt``, in friction (viscous ``∫ B_eq |omega_w|² dt``, plus any
        dry friction effect's) and in the gear ``(1 - eta) ∫ Σ K N omega_i j_i dt``.
    kinetic_energy : float
        ``½ v_rᵀ D v_r + ½ J_eq |omega_w|²`` = ``½ omega_wᵀ H_j omega_w`` [J] at the end of
        the step. With the reset value :attr:`OmniPlant.initial_kinetic_energy`, the books
        close: electrical = copper + friction + gear + (kinetic - initial). With ``traction``
        the friction book holds the floor's slip loss too (``Σ F_i s_i - Fr_i u_i``).
    slip_speeds : ndarray, shape (n,)
        ``s = r omega_w - M v_r`` [m/s] at the end of the step: zero without slip (``seed``,
        ``rigid_body``).
    normal_loads : ndarray, shape (n,)
        Normal load of each wheel [N] at the end of the step, clamped at zero: with
        ``traction`` the loads solved with the contact forces; otherwise FloorModel's loads
        of the body acceleration the model's own equations give (``plant/loads.py``).
    lifted_wheels : int
        Wheels whose load was clamped at zero at the end of the step (lifting off).
    true_twist : ndarray, shape (3,)
        The body's own twist ``[v, v_n, omega]`` in ``base_link`` [m/s, m/s, rad/s]: the
        ``body_twist`` states of ``traction``; ``body_twist`` itself without slip.
    true_pose : ndarray, shape (3,)
        The true ``[x, y, psi]`` of ``base_link`` in ``odom`` [m, m, rad], psi in [-pi, pi]:
        the integral of ``true_twist``; ``pose`` itself without slip.

    """

    time: float
    wheel_speeds: np.ndarray
    measured_wheel_speeds: np.ndarray
    wheel_angles: np.ndarray
    commanded_currents: np.ndarray
    applied_currents: np.ndarray
    terminal_voltages: np.ndarray
    voltage_limited: np.ndarray
    body_twist: np.ndarray
    pose: np.ndarray
    null_space_speed: float
    watchdog_tripped: bool
    mode_switches: int
    electrical_energy: float
    copper_loss: float
    friction_loss: float
    gear_loss: float
    kinetic_energy: float
    slip_speeds: np.ndarray
    normal_loads: np.ndarray
    lifted_wheels: int
    true_twist: np.ndarray
    true_pose: np.ndarray


class StepCounts(NamedTuple):
    """How the plant's steps were integrated since it was built."""

    #: Steps taken by the exact integrator's fast step (no mode switch possible).
    fast: int
    #: Steps split at located mode switches, or taken by the general integrator.
    located: int


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _as_vector(value, length: int, name: str) -> np.ndarray:
    """
    Return ``value`` as a finite float vector of ``length`` (maybe a view), or raise.

    Raises
    ------
    PlantInputError
        If ``value`` is not ``length`` finite real numbers.

    """
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as error:
        raise PlantInputError(f'{name} must be a sequence of {length} numbers ({error})') \
            from None
    if array.dtype.kind not in 'iuf':
        raise PlantInputError(f'{name} must be real numbers, got {type(value).__name__} of '
                              f'dtype {array.dtype}')
    if array.shape != (length,):
        raise PlantInputError(f'{name} must have shape ({length},), one value per wheel or '
                              f'coordinate, got shape {array.shape}')
    array = array.astype(float, copy=False)
    if not _all(np.isfinite(array)):
        raise _not_finite(array, name)
    return array


def _not_finite(array: np.ndarray, name: str) -> PlantInputError:
    """Return the error for a float vector ``array`` with a NaN or an infinity."""
    bad = np.flatnonzero(~np.isfinite(array))
    return PlantInputError(f'{name} must be finite, got {array[bad].tolist()} at index '
                           f'{bad.tolist()}')


class SubstepCounts(NamedTuple):
    """How the Rosenbrock integrator's sub-steps went since the plant was built."""

    #: Sub-steps accepted by the error test.
    accepted: int
    #: Sub-steps rejected and tried again shorter.
    rejected: int
    #: Sub-steps accepted at the shortest length although the error test failed.
    forced: int


class OmniPlant:
    """
    The simulated robot: driver, wheels and body, stepped at ``plant.rate_hz``.

    Parameters
    ----------
    params : OmniParams
        The plant's own configuration (it may differ from the controller's). ``params.plant``
        selects the model, the driver, the rate, the noise and the watchdog; ``params.floor``
        the floor of ``traction`` (and the loads every model reports).
    model : OmniModel, optional
        The model of ``params`` if already built; it must have been built from ``params``.
    max_substep : float, optional
        Longest sub-step of the general and Rosenbrock integrators [s] (default 1 ms); unused
        by 'exact'.
    integrator : {'auto', 'general', 'exact', 'rosenbrock'}, optional
        'auto' (default): 'exact' when every effect is linear per mode, 'rosenbrock' for
        ``traction`` (the body twist is a state of its own), else 'general'.
    effects : sequence of Effect, optional
        Effects added to those of ``params.plant`` (e.g.
        :class:`~ssl_omni_sim.plant.effects.DryFriction`); each is bound to this plant.
    tolerance : float, optional
        The Rosenbrock integrator's local error tolerance per sub-step, as a fraction of
        ``floor.slip_velocity`` (default :data:`DEFAULT_TOLERANCE`): the error allowed is
        that times ``slip_velocity`` on the body's speeds, ``slip_velocity / r`` on the
        wheel speeds and ``slip_velocity / mean(l)`` on its spin (RMS over the states).

    Raises
    ------
    ValueError
        If ``model`` does not belong to ``params``, ``max_substep`` or ``tolerance`` is not
        > 0, the integrator is unknown, 'exact' is asked for effects that are not linear per
        mode, or 'general' for ``traction``.

    Notes
    -----
    :meth:`reset` resets the physical state only; the simulated time stays monotonic.

    """

    def __init__(self, params: OmniParams, *, model: Optional[OmniModel] = None,
                 max_substep: float = DEFAULT_MAX_SUBSTEP, integrator: str = 'auto',
                 effects: Sequence[Effect] = (), tolerance: float = DEFAULT_TOLERANCE):
        """Build the plant at rest at the origin, time 0, with no command (see the class)."""
        if model is None:
            model = OmniModel(params)
        elif model.params != params:
            raise ValueError('model must be built from the same params as the plant')
        if not (isinstance(max_substep, (int, float)) and math.isfinite(max_substep)
                and max_substep > 0.0):
            raise ValueError(f'max_substep must be a finite number > 0 s, got {max_substep!r}')
        if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance)
                and tolerance > 0.0):
            raise ValueError(f'tolerance must be a finite number > 0, got {tolerance!r}')
        if integrator not in INTEGRATORS:
            raise ValueError(f'integrator must be one of {", ".join(INTEGRATORS)}, got '
                             f'{integrator!r}')
        self._integrator_choice = integrator
        self._tolerance = float(tolerance)
        self._added_effects = tuple(effects)
        self._velocity = None
        self._configure(params, model, max_substep)
        self._rng = np.random.default_rng(params.plant.noise_seed)
        self._step_index = 0
        self._fast_steps = 0
        self._located_steps = 0
        self.reset()

    def _configure(self, params: OmniParams, model: OmniModel, max_substep: float) -> None:
        """Derive every constant of the plant and its integrator from its parameters."""
        self._params = params
        self._model = model
        self._max_substep = max_substep
        motor, plant = params.motor, params.plant
        self._count = n = model.wheel_count
        self._period = 1.0 / plant.rate_hz
        base, driver, further = plant_effects(model)
        self._system = system = EffectSum(base, driver, further + self._added_effects)
        self._base, self._driver = base, driver
        self._resistance = driver.resistance
        self._emf = driver.back_emf                                  # K N [V*s/rad]
        self._max_current = motor.max_current
        self._gear_loss_fraction = 1.0 - motor.gear_efficiency
        self._twist_map = model.wheel_radius * np.array(model.M_pinv)   # r M⁺, (3, n)
        self._projector = np.array(model.null_projector)
        self._speed_readout = np.vstack((self._twist_map, self._projector))
        self._noise_std = plant.encoder_noise_std
        self._timeout_steps = plant.command_timeout / self._period - 1e-9
        self._zeros = _read_only(np.zeros(n))
        self._no_command = [0.0] * n
        self._shape = (n,)
        layout = system.layout
        #: traction: the body twist is a state of its own, and the wheels may slip.
        self._slipping = 'body_twist' in layout
        self._contact = next((effect for effect in system.effects
                              if isinstance(effect, FloorContact)), None)
        if self._slipping:
            self._body_inertia_rows = tuple(map(tuple, base.body_inertia.tolist()))
        self._rigid_loads = (None if self._slipping else
                             RigidBodyLoads(model, plant.model == 'rigid_body'))
        self._extra_slice = slice(2 * n, layout.dynamic.stop)
        reason = exact_applies(system)
        choice = self._integrator_choice
        if choice == 'exact' and reason is not None:
            raise ValueError(f"integrator 'exact' does not apply to this plant: {reason}; use "
                             "'general' or 'auto'")
        if choice == 'general' and self._slipping:
            raise ValueError("integrator 'general' does not apply to plant.model traction "
                             "(the body twist is a state of its own); use 'rosenbrock' or "
                             "'auto'")
        self._exact: Optional[ExactIntegrator] = None
        self._general: Optional[GeneralIntegrator] = None
        self._rosenbrock: Optional[RosenbrockIntegrator] = None
        #: traction's compiled integrator (also ``_rosenbrock``: the same counters).
        self._kernel = None
        if choice == 'exact' or (choice == 'auto' and reason is None):
            self._exact = exact = ExactIntegrator(
                system, self._period, self._twist_map, self._projector,
                load_map=(self._rigid_loads.static_loads, self._rigid_loads.acceleration_map))
            self._z, self._z_state, self._z_input = exact.z, exact.z_state, exact.z_input
            self._blocks = exact.blocks
            self._buffer_pose = exact.buffer_pose
            self._buffer_exported = exact.buffer_exported
            self._buffer_quadratic = exact.buffer_quadratic
            self._all_current = exact.all_current
        elif choice == 'rosenbrock' or (choice == 'auto' and self._slipping):
            self._configure_rosenbrock(params, model, system, max_substep)
            self._all_current = None
        else:
            self._general = GeneralIntegrator(system, self._period, max_substep)
            self._all_current = system.linear_mode(system.initial_mode())
        self._last_mode = self._all_current

    def _configure_rosenbrock(self, params: OmniParams, model: OmniModel, system: EffectSum,
                              max_substep: float) -> None:
        """Build the Rosenbrock integrator and its tolerances (see the class)."""
        layout = system.layout
        coordinates = [block.name for block in layout.blocks
                       if layout[block.name].start >= layout.velocity.stop
                       and layout[block.name].stop <= layout.dynamic.stop]
        if coordinates != ['wheel_angles']:
            raise ValueError("integrator 'rosenbrock' keeps the wheel angles as the only "
                             f'coordinates; the effects add {coordinates}')
        velocity = layout.velocity
        slip = params.floor.slip_velocity * self._tolerance          # [m/s] per sub-step
        robot = params.robot
        tolerance = np.full(velocity.stop - velocity.start, self._tolerance)
        tolerance[layout['wheel_speeds']] = slip / robot.wheel_radius
        if 'body_twist' in layout:
            twist = layout['body_twist']
            tolerance[twist] = (slip, slip, slip / float(np.mean(robot.wheel_distances)))
        if fusable(system):
            # Imported here: numba (its import alone takes about 0.5 s) only for traction.
            from ssl_omni_sim.plant.integrators.traction_kernel import TractionKernel
            self._kernel = kernel = TractionKernel(TractionRates(system), self._period,
                                                   max_substep, tolerance, self._twist_map,
                                                   self._projector)
            if self._velocity is not None:           # update_params: the state goes on
                kernel.set_velocity(self._velocity)
            self._rosenbrock = kernel
            self._floor_state = kernel.contact
            self._spans = tuple(kernel.span(name) for name in (
                'velocity', 'travel', 'means', 'voltages', 'limited', 'slip', 'loads',
                'commanded', 'twist', 'scalars'))
        else:
            self._rosenbrock = RosenbrockIntegrator(EffectRates(system), self._period,
                                                    max_substep, tolerance)
            self._floor_state = self._effect_floor_state
        self._speed_rows = layout['wheel_speeds']
        self._twist_rows = layout['body_twist'] if self._slipping else None

    def update_params(self, params: OmniParams) -> None:
        """
        Apply new run-time parameters, keeping the state, the time and the command.

        Only the plant schema's run-time parameters (``PLANT_SCHEMA.runtime``) may differ:
        ``motor.max_current``, ``motor.supply_voltage``, ``plant.encoder_noise_std`` and
        ``plant.command_timeout``. The command in force is clamped again to the new limit and
        keeps its time stamp; the noise generator continues.

        Raises
        ------
        PlantInputError
            If any other robot, motor, wheel, floor or plant parameter differs; nothing
            changes.

        """
        for section in ('robot', 'motor', 'wheel', 'floor', 'plant'):
            writable = {name.split('.', 1)[1] for name in PLANT_SCHEMA.runtime
                        if name.startswith(section + '.')}
            old, new = getattr(self._params, section), getattr(params, section)
            if replace(new, **{name: getattr(old, name) for name in writable}) != old:
                allowed = ', '.join(sorted(writable)) or 'none'
                raise PlantInputError(f'{section} parameters are read-only at run time (writable: '
                                      f'{allowed})')
        model = OmniModel(params)
        self._configure(params, model, self._max_substep)
        if self._command is not None:
            self._command = self._clamp(self._requested)

    # -- public state --------------------------------------------------------------------

    @property
    def params(self) -> OmniParams:
        """Return the plant's configuration."""
        return self._params

    @property
    def model(self) -> OmniModel:
        """Return the model whose matrices the plant integrates."""
        return self._model

    @property
    def effects(self) -> Tuple[Effect, ...]:
        """Return the effects the plant's right-hand side is the sum of (the base first)."""
        return self._system.effects

    @property
    def layout(self) -> StateLayout:
        """Return the layout of the plant's state vector (see :attr:`state`)."""
        return self._system.layout

    @property
    def integrator(self) -> str:
        """Return the integrator in use: ``'exact'``, ``'general'`` or ``'rosenbrock'``."""
        if self._exact is not None:
            return 'exact'
        return 'rosenbrock' if self._rosenbrock is not None else 'general'

    @property
    def substep(self) -> float:
        """
        Return the general integrator's sub-step [s] (the step itself for 'exact').

        For 'rosenbrock', the sub-step its controller proposes for the next step.
        """
        if self._rosenbrock is not None:
            return self._rosenbrock.substep
        return self._period if self._general is None else self._general.substep

    @property
    def step_counts(self) -> StepCounts:
        """Return how many steps took the exact fast step and how many were located."""
        return StepCounts(self._fast_steps, self._located_steps)

    @property
    def substep_counts(self) -> SubstepCounts:
        """Return the Rosenbrock integrator's sub-step counts (zeros for the others)."""
        rosenbrock = self._rosenbrock
        if rosenbrock is None:
            return SubstepCounts(0, 0, 0)
        return SubstepCounts(rosenbrock.accepted, rosenbrock.rejected, rosenbrock.forced)

    @property
    def period(self) -> float:
        """Return the step length ``1 / plant.rate_hz`` [s]."""
        return self._period

    @property
    def time(self) -> float:
        """Return the simulated time [s]; monotonic, not reset by :meth:`reset`."""
        return self._step_index * self._period

    @property
    def wheel_speeds(self) -> np.ndarray:
        """Return the true wheel speeds omega_w [rad/s], shape (n,), read-only."""
        return self._speeds

    @property
    def wheel_angles(self) -> np.ndarray:
        """Return the wheel angles theta [rad], shape (n,), read-only, not wrapped."""
        return self._angles

    @property
    def state(self) -> np.ndarray:
        """Return the state vector of :attr:`layout` (integral blocks since the last reset)."""
        layout = self._system.layout
        state = layout.zeros()
        state[layout['wheel_speeds']] = self._speeds
        state[layout['wheel_angles']] = self._angles
        if self._rosenbrock is not None:
            state[layout.velocity] = self._velocity
        else:
            state[self._extra_slice] = self._extra
        state[layout.integral] = self._energy
        return _read_only(state)

    @property
    def pose(self) -> np.ndarray:
        """Return the wheel-odometry pose ``[x, y, psi]`` in ``odom`` [m, m, rad]."""
        return np.array(self._pose)

    @property
    def body_twist(self) -> np.ndarray:
        """Return ``r M⁺ omega_w`` [m/s, m/s, rad/s] in ``base_link`` (eq. 7)."""
        return np.array(self._twist)

    @property
    def true_pose(self) -> np.ndarray:
        """Return the true pose ``[x, y, psi]`` of ``base_link`` in ``odom`` [m, m, rad]."""
        return np.array(self._true_pose if self._slipping else self._pose)

    @property
    def true_twist(self) -> np.ndarray:
        """Return the body's own twist ``[v, v_n, omega]`` in ``base_link``."""
        return np.array(self._true_twist if self._slipping else self._twist)

    @property
    def initial_kinetic_energy(self) -> float:
        """Return the kinetic energy [J] at the last reset, where the energy books start."""
        return self._initial_kinetic

    # -- inputs --------------------------------------------------------------------------

    def command(self, currents: Sequence[float]) -> None:
        """
        Set the current command [A], shape (n,), stamped with the current simulated time.

        The command is clamped to ``±motor.max_current`` and drives every following step
        until a newer command arrives or ``plant.command_timeout`` passes (then zero current).

        Raises
        ------
        PlantInputError
            If ``currents`` is not n finite numbers; the last valid command stays in force and
            its watchdog timer is not refreshed.

        """
        if (type(currents) is np.ndarray and currents.dtype is _FLOAT64
                and currents.shape == self._shape):
            # The usual caller (the controller) passes a float64 vector of the right shape:
            # only its finiteness is left to check, on the floats.
            values = currents.tolist()
            if not all(map(math.isfinite, values)):
                raise _not_finite(currents, 'currents')
        else:
            values = _as_vector(currents, self._count, 'currents').tolist()
        self._command = self._clamp(values)
        self._requested = values
        self._command_step = self._step_index

    def expire_command(self) -> None:
        """
        Trip the watchdog now: zero current from the next step until a newer command.

        For a caller that knows the command is stale before ``plant.command_timeout`` of
        simulated time has passed: the node, when it waited that long on the wall clock for a
        command that did not come (``plant.max_steps_per_command``).
        """
        self._command = None

    def _clamp(self, values: List[float]) -> List[float]:
        """Return finite ``values`` [A] clamped to ``±motor.max_current``."""
        high = self._max_current
        low = -high
        return [low if value < low else high if value > high else value for value in values]

    def reset(self, *, wheel_speeds: Optional[Sequence[float]] = None,
              twist: Optional[Sequence[float]] = None,
              wheel_angles: Optional[Sequence[float]] = None,
              pose: Optional[Sequence[float]] = None) -> PlantSample:
        """
        Reset the physical state; by default at rest, at the origin, wheel angles zero.

        The simulated time is kept (it stays monotonic), the command is cleared (zero current
        until the next :meth:`command`), the energy books restart and the noise generator
        continues its sequence. States that effects add start at zero, but for ``traction``'s
        body twist, which starts rolling with the wheels.

        Parameters
        ----------
        wheel_speeds : sequence of float, shape (n,), optional
            Initial omega_w [rad/s] (``traction``: the body twist starts at
            ``r M⁺ omega_w``; a part outside range(M) slips).
        twist : sequence of float, shape (3,), optional
            Initial body twist ``[v, v_n, omega]`` [m/s, m/s, rad/s] instead of wheel speeds:
            ``omega_w = M v_r / r`` (eq. 6), no slip.
        wheel_angles : sequence of float, shape (n,), optional
            Initial theta [rad].
        pose : sequence of float, shape (3,), optional
            Initial ``[x, y, psi]`` in ``odom`` [m, m, rad] (the true and the odometry pose).

        Returns
        -------
        PlantSample
            The new state at the current time, with the driver's output for zero command.

        Raises
        ------
        PlantInputError
            For a wrong shape or a non-finite value, a state so large that its kinetic energy
            overflows, or both ``wheel_speeds`` and ``twist``; the state is then unchanged.

        """
        n = self._count
        if wheel_speeds is not None and twist is not None:
            raise PlantInputError('give wheel_speeds or twist, not both')
        speeds = np.zeros(n)
        if wheel_speeds is not None:
            speeds = np.array(_as_vector(wheel_speeds, n, 'wheel_speeds'))
        elif twist is not None:
            speeds = self._model.wheel_speeds(_as_vector(twist, 3, 'twist'))
        angles = np.zeros(n) if wheel_angles is None else np.array(
            _as_vector(wheel_angles, n, 'wheel_angles'))
        start = np.zeros(3) if pose is None else _as_vector(pose, 3, 'pose')
        true_twist = (np.array(_as_vector(twist, 3, 'twist')) if twist is not None
                      else self._twist_map @ speeds)
        with np.errstate(over='ignore', invalid='ignore'):
            kinetic = self._kinetic_energy(speeds, true_twist)
            derived = [kinetic, *(self._twist_map @ speeds), *(self._projector @ speeds),
                       *speeds]
        if not all(map(math.isfinite, derived)):
            raise PlantInputError('the initial state must have a finite kinetic energy (got '
                                  f'wheel speeds {np.asarray(speeds).tolist()} rad/s)')
        self._set_state(speeds, angles)
        self._extra = np.zeros(self._extra_slice.stop - self._extra_slice.start)
        self._pose = (float(start[0]), float(start[1]), se2.wrap_angle(float(start[2])))
        self._twist = tuple((self._twist_map @ speeds).tolist())
        self._true_pose = self._pose
        self._true_twist = tuple(true_twist.tolist()) if self._slipping else self._twist
        if self._rosenbrock is not None:
            layout = self._system.layout
            velocity = layout.zeros()
            velocity[layout['wheel_speeds']] = speeds
            if self._slipping:
                velocity[layout['body_twist']] = true_twist
            self._velocity = _read_only(velocity[layout.velocity].copy())
            self._rosenbrock.reset()
            if self._kernel is not None:
                self._kernel.set_velocity(self._velocity)
        self._command = None
        self._command_step = self._step_index
        self._energy = [0.0] * len(self._system.integral_names)
        self._initial_kinetic = kinetic
        return self._state_sample()

    def _kinetic_energy(self, speeds: np.ndarray, twist) -> float:
        """Return the kinetic energy [J] of wheel speeds and (for ``traction``) body twist."""
        if self._slipping:
            return self._base.kinetic_energy(speeds, twist)
        return self._base.kinetic_energy(speeds)

    def _state_sample(self) -> PlantSample:
        """Return a sample of the present state without stepping; zero command in force."""
        currents, voltages, limited = self._driver.law(self._speeds, self._zeros)
        null_speeds = self._projector @ self._speeds
        if self._slipping:
            floor = self._floor_state(self._velocity)
        else:
            state = self._system.layout.zeros()
            state[:2 * self._count] = self._state
            state[self._extra_slice] = self._extra
            rate = self._system.rate(state, self._zeros, self._system.classify(state,
                                                                               self._zeros))
            floor = self._rigid_floor(self._speeds, rate[:self._count])
        return self._sample(self._zeros, True, _read_only(currents), _read_only(voltages),
                            _read_only(limited), _read_only(np.array(self._twist)),
                            math.sqrt(null_speeds @ null_speeds), self._initial_kinetic, 0,
                            floor)

    # -- stepping ------------------------------------------------------------------------

    def step(self) -> PlantSample:
        """Advance one fixed step of ``1 / plant.rate_hz`` and return the new sample."""
        command = self._command
        tripped = command is None or (self._step_index - self._command_step
                                      >= self._timeout_steps)
        if tripped:
            command = self._no_command      # the watchdog: zero current
        exact = self._exact
        if exact is None:
            if self._kernel is not None:
                return self._traction_step(command, tripped)
            if self._rosenbrock is not None:
                return self._rosenbrock_step(command, tripped)
            return self._located_step(command, tripped)
        self._z_state[...] = self._state
        self._z_input[...] = command
        found = exact.fast_step(self._last_mode, self._speeds, command)
        if found is None:
            return self._located_step(command, tripped)
        # The fast step: every output is in the exact integrator's readout buffer.
        mode, scalars = found
        (_, _, pose, speeds, angles, state, applied, voltages, commanded, twist_rows, loads,
         twist_end, load_values, twist_integral, _, _, null) = self._blocks
        electrical, copper, friction, kinetic = self._buffer_quadratic.dot(self._z).tolist()
        twist = tuple(scalars[twist_end])
        forward, left, turn = scalars[twist_integral]
        self._pose = se2.advance_pose(self._pose, forward, left, turn, self._twist, twist,
                                      self._period)
        self._twist = twist
        self._buffer_pose[...] = self._pose
        # The sample's arrays: read-only views of one fresh copy of the exported block.
        out = self._buffer_exported.copy()
        out.setflags(write=False)
        self._last_mode = mode
        self._state = out[state]
        self._speeds = wheel_speeds = out[speeds]
        self._angles = wheel_angles = out[angles]
        energy = self._energy
        energy[0] += electrical
        energy[1] += copper
        energy[2] += friction
        self._step_index += 1
        self._fast_steps += 1
        normal_loads, lifted = out[loads], 0
        if min(scalars[load_values]) < 0.0:
            normal_loads, lifted = clamp_loads(np.array(normal_loads))
        twist_out, pose_out = out[twist_rows], out[pose]
        # As _sample, inline: this is the hot path.
        return PlantSample(
            self._step_index * self._period, wheel_speeds,
            self._measure(wheel_speeds) if self._noise_std > 0.0 else wheel_speeds,
            wheel_angles, out[commanded], out[applied], out[voltages], mode.saturated,
            twist_out, pose_out, math.hypot(*scalars[null]), tripped, 0, energy[0],
            energy[1], energy[2], self._gear_loss_fraction * (energy[0] - energy[1]), kinetic,
            self._zeros, normal_loads, lifted, twist_out, pose_out)

    def _located_step(self, command: List[float], tripped: bool) -> PlantSample:
        """Integrate a step with possible mode switches, or on the general integrator."""
        currents = _read_only(np.array(command))
        if self._exact is not None:
            result = self._exact.step(self._speeds, currents)
        else:
            result = self._general.step(self._speeds, self._extra, currents)
            self._extra = result.extra
        self._accumulate(result)
        self._last_mode = result.mode
        period = self._period
        speeds = result.speeds
        self._set_state(speeds, self._angles + result.angle)
        self._step_index += 1
        self._located_steps += 1
        mean_currents = result.current_integral / period
        mean_voltages = self._resistance * mean_currents + self._emf * result.angle / period
        null_speeds = self._projector.dot(speeds)
        null = math.sqrt(null_speeds.dot(null_speeds))
        return self._sample(currents, tripped, _read_only(mean_currents),
                            _read_only(mean_voltages), _read_only(result.limited),
                            _read_only(np.array(self._twist)), null,
                            self._base.kinetic_energy(speeds), result.switches,
                            self._rigid_floor(speeds, result.rate))

    def _traction_step(self, command: List[float], tripped: bool) -> PlantSample:
        """Integrate a step of ``traction`` on its compiled integrator (traction_kernel)."""
        out = self._kernel.step(command).copy()
        # The sample's arrays: read-only views of the copy of what the kernel wrote.
        out.setflags(write=False)
        (velocity, travel, means, voltages, limited, slip, loads, commanded, twist,
         scalars) = self._spans
        (electrical, copper, friction, forward, left, turn, null, kinetic, lifted, switches,
         _, _, _) = out[scalars].tolist()
        energy = self._energy
        energy[0] += electrical
        energy[1] += copper
        energy[2] += friction
        period, n = self._period, self._count
        self._velocity = state = out[velocity]
        speeds, body = state[:n], state[n:]
        odometry_twist = out[twist]
        end_twist = tuple(odometry_twist.tolist())
        # One SE(2) arc per plant step for each pose, with the step's travel (as the exact
        # integrator's): the wheel odometry of the angles, the true pose of the body twist.
        self._pose = se2.advance_pose(self._pose, forward, left, turn, self._twist, end_twist,
                                      period)
        self._twist = end_twist
        body_twist = tuple(body.tolist())
        steps = out[travel]
        forward, left, turn = steps[n:].tolist()
        self._true_pose = se2.advance_pose(self._true_pose, forward, left, turn,
                                           self._true_twist, body_twist, period)
        self._true_twist = body_twist
        self._speeds = speeds
        self._angles = angles = _read_only(self._angles + steps[:n])
        self._step_index += 1
        self._located_steps += 1
        poses = _read_only(np.array(self._pose + self._true_pose))
        return PlantSample(
            self._step_index * period, speeds,
            self._measure(speeds) if self._noise_std > 0.0 else speeds, angles,
            out[commanded], out[means], out[voltages], _read_only(out[limited] != 0.0),
            odometry_twist, poses[:3], null, tripped, int(switches), energy[0], energy[1],
            energy[2], self._gear_loss_fraction * (energy[0] - energy[1]), kinetic, out[slip],
            out[loads], int(lifted), body, poses[3:])

    def _rosenbrock_step(self, command: List[float], tripped: bool) -> PlantSample:
        """Integrate a step on the Rosenbrock integrator (any sum but the fused traction)."""
        currents = _read_only(np.array(command))
        result: RosenbrockStep = self._rosenbrock.step(self._velocity, currents)
        energy = self._energy
        for index, value in enumerate(result.integrals):
            energy[index] += value
        period = self._period
        self._velocity = velocity = result.velocity
        velocity.setflags(write=False)
        speed_rows, twist_rows = self._speed_rows, self._twist_rows
        speeds = velocity[speed_rows]
        angle = result.travel[speed_rows]
        travel = result.travel.tolist()
        # [r M⁺; P] omega_w: the odometry's twist and the speeds outside range(M) (P2).
        readout = self._speed_readout.dot(speeds)
        odometry_twist = _read_only(readout[:3])
        values = readout.tolist()
        end_twist = tuple(values[:3])
        null = math.sqrt(sum([value * value for value in values[3:]]))
        # One SE(2) arc per plant step for each pose, with the step's travel (as the exact
        # integrator's): the wheel odometry of the angles, the true pose of the body twist.
        forward, left, turn = self._twist_map.dot(angle).tolist()
        self._pose = se2.advance_pose(self._pose, forward, left, turn, self._twist, end_twist,
                                      period)
        self._twist = end_twist
        if twist_rows is not None:
            body = velocity[twist_rows]
            state = velocity.tolist()
            body_twist = tuple(state[twist_rows])
            forward, left, turn = travel[twist_rows]
            self._true_pose = se2.advance_pose(self._true_pose, forward, left, turn,
                                               self._true_twist, body_twist, period)
            self._true_twist = body_twist
            floor = self._floor_state(velocity)
            # ½ J_eq |omega_w|² + ½ v_rᵀ D v_r in floats (the base's block-diagonal inertia).
            (d00, d01, d02), (d10, d11, d12), (d20, d21, d22) = self._body_inertia_rows
            v, v_n, w = body_twist
            kinetic = 0.5 * (self._base.wheel_inertia * sum([speed * speed for speed
                                                             in state[speed_rows]])
                             + v * (d00 * v + d01 * v_n + d02 * w)
                             + v_n * (d10 * v + d11 * v_n + d12 * w)
                             + w * (d20 * v + d21 * v_n + d22 * w))
        else:
            self._true_pose, self._true_twist = self._pose, self._twist
            rates = self._rosenbrock.rates.evaluate(velocity).rate
            floor = self._rigid_floor(speeds, rates[speed_rows])
            kinetic = self._base.kinetic_energy(speeds)
        # The speeds as a read-only view of the velocity states, the angles apart (the
        # [omega; theta] array of the other integrators is not needed here).
        self._speeds = speeds
        self._angles = angles = _read_only(self._angles + angle)
        self._step_index += 1
        self._located_steps += 1
        # The means over the step in floats: R j + K N theta' for the voltages.
        means = [value / period for value in result.current_integral]
        resistance, emf = self._resistance, self._emf / period
        n = self._count
        # One flat array each (cheaper to build than nested ones), the sample's are views.
        means_and_voltages = _read_only(np.array(means + [
            resistance * mean + emf * step for mean, step in zip(means, travel[speed_rows])]))
        poses = _read_only(np.array(self._pose + self._true_pose))
        pose = poses[:3]
        if twist_rows is not None:
            true_twist, true_pose = body, poses[3:]
        else:
            true_twist, true_pose = odometry_twist, pose
        slip, loads, lifted = floor
        return PlantSample(
            self._step_index * period, speeds,
            self._measure(speeds) if self._noise_std > 0.0 else speeds, angles, currents,
            means_and_voltages[:n], means_and_voltages[n:], _read_only(result.limited),
            odometry_twist, pose, null, tripped, result.switches,
            energy[0], energy[1], energy[2], self._gear_loss_fraction * (energy[0] - energy[1]),
            kinetic, slip, loads, lifted, true_twist, true_pose)

    def _effect_floor_state(self, velocity: np.ndarray) -> Tuple[np.ndarray, np.ndarray, int]:
        """Return (slip [m/s], loads [N], lifted) of ``traction`` at the velocity states."""
        state = self._system.layout.zeros()
        state[self._system.layout.velocity] = velocity
        contact = self._contact.contact(state)
        return (_read_only(contact.slip), _read_only(contact.loads),
                int(np.count_nonzero(contact.lifted)))

    def _rigid_floor(self, speeds: np.ndarray,
                     rates: np.ndarray) -> Tuple[np.ndarray, np.ndarray, int]:
        """Return (zero slip, loads [N], lifted) of a no-slip model (``plant/loads.py``)."""
        loads, lifted = self._rigid_loads.loads(speeds, rates)
        return self._zeros, loads, lifted

    def _accumulate(self, result: StepResult) -> None:
        """Add each piece of a step to the energy books and move the pose along it."""
        energy = self._energy
        for piece in result.pieces:
            for index, value in enumerate(piece.integrals.tolist()):
                energy[index] += value
            end_twist = tuple(self._twist_map.dot(piece.speeds).tolist())
            forward, left, turn = self._twist_map.dot(piece.angle).tolist()
            self._pose = se2.advance_pose(self._pose, forward, left, turn, self._twist,
                                          end_twist, piece.duration)
            self._twist = end_twist

    def _measure(self, speeds: np.ndarray) -> np.ndarray:
        """Return ``speeds`` plus the encoder noise, read-only."""
        return _read_only(speeds + self._noise_std * self._rng.standard_normal(self._count))

    def _sample(self, commanded, tripped, currents, voltages, limited, twist, null, kinetic,
                switches, floor) -> PlantSample:
        speeds = self._speeds
        measured = self._measure(speeds) if self._noise_std > 0.0 else speeds
        energy = self._energy
        pose = _read_only(np.array(self._pose))
        slip, loads, lifted = floor
        if self._slipping:
            true_twist = self._velocity[self._twist_rows]
            true_pose = _read_only(np.array(self._true_pose))
        else:
            true_twist, true_pose = twist, pose
        return PlantSample(
            self._step_index * self._period, speeds, measured, self._angles, commanded,
            currents, voltages, limited, twist, pose, null, tripped, switches, energy[0],
            energy[1], energy[2], self._gear_loss_fraction * (energy[0] - energy[1]), kinetic,
            slip, loads, lifted, true_twist, true_pose)

    def _set_state(self, speeds: np.ndarray, angles: np.ndarray) -> None:
        """Store omega_w and theta as read-only views of one array [omega; theta]."""
        state = _read_only(np.concatenate([speeds, angles]))
        self._state = state
        self._speeds, self._angles = state[:self._count], state[self._count:]
