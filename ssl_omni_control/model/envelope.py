"""
Performance envelope: the acceleration and speed limits of the robot in every direction.

The report's §7 leaves "the acceleration limits imposed by floor friction" and "the influence of
the design parameters on performance" open; this module computes them from the model, and
``ssl_omni envelope`` prints and plots them. Pure numpy/scipy: a sweep over design parameters
calls :func:`compute_envelope` once per variant.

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
    m g / 4. Both ignore the load transfer under acceleration (the CM height is not a
    parameter). With both the current and the floor constraints the maximum is again an LP:
    ``floor_limited_acceleration``.

Top speed (supply voltage)
    The steady state of eq. (25), ``C_v omega = k_v V`` with ``|V_i| <= V_s`` (back-EMF of the
    geared motor, MODEL_NOTES E2), bounds every wheel by ``k_v V_s / C_v,ii``; the current
    that steady state needs, ``B_eq omega / k_j``, bounds it by ``k_j I_lim / B_eq`` as well.
    With ``omega_w = M v_r / r`` the top speed along u is ``omega_max r / max_i |M_i u|``. It
    is the free speed at the full supply voltage, approached asymptotically; the controller's
    ``voltage_margin`` is not applied.
"""

import argparse
from dataclasses import dataclass
import json
import math
import numbers
import os
import sys
from typing import Any, Dict, Optional, Sequence, Tuple, Union

import numpy as np
from scipy.sparse import coo_matrix

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.params import MotorParams
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.cli.args import finite_positive, writable_png
from ssl_omni_sim.studies.config import load_params

#: Standard gravity g [m/s²].
STANDARD_GRAVITY = 9.80665
#: Directions of :func:`compute_envelope` by default: every 5°.
DEFAULT_DIRECTION_COUNT = 72
#: Ways to share the weight between the wheels (see the module docstring).
LOAD_SHARES = ('equal', 'static')
#: Direction step of the ``ssl_omni envelope`` table and JSON [deg], by default.
DEFAULT_TABLE_STEP_DEG = 15.0
#: Direction step of the ``--plot`` figure [deg].
PLOT_STEP_DEG = 1.0
#: The rotation twist direction ``[0, 0, 1]``: spin about the reference point.
ROTATION = np.array([0.0, 0.0, 1.0])
#: Relative margin under which a constraint is said not to limit (the LP solves to ~1e-9).
LIMIT_RTOL = 1e-6

CURRENT = 'current'
SUPPLY = 'supply'
FLOOR = 'floor'

_NAMED_DIRECTIONS = {0: 'forward', 90: 'left', 180: 'back', 270: 'right'}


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
    weight = robot.mass * STANDARD_GRAVITY
    count = robot.wheel_count
    if load_share == 'equal':
        return np.full(count, weight / count)
    if load_share != 'static':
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
                      ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the largest acceleration from rest along each twist direction, and its currents.

    For each unit direction u (a row of ``twists``, shape (K, 3)) the linear program::

        maximise s  subject to  (D + J_eq/r² MᵀM) s u = (k_j/r) Mᵀ j,  |j_i| <= current_bound
                                and, with floor_torque_limits, |k_j j_i - J_eq (M_i u) s/r|
                                <= floor_torque_limits[i]   (|tau_i| <= mu N_i r, eq. 20)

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
        inequality = _block_diagonal(np.concatenate((torque, -torque), axis=1)).tocsr()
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
        floor_best, floor_currents = max_accelerations(
            model, twists, current_bound=bound,
            floor_torque_limits=force_limits * model.wheel_radius)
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
        load_share=load_share, wheel_loads=_frozen(loads),
        acceleration_limited_by=tuple(limited_by[:-1]),
        angular_acceleration_limited_by=limited_by[-1], **figures)


# --- ssl_omni envelope ---------------------------------------------------------------------


def _table_step(text: str) -> float:
    value = finite_positive(text)
    if value > 90.0:
        raise argparse.ArgumentTypeError(f'must be at most 90 deg, got {text!r}')
    return value


def add_parser(commands) -> argparse.ArgumentParser:
    """Register ``ssl_omni envelope`` in the subparsers ``commands`` of ``ssl_omni``."""
    parser = commands.add_parser(
        'envelope', help='print the acceleration and speed limits in every direction',
        description='Largest acceleration from rest (motor.max_current) and top speed '
                    '(supply voltage) in every direction of travel and for rotation, from '
                    'the model; with --mu also the floor friction limit.')
    parser.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    parser.add_argument('--mu', type=finite_positive, metavar='MU',
                        help='floor friction coefficient: add the floor limit (e.g. 0.8)')
    parser.add_argument('--load-share', choices=LOAD_SHARES, default='equal',
                        help="normal load per wheel: 'equal' m g / n (default) or 'static' "
                             '(statics of the layout and robot.com_offset)')
    parser.add_argument('--step', type=_table_step, default=DEFAULT_TABLE_STEP_DEG,
                        metavar='DEG', help='direction step of the table and JSON '
                                            f'(default {DEFAULT_TABLE_STEP_DEG:g} deg)')
    parser.add_argument('--plot', type=writable_png, metavar='OUT.png',
                        help=f'also write a polar plot (every {PLOT_STEP_DEG:g} deg)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.set_defaults(handler=run_envelope_command)
    return parser


def _direction_name(degrees: float) -> str:
    rounded = round(degrees)
    return _NAMED_DIRECTIONS.get(rounded, '') if abs(degrees - rounded) < 1e-9 else ''


def _layout_text(params: OmniParams) -> str:
    robot = params.robot
    angles = ', '.join(f'{math.degrees(a):g}' for a in robot.wheel_angles)
    return f'{robot.wheel_count} wheels at alpha = [{angles}] deg'


def format_envelope(envelope: Envelope, params: OmniParams, config: str) -> str:
    """Return the table of ``ssl_omni envelope``: one row per direction, then rotation."""
    robot, motor, controller = params.robot, params.motor, params.controller
    floor = envelope.mu is not None
    lines = [
        f'Performance envelope of {config}',
        f'  robot: {_layout_text(params)}, m = {robot.mass:g} kg, '
        f'I_cm = {robot.inertia:g} kg*m^2, r = {robot.wheel_radius:g} m',
        f'  motors from rest: |j_i| <= {envelope.current_limit:g} A '
        f'({_limit_words(envelope.current_limited_by, motor)}); best currents (LP) and '
        'eq. (21) allocation',
        f'  top speed: wheels <= {envelope.wheel_speed_limit:.1f} rad/s '
        f'({_limit_words(envelope.speed_limited_by, motor)}; steady state of eq. 25 with E2)',
    ]
    if floor:
        loads = ', '.join(f'{load:.2f}' for load in envelope.wheel_loads)
        lines.append(f'  floor: mu = {envelope.mu:g}, |F_i| <= mu N_i per wheel, '
                     f'N = [{loads}] N ({envelope.load_share} shares of m g)')
    lines.append(f'  controller limits: {controller.max_linear_acceleration:g} m/s^2, '
                 f'{controller.max_linear_velocity:g} m/s, '
                 f'{controller.max_angular_acceleration:g} rad/s^2, '
                 f'{controller.max_angular_velocity:g} rad/s')
    lines.append('')
    names = ['direction', '', 'motors LP', 'eq. (21)'] + (['floor+motors'] if floor else [])
    units = ['[deg]', '', '[m/s^2]', '[m/s^2]'] + (['[m/s^2]'] if floor else [])
    widths = [9, 8, 11, 10] + ([14] if floor else [])
    names += ['top speed', 'accel limited by']
    units += ['[m/s]', '']
    widths += [11, 0]
    for row in (names, units):
        lines.append(' '.join(f'{text:>{width}}' if width else f' {text}'
                              for text, width in zip(row, widths)).rstrip())
    usable = envelope.usable_acceleration
    short_acceleration = usable < controller.max_linear_acceleration
    short_speed = envelope.top_speed < controller.max_linear_velocity
    for index, degrees in enumerate(envelope.directions_deg):
        cells = [f'{degrees:9.1f}', f' {_direction_name(degrees):<7}',
                 f'{envelope.max_acceleration[index]:11.2f}',
                 f'{envelope.pattern_acceleration[index]:10.2f}']
        if floor:
            cells.append(f'{envelope.floor_limited_acceleration[index]:14.2f}')
        if short_acceleration[index]:
            cells[-1] = cells[-1][1:] + '*'
        cells.append(f'{envelope.top_speed[index]:11.2f}')
        if short_speed[index]:
            cells[-1] = cells[-1][1:] + '*'
        cells.append(f'  {envelope.acceleration_limited_by[index]}')
        lines.append(' '.join(cells))
    if short_acceleration.any() or short_speed.any():
        lines.append('* below the controller limit (controller.max_linear_acceleration or '
                     'max_linear_velocity):')
        lines.append('  the reference can ask for more than the robot can do there')
    lines.append('')
    floor_text = (f', {envelope.floor_limited_angular_acceleration:.1f} (floor+motors)'
                  if floor else '')
    lines.append(f'rotation: angular acceleration {envelope.max_angular_acceleration:.1f} '
                 f'rad/s^2 (motors LP), {envelope.pattern_angular_acceleration:.1f} '
                 f'(eq. 21){floor_text}, limited by {envelope.angular_acceleration_limited_by}')
    lines.append(f'          top spin {envelope.top_angular_speed:.1f} rad/s')
    return '\n'.join(lines)


def _limit_words(limited_by: str, motor: MotorParams) -> str:
    if limited_by == CURRENT:
        return 'motor.max_current'
    return f'supply {motor.supply_voltage:g} V'


def envelope_json(envelope: Envelope, params: OmniParams, config: str) -> Dict[str, Any]:
    """Return the JSON object of ``ssl_omni envelope --json``."""
    controller = params.controller
    figures = envelope.as_dict()
    figures.update({
        'config': config,
        'wheel_count': params.robot.wheel_count,
        'wheel_angles_deg': [math.degrees(a) for a in params.robot.wheel_angles],
        'gravity': STANDARD_GRAVITY,
        'controller_limits': {
            'max_linear_acceleration': controller.max_linear_acceleration,
            'max_linear_velocity': controller.max_linear_velocity,
            'max_angular_acceleration': controller.max_angular_acceleration,
            'max_angular_velocity': controller.max_angular_velocity,
        },
        'units': {'acceleration': 'm/s^2', 'speed': 'm/s', 'angular_acceleration': 'rad/s^2',
                  'angular_speed': 'rad/s', 'current': 'A', 'force': 'N',
                  'wheel_speed': 'rad/s', 'direction': 'deg, base_link, 0 forward, 90 left'},
    })
    return figures


def write_envelope_plot(envelope: Envelope, params: OmniParams, config: str, path: str) -> None:
    """Write the polar plot of ``envelope`` to ``path`` (PNG)."""
    # Imported here: matplotlib is slow to import and only this command needs it.
    from ssl_omni_sim.studies.plots import plot_envelope

    robot, controller = params.robot, params.controller
    notes = [f'rotation: {envelope.max_angular_acceleration:.0f} rad/s^2 (motors)'
             + (f', {envelope.floor_limited_angular_acceleration:.0f} rad/s^2 (floor, '
                f'mu = {envelope.mu:g})' if envelope.mu is not None else '')
             + f'; top spin {envelope.top_angular_speed:.1f} rad/s',
             f'motors: |j_i| <= {envelope.current_limit:g} A; wheels <= '
             f'{envelope.wheel_speed_limit:.0f} rad/s at {params.motor.supply_voltage:g} V; '
             f'm = {robot.mass:g} kg, r = {robot.wheel_radius:g} m']
    if envelope.mu is not None:
        notes.append(f'floor: each wheel |F_i| <= mu N_i, {envelope.load_share} load shares '
                     f'of m g = {robot.mass * STANDARD_GRAVITY:.1f} N')
    else:
        notes.append('floor friction not included (ssl_omni envelope --mu MU, e.g. 0.8)')
    plot_envelope(
        path, title=f'Performance envelope of {os.path.basename(config)}: {_layout_text(params)}',
        directions_rad=envelope.directions_rad, max_acceleration=envelope.max_acceleration,
        pattern_acceleration=envelope.pattern_acceleration,
        floor_limited_acceleration=envelope.floor_limited_acceleration, mu=envelope.mu,
        top_speed=envelope.top_speed,
        acceleration_reference=controller.max_linear_acceleration,
        speed_reference=controller.max_linear_velocity,
        wheel_angles_rad=robot.wheel_angles, notes=notes)


def run_envelope_command(arguments: argparse.Namespace) -> int:
    """Run ``ssl_omni envelope``: print the table (or JSON), write the plot; return 0."""
    params = load_params(arguments.config)
    step = math.radians(arguments.step)
    angles = np.arange(0.0, 2.0 * math.pi - 1e-9, step)
    envelope = compute_envelope(params, mu=arguments.mu, directions=angles,
                                load_share=arguments.load_share)
    if arguments.plot:
        fine = compute_envelope(params, mu=arguments.mu,
                                directions=int(round(360.0 / PLOT_STEP_DEG)),
                                load_share=arguments.load_share)
        try:
            write_envelope_plot(fine, params, arguments.config, arguments.plot)
        except OSError as error:
            raise ValueError(f'argument --plot: cannot write {arguments.plot!r} '
                             f'({error.strerror or error})') from None
    if arguments.json:
        figures = envelope_json(envelope, params, arguments.config)
        figures['plot'] = arguments.plot
        json.dump(figures, sys.stdout)
        sys.stdout.write('\n')
    else:
        print(format_envelope(envelope, params, arguments.config))
        if arguments.plot:
            print(f'plot: {arguments.plot}')
    return 0
