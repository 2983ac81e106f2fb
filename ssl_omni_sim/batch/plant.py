"""
Every plant model of N robots at once: ``seed``, ``rigid_body`` and ``traction`` (numpy).

Robot ``i`` of the batch is :class:`~ssl_omni_sim.plant.omni_plant.OmniPlant` of
``params[i]``, any robot, motor or wheel value per robot, a common wheel count n and plant
rate. Per step, for the whole batch, one array operation per term:

======================= ============================================== =================
state                   wheel speeds omega_w (N, n), angles theta       rad/s, rad
                        (N, n), pose [x, y, psi] (N, 3), energy books   m, m, rad; J
                        (``traction``: the body twist (N, 3) and the    m/s, rad/s
                        true pose (N, 3) too)
input                   current command (N, n), clamped to              A
                        ±motor.max_current, zero after
                        ``plant.command_timeout`` (the watchdog)
output                  :class:`BatchSample`
======================= ============================================== =================

In the current-driven mode (every wheel of ``ideal_current``, and of ``voltage_limited``
while no terminal voltage reaches the supply) a step is the exact ZOH of eq. (26),
``[omega(h); Δtheta] = G [omega(0); u]`` with G of :func:`batched_augmented_zoh`, the
electrical and copper energy exact closed forms of the constant current, and the pose the
SE(2) update of :func:`~ssl_omni_control.model.se2.advance_pose` (:func:`advance_poses`).
A ``voltage_limited`` robot whose step the single plant's bound cannot prove free of a
driver mode switch (``|d|∞ + |omega'(0)|∞ h φ1(‖A‖∞ h) >= V_s / (K N)``, d = omega + R u /
(K N); :mod:`ssl_omni_sim.plant.integrators.exact`) is stepped alone by the single plant's
own :class:`~ssl_omni_sim.plant.integrators.exact.ExactIntegrator`, switches located inside
the step: the same integrator, not a second one.

``seed`` with dry friction (``motor.coulomb_friction``, ``wheel.coulomb_friction`` > 0,
``T_c tanh(omega / plant.coulomb_speed)``) and ``rigid_body`` (Newton-Euler with the CM
offset: the velocity-product term of MODEL_NOTES E3) are not linear per mode; the single
plant integrates them with its general integrator (integrating-factor RK4, Lawson), and the
batch with the same scheme vectorised, :class:`~ssl_omni_sim.batch.general.BatchGeneral`
(a robot whose step may switch a driver mode again stepped alone on its own single-robot
integrator). A batch with any such robot steps every robot that way (a ``seed`` robot
without dry friction then has a zero remainder: its step is the exact ZOH again).

``traction`` (wheels and body coupled by the floor's contact forces, the normal loads
solved with the accelerations, roller friction, lift-off, dry friction) is the single
plant's ROS2 step on its fused law, vectorised with each robot's own adaptive sub-steps:
:class:`~ssl_omni_sim.batch.traction.BatchTraction`. Its sample carries the slip speeds,
normal loads, lifted wheels and the true twist and pose. A batch that mixes ``traction``
robots with others steps them as two batches, one per integrator, and merges the samples.
"""

import math
from typing import Dict, List, NamedTuple, Optional, Sequence

import numpy as np
from scipy.linalg import expm

from ssl_omni_control.model import se2
from ssl_omni_control.model.dynamics import coulomb_torque, OmniModel
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.batch.general import BatchGeneral
from ssl_omni_sim.batch.traction import BatchTraction
from ssl_omni_sim.plant.effects import plant_effects
from ssl_omni_sim.plant.integrators.exact import exact_applies, ExactIntegrator
from ssl_omni_sim.plant.integrators.general import GeneralIntegrator
from ssl_omni_sim.plant.omni_plant import DEFAULT_MAX_SUBSTEP, DEFAULT_TOLERANCE
from ssl_omni_sim.plant.system import EffectSum

#: Steps of encoder noise drawn at a time from each robot's generator (the stream is the
#: single plant's: ``standard_normal(n)`` k times equals ``standard_normal((k, n))``).
NOISE_BLOCK = 256
#: Below this |angle| [rad] the arc functions use their series (as :mod:`se2`).
_SERIES_ANGLE = 1e-3


class BatchError(ValueError):
    """A batch that cannot be built: empty, mixed wheel counts or rates, a feature not batched."""


class BatchSample(NamedTuple):
    """
    The batch after one plant step (arrays owned by the plant: copy what you keep).

    Attributes
    ----------
    wheel_speeds, measured_wheel_speeds : ndarray, shape (N, n)
        True omega_w and omega_w plus the encoder noise [rad/s].
    applied_currents : ndarray, shape (N, n)
        Mean current the driver applied over the step [A].
    voltage_limited : ndarray of bool, shape (N,)
        Any wheel of the robot was voltage-saturated in the step.
    body_twist : ndarray, shape (N, 3)
        ``r M⁺ omega_w`` in base_link (eq. 7) [m/s, m/s, rad/s].
    pose : ndarray, shape (N, 3)
        [x, y, psi] in odom [m, m, rad], psi in [-pi, pi].
    null_space_speed : ndarray, shape (N,)
        ``|P omega_w|`` [rad/s] (MODEL_NOTES P2).
    electrical_energy, copper_loss : ndarray, shape (N,)
        Energy since the reset [J].
    slip_speeds : ndarray, shape (N, n)
        ``s = r omega_w - M v_r`` [m/s] with v_r the body's own twist (``traction``); zero
        on the no-slip models.
    true_twist, true_pose : ndarray, shape (N, 3)
        The body's own twist (base_link) and pose (odom): ``traction``'s body states and
        their integral; ``body_twist`` and ``pose`` themselves without slip.
    normal_loads : ndarray, shape (N, n), or None
        Normal loads [N], clamped at zero, solved with the contact forces (``traction``);
        None on a batch of no-slip models (not batched), NaN for those in a mixed batch.
    lifted_wheels : ndarray of int, shape (N,)
        Wheels whose load was clamped at zero (zero on the no-slip models).

    """

    wheel_speeds: np.ndarray
    measured_wheel_speeds: np.ndarray
    applied_currents: np.ndarray
    voltage_limited: np.ndarray
    body_twist: np.ndarray
    pose: np.ndarray
    null_space_speed: np.ndarray
    electrical_energy: np.ndarray
    copper_loss: np.ndarray
    slip_speeds: np.ndarray
    true_twist: np.ndarray
    true_pose: np.ndarray
    normal_loads: Optional[np.ndarray]
    lifted_wheels: np.ndarray


def wheel_state_space(models: Sequence[OmniModel]):
    """
    Return (A, B), shapes (N, n, n): eq. (26) for current input, ``A = -H_j⁻¹ C_j``.

    ``B = k_j H_j⁻¹`` with H_j = H_r + J_eq I and C_j = B_eq I of eq. (21): the dynamics of
    ``seed`` with every wheel current-driven.
    """
    inertia = np.stack([model.H_j for model in models])
    inverse = np.linalg.inv(inertia)
    damping = np.array([model.B_eq for model in models])
    gain = np.array([model.k_j for model in models])
    return -damping[:, None, None] * inverse, gain[:, None, None] * inverse


def batched_augmented_zoh(state: np.ndarray, inputs: np.ndarray, period) -> np.ndarray:
    """
    Return G, shape (N, 2n, 2n): ``[omega(h); Δtheta] = G [omega(0); u]`` per robot.

    Van Loan's block exponential, as :func:`~ssl_omni_sim.plant.linear.augmented_zoh`, of
    ``[[A, 0, B], [I, 0, 0], [0, 0, 0]] h`` for the whole batch in one ``expm`` call; h
    [s] is one step for all, or one per robot, shape (N,).
    """
    count, n = state.shape[0], state.shape[1]
    augmented = np.zeros((count, 3 * n, 3 * n))
    augmented[:, :n, :n] = state
    augmented[:, :n, 2 * n:] = inputs
    augmented[:, n:2 * n, :n] = np.eye(n)
    exponential = expm(augmented * np.reshape(period, (-1, 1, 1)))
    flow = np.empty((count, 2 * n, 2 * n))
    flow[:, :, :n] = exponential[:, :2 * n, :n]
    flow[:, :, n:] = exponential[:, :2 * n, 2 * n:]
    return flow


def arc_coefficients(angle: np.ndarray):
    """Return ``sin(a)/a`` and ``(1 - cos(a))/a`` elementwise (:func:`se2.arc_coefficients`)."""
    square = angle * angle
    small = np.abs(angle) < _SERIES_ANGLE
    safe = np.where(small, 1.0, angle)
    sine = np.where(small, 1.0 - square / 6.0 + square * square / 120.0, np.sin(safe) / safe)
    cosine = np.where(small, angle / 2.0 - angle * square / 24.0, (1.0 - np.cos(safe)) / safe)
    return sine, cosine


def advance_poses(pose: np.ndarray, travel: np.ndarray, start_twist: np.ndarray,
                  end_twist: np.ndarray, period) -> np.ndarray:
    """
    Return the poses (N, 3) after a step: :func:`se2.advance_pose` for every robot.

    ``travel`` (N, 3) is ``∫ [v, v_n, omega] dt`` over the step (body frame), the twists
    (N, 3) those at its start and end: ``g(h) = g(0) exp(Ω)`` with the second Magnus term;
    ``period`` [s] one for all or one per robot, shape (N,).
    """
    factor = period * period / 12.0
    v0, n0, w0 = start_twist[:, 0], start_twist[:, 1], start_twist[:, 2]
    v1, n1, w1 = end_twist[:, 0], end_twist[:, 1], end_twist[:, 2]
    forward = travel[:, 0] + factor * (w1 * n0 - w0 * n1)
    left = travel[:, 1] + factor * (w0 * v1 - w1 * v0)
    angle = travel[:, 2]
    sine, cosine = arc_coefficients(angle)
    step_x = sine * forward - cosine * left
    step_y = cosine * forward + sine * left
    heading = pose[:, 2]
    cos_h, sin_h = np.cos(heading), np.sin(heading)
    result = np.empty_like(pose)
    result[:, 0] = pose[:, 0] + cos_h * step_x - sin_h * step_y
    result[:, 1] = pose[:, 1] + sin_h * step_x + cos_h * step_y
    result[:, 2] = np.remainder(heading + angle + math.pi, 2.0 * math.pi) - math.pi
    return result


def _row_max(values: np.ndarray) -> np.ndarray:
    """Return the largest entry of each row of (N, k) (faster than ``max(axis=1)``)."""
    largest = values[:, 0].copy()
    for column in range(1, values.shape[1]):
        np.maximum(largest, values[:, column], out=largest)
    return largest


def common_value(params: Sequence[OmniParams], value_of, what: str):
    """
    Return the one value ``value_of(p)`` every robot of the batch shares.

    Raises
    ------
    BatchError
        For an empty batch, or robots that differ in it (``what`` names it).

    """
    if not params:
        raise BatchError('a batch needs at least one robot')
    values = {value_of(p) for p in params}
    if len(values) != 1:
        raise BatchError(f'every robot of a batch must have the same {what}, got '
                         f'{sorted(values)}')
    return values.pop()


def _check(params: Sequence[OmniParams]) -> None:
    common_value(params, lambda p: p.robot.wheel_count, 'wheel count')
    common_value(params, lambda p: p.plant.rate_hz, 'plant.rate_hz')


def _exact(params: OmniParams) -> bool:
    """Return whether the single plant of ``params`` takes the exact integrator."""
    return params.plant.model == 'seed' and coulomb_torque(params.motor, params.wheel) == 0.0


class BatchPlant:
    """
    N ``seed`` or ``rigid_body`` plants stepped together at ``plant.rate_hz`` (see the module).

    Parameters
    ----------
    params : sequence of OmniParams, length N
        Each robot's plant configuration; equal entries share their model.

    Raises
    ------
    BatchError
        For an empty batch, or mixed wheel counts or plant rates.

    Notes
    -----
    A batch that mixes ``traction`` robots with others is two batches, one per integrator,
    stepped together; their samples are merged in the robots' order.

    """

    def __init__(self, params: Sequence[OmniParams]):
        """Build the batch at rest at the origin with no command (see the class)."""
        params = list(params)
        _check(params)
        self.params = params
        self.count = len(params)
        self._groups: List = []
        traction = np.array([p.plant.model == 'traction' for p in params])
        if traction.any() and not traction.all():
            self._groups = [(indices, BatchPlant([params[i] for i in indices.tolist()]))
                            for indices in (np.flatnonzero(~traction),
                                            np.flatnonzero(traction))]
            self.wheel_count = self._groups[0][1].wheel_count
            self.period = self._groups[0][1].period
            self.general = self.traction = None
            self.models = [None] * self.count
            for indices, group in self._groups:
                for index, model in zip(indices.tolist(), group.models):
                    self.models[index] = model
            self.fast_steps = self.located_steps = 0
            return
        cache: Dict[OmniParams, OmniModel] = {}
        models = []
        for robot in params:
            model = cache.get(robot)
            if model is None:
                model = cache[robot] = OmniModel(robot)
            models.append(model)
        self.models = models
        self.wheel_count = n = models[0].wheel_count
        self.period = period = 1.0 / params[0].plant.rate_hz
        state, inputs = wheel_state_space(models)
        self._state_matrix, self._input_matrix = state, inputs
        flow = batched_augmented_zoh(state, inputs, period)
        self._twist_map = twist_map = np.stack([model.wheel_radius * np.asarray(model.M_pinv)
                                                for model in models])
        self._projector = np.stack([np.asarray(model.null_projector) for model in models])
        # One readout per robot, every output of a current-driven step as rows @ [omega; u]
        # (as the single plant's readout): omega(h), Δtheta, twist(h), ∫twist, P omega(h),
        # omega'(0).
        self._readout = np.concatenate(
            (flow, twist_map @ flow[:, :n], twist_map @ flow[:, n:],
             self._projector @ flow[:, :n], np.concatenate((state, inputs), axis=2)), axis=1)
        self._rows = {'speeds': slice(0, n), 'angles': slice(n, 2 * n),
                      'twist': slice(2 * n, 2 * n + 3), 'travel': slice(2 * n + 3, 2 * n + 6),
                      'null': slice(2 * n + 6, 3 * n + 6), 'rate': slice(3 * n + 6, 4 * n + 6)}
        motor = [p.motor for p in params]
        self._resistance = np.array([m.resistance for m in motor])
        emf = np.array([m.torque_constant * m.gear_ratio for m in motor])     # K N
        self._emf = emf
        self._max_current = np.array([m.max_current for m in motor])
        self._half_band = np.array([m.supply_voltage for m in motor]) / emf     # V_s / (K N)
        self._input_factor = self._resistance / emf                            # R / (K N)
        self._modal = np.array([p.plant.driver == 'voltage_limited' for p in params])
        # h φ1(‖A‖∞ h) of the current-driven mode (LinearMode.reach).
        growth = np.abs(state).sum(axis=2).max(axis=1) * period
        self._reach = period * np.where(growth > 0.0, np.expm1(growth)
                                        / np.where(growth > 0.0, growth, 1.0), 1.0)
        self._noise_std = np.array([p.plant.encoder_noise_std for p in params])
        self._noisy = np.flatnonzero(self._noise_std > 0.0)
        self._seeds = [p.plant.noise_seed for p in params]
        self._timeout_steps = np.array([p.plant.command_timeout for p in params]) / period \
            - 1e-9
        self._integrators: Dict[int, object] = {}
        #: The general integrator of the batch, None where every robot is exact (``seed``
        #: without dry friction).
        self.general = None
        #: The Rosenbrock integrator of a batch of ``traction`` robots, else None.
        self.traction = None
        if params[0].plant.model == 'traction':
            self.traction = BatchTraction(models, period, DEFAULT_MAX_SUBSTEP,
                                          DEFAULT_TOLERANCE)
        elif not all(_exact(p) for p in params):
            inverse = np.stack([np.linalg.inv(model.H_j) for model in models])
            self.general = BatchGeneral(models, state, inputs, inverse, period,
                                        DEFAULT_MAX_SUBSTEP, batched_augmented_zoh)
        #: Robot-steps integrated by the batch's fast path and by the located fallback.
        self.fast_steps = 0
        self.located_steps = 0
        self.reset()

    def reset(self) -> BatchSample:
        """Bring every robot to rest at the origin, energy books empty, no command."""
        if self._groups:
            return self._merge([group.reset() for _, group in self._groups])
        n, count = self.wheel_count, self.count
        self._speeds = np.zeros((count, n))
        self._angles = np.zeros((count, n))
        self._pose = np.zeros((count, 3))
        self._twist = np.zeros((count, 3))
        self._electrical = np.zeros(count)
        self._copper = np.zeros(count)
        self._command = np.zeros((count, n))
        self._since_command = np.full(count, np.inf)   # steps since the command (none: inf)
        self._rngs = [np.random.default_rng(seed) for seed in self._seeds]
        self._noise = np.zeros((count, NOISE_BLOCK, n))
        self._noise_index = NOISE_BLOCK
        # The single plant draws once when built (its own reset) and once per reset: the
        # stream of a fresh OmniPlant reset once, as run_lockstep sees it.
        self._measure(self._speeds)
        self._no_slip = np.zeros((count, n))
        self._no_lift = np.zeros(count, int)
        if self.traction is not None:
            self._velocity = np.zeros((count, n + 3))
            self._true_pose, self._true_twist = np.zeros((count, 3)), np.zeros((count, 3))
            self.traction.reset()
        return self._sample(self._speeds, np.zeros((count, n)), np.zeros(count, bool),
                            self._twist, self._pose, np.zeros(count))

    def _merge(self, samples: Sequence[BatchSample]) -> BatchSample:
        """Return the groups' samples as one, in the robots' order (loads NaN if none)."""
        fields = []
        for name in BatchSample._fields:
            parts = [getattr(sample, name) for sample in samples]
            template = next(part for part in parts if part is not None)
            merged = np.full((self.count,) + template.shape[1:],
                             np.nan if template.dtype.kind == 'f' else 0, template.dtype)
            for (indices, _), part in zip(self._groups, parts):
                if part is not None:
                    merged[indices] = part
            fields.append(merged)
        return BatchSample(*fields)

    def _sample(self, speeds: np.ndarray, applied: np.ndarray, limited: np.ndarray,
                twist: np.ndarray, pose: np.ndarray, null: np.ndarray) -> BatchSample:
        """Return the sample of the state just taken (the floor's for ``traction``)."""
        if self.traction is None:
            return BatchSample(speeds, self._measure(speeds), applied, limited, twist, pose,
                               null, self._electrical, self._copper, self._no_slip, twist,
                               pose, None, self._no_lift)
        n = self.wheel_count
        floor = self.traction.contact(self._velocity, slice(None))
        slip = floor.scaled[:, :n] * self.traction.slip_velocity[:, None]
        return BatchSample(speeds, self._measure(speeds), applied, limited, twist, pose, null,
                           self._electrical, self._copper, slip, self._true_twist,
                           self._true_pose, floor.loads[:, :n],
                           np.count_nonzero(floor.lifted[:, :n], axis=1))

    def command(self, currents: np.ndarray) -> None:
        """
        Set the current commands [A], shape (N, n), clamped to ±motor.max_current per robot.

        Raises
        ------
        ValueError
            If ``currents`` has the wrong shape or a value that is not finite.

        """
        currents = np.asarray(currents, dtype=float)
        shape = (self.count, self.wheel_count)
        if currents.shape != shape:
            raise ValueError(f'currents must have shape {shape}, got {currents.shape}')
        if not np.isfinite(currents).all():
            raise ValueError('currents must be finite')
        if self._groups:
            for indices, group in self._groups:
                group.command(currents[indices])
            return
        limit = self._max_current[:, None]
        np.clip(currents, -limit, limit, out=self._command)
        self._since_command[:] = 0.0

    def _integrator(self, index: int):
        """
        Return the single plant's step of robot ``index`` (built once): ``f(speeds, u)``.

        The exact integrator where :func:`exact_applies`, else the general one, as
        :class:`~ssl_omni_sim.plant.omni_plant.OmniPlant` chooses.
        """
        step = self._integrators.get(index)
        if step is None:
            model = self.models[index]
            base, driver, further = plant_effects(model)
            system = EffectSum(base, driver, further)
            if exact_applies(system) is None:
                step = ExactIntegrator(system, self.period, self._twist_map[index],
                                       self._projector[index]).step
            else:
                general = GeneralIntegrator(system, self.period, DEFAULT_MAX_SUBSTEP)
                extra = np.zeros(0)

                def step(speeds, command, general=general, extra=extra):
                    return general.step(speeds, extra, command)
            self._integrators[index] = step
        return step

    def step(self) -> BatchSample:
        """Advance every robot one step of ``1 / plant.rate_hz``; return the batch sample."""
        if self._groups:
            samples = [group.step() for _, group in self._groups]
            self.fast_steps = sum(group.fast_steps for _, group in self._groups)
            self.located_steps = sum(group.located_steps for _, group in self._groups)
            return self._merge(samples)
        period = self.period
        tripped = self._since_command >= self._timeout_steps
        command = np.where(tripped[:, None], 0.0, self._command)
        if self.traction is not None:
            return self._traction_step(command)
        if self.general is not None:
            return self._general_step(command)
        speeds = self._speeds
        stimulus = np.concatenate((speeds, command), axis=1)
        rows = self._rows
        result = np.einsum('nij,nj->ni', self._readout, stimulus)
        new_speeds, travel = result[:, rows['speeds']], result[:, rows['angles']]
        new_twist = result[:, rows['twist']]
        # Robots the current-driven ZOH integrates exactly: ideal drivers, and voltage-limited
        # ones whose step provably keeps every terminal voltage inside the supply.
        located = np.zeros(self.count, bool)
        if self._modal.any():
            deviation = _row_max(np.abs(speeds + self._input_factor[:, None] * command))
            bound = _row_max(np.abs(result[:, rows['rate']])) * self._reach
            located = self._modal & ~(self._half_band - deviation > bound)
        pose = advance_poses(self._pose, result[:, rows['travel']], self._twist, new_twist,
                             period)
        squares = np.einsum('ni,ni->n', command, command)
        copper = self._resistance * squares * period
        electrical = copper + self._emf * np.einsum('ni,ni->n', command, travel)
        applied, limited = self._settle(command, located, new_speeds, travel, pose, new_twist,
                                        copper, electrical)
        null = result[:, rows['null']]
        if located.any():
            null = np.einsum('nij,nj->ni', self._projector, new_speeds)
        return self._sample(new_speeds, applied, limited, new_twist, pose,
                            np.sqrt(np.einsum('ni,ni->n', null, null)))

    def _general_step(self, command: np.ndarray) -> BatchSample:
        """Advance every robot on the general integrator (see the module)."""
        result = self.general.step(self._speeds, command, self._modal, self._half_band,
                                   self._input_factor, self._emf, self._resistance)
        speeds, travel = result.speeds, result.travel
        electrical, copper = result.electrical, result.copper
        pose, twist = self._pose, self._twist
        twist_map = self._twist_map
        for length, angle, end_speeds in result.pieces:
            end_twist = np.einsum('nij,nj->ni', twist_map, end_speeds)
            pose = advance_poses(pose, np.einsum('nij,nj->ni', twist_map, angle), twist,
                                 end_twist, length)
            twist = end_twist
        applied, limited = self._settle(command, result.located, speeds, travel, pose, twist,
                                        copper, electrical)
        null = np.einsum('nij,nj->ni', self._projector, speeds)
        return self._sample(speeds, applied, limited, twist, pose,
                            np.sqrt(np.einsum('ni,ni->n', null, null)))

    def _traction_step(self, command: np.ndarray) -> BatchSample:
        """Advance every robot on the batched Rosenbrock integrator (``traction``)."""
        n, period = self.wheel_count, self.period
        result = self.traction.step(self._velocity, command)
        velocity, travel = result.velocity, result.travel
        speeds, body = velocity[:, :n], velocity[:, n:]
        # One SE(2) arc per plant step for each pose, as the single plant's: the wheel
        # odometry of the angles, the true pose of the body twist.
        twist = np.einsum('nij,nj->ni', self._twist_map, speeds)
        angle = travel[:, :n]
        self._pose = advance_poses(self._pose, np.einsum('nij,nj->ni', self._twist_map, angle),
                                   self._twist, twist, period)
        self._true_pose = advance_poses(self._true_pose, travel[:, n:], self._true_twist, body,
                                        period)
        self._twist, self._true_twist = twist, body
        self._velocity = velocity
        self._speeds = speeds
        self._angles += angle
        self._electrical += result.integrals[:, 0]
        self._copper += result.integrals[:, 1]
        self._since_command += 1.0
        self.fast_steps += self.count
        null = np.einsum('nij,nj->ni', self._projector, speeds)
        return self._sample(speeds, result.current_integral / period, result.limited.any(axis=1),
                            twist, self._pose, np.sqrt(np.einsum('ni,ni->n', null, null)))

    def _settle(self, command: np.ndarray, located: np.ndarray, speeds: np.ndarray,
                travel: np.ndarray, pose: np.ndarray, twist: np.ndarray, copper: np.ndarray,
                electrical: np.ndarray):
        """
        Step the ``located`` robots alone, then take the step's state; return the driver's.

        The arrays (N, ...) hold the batch's step and are overwritten for those robots;
        returns (applied currents (N, n) [A], voltage-limited (N,)).
        """
        applied = command.copy()
        limited = np.zeros(self.count, bool)
        for index in np.flatnonzero(located).tolist():
            self._located(index, command[index], speeds, travel, applied, limited, pose,
                          twist, copper, electrical)
        self.located_steps += int(located.sum())
        self.fast_steps += self.count - int(located.sum())
        self._electrical += electrical
        self._copper += copper
        self._speeds = speeds
        self._angles += travel
        self._pose, self._twist = pose, twist
        self._since_command += 1.0
        return applied, limited

    def _located(self, index: int, command: np.ndarray, speeds: np.ndarray,
                 travel: np.ndarray, applied: np.ndarray, limited: np.ndarray,
                 pose: np.ndarray, twist: np.ndarray, copper: np.ndarray,
                 electrical: np.ndarray) -> None:
        """Step robot ``index`` alone on the single plant's integrator (mode switches)."""
        result = self._integrator(index)(self._speeds[index].copy(), command.copy())
        twist_map = self._twist_map[index]
        robot_pose = tuple(self._pose[index].tolist())
        robot_twist = tuple(self._twist[index].tolist())
        electrical[index] = copper[index] = 0.0
        for piece in result.pieces:
            electrical[index] += piece.integrals[0]
            copper[index] += piece.integrals[1]
            end_twist = tuple((twist_map @ piece.speeds).tolist())
            forward, left, turn = (twist_map @ piece.angle).tolist()
            robot_pose = se2.advance_pose(robot_pose, forward, left, turn, robot_twist,
                                          end_twist, piece.duration)
            robot_twist = end_twist
        speeds[index] = result.speeds
        travel[index] = result.angle
        applied[index] = result.current_integral / self.period
        limited[index] = bool(result.limited.any())
        pose[index] = robot_pose
        twist[index] = robot_twist

    def _measure(self, speeds: np.ndarray) -> np.ndarray:
        """Return the speeds plus each noisy robot's encoder noise (its own seeded stream)."""
        if not self._noisy.size:
            return speeds
        if self._noise_index == NOISE_BLOCK:
            for index in self._noisy.tolist():
                self._noise[index] = self._rngs[index].standard_normal(
                    (NOISE_BLOCK, self.wheel_count))
            self._noise_index = 0
        measured = speeds + self._noise_std[:, None] * self._noise[:, self._noise_index]
        self._noise_index += 1
        return measured

    def integrator_counts(self) -> List[int]:
        """Return [fast, located] robot-steps since the plant was built."""
        return [self.fast_steps, self.located_steps]
