"""
The simulated plant: motor drivers, wheels and body of the robot (no ROS; numpy and scipy).

State: wheel speeds omega_w [rad/s], wheel angles theta [rad], the pose ``[x, y, psi]`` of
``base_link`` in ``odom`` (REP-103/105) and the simulated time. Input: one current command per
wheel [A], held for a fixed step of ``1 / plant.rate_hz`` (zero-order hold).

Motor driver (``plant.driver``)
    ``'voltage_limited'``, as a real driver with a current loop: the command is clamped to
    ``±motor.max_current``; the terminal voltage it needs, ``V = R j + K N omega`` (back-EMF
    of the geared motor, MODEL_NOTES E2), is clamped to ``±motor.supply_voltage``. A wheel
    whose voltage is clamped gets ``j = (±V_s - K N omega) / R``, i.e. it follows eq. (25).
    At low speed the plant is eq. (21) exactly. ``'ideal_current'``: eq. (21) with the clamped
    currents and no voltage limit.

Model (``plant.model``)
    ``'seed'``: eqs. (21)/(25) as the report has them, with E2's back-EMF. ``'rigid_body'``
    adds the velocity-product term of MODEL_NOTES E3, ``r (M⁺)ᵀ c(r M⁺ omega_w)``, to the left
    side of eq. (21).

Integration
    Each wheel is either current-driven or voltage-saturated at +V_s or -V_s; each pattern of
    these modes makes eq. (21) linear, ``omega' = A_p omega + B u_p`` with
    ``A_p = -H_j⁻¹ (C_j + (N² eta K² / R) S_p)``, ``B = k_j H_j⁻¹`` (eq. 26) and an effective
    current ``u_p`` (the command, or ``±V_s / R`` on a saturated wheel). The driver law is
    continuous in omega, so the trajectory is piecewise exponential with C¹ joints.

    * Seed model: the exact zero-order hold of ``[omega, theta]`` (Van Loan: one matrix
      exponential of ``[[A_p, 0, B], [I, 0, 0], [0, 0, 0]] h``), computed once per mode
      pattern and step size and cached, gives the wheel speeds and the exact wheel-angle
      increment; the energy integrals over the step are exact quadratic forms (Van Loan
      Gramians). A rigorous bound on how far omega can move within the step,
      ``|omega(t) - omega_0|∞ <= |omega'(0)|∞ t φ1(‖A‖∞ t)`` (as ``omega'(t) = e^{At}
      omega'(0)``), proves for almost every step that no wheel can change mode; then the
      step is two matrix-vector products of precomputed maps of ``[omega; theta; u; 1]``,
      one set per mode, and float arithmetic on the few scalars (pose, bound).
    * Otherwise the end state and the derivatives at both ends give a cubic Hermite
      interpolant of each wheel's distance to its mode boundary. If it (or the end state)
      leaves the mode, the first crossing is located on the exact solution (modal closed form
      of the mode's exponential) by Illinois regula falsi to 4 ulp of the step, the step is
      split there and continued in the new mode (up to :data:`MAX_SWITCHES_PER_STEP` times).
      No cubic spans more than :data:`EVENT_CHECK_INTERVAL` (1 ms): a longer seed piece is
      screened on a grid of the exact solution.
      Because the vector field is continuous at the boundary, an error ``δt`` in the switch
      time costs only ``O(δt²)``. A crossing and return within one check interval
      (h <= 1 ms) that the cubic misses changes the wheel's current by at most the cubic's
      error, ``h⁴ |omega⁽⁴⁾| / 384`` times K N / R, over at most h: a wheel-speed error below
      ``‖B‖∞ h⁵ |omega⁽⁴⁾| K N / (384 R)``. Measured: the same result at 1 kHz and at 2 Hz,
      within ~3e-11 (relative) of two independent tight ODE solutions.
    * Rigid-body model: the same mode logic; within each sub-step of at most
      ``max_substep`` (default 1 ms) an integrating-factor (Lawson) fourth-order Runge-Kutta
      scheme treats the linear part exactly (the same cached exponentials) and the
      velocity-product term as the only approximated part; the energy integrals use the same
      stages. Global error is O(h⁴) in the velocity-product term alone.
    * Pose: the body twist ``v_r = r M⁺ omega_w`` (eq. 7) integrated exactly over the step is
      ``r M⁺ Δtheta``; the pose moves on the SE(2) arc ``exp(r M⁺ Δtheta + (h²/12)[xi_0,
      xi_1])`` (first Magnus term plus the second Magnus term of a linearly varying twist).
      It is exact for a constant twist (a circle) and fourth order otherwise.

Safety and run time
    A command older than ``plant.command_timeout`` (simulated time), or none at all, means zero
    current (the watchdog). A command with the wrong length or a non-finite value raises
    :class:`PlantInputError` and changes nothing. :meth:`OmniPlant.reset` resets the physical
    state only (the simulated time stays monotonic); :meth:`OmniPlant.update_params` applies
    the parameters the schema marks writable without touching the state.
"""

from dataclasses import replace
import math
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np
from scipy.linalg import expm

from ssl_omni_control.model import se2
from ssl_omni_control.model.dynamics import back_emf_damping, OmniModel, velocity_product_body
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.plant.schema import PLANT_SCHEMA

#: Default longest sub-step of the rigid-body integrator [s].
DEFAULT_MAX_SUBSTEP = 1e-3
#: Longest interval [s] that one cubic Hermite screen of a driver-mode switch may span.
EVENT_CHECK_INTERVAL = 1e-3
#: At most this many located driver-mode switches per step (per sub-step of the rigid-body
#: model); the rest is then finished in the last mode (a guard that real inputs never reach).
MAX_SWITCHES_PER_STEP = 16
#: A wheel must cross its mode boundary by this fraction of V_s / (K N) to count as a switch
#: (absorbs rounding when several wheels switch at the same instant).
_BOUNDARY_TOLERANCE = 1e-12
#: Relative width of the bracket that ends the switch-time search.
_TIME_TOLERANCE = 4.0 * np.finfo(float).eps

_CURRENT, _VOLTAGE_HIGH, _VOLTAGE_LOW = 0, 1, -1
_FLOAT64 = np.dtype(np.float64)
_maximum = np.maximum.reduce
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
        ``[v, v_n, omega]`` in ``base_link`` at the end of the step [m/s, m/s, rad/s] (eq. 7).
    pose : ndarray, shape (3,)
        ``[x, y, psi]`` of ``base_link`` in ``odom`` [m, m, rad]; psi in [-pi, pi].
    null_space_speed : float
        ``|P omega_w|`` [rad/s]: wheel speed outside range(M) (MODEL_NOTES P2).
    watchdog_tripped : bool
        No valid command within ``plant.command_timeout``: the driver applied zero current.
    mode_switches : int
        Driver mode switches located inside the step.
    electrical_energy, copper_loss, friction_loss, gear_loss : float
        Energy [J] since the last reset: drawn from the supply ``∫ Σ V_i j_i dt``, lost in the
        windings ``∫ Σ R j_i² dt``, in viscous friction ``∫ B_eq |omega_w|² dt`` and in the
        gear ``(1 - eta) ∫ Σ K N omega_i j_i dt``.
    kinetic_energy : float
        ``½ v_rᵀ D v_r + ½ J_eq |omega_w|²`` = ``½ omega_wᵀ H_j omega_w`` [J] at the end of
        the step. With the reset value :attr:`OmniPlant.initial_kinetic_energy`, the books
        close: electrical = copper + friction + gear + (kinetic - initial).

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


class _Blocks(NamedTuple):
    """
    Where the outputs of the fast seed step are (see :meth:`OmniPlant._fast_step`).

    The step writes ``[pose; rows @ z]`` (rows of :meth:`OmniPlant._readout`) into one
    buffer. ``exported`` and ``scalars`` slice the buffer: the sample's arrays are views of
    one read-only copy of ``exported`` (the next eight fields slice that copy); ``scalars``
    (twist(h) to ``P omega(h)``) is read as floats, indexed by the last five fields.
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
    twist_end: slice
    twist_integral: slice
    rates: slice
    violations: slice
    null: slice


def _readout_blocks(n: int) -> _Blocks:
    """Return the blocks of the fast seed step of n wheels."""
    return _Blocks(exported=slice(0, 5 * n + 6), scalars=slice(5 * n + 3, 10 * n + 9),
                   pose=slice(0, 3), speeds=slice(3, n + 3), angles=slice(n + 3, 2 * n + 3),
                   state=slice(3, 2 * n + 3), applied=slice(2 * n + 3, 3 * n + 3),
                   voltages=slice(3 * n + 3, 4 * n + 3), commanded=slice(4 * n + 3, 5 * n + 3),
                   twist=slice(5 * n + 3, 5 * n + 6), twist_end=slice(0, 3),
                   twist_integral=slice(3, 6), rates=slice(6, 2 * n + 6),
                   violations=slice(2 * n + 6, 4 * n + 6), null=slice(4 * n + 6, 5 * n + 6))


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


def _phi_series(order: int) -> np.ndarray:
    """Coefficients of phi_order(x) = sum x^k / (k + order)!, highest power first."""
    return np.array([1.0 / math.factorial(k + order) for k in range(12)])[::-1]


_PHI1_SERIES, _PHI2_SERIES = _phi_series(1), _phi_series(2)


def _phi_functions(x: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return phi1 = (e^x - 1)/x and phi2 = (e^x - 1 - x)/x², to full precision at any x."""
    small = np.abs(x) < 0.1
    safe = np.where(small, 1.0, x)
    phi1 = np.where(small, np.polyval(_PHI1_SERIES, x), np.expm1(safe) / safe)
    phi2 = np.where(small, np.polyval(_PHI2_SERIES, x), (np.expm1(safe) - safe) / safe ** 2)
    return phi1, phi2


def _augmented_zoh(state: np.ndarray, inputs: np.ndarray, period: float) -> np.ndarray:
    """Return G, shape (2n, 2n): ``[omega(h); Δtheta] = G @ [omega(0); u]`` (Van Loan)."""
    n = state.shape[0]
    augmented = np.zeros((3 * n, 3 * n))
    augmented[:n, :n] = state
    augmented[:n, 2 * n:] = inputs
    augmented[n:2 * n, :n] = np.eye(n)
    exponential = expm(augmented * period)
    return np.block([[exponential[:n, :n], exponential[:n, 2 * n:]],
                     [exponential[n:2 * n, :n], exponential[n:2 * n, 2 * n:]]])


def _gramians(system: np.ndarray, weights: np.ndarray, period: float) -> np.ndarray:
    """
    Return ``W_k = ∫₀ʰ exp(Fᵀt) Q_k exp(Ft) dt`` for each of ``weights`` (k, m, m).

    One matrix exponential of ``[[-Fᵀ, Q_1 .. Q_k], [0, diag(F, .., F)]] h`` (Van Loan 1978):
    ``W_k = exp(Fh)ᵀ X_k`` with ``X_k`` the k-th block of the upper right corner.
    """
    count, size, _ = weights.shape
    big = np.zeros(((count + 1) * size, (count + 1) * size))
    big[:size, :size] = -system.T
    for k in range(count):
        big[:size, (k + 1) * size:(k + 2) * size] = weights[k]
        big[(k + 1) * size:(k + 2) * size, (k + 1) * size:(k + 2) * size] = system
    exponential = expm(big * period)
    transition = exponential[size:2 * size, size:2 * size]
    return np.stack([transition.T @ exponential[:size, (k + 1) * size:(k + 2) * size]
                     for k in range(count)])


class _Mode:
    """
    One driver pattern: each wheel current-driven (0) or saturated at +V_s (1) / -V_s (-1).

    Holds the linear system of the pattern and its discretizations, cached per step size.
    """

    def __init__(self, plant: 'OmniPlant', code: Tuple[int, ...]):
        self.code = code
        signs = np.array(code, dtype=float)
        self.saturated = _read_only(signs != 0.0)
        self.any_saturated = bool(self.saturated.any())
        self.keep = (~self.saturated).astype(float)
        self.offset = signs * plant._supply / plant._resistance
        self.emf_current = self.saturated * (plant._emf / plant._resistance)
        damping = plant._damping + plant._emf_damping * self.saturated
        self.state = -plant._inertia_inv * damping[np.newaxis, :]
        n = plant._count
        # F of z' = F z, z = [omega; u]: the mode's eq. (26) with a constant input.
        self.system = np.zeros((2 * n, 2 * n))
        self.system[:n, :n] = self.state
        self.system[:n, n:] = plant._input
        self.norm_state = float(np.abs(self.state).sum(axis=1).max())
        # Violation e of each wheel's mode (e > 0: left it), from d = omega - mid:
        # current |d| - hw, high hw - d, low d + hw.
        self.violation_linear = -signs
        self.violation_absolute = self.keep
        self.violation_constant = np.where(self.saturated, 1.0, -1.0) * plant._half_band
        self.power_weights = self._power_weights(plant)
        self._plant = plant
        self._cache: Dict[float, dict] = {}
        self._modal: Optional[Tuple[np.ndarray, ...]] = None
        #: (map, reach) of a full seed step, built on first use by OmniPlant._readout.
        self.readout: Optional[Tuple[np.ndarray, float]] = None

    def _power_weights(self, plant: 'OmniPlant') -> np.ndarray:
        """
        Return Q, shape (3, 2n, 2n): electrical, copper and friction power as zᵀ Q z.

        ``z = [omega; u]``; the applied current is ``j = u - S (K N / R) omega`` and the
        terminal voltage ``V = R j + K N omega``.
        """
        n = plant._count
        current = np.hstack([-np.diag(self.emf_current), np.eye(n)])
        voltage = plant._resistance * current + np.hstack([plant._emf * np.eye(n),
                                                           np.zeros((n, n))])
        electrical = 0.5 * (voltage.T @ current + current.T @ voltage)
        copper = plant._resistance * current.T @ current
        friction = np.zeros((2 * n, 2 * n))
        friction[:n, :n] = plant._damping * np.eye(n)
        return np.stack([electrical, copper, friction])

    def effective_input(self, currents: np.ndarray) -> np.ndarray:
        """Return u_p [A]: the command on current-driven wheels, ±V_s / R on saturated ones."""
        if not self.any_saturated:
            return currents
        return self.keep * currents + self.offset

    def violation(self, deviation: np.ndarray) -> np.ndarray:
        """Return e for d = omega - mid; e > 0 where a wheel has left this mode."""
        return (self.violation_linear * deviation
                + self.violation_absolute * np.abs(deviation) + self.violation_constant)

    def discretized(self, period: float) -> dict:
        """
        Return the cached exact discretization of this mode at ``period`` [s].

        ``zoh`` (2n, 2n) of :func:`_augmented_zoh` (and ``half_zoh`` at ``period / 2`` for
        the rigid-body model); ``gramians`` (3, 2n, 2n) of the power forms; ``reach`` of
        :meth:`reach`.
        """
        data = self._cache.get(period)
        if data is None:
            plant = self._plant
            data = {
                'zoh': _augmented_zoh(self.state, plant._input, period),
                'gramians': _gramians(self.system, self.power_weights, period),
                'reach': self.reach(period),
            }
            if plant._rigid:
                data['half_zoh'] = _augmented_zoh(self.state, plant._input, 0.5 * period)
            self._cache[period] = data
        return data

    def reach(self, period: float) -> float:
        """
        Return ``h φ1(‖A‖∞ h)`` [s]: ``|omega(t) - omega(0)|∞ <= |omega'(0)|∞ h φ1``.

        For ``t <= h``, since ``omega'(t) = e^{A t} omega'(0)`` and
        ``‖e^{A t}‖∞ <= e^{‖A‖∞ t}``.
        """
        growth = self.norm_state * period
        return period * (math.expm1(growth) / growth if growth > 0.0 else 1.0)

    def modal(self) -> Tuple[np.ndarray, ...]:
        """
        Return (V, V⁻¹, lambda, V⁻¹B): ``A = V diag(lambda) V⁻¹``, real lambda <= 0.

        ``A = -H⁻¹ C`` with H symmetric positive definite and C diagonal >= 0 is similar to
        the symmetric ``-H^-½ C H^-½``, so the decomposition is real and well conditioned.
        """
        if self._modal is None:
            plant = self._plant
            values, vectors = np.linalg.eigh(plant._inertia)
            root = vectors @ np.diag(np.sqrt(values)) @ vectors.T
            root_inv = vectors @ np.diag(1.0 / np.sqrt(values)) @ vectors.T
            damping = plant._damping + plant._emf_damping * self.saturated
            rates, basis = np.linalg.eigh(root_inv @ np.diag(damping) @ root_inv)
            right = root_inv @ basis
            left = basis.T @ root
            self._modal = (right, left, -rates, left @ plant._input)
        return self._modal

    def flow(self, period: float) -> np.ndarray:
        """Return the ``zoh`` of :meth:`discretized` for any ``period`` (modal form, no cache)."""
        right, left, rates, left_input = self.modal()
        phi1, phi2 = _phi_functions(rates * period)
        decay = np.exp(rates * period)
        one = period * phi1
        two = period * period * phi2
        n = self._plant._count
        zoh = np.empty((2 * n, 2 * n))
        zoh[:n, :n] = (right * decay) @ left
        zoh[:n, n:] = (right * one) @ left_input
        zoh[n:, :n] = (right * one) @ left
        zoh[n:, n:] = (right * two) @ left_input
        return zoh


class OmniPlant:
    """
    The simulated robot: driver, wheels and body, stepped at ``plant.rate_hz``.

    Parameters
    ----------
    params : OmniParams
        The plant's own configuration (it may differ from the controller's). ``params.plant``
        selects the model, the driver, the rate, the noise and the watchdog.
    model : OmniModel, optional
        The model of ``params`` if already built; it must have been built from ``params``.
    max_substep : float, optional
        Longest sub-step of the rigid-body integrator [s] (default 1 ms); unused by 'seed'.

    Raises
    ------
    ValueError
        If ``model`` does not belong to ``params`` or ``max_substep`` is not > 0.

    Notes
    -----
    :meth:`reset` resets the physical state only; the simulated time stays monotonic.

    """

    def __init__(self, params: OmniParams, *, model: Optional[OmniModel] = None,
                 max_substep: float = DEFAULT_MAX_SUBSTEP):
        """Build the plant at rest at the origin, time 0, with no command (see the class)."""
        if model is None:
            model = OmniModel(params)
        elif model.params != params:
            raise ValueError('model must be built from the same params as the plant')
        if not (isinstance(max_substep, (int, float)) and math.isfinite(max_substep)
                and max_substep > 0.0):
            raise ValueError(f'max_substep must be a finite number > 0 s, got {max_substep!r}')
        self._configure(params, model, max_substep)
        self._rng = np.random.default_rng(params.plant.noise_seed)
        self._step_index = 0
        self.reset()

    def _configure(self, params: OmniParams, model: OmniModel, max_substep: float) -> None:
        """Derive every constant and cache of the plant from its parameters."""
        self._params = params
        self._model = model
        self._max_substep = max_substep
        motor, plant = params.motor, params.plant
        self._count = n = model.wheel_count
        self._period = 1.0 / plant.rate_hz
        self._rigid = plant.model == 'rigid_body'
        self._ideal = plant.driver == 'ideal_current'
        self._resistance = motor.resistance
        self._emf = motor.torque_constant * motor.gear_ratio      # K N [V*s/rad]
        self._emf_damping = back_emf_damping(motor)                 # N² eta K² / R
        self._supply = motor.supply_voltage
        self._max_current = motor.max_current
        self._half_band = motor.supply_voltage / self._emf         # V_s / (K N) [rad/s]
        self._mid_factor = -motor.resistance / self._emf
        self._gear_loss_fraction = 1.0 - motor.gear_efficiency
        self._damping = model.B_eq
        self._inertia = np.array(model.H_j)
        self._inertia_inv = np.linalg.inv(self._inertia)
        self._input = model.k_j * self._inertia_inv                 # B of eq. (26)
        self._twist_map = model.wheel_radius * np.array(model.M_pinv)   # r M⁺, (3, n)
        self._projector = np.array(model.null_projector)
        self._mass, self._com_offset = params.robot.mass, params.robot.com_offset
        # omega' gets -H⁻¹ r (M⁺)ᵀ c(r M⁺ omega): E3 on the left side of eq. (21).
        self._product_map = -self._inertia_inv @ self._twist_map.T
        substeps = max(1, math.ceil(self._period / max_substep - 1e-9))
        self._substep = self._period / substeps
        self._substeps = substeps
        self._noise_std = plant.encoder_noise_std
        self._timeout_steps = plant.command_timeout / self._period - 1e-9
        self._modes: Dict[Tuple[int, ...], _Mode] = {}
        self._all_current = self._mode((_CURRENT,) * n)
        self._zeros = _read_only(np.zeros(n))
        self._no_command = [0.0] * n
        self._no_limits = _read_only(np.zeros(n, dtype=bool))
        self._shape = (n,)
        # z = [omega; theta; u; 1] of the fast seed step (the 1 carries the ±V_s / R of
        # saturated wheels), loaded through two views.
        self._z = np.zeros(3 * n + 1)
        self._z[3 * n] = 1.0
        self._z_state, self._z_input = self._z[:2 * n], self._z[2 * n:3 * n]
        # The buffer of the fast seed step: [pose; rows @ z] (see _Blocks), and its views.
        self._blocks = blocks = _readout_blocks(n)
        buffer = np.empty(3 + 10 * n + 6 + 4 * (3 * n + 1))
        self._buffer_pose, self._buffer_rows = buffer[:3], buffer[3:]
        self._buffer_exported = buffer[blocks.exported]
        self._buffer_scalars = buffer[blocks.scalars]
        self._buffer_quadratic = buffer[blocks.scalars.stop:].reshape(4, 3 * n + 1)
        self._last_mode = self._all_current
        if not self._rigid:
            self._readout(self._all_current)        # the usual mode, ready for the first step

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
            If any other robot, motor, wheel or plant parameter differs; nothing changes.

        """
        for section in ('robot', 'motor', 'wheel', 'plant'):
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
    def pose(self) -> np.ndarray:
        """Return the pose ``[x, y, psi]`` of ``base_link`` in ``odom`` [m, m, rad]."""
        return np.array(self._pose)

    @property
    def body_twist(self) -> np.ndarray:
        """Return the twist ``[v, v_n, omega]`` in ``base_link`` [m/s, m/s, rad/s] (eq. 7)."""
        return np.array(self._twist)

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
        continues its sequence.

        Parameters
        ----------
        wheel_speeds : sequence of float, shape (n,), optional
            Initial omega_w [rad/s].
        twist : sequence of float, shape (3,), optional
            Initial body twist ``[v, v_n, omega]`` [m/s, m/s, rad/s] instead of wheel speeds:
            ``omega_w = M v_r / r`` (eq. 6).
        wheel_angles : sequence of float, shape (n,), optional
            Initial theta [rad].
        pose : sequence of float, shape (3,), optional
            Initial ``[x, y, psi]`` in ``odom`` [m, m, rad].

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
        with np.errstate(over='ignore', invalid='ignore'):
            derived = [self._kinetic_energy(speeds), *(self._twist_map @ speeds),
                       *(self._projector @ speeds), *speeds]
        if not all(map(math.isfinite, derived)):
            raise PlantInputError('the initial state must have a finite kinetic energy (got '
                                  f'wheel speeds {np.asarray(speeds).tolist()} rad/s)')
        self._set_state(speeds, angles)
        self._pose = (float(start[0]), float(start[1]), se2.wrap_angle(float(start[2])))
        self._twist = tuple((self._twist_map @ speeds).tolist())
        self._command = None
        self._command_step = self._step_index
        self._energy = [0.0, 0.0, 0.0]
        self._initial_kinetic = self._kinetic_energy(speeds)
        return self._state_sample()

    def _state_sample(self) -> PlantSample:
        """Return a sample of the present state without stepping; zero command in force."""
        back_emf = self._emf * self._speeds
        if self._ideal:
            voltages, limited = back_emf, self._no_limits
        else:
            voltages = np.clip(back_emf, -self._supply, self._supply)
            limited = _read_only(np.abs(back_emf) > self._supply)
        currents = (voltages - back_emf) / self._resistance
        null_speeds = self._projector @ self._speeds
        return self._sample(self._zeros, True, _read_only(currents), _read_only(voltages),
                            limited, _read_only(np.array(self._twist)),
                            math.sqrt(null_speeds @ null_speeds), self._initial_kinetic, 0)

    # -- stepping ------------------------------------------------------------------------

    def step(self) -> PlantSample:
        """Advance one fixed step of ``1 / plant.rate_hz`` and return the new sample."""
        command = self._command
        tripped = command is None or (self._step_index - self._command_step
                                      >= self._timeout_steps)
        if tripped:
            command = self._no_command      # the watchdog: zero current
        if self._rigid:
            return self._general_step(command, tripped)
        self._z_state[...] = self._state
        self._z_input[...] = command
        # A fast step in the mode that no wheel can leave within the step: first the mode
        # of the last step (saturated ones at top speed), then all current-driven, then the
        # mode the wheels are in now. Modes are disjoint, so the order changes no result.
        last, all_current = self._last_mode, self._all_current
        sample = self._fast_step(last, tripped)
        if sample is None and last is not all_current:
            sample = self._fast_step(all_current, tripped)
        if sample is None:
            mode = self._mode(self._classify(self._speeds, self._drive(np.array(command))))
            if mode is not all_current and mode is not last:
                sample = self._fast_step(mode, tripped)
        if sample is None:
            sample = self._general_step(command, tripped)
        return sample

    def _drive(self, currents: np.ndarray) -> dict:
        """Return a clamped command [A] with ``mid`` [rad/s] (d = omega - mid, V = K N d)."""
        return {'currents': currents, 'mid': currents * self._mid_factor}

    def _mode(self, code: Tuple[int, ...]) -> _Mode:
        mode = self._modes.get(code)
        if mode is None:
            mode = self._modes[code] = _Mode(self, code)
        return mode

    def _classify(self, speeds: np.ndarray, drive: dict) -> Tuple[int, ...]:
        if self._ideal:
            return self._all_current.code
        deviation = speeds - drive['mid']
        return tuple(((deviation > self._half_band).astype(int)
                      - (deviation < -self._half_band)).tolist())

    def _readout(self, mode: _Mode) -> Tuple[np.ndarray, float]:
        """
        Return (rows, reach) of one full seed step in ``mode``: every output as rows @ z.

        ``z = [omega; theta; u; 1]``, shape (m,), m = 3n + 1, with u the command; the mode's
        effective input is ``u_p = keep u + offset`` (:meth:`_Mode.effective_input`). Rows
        (exact), shape (10n + 6 + 4m, m), in the order of :class:`_Blocks`: omega(h),
        theta(h) = theta + Δtheta, mean current, mean voltage, u itself (the commanded
        currents the sample reports), twist(h), ∫twist, ±omega'(0) (their max is
        ``|omega'(0)|∞``), each wheel's violation e of the mode as the larger of two rows
        (:meth:`_Mode.violation` with ``|d| = max(d, -d)``, d = ``omega + (R / K N) u`` =
        omega - mid), ``P omega(h)``
        (as a quadratic form, ``|P omega|²`` would lose its digits when u_p = ±V_s / R); then
        the quadratic forms Q_k of the electrical, copper and friction energy and the kinetic
        energy at h, m rows each: the block of Q_k gives ``Q_k z``, the energy is ``zᵀ Q_k z``.
        ``reach`` is :meth:`_Mode.reach` of the step.
        """
        if mode.readout is not None:
            return mode.readout
        n, period = self._count, self._period
        data = mode.discretized(period)
        size = 3 * n + 1
        identity = np.eye(n)
        # [omega; u_p] = effective @ z: entries 0 and 1 (and the offsets), so the rows of a
        # current-driven mode are those of the zoh exactly.
        effective = np.zeros((2 * n, size))
        effective[:n, :n] = identity
        effective[n:, 2 * n:3 * n] = np.diag(mode.keep)
        effective[n:, 3 * n] = mode.offset
        zoh = data['zoh'] @ effective
        speed, angle = zoh[:n], zoh[n:]
        current = -(mode.emf_current[:, np.newaxis] / period) * angle + effective[n:]
        voltage = self._resistance * current + (self._emf / period) * angle
        theta = angle.copy()
        theta[:, n:2 * n] += identity
        rate = mode.system[:n] @ effective
        deviation = np.zeros((n, size))
        deviation[:, :n] = identity
        deviation[:, 2 * n:3 * n] = (self._resistance / self._emf) * identity
        constant = np.zeros((n, size))
        constant[:, 3 * n] = mode.violation_constant
        linear = mode.violation_linear[:, np.newaxis]
        absolute = mode.violation_absolute[:, np.newaxis]
        violation = [(linear + absolute) * deviation + constant,
                     (linear - absolute) * deviation + constant]
        kinetic = 0.5 * speed.T @ self._inertia @ speed
        quadratic = [effective.T @ gramian @ effective for gramian in data['gramians']]
        command = np.zeros((n, size))
        command[:, 2 * n:3 * n] = identity
        rows = np.vstack([speed, theta, current, voltage, command, self._twist_map @ speed,
                          self._twist_map @ angle, rate, -rate] + violation
                         + [self._projector @ speed] + quadratic + [kinetic])
        mode.readout = (_read_only(rows), data['reach'])
        return mode.readout

    def _fast_step(self, mode: _Mode, tripped: bool) -> Optional[PlantSample]:
        """
        Take a seed step in ``mode`` from the loaded z if no wheel can leave it, else None.

        The step is exact when each wheel's distance to its mode boundary, ``-e``, exceeds
        ``|omega'(0)|∞ h φ1(‖A‖∞ h)``, a bound on ``|omega(t) - omega(0)|∞`` over the step
        because ``omega'(t) = e^{A t} omega'(0)``. The ideal driver has one mode.
        """
        rows, reach = mode.readout if mode.readout is not None else self._readout(mode)
        z = self._z
        # Every linear output of the step and the Q_k z at once (the ndarray method: no
        # __array_function__ dispatch), then the no-switch bound on the floats.
        rows.dot(z, out=self._buffer_rows)
        (_, _, pose, speeds, angles, state, applied, voltages, commanded, twist_rows, twist_end,
         twist_integral, rates, violations, null) = self._blocks
        scalars = self._buffer_scalars.tolist()
        # -max(violations): the least distance of a wheel to its mode boundary [rad/s];
        # max(rates) = |omega'(0)|∞.
        if not self._ideal and not -max(scalars[violations]) > max(scalars[rates]) * reach:
            return None
        electrical, copper, friction, kinetic = self._buffer_quadratic.dot(z).tolist()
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
        # As _sample, inline: this is the hot path.
        return PlantSample(
            self._step_index * self._period, wheel_speeds,
            self._measure(wheel_speeds) if self._noise_std > 0.0 else wheel_speeds,
            wheel_angles, out[commanded], out[applied], out[voltages], mode.saturated,
            out[twist_rows], out[pose], math.hypot(*scalars[null]), tripped, 0, energy[0],
            energy[1], energy[2], self._gear_loss_fraction * (energy[0] - energy[1]), kinetic)

    def _measure(self, speeds: np.ndarray) -> np.ndarray:
        """Return ``speeds`` plus the encoder noise, read-only."""
        return _read_only(speeds + self._noise_std * self._rng.standard_normal(self._count))

    def _sample(self, commanded, tripped, currents, voltages, limited, twist, null, kinetic,
                switches) -> PlantSample:
        speeds = self._speeds
        measured = self._measure(speeds) if self._noise_std > 0.0 else speeds
        energy = self._energy
        pose = _read_only(np.array(self._pose))
        return PlantSample(
            self._step_index * self._period, speeds, measured, self._angles, commanded,
            currents, voltages, limited, twist, pose, null, tripped, switches, energy[0],
            energy[1], energy[2], self._gear_loss_fraction * (energy[0] - energy[1]), kinetic)

    def _set_state(self, speeds: np.ndarray, angles: np.ndarray) -> None:
        """Store omega_w and theta as read-only views of one array [omega; theta]."""
        state = _read_only(np.concatenate([speeds, angles]))
        self._state = state
        self._speeds, self._angles = state[:self._count], state[self._count:]

    def _general_step(self, command: List[float], tripped: bool) -> PlantSample:
        """Integrate a step with possible mode switches, or of the rigid-body model."""
        n = self._count
        currents = _read_only(np.array(command))
        drive = self._drive(currents)
        speeds = self._speeds
        totals = {'angle': np.zeros(n), 'current': np.zeros(n), 'limited': np.zeros(n, bool),
                  'switches': 0}
        if self._rigid:
            for _ in range(self._substeps):
                speeds = self._advance_interval(speeds, drive, self._substep, totals)
        else:
            speeds = self._advance_interval(speeds, drive, self._period, totals)
        self._last_mode = totals['mode']
        period = self._period
        self._set_state(speeds, self._angles + totals['angle'])
        self._step_index += 1
        mean_currents = totals['current'] / period
        mean_voltages = self._resistance * mean_currents + self._emf * totals['angle'] / period
        null_speeds = self._projector @ speeds
        null = math.sqrt(null_speeds @ null_speeds)
        return self._sample(currents, tripped, _read_only(mean_currents),
                            _read_only(mean_voltages), _read_only(totals['limited']),
                            _read_only(np.array(self._twist)), null,
                            self._kinetic_energy(speeds), totals['switches'])

    def _advance_interval(self, speeds: np.ndarray, drive: dict, span: float,
                          totals: dict) -> np.ndarray:
        """
        Integrate over ``span`` [s] (a step or a rigid-body sub-step), split at mode switches.

        Accumulates angle, current, energy and pose in ``totals`` and the plant.
        """
        mode = self._mode(self._classify(speeds, drive))
        elapsed = 0.0
        switches = 0
        while True:
            remaining = span - elapsed
            cached = elapsed == 0.0
            inputs = mode.effective_input(drive['currents'])
            piece = self._propagate(mode, speeds, inputs, remaining, cached)
            switch = None
            if not self._ideal and switches < MAX_SWITCHES_PER_STEP:
                switch = self._first_switch(mode, speeds, inputs, drive, remaining, piece)
            if switch is not None:
                duration, wheel, target = switch
                piece = self._propagate(mode, speeds, inputs, duration, False)
            else:
                duration = remaining
            self._accumulate(mode, inputs, piece, duration, totals)
            speeds = piece['speeds']
            if switch is None:
                totals['mode'] = mode
                return speeds
            elapsed += duration
            switches += 1
            totals['switches'] += 1
            code = list(self._classify(speeds, drive))
            code[wheel] = target
            mode = self._mode(tuple(code))

    def _accumulate(self, mode: _Mode, inputs: np.ndarray, piece: dict, duration: float,
                    totals: dict) -> None:
        """Add one piece of a step to the totals, the energy books and the pose."""
        angle = piece['angle']
        totals['angle'] += angle
        totals['current'] += inputs * duration - mode.emf_current * angle
        totals['limited'] |= mode.saturated
        for index, value in enumerate(piece['energy'].tolist()):
            self._energy[index] += value
        end_twist = tuple((self._twist_map @ piece['speeds']).tolist())
        forward, left, turn = (self._twist_map @ angle).tolist()
        self._pose = se2.advance_pose(self._pose, forward, left, turn, self._twist, end_twist,
                                      duration)
        self._twist = end_twist

    def _propagate(self, mode: _Mode, speeds: np.ndarray, inputs: np.ndarray, period: float,
                   cached: bool, *, energy: bool = True) -> dict:
        """
        Integrate one mode over ``period`` [s] from ``speeds``; ``cached``: the full step.

        Returns speeds and Δtheta at the end, the energy integrals (electrical, copper,
        friction) and, for the switch test, the derivatives of omega at both ends.
        """
        if self._rigid:
            return self._lawson_step(mode, speeds, inputs, period, cached, energy=energy)
        stimulus = np.concatenate([speeds, inputs])
        if cached:
            data = mode.discretized(period)
            zoh, gramians = data['zoh'], data['gramians']
        else:
            zoh = mode.flow(period)
            gramians = _gramians(mode.system, mode.power_weights, period) if energy else None
        result = zoh @ stimulus
        n = self._count
        end = result[:n]
        piece = {'speeds': end, 'angle': result[n:],
                 'start_rate': mode.state @ speeds + self._input @ inputs,
                 'end_rate': mode.state @ end + self._input @ inputs}
        if gramians is not None:
            piece['energy'] = (gramians @ stimulus) @ stimulus
        return piece

    # -- the rigid-body model ------------------------------------------------------------

    def _velocity_product(self, speeds: np.ndarray) -> np.ndarray:
        """Return -H_j⁻¹ r (M⁺)ᵀ c(r M⁺ omega_w) [rad/s²] (MODEL_NOTES E3)."""
        product = velocity_product_body(self._twist_map @ speeds, self._mass,
                                        self._com_offset)
        return self._product_map @ product

    def _lawson_step(self, mode: _Mode, speeds: np.ndarray, inputs: np.ndarray, period: float,
                     cached: bool, *, energy: bool = True) -> dict:
        """
        One integrating-factor RK4 step of the rigid-body model in one driver mode.

        ``y' = A y + B u + N(y)``: the affine part is the exact flow ``Φ_t``, RK4 is applied
        to ``w = Φ_{-t}(y)``, so only the velocity-product term N is approximated (O(h⁵)
        locally). Energies use the RK4 weights on the stage states.
        """
        n = self._count
        if cached:
            data = mode.discretized(period)
            full, half = data['zoh'], data['half_zoh']
        else:
            full, half = mode.flow(period), mode.flow(0.5 * period)
        stimulus = np.concatenate([speeds, inputs])
        full_free = full @ stimulus
        half_free = half @ stimulus
        half_transition = half[:n, :n]
        k1 = self._velocity_product(speeds)
        stage2 = half_free[:n] + (0.5 * period) * (half_transition @ k1)
        k2 = self._velocity_product(stage2)
        stage3 = half_free[:n] + (0.5 * period) * k2
        k3 = self._velocity_product(stage3)
        stage4 = full_free[:n] + period * (half_transition @ k3)
        k4 = self._velocity_product(stage4)
        result = full_free + (period / 6.0) * (full[:, :n] @ k1 + 2.0 * (half[:, :n] @ (k2 + k3)))
        result[:n] += (period / 6.0) * k4
        end = result[:n]
        piece = {'speeds': end, 'angle': result[n:]}
        if not self._ideal:
            forcing = self._input @ inputs
            piece['start_rate'] = mode.state @ speeds + forcing + k1
            piece['end_rate'] = mode.state @ end + forcing + self._velocity_product(end)
        if energy:
            stages = np.empty((2 * n, 4))
            stages[n:] = inputs[:, np.newaxis]
            stages[:n, 0], stages[:n, 1], stages[:n, 2], stages[:n, 3] = (speeds, stage2,
                                                                          stage3, stage4)
            powers = np.einsum('kij,is,js->ks', mode.power_weights, stages, stages)
            piece['energy'] = powers @ np.array([1.0, 2.0, 2.0, 1.0]) * (period / 6.0)
        return piece

    # -- driver mode switches ------------------------------------------------------------

    def _first_switch(self, mode: _Mode, speeds: np.ndarray, inputs: np.ndarray,
                      drive: dict, period: float,
                      piece: dict) -> Optional[Tuple[float, int, int]]:
        """
        Return (time, wheel, new mode) of the first driver switch in the piece, or None.

        Screens each wheel with the cubic Hermite interpolant of its distance to the mode
        boundary (values and derivatives at both ends of each check interval of at most
        :data:`EVENT_CHECK_INTERVAL`), then locates the crossing on the integrator's own
        solution.
        """
        if not self._rigid:
            margin = -_maximum(mode.violation(speeds - drive['mid']))
            if margin > _maximum(np.abs(piece['start_rate'])) * mode.reach(period):
                return None
        count = math.ceil(period / EVENT_CHECK_INTERVAL - 1e-9)
        if self._rigid or count <= 1:
            # One interval: the piece itself (a rigid-body piece is at most one sub-step).
            times = np.array([0.0, period])
            values = np.column_stack([speeds, piece['speeds']])
            rates = np.column_stack([piece['start_rate'], piece['end_rate']])
        else:
            # A long seed piece: the exact solution on a grid, so that no cubic spans more
            # than EVENT_CHECK_INTERVAL.
            times = np.linspace(0.0, period, count + 1)
            values, rates = self._seed_samples(mode, speeds, inputs, times)
            values[:, -1] = piece['speeds']
        tolerance = _BOUNDARY_TOLERANCE * self._half_band
        deviation = values - drive['mid'][:, np.newaxis]
        # Hermite slopes of each interval k: omega' at both ends times its length.
        lengths = np.diff(times)
        slopes = (rates[:, :-1] * lengths, rates[:, 1:] * lengths)
        violation = mode.violation_linear[:, np.newaxis] * deviation + (
            mode.violation_absolute[:, np.newaxis] * np.abs(deviation)
            + mode.violation_constant[:, np.newaxis])
        # The cubic is the chord plus at most (4/27)(|m0| + |m1|); the violation is convex
        # and 1-Lipschitz in d, so this bounds it on the whole cubic of each interval.
        bound = (np.maximum(violation[:, :-1], violation[:, 1:])
                 + (4.0 / 27.0) * (np.abs(slopes[0]) + np.abs(slopes[1])))
        for interval in np.flatnonzero(_maximum(bound, axis=0) > tolerance).tolist():
            switch = self._switch_in_interval(mode, speeds, inputs, drive, times, values,
                                              deviation, slopes, interval, tolerance)
            if switch is not None:
                if switch[0] >= period * (1.0 - _TIME_TOLERANCE):
                    return None
                return switch
        return None

    def _switch_in_interval(self, mode: _Mode, speeds: np.ndarray, inputs: np.ndarray,
                            drive: dict, times: np.ndarray, values: np.ndarray,
                            deviation: np.ndarray, slopes: Tuple[np.ndarray, np.ndarray],
                            interval: int, tolerance: float) -> Optional[Tuple[float, int, int]]:
        """Return the first switch inside check interval ``interval`` (see _first_switch)."""
        start_time, end_time = float(times[interval]), float(times[interval + 1])
        half_band = self._half_band
        best = None
        for wheel, state in enumerate(mode.code):
            cubic = _HermiteCubic(float(deviation[wheel, interval]),
                                  float(deviation[wheel, interval + 1]),
                                  float(slopes[0][wheel, interval]),
                                  float(slopes[1][wheel, interval]))
            if state == _CURRENT:
                limits = ((1.0, half_band, _VOLTAGE_HIGH), (-1.0, half_band, _VOLTAGE_LOW))
            elif state == _VOLTAGE_HIGH:
                limits = ((-1.0, -half_band, _CURRENT),)
            else:
                limits = ((1.0, -half_band, _CURRENT),)
            for direction, level, target in limits:
                # Crossed when direction * d - level > tolerance; try the cubic's extrema
                # beyond the boundary in order, then the end of the interval.
                for fraction in cubic.exceeding(direction, level + tolerance):
                    end_value = (float(values[wheel, interval + 1]) if fraction == 1.0
                                 else None)
                    candidate = self._locate(
                        mode, speeds, inputs, wheel, direction, level + tolerance,
                        float(drive['mid'][wheel]), start_time,
                        float(values[wheel, interval]),
                        start_time + fraction * (end_time - start_time), end_value)
                    if candidate is not None:
                        if best is None or candidate < best[0]:
                            best = (candidate, wheel, target)
                        break
        return best

    def _seed_samples(self, mode: _Mode, speeds: np.ndarray, inputs: np.ndarray,
                      times: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return omega(t) and omega'(t), shape (n, len(times)), of a seed mode (exact)."""
        right, left, rates, left_input = mode.modal()
        exponents = np.outer(rates, times)
        phi1, _ = _phi_functions(exponents)
        modal = (np.exp(exponents) * (left @ speeds)[:, np.newaxis]
                 + times * phi1 * (left_input @ inputs)[:, np.newaxis])
        values = right @ modal
        return values, mode.state @ values + (self._input @ inputs)[:, np.newaxis]

    def _locate(self, mode: _Mode, speeds: np.ndarray, inputs: np.ndarray, wheel: int,
                direction: float, level: float, mid: float, lower: float, lower_value: float,
                upper: float, upper_value: Optional[float]) -> Optional[float]:
        """
        Return the first time [s] in (lower, upper] with direction * (omega_i - mid) > level.

        Illinois regula falsi over the mode's exact (seed) or RK4 (rigid-body) solution from
        ``speeds`` at time 0; the returned time is on the crossed side, within 4 ulp (of the
        piece length) of the crossing. ``lower_value`` and ``upper_value`` (if known) are
        omega_i there. None if the solution has not crossed at ``upper`` (the cubic's false
        alarm).
        """
        speed = self._speed_function(mode, speeds, inputs, wheel)

        def excess(time: float) -> float:
            return direction * (speed(time) - mid) - level

        low, high = lower, upper
        f_low = direction * (lower_value - mid) - level
        f_high = (direction * (upper_value - mid) - level if upper_value is not None
                  else excess(high))
        if f_high <= 0.0:
            return None
        if f_low > 0.0:
            return low
        side = 0
        width = _TIME_TOLERANCE * max(upper, EVENT_CHECK_INTERVAL)
        for _ in range(200):
            if high - low <= width:
                break
            guess = (low * f_high - high * f_low) / (f_high - f_low)
            if not low < guess < high:
                guess = 0.5 * (low + high)
            value = excess(guess)
            if value > 0.0:
                high, f_high = guess, value
                if side == 1:
                    f_low *= 0.5
                side = 1
            else:
                low, f_low = guess, value
                if side == -1:
                    f_high *= 0.5
                side = -1
        return high

    def _speed_function(self, mode: _Mode, speeds: np.ndarray, inputs: np.ndarray,
                        wheel: int):
        """Return t ↦ omega_i(t) on the mode's solution from ``speeds`` (any t in the piece)."""
        if self._rigid:
            def rigid_speed(time: float) -> float:
                if time <= 0.0:
                    return float(speeds[wheel])
                return float(self._lawson_step(mode, speeds, inputs, time, False,
                                               energy=False)['speeds'][wheel])
            return rigid_speed
        right, left, rates, left_input = mode.modal()
        initial = left @ speeds
        forcing = left_input @ inputs
        row = right[wheel]

        def exact_speed(time: float) -> float:
            phi1, _ = _phi_functions(rates * time)
            return float(row @ (np.exp(rates * time) * initial + time * phi1 * forcing))
        return exact_speed

    def _kinetic_energy(self, speeds: np.ndarray) -> float:
        """Return ½ omega_wᵀ H_j omega_w = ½ v_rᵀ D v_r + ½ J_eq |omega_w|² [J]."""
        return 0.5 * float(speeds @ self._inertia @ speeds)


class _HermiteCubic:
    """The cubic p(s), s in [0, 1], with p(0), p(1), p'(0), p'(1) given."""

    def __init__(self, start: float, end: float, start_slope: float, end_slope: float):
        self.coefficients = (start, start_slope,
                             3.0 * (end - start) - 2.0 * start_slope - end_slope,
                             2.0 * (start - end) + start_slope + end_slope)

    def value(self, s: float) -> float:
        """Return p(s)."""
        c0, c1, c2, c3 = self.coefficients
        return c0 + s * (c1 + s * (c2 + s * c3))

    def stationary_points(self) -> List[float]:
        """Return the s in (0, 1) where p'(s) = 0, ascending."""
        _, c1, c2, c3 = self.coefficients
        a, b, c = 3.0 * c3, 2.0 * c2, c1
        if abs(a) < 1e-300:
            roots = [-c / b] if abs(b) > 1e-300 else []
        else:
            discriminant = b * b - 4.0 * a * c
            if discriminant < 0.0:
                roots = []
            else:
                root = math.sqrt(discriminant)
                q = -0.5 * (b + math.copysign(root, b))
                roots = [q / a] + ([c / q] if q != 0.0 else [])
        return sorted(s for s in roots if 0.0 < s < 1.0)

    def exceeding(self, direction: float, level: float) -> List[float]:
        """Return the extrema in (0, 1), and 1, at which direction * p > level, ascending."""
        return [s for s in self.stationary_points() + [1.0] if direction * self.value(s) > level]
