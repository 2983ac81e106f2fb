"""
The sweep of ``ssl_omni sweep``: envelope and closed-loop figures over a grid of parameters.

Each variant is the configuration file with one value of every swept parameter
(:class:`ParamRange`; several make the grid of all their combinations, the first one slowest,
:func:`grid`). Its figures are those of the engine (:mod:`ssl_omni_sim.studies.engine`): the
envelope of :mod:`ssl_omni_control.model.envelope` (acceleration from rest in 24 directions,
motors alone and with the floor limit at ``mu``; top speeds) and the tracking report of one
closed-loop run of the scenario, on the batched core where it takes the variant and on the
single-robot runner otherwise (the same figures within 1e-9: the engine's ``engine``). This
module turns the outcomes into the CSV (one row per variant, :func:`columns`,
:func:`rows_of`, :func:`csv_text`) and the plot (:func:`plot_sweep`). Every run is
deterministic and the batches come from the grid alone, so the CSV does not depend on the
number of worker processes.
"""

import csv
from dataclasses import dataclass
import io
import itertools
import math
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
from ssl_omni_control.model.schema import DOUBLE, INTEGER
from ssl_omni_sim.studies.config import STUDY_SCHEMA
from ssl_omni_sim.studies.engine import CLOSED_LOOP_COLUMNS, ENVELOPE_COLUMNS, Outcome

#: Points of a LO:HI range without a step, by default.
DEFAULT_POINTS = 5
#: Floor friction of the envelope's floor limit, by default (MODEL_NOTES: grSim's default).
DEFAULT_MU = 0.8
#: Guard against a grid nobody means to run.
MAX_VARIANTS = 1_000_000
#: The last CSV column: why a variant failed (empty if it did not).
ERROR_COLUMN = 'error'


# --- ranges of parameters ------------------------------------------------------------------


@dataclass(frozen=True)
class ParamRange:
    """
    A numeric parameter of the schema and its range ``LO:HI`` or ``LO:HI:STEP``.

    Without a step the range gives ``points`` evenly spaced values, both ends included; with
    one, ``LO, LO + STEP, ...`` up to HI (included when it falls on the grid).
    """

    name: str
    low: float
    high: float
    step: Optional[float] = None

    @property
    def integer(self) -> bool:
        """Whether the parameter is an integer one (its values are then ints)."""
        return STUDY_SCHEMA.by_name[self.name].kind == INTEGER

    @property
    def unit(self) -> str:
        """Return the unit of the parameter (the schema's)."""
        return STUDY_SCHEMA.by_name[self.name].unit

    def count(self, points: int = DEFAULT_POINTS) -> int:
        """
        Return how many values :meth:`values` gives, computed without building them.

        Raises
        ------
        ValueError
            For fewer than 2 ``points``, or a range whose count is not even a finite number.

        """
        if self.step is None:
            if points < 2:
                raise ValueError(f'--points must be at least 2, got {points}')
            return points
        # HI is included when it is within rounding of the grid: the 1e-12 and 1e-9.
        intervals = (self.high - self.low) / self.step * (1.0 + 1e-12) + 1e-9
        if not math.isfinite(intervals):
            raise ValueError(f'the range {self.name}={self.text} has more than '
                             f'{MAX_VARIANTS} values')
        return int(math.floor(intervals)) + 1

    def values(self, points: int = DEFAULT_POINTS) -> Tuple[Any, ...]:
        """
        Return the values of the range (``points`` of them if it has no step).

        Raises
        ------
        ValueError
            For more than :data:`MAX_VARIANTS` values (refused before any is built), or
            values of an integer parameter that are not integers.

        """
        count = self.count(points)
        if count > MAX_VARIANTS:
            raise ValueError(f'the range {self.name}={self.text} has {count} values, more than '
                             f'{MAX_VARIANTS}')
        if self.step is None:
            raw = np.linspace(self.low, self.high, count)
        else:
            raw = self.low + self.step * np.arange(count)
        values = [float(f'{value:.12g}') for value in raw]
        if self.integer:
            if any(value != round(value) for value in values):
                raise ValueError(f'{self.name} is an integer parameter: the range '
                                 f'{self.text} gives values that are not integers')
            return tuple(int(round(value)) for value in values)
        return tuple(values)

    @property
    def text(self) -> str:
        """Return the range as written on the command line."""
        step = '' if self.step is None else f':{self.step:g}'
        return f'{self.low:g}:{self.high:g}{step}'


def parse_range(text: str) -> ParamRange:
    """
    Return the :class:`ParamRange` of ``NAME=LO:HI`` or ``NAME=LO:HI:STEP``.

    Raises
    ------
    ValueError
        For a name the schema does not know or that is not numeric, numbers that are not
        finite, HI <= LO, STEP <= 0 or a STEP larger than HI - LO.

    """
    name, equals, span = text.partition('=')
    name = name.strip()
    if not equals or not name:
        raise ValueError(f'must be NAME=LO:HI or NAME=LO:HI:STEP, got {text!r}')
    spec = STUDY_SCHEMA.by_name.get(name)
    if spec is None:
        raise ValueError(f'{name!r} is not a parameter of the schema (see ssl_omni_control.'
                         'the schemas of ssl_omni_sim.studies.config)')
    if spec.kind not in (DOUBLE, INTEGER):
        raise ValueError(f'{name!r} is not a numeric parameter ({spec.kind}): only numbers '
                         'can be swept')
    parts = span.split(':')
    if len(parts) not in (2, 3):
        raise ValueError(f'the range of {name} must be LO:HI or LO:HI:STEP, got {span!r}')
    try:
        numbers = [float(part) for part in parts]
    except ValueError:
        raise ValueError(f'the range of {name} must be numbers LO:HI or LO:HI:STEP, '
                         f'got {span!r}') from None
    if not all(math.isfinite(number) for number in numbers):
        raise ValueError(f'the range of {name} must be finite numbers, got {span!r}')
    low, high = numbers[:2]
    if not high > low:
        raise ValueError(f'the range of {name} needs HI > LO, got {span!r}')
    step = numbers[2] if len(numbers) == 3 else None
    if step is not None:
        if not step > 0.0:
            raise ValueError(f'the range of {name} needs STEP > 0, got {span!r}')
        if step > high - low:
            raise ValueError(f'the range of {name} needs STEP <= HI - LO, got {span!r}')
    if spec.kind == INTEGER and any(number != round(number) for number in numbers):
        raise ValueError(f'{name} is an integer parameter: LO, HI and STEP must be integers, '
                         f'got {span!r}')
    return ParamRange(name, low, high, step)


# --- variants and the CSV ------------------------------------------------------------------


def grid(ranges: Sequence[ParamRange], points: int = DEFAULT_POINTS
         ) -> List[Tuple[Tuple[str, Any], ...]]:
    """Return every combination of the ranges' values as override tuples, first slowest."""
    names = [item.name for item in ranges]
    if len(set(names)) != len(names):
        raise ValueError('each parameter may be swept once: ' + ', '.join(names))
    # Counted before any value is built: a tiny STEP would otherwise fill the memory first.
    size = math.prod(item.count(points) for item in ranges)
    if size > MAX_VARIANTS:
        raise ValueError(f'the grid has {size} variants, more than {MAX_VARIANTS}')
    axes = [item.values(points) for item in ranges]
    return [tuple(zip(names, combination)) for combination in itertools.product(*axes)]


def columns(ranges: Sequence[ParamRange]) -> List[str]:
    """Return the CSV header: the parameters, the figures, then ``error``."""
    return ([item.name for item in ranges] + [name for name, _ in ENVELOPE_COLUMNS]
            + [name for name, _ in CLOSED_LOOP_COLUMNS] + [ERROR_COLUMN])


def rows_of(variants: Sequence[Sequence[Tuple[str, Any]]], outcomes: Sequence[Outcome]
            ) -> List[List[Any]]:
    """Return one CSV row per variant (nan figures and the message if it failed)."""
    figure_names = [name for name, _ in ENVELOPE_COLUMNS + CLOSED_LOOP_COLUMNS]
    rows = []
    for overrides, outcome in zip(variants, outcomes):
        values = [value for _, value in overrides]
        values += [outcome.figures.get(name, math.nan) for name in figure_names]
        rows.append(values + [outcome.error])
    return rows


def csv_text(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """Return the CSV text (floats at full precision: repr)."""
    stream = io.StringIO()
    writer = csv.writer(stream, lineterminator='\n')
    writer.writerow(header)
    for row in rows:
        writer.writerow([repr(value) if isinstance(value, float) else value for value in row])
    return stream.getvalue()


# --- the plot ------------------------------------------------------------------------------


#: What the sweep plot shows: (title, unit, [(column, label), ...]).
SWEEP_PANELS = (
    ('tracking error (RMS)', 'm/s', [('rms_error_v_mps', 'v'), ('rms_error_vn_mps', 'v_n'),
                                     ('rms_error_combined_mps', '|[v, v_n, l*omega]|')]),
    ('settling time (worst step)', 's', [('settling_time_v_s', 'v'),
                                         ('settling_time_vn_s', 'v_n'),
                                         ('settling_time_omega_s', 'omega')]),
    ('current (worst wheel)', 'A', [('peak_current_A', 'peak'), ('rms_current_A', 'RMS')]),
    ('copper loss', 'J', [('copper_loss_J', 'copper loss')]),
    ('acceleration from rest', 'm/s^2', [('accel_forward_mps2', 'forward, motors'),
                                         ('accel_min_mps2', 'worst direction, motors'),
                                         ('floor_accel_min_mps2', 'worst direction, floor')]),
    ('top speed', 'm/s', [('top_speed_forward_mps', 'forward'),
                          ('top_speed_min_mps', 'worst direction')]),
)
#: The heat maps of a 2-parameter sweep: (column, title).
HEAT_MAPS = (
    ('rms_error_combined_mps', 'RMS |[v, v_n, l*omega]| error [m/s]'),
    ('peak_current_A', 'peak current, worst wheel [A]'),
    ('copper_loss_J', 'copper loss [J]'),
    ('saturated_fraction', 'saturated fraction [1]'),
    ('floor_accel_min_mps2', 'acceleration, worst direction, floor [m/s^2]'),
    ('top_speed_min_mps', 'top speed, worst direction [m/s]'),
)


def _colour_limits(values: np.ndarray) -> Dict[str, float]:
    """Return vmin and vmax that keep a (nearly) constant map readable; {} otherwise."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return {}
    low, high = float(finite.min()), float(finite.max())
    if high - low > 1e-9 * max(1.0, abs(high)):
        return {}
    margin = max(0.01 * abs(high), 1e-12)
    return {'vmin': low - margin, 'vmax': high + margin}


def plot_sweep(path: str, ranges: Sequence[ParamRange], variants, outcomes, *,
               title: str, points: int = DEFAULT_POINTS) -> None:
    """
    Write the sweep's figures against the parameter (1 parameter) or heat maps (2) as PNG.

    Failed variants are gaps (nan).
    """
    # Imported here: matplotlib is slow to import and the workers never plot.
    from matplotlib.figure import Figure

    figure = Figure(figsize=(13.0, 7.5), layout='constrained')
    figure.suptitle(title, fontsize=10)
    panels = figure.subplots(2, 3)
    if len(ranges) == 1:
        parameter = ranges[0]
        x_values = np.array([overrides[0][1] for overrides in variants], dtype=float)
        for axes, (panel_title, unit, curves) in zip(panels.flat, SWEEP_PANELS):
            for column, label in curves:
                y_values = np.array([outcome.figures.get(column, math.nan)
                                     for outcome in outcomes], dtype=float)
                y_values[~np.isfinite(y_values)] = math.nan
                axes.plot(x_values, y_values, marker='.', label=label)
            axes.set_title(panel_title, fontsize=9)
            axes.set_xlabel(f'{parameter.name} [{parameter.unit}]')
            axes.set_ylabel(f'[{unit}]')
            axes.grid(True, alpha=0.4)
            axes.legend(fontsize=7)
    else:
        first, second = (item.values(points) for item in ranges)
        for axes, (column, panel_title) in zip(panels.flat, HEAT_MAPS):
            values = np.array([outcome.figures.get(column, math.nan) for outcome in outcomes],
                              dtype=float).reshape(len(first), len(second))
            values[~np.isfinite(values)] = math.nan
            mesh = axes.pcolormesh(np.array(first, dtype=float), np.array(second, dtype=float),
                                   values.T, shading='nearest', cmap='viridis',
                                   **_colour_limits(values))
            figure.colorbar(mesh, ax=axes)
            axes.set_xlabel(f'{ranges[0].name} [{ranges[0].unit}]')
            axes.set_ylabel(f'{ranges[1].name} [{ranges[1].unit}]')
            axes.set_title(panel_title, fontsize=9)
    figure.savefig(path, format='png', dpi=110)
