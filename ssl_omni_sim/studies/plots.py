"""
Figures of the ``ssl_omni`` tools, drawn on matplotlib's Agg canvas.

Each public function takes plain data (numbers, numpy arrays, strings) and an output path,
writes one PNG there and returns nothing. No pyplot: every figure is a
:class:`matplotlib.figure.Figure` of its own, so nothing global is touched and the functions
are safe to call from tests, sweeps and threads.

Polar axes show directions in ``base_link`` seen from above with the front up: 0° (forward) at
the top, 90° (left) on the left, counter-clockwise as REP-103.
"""

import math
from typing import Optional, Sequence

from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
import numpy as np

#: Resolution of the written PNG files [dots per inch].
DPI = 120
#: Colours of the quantities, reused by every figure of this module.
COLOURS = {
    'motor': '#1f5fa8',
    'pattern': '#6fa8dc',
    'floor': '#d9661f',
    'speed': '#2e8b57',
    'reference': '#555555',
    'wheel': '#444444',
}

_DIRECTION_LABELS = {0: '0°\nforward', 90: 'left  90°', 180: '180°\nback', 270: '270°  right'}


def save_figure(figure: Figure, path: str) -> None:
    """Write ``figure`` to ``path`` as PNG at :data:`DPI`."""
    figure.savefig(path, format='png', dpi=DPI)


def style_body_polar(axes) -> None:
    """Turn polar ``axes`` into the base_link view: forward up, counter-clockwise, labelled."""
    axes.set_theta_zero_location('N')
    axes.set_theta_direction(1)
    angles = np.arange(0, 360, 45)
    axes.set_thetagrids(angles, [_DIRECTION_LABELS.get(int(a), f'{a}°') for a in angles])
    axes.tick_params(axis='x', pad=6)
    axes.yaxis.set_major_locator(MaxNLocator(5))
    axes.grid(True, alpha=0.4)


def _closed(angles: np.ndarray, values: np.ndarray):
    """Return the curve with its first point repeated at the end (a closed polar line)."""
    angles = np.asarray(angles, dtype=float)
    values = np.asarray(values, dtype=float)
    return np.append(angles, angles[0] + 2.0 * math.pi), np.append(values, values[0])


def _mark_wheels(axes, wheel_angles_rad: Sequence[float], radius: float) -> None:
    """Mark the wheel positions alpha_i on the rim of polar ``axes``, labelled inwards."""
    for number, angle in enumerate(wheel_angles_rad, start=1):
        axes.plot([angle], [radius], marker='s', markersize=8, color=COLOURS['wheel'],
                  zorder=5, clip_on=False)
        # Display direction of the rim point with 0 up and angles counter-clockwise.
        outward = np.array([-math.sin(angle), math.cos(angle)])
        axes.annotate(f'w{number}', (angle, radius), xytext=tuple(-16.0 * outward),
                      textcoords='offset points', ha='center', va='center', fontsize=9,
                      fontweight='bold', color=COLOURS['wheel'])


def _reference_circle(axes, value: Optional[float], label: str) -> None:
    if value is None:
        return
    circle = np.linspace(0.0, 2.0 * math.pi, 361)
    axes.plot(circle, np.full_like(circle, value), linestyle='--', linewidth=1.2,
              color=COLOURS['reference'], label=label)


def _label_extremes(axes, angles: np.ndarray, values: np.ndarray, unit: str,
                    colour: str) -> None:
    """Write the smallest and the largest value of a polar curve beside its points."""
    # The first of tied extremes (a symmetric layout has several), to within rounding.
    span = float(np.ptp(values))
    lowest = int(np.flatnonzero(values <= values.min() + 1e-9 * span)[0])
    highest = int(np.flatnonzero(values >= values.max() - 1e-9 * span)[0])
    for index in sorted({lowest, highest}):
        axes.annotate(f'{values[index]:.2f} {unit}\nat {math.degrees(angles[index]):.0f}°',
                      (angles[index], values[index]), xytext=(6, 6),
                      textcoords='offset points', fontsize=8, color=colour,
                      bbox={'boxstyle': 'round,pad=0.2', 'fc': 'white', 'ec': colour,
                            'alpha': 0.85})


def plot_envelope(path: str, *, title: str, directions_rad: np.ndarray,
                  max_acceleration: np.ndarray, top_speed: np.ndarray,
                  pattern_acceleration: Optional[np.ndarray] = None,
                  floor_limited_acceleration: Optional[np.ndarray] = None,
                  mu: Optional[float] = None,
                  acceleration_reference: Optional[float] = None,
                  speed_reference: Optional[float] = None,
                  wheel_angles_rad: Sequence[float] = (),
                  notes: Sequence[str] = ()) -> None:
    """
    Write the polar envelope plot: acceleration limits (left), top speed (right).

    Parameters
    ----------
    path : str
        Output PNG file.
    title : str
        Figure title (name the configuration).
    directions_rad : array, shape (K,)
        Directions of travel in base_link [rad], evenly spread over the circle.
    max_acceleration, top_speed : array, shape (K,)
        Acceleration the motors can give from rest [m/s²]; top speed [m/s].
    pattern_acceleration : array, shape (K,), optional
        The same with eq. (21)'s current allocation (dotted; drawn only where it differs).
    floor_limited_acceleration : array, shape (K,), optional
        Acceleration within both the current and the floor limits [m/s²] (filled: usable).
    mu : float, optional
        Friction coefficient, for the legend.
    acceleration_reference, speed_reference : float, optional
        The controller's limits, drawn as dashed circles.
    wheel_angles_rad : sequence of float
        Wheel positions alpha_i, marked on both panels.
    notes : sequence of str
        Lines written under the panels (rotation figures, assumptions).

    """
    angles = np.asarray(directions_rad, dtype=float)
    figure = Figure(figsize=(13.0, 8.0))
    figure.suptitle(title, fontsize=13, fontweight='bold', y=0.975)
    bottom = 0.19 + 0.022 * len(notes)
    acceleration_axes = figure.add_axes((0.04, bottom, 0.42, 0.86 - bottom), projection='polar')
    speed_axes = figure.add_axes((0.54, bottom, 0.42, 0.86 - bottom), projection='polar')

    motor = np.asarray(max_acceleration, dtype=float)
    floor = None if floor_limited_acceleration is None else np.asarray(
        floor_limited_acceleration, dtype=float)
    usable = motor if floor is None else floor
    style_body_polar(acceleration_axes)
    theta, usable_closed = _closed(angles, usable)
    acceleration_axes.fill(theta, usable_closed, color=COLOURS['motor' if floor is None
                                                               else 'floor'],
                           alpha=0.22, linewidth=0, label='usable (within every limit)')
    acceleration_axes.plot(*_closed(angles, motor), color=COLOURS['motor'], linewidth=2.0,
                           label='motors: max current, best currents (LP)')
    if pattern_acceleration is not None:
        pattern = np.asarray(pattern_acceleration, dtype=float)
        if not np.allclose(pattern, motor, rtol=1e-6):
            acceleration_axes.plot(*_closed(angles, pattern), color=COLOURS['pattern'],
                                   linewidth=1.5, linestyle=':',
                                   label='motors: eq. (21) current allocation')
    if floor is not None:
        acceleration_axes.plot(theta, usable_closed, color=COLOURS['floor'], linewidth=2.0,
                               label='floor friction' + (f' (mu = {mu:g})' if mu else '')
                               + ' and motors')
        _label_extremes(acceleration_axes, angles, floor, 'm/s²', COLOURS['floor'])
    _label_extremes(acceleration_axes, angles, motor, 'm/s²', COLOURS['motor'])
    _reference_circle(acceleration_axes, acceleration_reference, 'controller limit')
    outer = 1.1 * max(float(motor.max()), acceleration_reference or 0.0)
    acceleration_axes.set_ylim(0.0, outer)
    acceleration_axes.set_rlabel_position(112.5)
    _mark_wheels(acceleration_axes, wheel_angles_rad, outer)
    acceleration_axes.set_title('Largest acceleration from rest [m/s²]', pad=34, fontsize=12)
    acceleration_axes.legend(loc='upper center', bbox_to_anchor=(0.5, -0.09), fontsize=9,
                             ncol=2, frameon=False)

    speed = np.asarray(top_speed, dtype=float)
    style_body_polar(speed_axes)
    theta, speed_closed = _closed(angles, speed)
    speed_axes.fill(theta, speed_closed, color=COLOURS['speed'], alpha=0.15, linewidth=0)
    speed_axes.plot(theta, speed_closed, color=COLOURS['speed'], linewidth=2.0,
                    label='supply voltage (steady state of eq. 25)')
    _label_extremes(speed_axes, angles, speed, 'm/s', COLOURS['speed'])
    _reference_circle(speed_axes, speed_reference, 'controller limit')
    outer = 1.1 * max(float(speed.max()), speed_reference or 0.0)
    speed_axes.set_ylim(0.0, outer)
    speed_axes.set_rlabel_position(112.5)
    _mark_wheels(speed_axes, wheel_angles_rad, outer)
    speed_axes.set_title('Top speed [m/s]', pad=34, fontsize=12)
    speed_axes.legend(loc='upper center', bbox_to_anchor=(0.5, -0.09), fontsize=9, ncol=2,
                      frameon=False)

    if notes:
        figure.text(0.5, 0.015, '\n'.join(notes), ha='center', va='bottom', fontsize=10,
                    color='#222222', linespacing=1.5)
    save_figure(figure, path)


def plot_run(record, scenario, path: str, *, title: str = '') -> None:
    """
    Write the figure of one closed-loop run: what a person reads before the table.

    Panels: reference against actual for v, v_n and omega; the wheel currents with the limit;
    the XY path in ``odom`` against the path the commanded twist would give.
    """
    from ssl_omni_sim.studies.report import commanded_path_points
    figure = Figure(figsize=(12.0, 8.0), layout='constrained')
    grid = figure.add_gridspec(3, 2, width_ratios=(1.6, 1.0))
    labels = (('v', 'm/s'), ('v_n', 'm/s'), ('omega', 'rad/s'))
    time = record.time
    for axis, (name, unit) in enumerate(labels):
        axes = figure.add_subplot(grid[axis, 0])
        axes.plot(time, record.command[:, axis], color=COLOURS['wheel'], lw=0.8, ls=':',
                  label='command')
        axes.plot(time, record.reference[:, axis], color=COLOURS['reference'], lw=1.6,
                  label='limited reference')
        axes.plot(time, record.twist[:, axis], color=COLOURS['motor'], lw=1.0, label='actual')
        axes.set_ylabel(f'{name} [{unit}]')
        low, high = axes.get_ylim()
        if high - low < 0.2:  # an axis that stays at zero: show zero, not rounding noise
            axes.set_ylim(-0.1, 0.1)
        axes.grid(True, alpha=0.4)
        if axis == 0:
            axes.legend(loc='upper right', fontsize='small')
        if axis == 2:
            axes.set_xlabel('time [s]')
    currents = figure.add_subplot(grid[0:2, 1])
    for wheel in range(record.currents.shape[1]):
        currents.plot(time, record.applied_currents[:, wheel], lw=0.9,
                      label=f'wheel {wheel + 1}')
    for sign in (1, -1):
        currents.axhline(sign * record.max_current, color=COLOURS['floor'], lw=1.2, ls='--')
    currents.set_title('applied current per wheel (limit dashed)', fontsize='medium')
    currents.set_ylabel('current [A]')
    currents.set_xlabel('time [s]')
    currents.grid(True, alpha=0.4)
    currents.legend(loc='upper right', fontsize='small', ncol=2)
    path_axes = figure.add_subplot(grid[2, 1])
    commanded = commanded_path_points(scenario, record.period, record.time.size)
    path_axes.plot(commanded[:, 0], commanded[:, 1], color=COLOURS['reference'], lw=1.2,
                   ls='--', label='commanded twist')
    path_axes.plot(record.pose[:, 0], record.pose[:, 1], color=COLOURS['motor'], lw=1.4,
                   label='robot')
    path_axes.plot(record.pose[-1, 0], record.pose[-1, 1], 'o', color=COLOURS['motor'])
    path_axes.set_aspect('equal', adjustable='datalim')
    path_axes.set_xlabel('x [m] (odom)')
    path_axes.set_ylabel('y [m]')
    path_axes.grid(True, alpha=0.4)
    path_axes.legend(loc='best', fontsize='small')
    figure.suptitle(title or f'{record.scenario}, {record.mode}')
    save_figure(figure, path)


def empirical_cdf(values: Sequence[float]):
    """Return (x, P): the sorted values and P(X <= x) = (k + 1) / N at the k-th of them."""
    ordered = np.sort(np.asarray(values, dtype=float))
    return ordered, np.arange(1, ordered.size + 1) / ordered.size


def montecarlo_figure(*, title: str, panels: Sequence, worst: dict,
                      tail: float = 0.99) -> Figure:
    """
    Return the figure of a Monte Carlo study: a CDF per controller, the worst parameters.

    Parameters
    ----------
    title : str
        The figure's title.
    panels : sequence of (label, {controller: values})
        One panel per figure: each controller's empirical CDF (:func:`empirical_cdf`, a step
        line, in the order given) and a dotted line at its ``tail`` quantile.
    worst : {controller: {parameter: (value, configured value)}}
        The worst sample of each controller: its parameters relative to the configured ones,
        as grouped bars (a note when nothing was varied).
    tail : float
        The quantile marked on every panel (0.99: the p99).

    """
    figure = Figure(figsize=(12.0, 3.6 * math.ceil((len(panels) + 1) / 3)),
                    layout='constrained')
    rows = math.ceil((len(panels) + 1) / 3)
    grid = figure.add_gridspec(rows, 3)
    colours = _cycle_colours()
    for number, (label, by_controller) in enumerate(panels):
        axes = figure.add_subplot(grid[number // 3, number % 3])
        for index, (controller, values) in enumerate(by_controller.items()):
            x, p = empirical_cdf(values)
            colour = colours[index % len(colours)]
            axes.step(x, p, where='post', color=colour, lw=1.4, label=controller)
            axes.axvline(float(np.quantile(x, tail)), color=colour, lw=0.9, ls=':')
        axes.axhline(tail, color=COLOURS['reference'], lw=0.6, ls='--')
        axes.set_xlabel(label)
        axes.set_ylabel('P(X <= x)')
        axes.set_ylim(0.0, 1.02)
        axes.grid(True, alpha=0.4)
        if number == 0:
            axes.legend(loc='best', fontsize='small')
    axes = figure.add_subplot(grid[len(panels) // 3, len(panels) % 3])
    _worst_bars(axes, worst, colours)
    figure.suptitle(title)
    return figure


def _cycle_colours() -> list:
    """Return the colours of matplotlib's default property cycle."""
    from matplotlib import rcParams

    return list(rcParams['axes.prop_cycle'].by_key()['color'])


def _worst_bars(axes, worst: dict, colours: Sequence[str]) -> None:
    names = sorted({name for parameters in worst.values() for name in parameters})
    axes.set_title('worst sample (RMS error): value / configured', fontsize='medium')
    if not names:
        axes.text(0.5, 0.5, 'no parameter varied', ha='center', va='center',
                  transform=axes.transAxes)
        axes.set_axis_off()
        return
    width = 0.8 / max(len(worst), 1)
    for index, (controller, parameters) in enumerate(worst.items()):
        ratios = np.array([parameters[name][0] / parameters[name][1] if parameters[name][1]
                           else math.nan for name in names])
        positions = np.arange(len(names)) + (index - (len(worst) - 1) / 2) * width
        # Bars from 1 (the configured robot): the deviation is what matters.
        axes.bar(positions, ratios - 1.0, width, bottom=1.0,
                 color=colours[index % len(colours)], label=controller)
        for position, name, ratio in zip(positions, names, ratios):
            axes.annotate(f'{parameters[name][0]:.4g}', (position, ratio), fontsize='x-small',
                          ha='center', va='bottom' if ratio >= 1.0 else 'top')
    axes.axhline(1.0, color=COLOURS['reference'], lw=0.8)
    axes.set_xticks(np.arange(len(names)), names, rotation=20, fontsize='small')
    axes.set_ylabel('value / configured')
    axes.legend(loc='best', fontsize='small')


def plot_montecarlo(path: str, *, title: str, panels: Sequence, worst: dict,
                    tail: float = 0.99) -> None:
    """Write :func:`montecarlo_figure` to ``path`` as PNG."""
    save_figure(montecarlo_figure(title=title, panels=panels, worst=worst, tail=tail), path)
