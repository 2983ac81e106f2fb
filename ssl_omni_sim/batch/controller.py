"""
The wheel-speed controller of N robots at once: :class:`OmniController`'s step over a batch.

Robot ``i`` runs :class:`~ssl_omni_control.control.controller.OmniController` of
``params[i]``: LQR with delay states or SISO, each robot with its own design
(:func:`~ssl_omni_control.control.controller.prepare_setup`, validated as the single
controller validates it, one design per distinct parameter set) and the same step matrix
(:func:`~ssl_omni_control.control.controller.step_matrix`): one product per design group
with the stacked states X = [omega_ref; omega_ref'; omega; z; u_{k-1..k-d}] (N, 4n + d n).
Then, as array operations over the batch: the dry-friction feedforward, the current limit
by scaling each robot's vector (direction kept, anti-windup while limited), the delay
states, the command and feedback timeouts.

The reference shaping is :mod:`ssl_omni_control.control.reference`'s five steps over the
batch: velocity, wheel-speed and centripetal limits (the arc's within what the floor carries
in its direction, with ``controller.traction_limit``), the acceleration limits with the
centripetal term, and the floor's traction limit (step 5): the acceleration scaled as a whole
until every wheel's force of W = D v_r' + c(v_r) (eqs. 10-11, MODEL_NOTES E3) is within
mu N_i, load transfer included, with the least-norm forces of eq. (21) or, with
``controller.traction_allocation``, the best split over null(Mᵀ)
(:class:`~ssl_omni_sim.batch.traction_limit.BatchFloor`). The feedforward adds, as the single
one does and in its order: the dry friction T_c tanh(omega_ref / omega_c) / k_j
(``motor.coulomb_friction``, ``wheel.coulomb_friction``), the velocity product
(r / k_j) (M⁺)ᵀ c(v_ref) (``controller.feedforward_velocity_product``), and with four or more
wheels and ``controller.traction_allocation`` the torque-vectoring shift (r / k_j) Z t of
``FloorModel.free_shift`` for the reference's wrench. Each is computed only for the robots
that have it on.
"""

from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from ssl_omni_control.control.controller import (COULOMB_FEEDFORWARD_SPEED, max_feedback_speed,
                                                 prepare_setup, step_matrix)
from ssl_omni_control.control.reference import CENTRIPETAL_SHARE
from ssl_omni_control.model.dynamics import coulomb_torque, OmniModel
from ssl_omni_control.model.floor import FloorModel
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.batch.plant import _row_max, BatchError, common_value
from ssl_omni_sim.batch.traction_limit import BatchFloor, products, velocity_products, wrenches

#: Above this many distinct designs the law runs as one stacked product (einsum) rather
#: than one matrix product per design.
STACKED_DESIGNS = 8


class BatchOutput(NamedTuple):
    """One control step of the batch (arrays owned by the controller: copy what you keep)."""

    #: The commanded currents [A], shape (N, n).
    currents: np.ndarray
    #: The limited reference twist and its rate, shape (N, 3) each.
    reference: np.ndarray
    reference_rate: np.ndarray
    #: The currents were scaled to the limit, shape (N,).
    saturated: np.ndarray
    #: The law gave a non-finite current (zero was sent, the loop's memory cleared), (N,).
    fault: np.ndarray


class _Design(NamedTuple):
    setup: object
    model: OmniModel
    matrix: np.ndarray
    #: The floor whose forces torque vectoring balances (None: no vectoring feedforward).
    shift_floor: Optional[FloorModel]
    #: (r / k_j) (M⁺)ᵀ, amperes of the velocity product (None: not in the feedforward).
    product_gain: Optional[np.ndarray]


def _design(index: int, params: OmniParams) -> _Design:
    """Design robot ``index``'s controller as the single controller does, or refuse it."""
    model = OmniModel(params)
    try:
        setup = prepare_setup(params, model)
    except ValueError as error:
        raise BatchError(f'robot {index}: {error}') from None
    controller = params.controller
    shift_floor = product_gain = None
    if controller.feedforward and controller.traction_allocation and model.wheel_count > 3:
        # As OmniController._install: the limit's floor (mu with the margin), else mu itself.
        shift_floor = setup.limits.floor or FloorModel(model)
    if controller.feedforward and controller.feedforward_velocity_product:
        product_gain = model.wheel_radius / model.k_j * np.asarray(model.M_pinv).T
    return _Design(setup, model, step_matrix(setup, model), shift_floor, product_gain)


def _robots(mask: np.ndarray):
    """Return the robots of ``mask`` as an index array, a whole slice if all, None if none."""
    if mask.all():
        return slice(None)
    return np.flatnonzero(mask) if mask.any() else None


class BatchController:
    """
    N controllers stepped together at ``controller.rate_hz`` (see the module).

    Parameters
    ----------
    params : sequence of OmniParams, length N
        Each robot's controller configuration; equal entries share one design.

    Raises
    ------
    BatchError
        For mixed wheel counts or control rates, or a design the single controller refuses
        (with the robot and the reason). Every option the single core reads is batched;
        its run-time retune (``apply``) and slip and spin-up diagnostics are not.

    """

    def __init__(self, params: Sequence[OmniParams]):
        """Design every distinct configuration and stack the batch (see the class)."""
        params = list(params)
        self.wheel_count = n = common_value(params, lambda p: p.robot.wheel_count,
                                            'wheel count')
        self.period = 1.0 / common_value(params, lambda p: p.controller.rate_hz,
                                         'controller.rate_hz')
        self.params = params
        self.count = len(params)
        designs: Dict[OmniParams, Tuple[int, _Design]] = {}
        owner = []
        for index, robot in enumerate(params):
            if robot not in designs:
                designs[robot] = (len(designs), _design(index, robot))
            owner.append(designs[robot][0])
        ordered = [design for _, design in sorted(designs.values(), key=lambda item: item[0])]
        width = 4 * n + max(d.matrix.shape[1] - 4 * n for d in ordered)
        self.width = width
        padded = []
        for design in ordered:
            matrix = np.zeros((3 * n, width))
            matrix[:, :design.matrix.shape[1]] = design.matrix
            padded.append(matrix)
        owner = np.array(owner)
        self.modes = [ordered[k].setup.gains.mode for k in owner.tolist()]
        #: Distinct designs of the batch.
        self.design_count = len(ordered)
        if len(ordered) > STACKED_DESIGNS:
            self._stacked = np.stack(padded)[owner]
            self._groups: List[Tuple[object, np.ndarray]] = []
        else:
            self._stacked = None
            self._groups = [(slice(None) if len(ordered) == 1 else np.flatnonzero(owner == k),
                             np.ascontiguousarray(matrix.T))
                            for k, matrix in enumerate(padded)]
        models = [ordered[k].model for k in owner.tolist()]
        limits = [ordered[k].setup.limits for k in owner.tolist()]
        self._max_linear_velocity = np.array([x.max_linear_velocity for x in limits])
        self._max_angular_velocity = np.array([x.max_angular_velocity for x in limits])
        self._max_linear_acceleration = np.array([x.max_linear_acceleration for x in limits])
        self._max_angular_acceleration = np.array([x.max_angular_acceleration for x in limits])
        self._max_wheel_speed = np.array([x.max_wheel_speed for x in limits])
        self._wheel_rows = np.stack([np.asarray(m.M) / m.wheel_radius for m in models])
        self._shared_rows = (np.ascontiguousarray(self._wheel_rows[0].T)
                             if len(ordered) == 1 else None)
        self._body_map = np.stack([m.wheel_radius * np.asarray(m.M_pinv) for m in models])
        self._cmd_vel_timeout = np.array([p.controller.cmd_vel_timeout for p in params])
        self._feedback_timeout = np.array([p.controller.feedback_timeout for p in params])
        self._max_current = np.array([p.motor.max_current for p in params])
        self._max_feedback_speed = np.array([max_feedback_speed(p, m)
                                             for p, m in zip(params, models)])
        self._coulomb_gain = np.array([
            coulomb_torque(p.motor, p.wheel) / m.k_j
            if p.controller.feedforward and coulomb_torque(p.motor, p.wheel) > 0.0 else 0.0
            for p, m in zip(params, models)])
        self._dry = bool(np.any(self._coulomb_gain))
        self._install_floor([ordered[k] for k in owner.tolist()], models, limits)
        self.reset()

    def _install_floor(self, designs, models, limits) -> None:
        """Stack the traction limit, the vectoring shift and the velocity product's gains."""
        #: D of eqs. (10-11), m and [x_cm, y_cm] per robot, for the wrench W = D v' + c(v).
        self._inertia = np.stack([np.asarray(m.D) for m in models])
        self._mass = np.array([p.robot.mass for p in self.params])
        self._com_offset = np.array([p.robot.com_offset for p in self.params], dtype=float)
        floors = [x.floor for x in limits]
        limited = np.array([f is not None for f in floors], bool)
        # The traction limit (step 5 and the arc's limit): robot i is row _floor_row[i] of
        # _limit_floor (-1: no floor).
        self._limited = _robots(limited)
        self._floor_row = np.cumsum(limited) - 1
        self._floor_row[~limited] = -1
        self._limit_floor = self._limit_vectoring = None
        if self._limited is not None:
            chosen = np.flatnonzero(limited)
            self._limit_floor = BatchFloor([floors[i] for i in chosen])
            self._limit_vectoring = np.array([limits[i].vectoring for i in chosen], bool)
        shifting = np.array([d.shift_floor is not None for d in designs], bool)
        self._shifting = _robots(shifting)
        self._shift_floor = None
        if self._shifting is not None:
            chosen = np.flatnonzero(shifting)
            self._shift_floor = BatchFloor([designs[i].shift_floor for i in chosen])
            self._amperes_per_newton = np.array([models[i].wheel_radius / models[i].k_j
                                                 for i in chosen])[:, None]
        producing = np.array([d.product_gain is not None for d in designs], bool)
        self._producing = _robots(producing)
        if self._producing is not None:
            self._product_gain = np.stack([designs[i].product_gain
                                           for i in np.flatnonzero(producing)])

    def reset(self) -> None:
        """Forget commands, feedback, references, integrators and past outputs."""
        n = self.wheel_count
        self._state = np.zeros((self.count, self.width))
        self._twist = np.zeros((self.count, 3))
        self._command = np.zeros(3)
        self._limited_command = None
        self._command_time = -np.inf
        self._feedback_time = np.full(self.count, -np.inf)
        self._feedback_lost = np.ones(self.count, bool)
        self._product = np.zeros((self.count, 3 * n))
        #: Steps each robot's currents were scaled to the limit.
        self.saturated_steps = np.zeros(self.count, dtype=int)
        #: Steps whose law gave a non-finite current.
        self.faults = np.zeros(self.count, dtype=int)
        #: Feedback samples refused (not finite, or beyond max_feedback_speed).
        self.rejected_feedback = np.zeros(self.count, dtype=int)

    @property
    def integral(self) -> np.ndarray:
        """Return a copy of the integral states z [rad], shape (N, n)."""
        n = self.wheel_count
        return self._state[:, 3 * n:4 * n].copy()

    def set_command(self, twist: Sequence[float], time: float) -> None:
        """Take one body twist [v, v_n, omega] for every robot, commanded at ``time`` [s]."""
        command = np.asarray(twist, dtype=float)
        if command.shape != (3,) or not np.isfinite(command).all():
            raise ValueError(f'twist must be 3 finite numbers, got {twist!r}')
        if not np.array_equal(command, self._command):
            self._limited_command = None
        self._command = command
        self._command_time = float(time)

    def set_feedback(self, wheel_speeds: np.ndarray, time: float) -> None:
        """
        Take measured wheel speeds [rad/s], shape (N, n), at ``time`` [s].

        A robot's sample that is not finite or beyond its ``max_feedback_speed`` is refused
        (the single controller raises): its last good feedback stays, its age keeps growing,
        and :attr:`rejected_feedback` counts it.
        """
        n = self.wheel_count
        speeds = np.asarray(wheel_speeds, dtype=float)
        with np.errstate(invalid='ignore'):
            good = np.isfinite(speeds).all(axis=1) & (
                np.abs(speeds).max(axis=1) <= self._max_feedback_speed)
        self.rejected_feedback += ~good
        if good.all():
            self._state[:, 2 * n:3 * n] = speeds
            self._feedback_time[:] = time
        else:
            self._state[good, 2 * n:3 * n] = speeds[good]
            self._feedback_time[good] = time

    def _wheel_speeds(self, twist: np.ndarray, robots=slice(None)) -> np.ndarray:
        """Return (1/r) M twist per robot (eq. 6), shape (k, n), for the ``robots`` (k,)."""
        if self._shared_rows is not None:
            return np.einsum('nj,ji->ni', twist, self._shared_rows)
        return np.einsum('nij,nj->ni', self._wheel_rows[robots], twist)

    # -- the reference (reference.py, steps 1-5) -------------------------------------------

    def _scale(self, twist: np.ndarray, robots=slice(None)) -> np.ndarray:
        """Scale each twist (k, 3) whose fastest wheel exceeds max_wheel_speed (eq. 6)."""
        fastest = _row_max(np.abs(self._wheel_speeds(twist, robots)))
        limit = self._max_wheel_speed[robots]
        over = fastest > limit
        if over.any():
            twist = twist.copy()
            twist[over] *= (limit[over] / fastest[over])[:, None]
        return twist

    def limit_velocity(self, twist: np.ndarray) -> np.ndarray:
        """Return the twists (N, 3) within the velocity, wheel-speed and centripetal limits."""
        return self._limit_velocity(twist)

    def _limit_velocity(self, twist: np.ndarray, robots=slice(None)) -> np.ndarray:
        """Apply steps 1-3 of the shaper to the twists (k, 3) of ``robots`` (indices or all)."""
        twist = np.array(twist, dtype=float)
        with np.errstate(over='ignore'):
            speed = np.hypot(twist[:, 0], twist[:, 1])
        huge = speed == np.inf
        if huge.any():
            # |[v, v_n]| overflows for huge finite components: the direction comes from the
            # components scaled by the larger one (as the single shaper; a factor of 0 would
            # stop the robot).
            twist[huge, :2] /= np.abs(twist[huge, :2]).max(axis=1)[:, None]
            speed[huge] = np.hypot(twist[huge, 0], twist[huge, 1])
        limit = self._max_linear_velocity[robots]
        over = speed > limit
        if over.any():
            twist[over, :2] *= (limit[over] / speed[over])[:, None]
        turn_limit = self._max_angular_velocity[robots]
        twist[:, 2] = np.minimum(np.maximum(twist[:, 2], -turn_limit), turn_limit)
        twist = self._scale(twist, robots)
        centripetal = np.abs(twist[:, 2]) * np.hypot(twist[:, 0], twist[:, 1])
        ceiling = self._max_linear_acceleration[robots]
        allowed = CENTRIPETAL_SHARE * ceiling
        if self._limit_floor is not None:
            # The arc's ground acceleration, omega x [v, v_n] (fixed in base_link on a steady
            # arc), within what the floor carries that way (ReferenceShaper, step 3).
            rows = self._floor_row[robots]
            arc = np.flatnonzero((rows >= 0) & (centripetal > 0.0))
            if arc.size:
                turn = np.copysign(1.0, twist[arc, 2])
                direction = np.column_stack((-turn * twist[arc, 1], turn * twist[arc, 0]))
                rows = rows[arc]
                allowed[arc] = CENTRIPETAL_SHARE * self._limit_floor.translation_limit(
                    direction, ceiling[arc], self._limit_vectoring[rows], rows)
        over = centripetal > allowed
        if over.any():
            twist[over] *= np.sqrt(allowed[over] / centripetal[over])[:, None]
        return twist

    def _traction_share(self, old: np.ndarray, ground: Tuple[np.ndarray, ...],
                        turn: Tuple[np.ndarray, np.ndarray], period: float):
        """
        Return the robots the floor limits (rows of the batch) and the share it carries.

        Step 5 of the shaper (``ReferenceShaper._traction_share``) for the robots with a
        floor: W = s D a + (c(v) - D turning / T) with a = ``ground`` / T; the robots whose
        W at s = 1 some wheel cannot carry get the largest s that it can.
        """
        robots = self._limited
        ground_v, ground_vn, d_omega = (x[robots] for x in ground)
        wanted = np.column_stack((ground_v / period, ground_vn / period, d_omega / period))
        rate = np.column_stack((wanted[:, 0] - turn[0][robots] / period,
                                wanted[:, 1] - turn[1][robots] / period, wanted[:, 2]))
        whole = wrenches(old[robots], rate, self._inertia[robots], self._mass[robots],
                         self._com_offset[robots])
        floor = self._limit_floor
        short = np.flatnonzero(~floor.carries(whole))
        if short.size == 0:
            return short, None
        if short.size == floor.count:
            # Every robot limited (a common step of a batch with one command): no copies.
            per_unit = products(floor.inertia, wanted)
            share = floor.traction_scale(per_unit, whole - per_unit, self._limit_vectoring)
            return np.arange(self.count)[robots], share
        per_unit = products(floor.inertia[short], wanted[short])
        share = floor.traction_scale(per_unit, whole[short] - per_unit,
                                     self._limit_vectoring[short], short)
        return np.arange(self.count)[robots][short], share

    def _step_reference(self, target: np.ndarray, period: float):
        """Advance the references towards ``target`` (N, 3, within the limits) (twist, rate)."""
        old = self._twist
        change = target - old
        turn_v = -old[:, 2] * old[:, 1] * period
        turn_vn = old[:, 2] * old[:, 0] * period
        ground_v, ground_vn = change[:, 0] + turn_v, change[:, 1] + turn_vn
        linear_step = self._max_linear_acceleration * period
        linear_change = np.hypot(ground_v, ground_vn)
        over = linear_change > linear_step
        if over.any():
            factor = linear_step[over] / linear_change[over]
            ground_v[over] *= factor
            ground_vn[over] *= factor
        angular_step = self._max_angular_acceleration * period
        d_omega = np.minimum(np.maximum(change[:, 2], -angular_step), angular_step)
        if self._limit_floor is not None:
            robots, share = self._traction_share(old, (ground_v, ground_vn, d_omega),
                                                 (turn_v, turn_vn), period)
            if robots.size:
                ground_v[robots] *= share
                ground_vn[robots] *= share
                d_omega[robots] *= share
        twist = np.column_stack((old[:, 0] + (ground_v - turn_v), old[:, 1]
                                 + (ground_vn - turn_vn), old[:, 2] + d_omega))
        twist = self._scale(twist)
        self._twist = twist
        return twist, (twist - old) / period

    # -- the step --------------------------------------------------------------------------

    def step(self, time: float) -> BatchOutput:
        """Run one control step of every robot at ``time`` [s]; return the batch output."""
        n, period, state = self.wheel_count, self.period, self._state
        timeout = self._cmd_vel_timeout
        fresh = (self._command_time > -np.inf) & (
            (timeout == 0.0) | (time - self._command_time <= timeout))
        lost = time - self._feedback_time > self._feedback_timeout
        back = ~lost & self._feedback_lost
        if back.any():
            # Feedback (re)starts: empty integrators and delay states, the reference from the
            # measured twist r M⁺ omega (eq. 7), within the limits.
            state[back, 3 * n:] = 0.0
            measured = np.einsum('nij,nj->ni', self._body_map[back], state[back, 2 * n:3 * n])
            restarted = np.flatnonzero(back)
            self._twist[back] = self._limit_velocity(measured, restarted)
        self._feedback_lost = lost
        if self._limited_command is None:
            # The command within steps 1-3, once per command (the single shaper caches it
            # too); the limits of zero are zero.
            self._limited_command = self.limit_velocity(
                np.broadcast_to(self._command, (self.count, 3)))
        target = np.where((fresh & ~lost)[:, None], self._limited_command, 0.0)
        twist, rate = self._step_reference(target, period)
        state[:, :n] = self._wheel_speeds(twist)
        state[:, n:2 * n] = self._wheel_speeds(rate)
        product = self._product
        if self._stacked is not None:
            np.einsum('nij,nj->ni', self._stacked, state, out=product)
        else:
            # einsum, not BLAS: BLAS picks kernels by the row count, so a robot's round-off
            # would depend on the size of its batch (and the figures on the chunking).
            for rows, transposed in self._groups:
                if isinstance(rows, slice):
                    np.einsum('nj,ji->ni', state, transposed, out=product)
                else:
                    product[rows] = np.einsum('nj,ji->ni', state[rows], transposed)
        if self._dry:
            dry = self._coulomb_gain[:, None] * np.tanh(state[:, :n] / COULOMB_FEEDFORWARD_SPEED)
            product[:, :n] += dry
            product[:, 2 * n:] += dry
        robots = self._producing
        if robots is not None:
            # The velocity product c(v_ref) of MODEL_NOTES E3 in amperes, (r / k_j) (M⁺)ᵀ c.
            extra = products(self._product_gain, velocity_products(
                twist[robots], self._mass[robots], self._com_offset[robots]))
            product[robots, :n] += extra
            product[robots, 2 * n:] += extra
        robots = self._shifting
        if robots is not None:
            # Torque vectoring: the feedforward's floor forces moved in null(Mᵀ) toward the
            # loaded wheels (FloorModel.free_shift), r / k_j amperes per newton.
            wrench = wrenches(twist[robots], rate[robots], self._inertia[robots],
                              self._mass[robots], self._com_offset[robots])
            extra = self._amperes_per_newton * self._shift_floor.free_shift(wrench)
            product[robots, :n] += extra
            product[robots, 2 * n:] += extra
        currents = product[:, :n].copy()
        largest = _row_max(np.abs(currents))
        fault = ~(largest < np.inf) & ~lost            # inf or nan
        limit = self._max_current
        saturated = (largest > limit) & ~fault & ~lost
        if saturated.any():
            with np.errstate(invalid='ignore', divide='ignore'):
                currents *= np.where(saturated, limit / largest, 1.0)[:, None]
            np.clip(currents, -limit[:, None], limit[:, None], out=currents)
        stopped = fault | lost
        integrate = ~saturated & ~stopped
        if stopped.any():
            keep = state[stopped, 3 * n:].copy()
        state[:, 3 * n:4 * n] += product[:, n:2 * n] * integrate[:, None]
        if self.width > 4 * n:
            # Shift in the newest command's deviation from the feedforward (delay states).
            state[:, 5 * n:] = state[:, 4 * n:-n]
            np.subtract(currents, product[:, 2 * n:], out=state[:, 4 * n:5 * n])
        if stopped.any():
            state[stopped, 3 * n:] = keep
            state[fault, 3 * n:] = 0.0
            self.faults += fault
            currents[stopped] = 0.0
        self.saturated_steps += saturated
        return BatchOutput(currents, twist, rate, saturated, fault)
