"""
The performance envelope as ``ssl_omni envelope`` shows it: the table, the JSON and the plot.

The figures are :func:`~ssl_omni_control.model.envelope.compute_envelope`'s; this module sets
them beside the controller's reference limits (``controller.max_linear_acceleration`` and the
others), so it takes a configuration with the ``controller`` section as well as the robot's.
"""

import math
import os
from typing import Any, Dict

from ssl_omni_control.model.envelope import CURRENT, Envelope
from ssl_omni_control.model.params import MotorParams
from ssl_omni_control.model.schema import OmniParams

_NAMED_DIRECTIONS = {0: 'forward', 90: 'left', 180: 'back', 270: 'right'}


def _direction_name(degrees: float) -> str:
    rounded = round(degrees)
    return _NAMED_DIRECTIONS.get(rounded, '') if abs(degrees - rounded) < 1e-9 else ''


def _layout_text(params: OmniParams) -> str:
    robot = params.robot
    angles = ', '.join(f'{math.degrees(a):g}' for a in robot.wheel_angles)
    return f'{robot.wheel_count} wheels at alpha = [{angles}] deg'


def _limit_words(limited_by: str, motor: MotorParams) -> str:
    if limited_by == CURRENT:
        return 'motor.max_current'
    return f'supply {motor.supply_voltage:g} V'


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


def envelope_json(envelope: Envelope, params: OmniParams, config: str) -> Dict[str, Any]:
    """Return the JSON object of ``ssl_omni envelope --json``."""
    controller = params.controller
    figures = envelope.as_dict()
    figures.update({
        'config': config,
        'wheel_count': params.robot.wheel_count,
        'wheel_angles_deg': [math.degrees(a) for a in params.robot.wheel_angles],
        'gravity': envelope.gravity,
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
    # Imported here: matplotlib is slow to import and only the plot needs it.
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
                     f'of m g = {robot.mass * envelope.gravity:.1f} N')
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
