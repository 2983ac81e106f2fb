"""
Performance envelope: the acceleration and speed limits of the robot in every direction.

The report's §7 leaves "the acceleration limits imposed by floor friction" and "the influence of
the design parameters on performance" open; this module computes them from the model (the
robot's sections of the configuration alone). Pure numpy/scipy: a sweep over design
parameters calls :func:`compute_envelope` once per variant, and ``ssl_omni envelope`` prints
and plots it (:mod:`ssl_omni_sim.studies.envelope_report`).

Directions are in ``base_link`` (REP-103): theta = 0 forward, 90° left. A direction of travel
is the body twist direction ``u = [cos theta, sin theta, 0]`` (translation without rotation);
rotation is ``u = [0, 0, 1]`` (spin without translating the reference point).

Acceleration from rest (current limit)
    The body-space model of MODEL_NOTES E3 at rest (``c(v_r) = 0``, no damping term)::

        (D + J_eq/r² MᵀM) v_r' = (k_j/r) Mᵀ j,   |j_i| <= I_lim

    with ``I_lim = min(motor.max_current, V_s/R)`` (the driver limit, or the stall current the
    supply can push). The largest ``s`` with ``v_r' = s u`` is a linear program in
    ``(s, j)``; with n > 3 wheels the currents have freedom beyond the allocation
    ``j = H_j omega'/k_j`` of eq. (21), which is the minimum-norm one. Both are reported:
    ``max_acceleration`` (the LP, the true maximum) and ``pattern_acceleration`` (eq. 21's
    allocation scaled uniformly until one wheel reaches the limit).

Floor limit (``mu``)
    The floor pushes wheel i along its rolling direction with ``F_i = tau_i / r``,
    ``tau_i = k_j j_i - J_eq omega_i'`` (eq. 20): what the motor gives minus what the wheel's
    own inertia keeps. No slip needs ``|F_i| <= mu N_i``, with ``N_i`` the wheel's normal load.
    ``load_share='equal'`` (default) takes ``N_i = m g / n``. ``'static'`` takes the static
    loads of a rigid robot on equally stiff wheels (the minimum-norm solution of the three
    equilibrium equations; exact for 3 wheels and for 4 wheels placed symmetrically about one
    axis, otherwise the loads of a 4-wheel robot are statically indeterminate). It matters when
    the centre of mass is offset, and also when the wheels' centroid is not at the reference
    point: with front wheels at ±60° and rear at ±135° the front wheels carry 17 % more than
    m g / 4. Both ignore the load transfer under acceleration. ``'transfer'`` adds it: the
    static loads plus what the acceleration moves (``floor.cm_height``), the loads of
    :class:`~ssl_omni_control.model.floor.FloorModel` that the plant and the controller's
    traction limit use; the loads are then affine in s. The weight is ``m floor.gravity``.
    With both the current and the floor constraints the maximum is again an LP:
    ``floor_limited_acceleration`` (the best split of the wheel forces, not eq. (21)'s).

Top speed (supply voltage)
    The steady state of eq. (25), ``C_v omega = k_v V`` with ``|V_i| <= V_s`` (back-EMF of the
    geared motor, MODEL_NOTES E2), bounds every wheel by ``k_v V_s / C_v,ii``; the current
    that steady state needs, ``B_eq omega / k_j``, bounds it by ``k_j I_lim / B_eq`` as well.
    With ``omega_w = M v_r / r`` the top speed along u is ``omega_max r / max_i |M_i u|``. It
    is the free speed at the full supply voltage, approached asymptotically; the controller's
    ``voltage_margin`` is not applied.
"""

from dataclasses import dataclass
import math
import numbers
from typing import Any, Dict, Optional, Sequence, Tuple, Union

import numpy as np
from scipy.sparse import coo_matrix

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.floor import FloorModel
from ssl_omni_control.model.params import MotorParams
from ssl_omni_control.model.schema import OmniParams

#: Standard gravity g [m/s²].
#: Directions of :func:`compute_envelope` by default: every 5°.
DEFAULT_DIRECTION_COUNT = 72
#: Ways to share the weight between the wheels (see the module docstring).
LOAD_SHARES = ('equal', 'static', 'transfer')
#: The rotation twist direction ``[0, 0, 1]``: spin about the reference point.
ROTATION = np.array([0.0, 0.0, 1.0])
#: Relative margin under which a constraint is said not to limit (the LP solves to ~1e-9).
LIMIT_RTOL = 1e-6

CURRENT = 'current'
SUPPLY = 'supply'
FLOOR = 'floor'


def _frozen(array) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


def direction_angles(count: int) -> np.ndarray:
    """Return ``count`` directions evenly spaced from 0 (forward) [rad], shape (count,)."""
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ValueError(f'the number of directions must be an integer >= 1, got {count!r}')
    return np.arange(count) * (2.0 * math.pi / count)


def travel_directions(angles: np.ndarray) -> np.ndarray:
    """Return the twist directions ``[cos theta, sin theta, 0]`` of ``angles`` [rad], (K, 3)."""
    angles = np.asarray(angles, dtype=float).reshape(-1)
    return np.column_stack((np.cos(angles), np.sin(angles), np.zeros_like(angles)))


def body_acceleration_matrix(model: OmniModel) -> np.ndarray:
    """
    Return ``D + J_eq/r² MᵀM``, the inertia of the body-space model (MODEL_NOTES E3), (3, 3).

    At rest ``(D + J_eq/r² MᵀM) v_r' = (k_j/r) Mᵀ j``. Units as D: [kg, kg*m; kg*m, kg*m²].
    """
    return model.D + (model.J_eq / model.wheel_radius ** 2) * (model.M.T @ model.M)


def current_limit(motor: MotorParams) -> Tuple[float, str]:
    """
    Return the largest current a motor can take from rest [A] and what sets it.

    ``min(motor.max_current, V_s / R)``: the driver's limit (``'current'``) or the stall
    current of the supply voltage (``'supply'``).
    """
    stall = motor.supply_voltage / motor.resistance
    if motor.max_current <= stall:
        return motor.max_current, CURRENT
    return stall, SUPPLY


def wheel_speed_limit(model: OmniModel) -> Tuple[float, str]:
    """
    Return the largest steady wheel speed [rad/s] and what sets it (eq. 25 with E2).

    ``k_v V_s / C_v,ii`` (``'supply'``), or ``k_j I_lim / B_eq`` if the current the wheel's own
    friction needs at that speed is above the limit (``'current'``).
    """
    limit, _ = current_limit(model.params.motor)
    by_supply = model.free_speed_limit()
    if model.B_eq > 0.0 and model.k_j * limit / model.B_eq < by_supply:
        return model.k_j * limit / model.B_eq, CURRENT
    return by_supply, SUPPLY


def top_speeds(model: OmniModel, twists: np.ndarray) -> np.ndarray:
    """
    Return the top speed along each twist direction, ``omega_max r / max_i |M_i u|``.

    ``twists`` has shape (K, 3) (unit directions); the result, shape (K,), is in m/s for a
    translation and rad/s for :data:`ROTATION`.
    """
    limit, _ = wheel_speed_limit(model)
    rim = np.abs(np.asarray(twists, dtype=float) @ model.M.T).max(axis=1)
    return limit * model.wheel_radius / rim


def wheel_loads(params: OmniParams, load_share: str = 'equal') -> np.ndarray:
    """
    Return the normal load on each wheel [N], shape (n,); they add up to m g.

    ``'equal'``: m g / n each. ``'static'``: the minimum-norm loads that balance the weight at
    the centre of mass about both horizontal axes (equally stiff wheels on a rigid chassis),
    the wheel contacts at ``l_i [cos alpha_i, sin alpha_i]``.

    Raises
    ------
    ValueError
        For an unknown ``load_share``, or if a static load is negative (the centre of mass is
        outside the wheels: the robot tips over).

    """
    robot = params.robot
    weight = robot.mass * params.floor.gravity
    count = robot.wheel_count
    if load_share == 'equal':
        return np.full(count, weight / count)
    if load_share not in ('static', 'transfer'):
        raise ValueError(f"load_share must be one of {', '.join(LOAD_SHARES)}, "
                         f'got {load_share!r}')
    angles = np.asarray(robot.wheel_angles)
    distances = np.asarray(robot.wheel_distances)
    support = np.vstack((np.ones(count), distances * np.cos(angles), distances * np.sin(angles)))
    moments = weight * np.array([1.0, robot.com_offset[0], robot.com_offset[1]])
    loads = np.linalg.lstsq(support, moments, rcond=None)[0]
    if not np.allclose(support @ loads, moments, rtol=1e-9, atol=1e-9 * weight):
        raise ValueError('static wheel loads need wheels that are not all on one line')
    if np.any(loads < 0.0):
        raise ValueError('the centre of mass robot.com_offset is outside the wheels: a static '
                         f'wheel load is negative ({loads.min():.3g} N), the robot tips over')
    return loads


def _block_diagonal(blocks: np.ndarray) -> coo_matrix:
    """Return the sparse block-diagonal matrix of ``blocks``, shape (K, p, q) -> (K p, K q)."""
    count, rows, columns = blocks.shape
    block, row, column = np.meshgrid(np.arange(count), np.arange(rows), np.arange(columns),
                                     indexing='ij')
    return coo_matrix((blocks.ravel(), ((block * rows + row).ravel(),
                                        (block * columns + column).ravel())),
                      shape=(count * rows, count * columns))


def max_accelerations(model: OmniModel, twists: np.ndarray, *, current_bound: float,
                      floor_torque_limits: Optional[np.ndarray] = None,
                      floor_limit_slopes: Optional[np.ndarray] = None,
                      ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the largest acceleration from rest along each twist direction, and its currents.

    For each unit direction u (a row of ``twists``, shape (K, 3)) the linear program::

        maximise s  subject to  (D + J_eq/r² MᵀM) s u = (k_j/r) Mᵀ j,  |j_i| <= current_bound
                                and, with floor_torque_limits, |k_j j_i - J_eq (M_i u) s/r|
                                <= floor_torque_limits[i] + s floor_limit_slopes[k, i]
                                (|tau_i| <= mu N_i r, eq. 20; the slopes, shape (K, n), are
                                the load transfer of direction k per unit s)

    The K programs are independent; they are solved as one block-diagonal LP (HiGHS), whose
    optimum is every block's optimum.

    Returns
    -------
    accelerations : ndarray, shape (K,)
        s [m/s² for a translation, rad/s² for :data:`ROTATION`].
    currents : ndarray, shape (K, n)
        Motor currents [A] that achieve it (one optimum; with n > 3 not always unique).

    """
    twists = np.atleast_2d(np.asarray(twists, dtype=float))
    count, wheels = twists.shape[0], model.wheel_count
    radius = model.wheel_radius
    width = wheels + 1
    needed = twists @ body_acceleration_matrix(model)           # rows: (D + ...) u (symmetric)
    equality = np.empty((count, 3, width))
    equality[:, :, 0] = -needed
    equality[:, :, 1:] = (model.k_j / radius) * model.M.T
    objective = np.zeros((count, width))
    objective[:, 0] = -1.0
    bounds = np.tile([(0.0, None)] + [(-current_bound, current_bound)] * wheels, (count, 1))
    inequality = upper = None
    if floor_torque_limits is not None:
        limits = np.broadcast_to(np.asarray(floor_torque_limits, dtype=float), (wheels,))
        torque = np.zeros((count, wheels, width))
        torque[:, :, 0] = -(model.J_eq / radius) * (twists @ model.M.T)
        torque[:, :, 1:] = model.k_j * np.eye(wheels)
        opposite = -torque
        if floor_limit_slopes is not None:
            slopes = np.broadcast_to(np.asarray(floor_limit_slopes, dtype=float),
                                     (count, wheels))
            torque[:, :, 0] -= slopes
            opposite[:, :, 0] -= slopes
        inequality = _block_diagonal(np.concatenate((torque, opposite), axis=1)).tocsr()
        upper = np.tile(np.concatenate((limits, limits)), count)
    # Imported here: ssl_omni builds every subcommand's parser, so importing this module must
    # stay cheap for the others; scipy.optimize alone takes ~0.1 s.
    from scipy.optimize import linprog

    result = linprog(objective.ravel(), A_ub=inequality, b_ub=upper,
                     A_eq=_block_diagonal(equality).tocsr(), b_eq=np.zeros(3 * count),
                     bounds=bounds, method='highs')
    if result.status != 0:
        raise RuntimeError(f'the acceleration LP failed: {result.message}')
    solution = result.x.reshape(count, width)
    return solution[:, 0].copy(), solution[:, 1:].copy()


def pattern_accelerations(model: OmniModel, twists: np.ndarray, *,
                          current_bound: float) -> np.ndarray:
    """
    Return the largest acceleration with eq. (21)'s current allocation, shape (K,).

    The feedforward ``j = H_j omega_w' / k_j`` with ``omega_w' = M s u / r`` equals
    ``s (r/k_j) (M⁺)ᵀ (D + J_eq/r² MᵀM) u``, the minimum-norm currents; ``s`` grows until
    one wheel reaches ``current_bound``. Equal to :func:`max_accelerations` for 3 wheels.
    """
    twists = np.atleast_2d(np.asarray(twists, dtype=float))
    inertia = body_acceleration_matrix(model)
    per_unit = (model.wheel_radius / model.k_j) * (twists @ inertia @ model.M_pinv)
    return current_bound / np.abs(per_unit).max(axis=1)


@dataclass(frozen=True)
class Envelope:
    """
    The limits of one configuration, from rest and at steady state, by direction.

    Arrays of shape (K,) follow ``directions_rad`` (base_link, 0 forward, counter-clockwise);
    currents are (K, n) [A]. Translation in m/s² and m/s, rotation in rad/s² and rad/s.
    Fields of the floor limit are None without ``mu``. ``*_limited_by`` names the binding
    limit: ``'current'`` (motor.max_current), ``'supply'`` (supply voltage) or ``'floor'``.
    """

    directions_rad: np.ndarray
    max_acceleration: np.ndarray
    pattern_acceleration: np.ndarray
    currents: np.ndarray
    top_speed: np.ndarray
    max_angular_acceleration: float
    pattern_angular_acceleration: float
    rotation_currents: np.ndarray
    top_angular_speed: float
    current_limit: float
    current_limited_by: str
    wheel_speed_limit: float
    speed_limited_by: str
    load_share: str
    wheel_loads: np.ndarray
    gravity: float
    mu: Optional[float] = None
    floor_limited_acceleration: Optional[np.ndarray] = None
    floor_currents: Optional[np.ndarray] = None
    floor_limited_angular_acceleration: Optional[float] = None
    floor_rotation_currents: Optional[np.ndarray] = None
    floor_force_limits: Optional[np.ndarray] = None
    acceleration_limited_by: Tuple[str, ...] = ()
    angular_acceleration_limited_by: str = ''

    @property
    def directions_deg(self) -> np.ndarray:
        """Return the directions [deg], shape (K,)."""
        return np.degrees(self.directions_rad)

    @property
    def usable_acceleration(self) -> np.ndarray:
        """Return the floor-limited acceleration with ``mu``, else the motor limit, (K,)."""
        if self.floor_limited_acceleration is None:
            return self.max_acceleration
        return self.floor_limited_acceleration

    def as_dict(self) -> Dict[str, Any]:
        """Return every figure as JSON-ready values (lists, floats, strings, None)."""
        def plain(value):
            if isinstance(value, np.ndarray):
                return value.tolist()
            return list(value) if isinstance(value, tuple) else value
        figures = {'directions_deg': self.directions_deg.tolist()}
        for name in self.__dataclass_fields__:
            figures[name] = plain(getattr(self, name))
        return figures


def compute_envelope(params: OmniParams, *, mu: Optional[float] = None,
                     directions: Union[int, Sequence[float], np.ndarray] = DEFAULT_DIRECTION_COUNT,
                     load_share: str = 'equal') -> Envelope:
    """
    Return the :class:`Envelope` of one configuration (see the module docstring).

    Parameters
    ----------
    params : OmniParams
        A validated configuration.
    mu : float, optional
        Floor friction coefficient along the rolling direction (> 0, finite): adds the floor
        limit. MODEL_NOTES uses 0.8 (grSim's default).
    directions : int or array of float
        Number of evenly spaced directions from 0 (72: every 5°), or the angles [rad]. A sweep
        over many variants may ask for fewer (all of them cost one LP call, ~10 ms for 72).
    load_share : {'equal', 'static'}
        How the weight is shared between the wheels for the floor limit (:func:`wheel_loads`).

    Raises
    ------
    ValueError
        For a ``mu`` that is not a finite number > 0, empty or non-finite directions, an
        unknown ``load_share`` or impossible static loads.

    """
    if mu is not None and (isinstance(mu, bool) or not isinstance(mu, numbers.Real)
                           or not (math.isfinite(mu) and mu > 0.0)):
        raise ValueError(f'mu must be a finite number > 0, got {mu!r}')
    if isinstance(directions, (int, np.integer)) and not isinstance(directions, bool):
        angles = direction_angles(int(directions))
    else:
        angles = np.asarray(directions, dtype=float).reshape(-1)
        if angles.size == 0 or not np.all(np.isfinite(angles)):
            raise ValueError('directions must be a count >= 1 or finite angles in rad')
    model = OmniModel(params)
    loads = wheel_loads(params, load_share)
    bound, bound_by = current_limit(params.motor)
    speed_limit, speed_by = wheel_speed_limit(model)
    twists = np.vstack((travel_directions(angles), ROTATION))
    motor_best, motor_currents = max_accelerations(model, twists, current_bound=bound)
    pattern = pattern_accelerations(model, twists, current_bound=bound)
    speeds = top_speeds(model, twists)
    figures = {}
    limited_by = [bound_by] * twists.shape[0]
    if mu is not None:
        force_limits = mu * loads
        slopes = None
        if load_share == 'transfer':
            # dN/ds along each direction: the transfer of the body's force D u (from rest).
            transfer = FloorModel(model).transfer
            slopes = mu * model.wheel_radius * (twists @ model.D)[:, :2] @ transfer.T
        floor_best, floor_currents = max_accelerations(
            model, twists, current_bound=bound,
            floor_torque_limits=force_limits * model.wheel_radius, floor_limit_slopes=slopes)
        limited_by = [FLOOR if floor < motor * (1.0 - LIMIT_RTOL) else bound_by
                      for floor, motor in zip(floor_best, motor_best)]
        figures = {
            'mu': float(mu),
            'floor_limited_acceleration': _frozen(floor_best[:-1]),
            'floor_currents': _frozen(floor_currents[:-1]),
            'floor_limited_angular_acceleration': float(floor_best[-1]),
            'floor_rotation_currents': _frozen(floor_currents[-1]),
            'floor_force_limits': _frozen(force_limits),
        }
    return Envelope(
        directions_rad=_frozen(angles), max_acceleration=_frozen(motor_best[:-1]),
        pattern_acceleration=_frozen(pattern[:-1]), currents=_frozen(motor_currents[:-1]),
        top_speed=_frozen(speeds[:-1]), max_angular_acceleration=float(motor_best[-1]),
        pattern_angular_acceleration=float(pattern[-1]),
        rotation_currents=_frozen(motor_currents[-1]), top_angular_speed=float(speeds[-1]),
        current_limit=float(bound), current_limited_by=bound_by,
        wheel_speed_limit=float(speed_limit), speed_limited_by=speed_by,
        load_share=load_share, wheel_loads=_frozen(loads), gravity=params.floor.gravity,
        acceleration_limited_by=tuple(limited_by[:-1]),
        angular_acceleration_limited_by=limited_by[-1], **figures)
