"""
``ssl_omni sweep``: envelope and closed-loop figures over a grid of design parameters.

Each variant is the configuration file with one value of every ``--param`` (several
``--param`` make the grid of all their combinations, the first one slowest). Every variant is
validated by :func:`~ssl_omni_control.model.params.params_from_flat` before any run starts. Its
figures are the envelope of :mod:`ssl_omni_control.model.envelope` (acceleration from rest in 24
directions, motors alone and with the floor limit at ``--mu``; top speeds) and the tracking
report of :mod:`ssl_omni_sim.studies.report` for one run of the scenario by
:func:`~ssl_omni_sim.studies.lockstep.run_lockstep`: the controller and plant of the file, as the
nodes run them.

Runs are spread over worker processes, chunks of variants at a time. The workers fork from a
server that imports this module (numpy, scipy, the model, controller and plant; nothing of
ROS), with one BLAS thread each: the matrices are 4x4 to 8x8, where more BLAS threads only
fight the workers for the cores. Every run is deterministic, so the CSV does not depend on
``--jobs``. The same engine (:func:`evaluate`) runs the study of ``ssl_omni compare``.
"""

import argparse
from contextlib import contextmanager
import csv
from dataclasses import dataclass
import io
import itertools
import math
import multiprocessing
import os
import sys
import time
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from ssl_omni_control.model.envelope import compute_envelope
from ssl_omni_control.model.schema import ConfigError, DOUBLE, INTEGER, OmniParams
from ssl_omni_sim.cli.args import check_output, finite_positive, integer_at_least
from ssl_omni_sim.studies.config import load_config, params_from_flat, STUDY_SCHEMA
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.report import analyse, RunReport
from ssl_omni_sim.studies.scenarios import (get_scenario, require_control_steps, Scenario,
                                            ScenarioError)

#: This module's name: what the fork server of the workers imports.
WORKER_MODULE = 'ssl_omni_sim.studies.sweep'
#: Top-level modules of ROS 2 that a worker process must never have imported.
ROS_MODULES = ('rclpy', 'rcl_interfaces', 'rosidl_runtime_py', 'rosidl_parser', 'rpyutils',
               'builtin_interfaces', 'std_msgs', 'geometry_msgs', 'sensor_msgs', 'nav_msgs',
               'msg_adapters', 'ssl_omni_control.ros.controller_node',
               'ssl_omni_control.ros.parameters', 'ssl_omni_sim.ros.plant_node')
#: Environment variables that set the thread count of the BLAS libraries numpy may use.
BLAS_THREAD_VARIABLES = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')
#: Largest number of variants one worker takes at a time.
MAX_CHUNK = 16
#: Points of a LO:HI range without a step, by default.
DEFAULT_POINTS = 5
#: Floor friction of the envelope's floor limit, by default (MODEL_NOTES: grSim's default).
DEFAULT_MU = 0.8
#: Directions of the envelope of each variant: every 15 degrees.
ENVELOPE_DIRECTIONS = 24
#: Guard against a grid nobody means to run.
MAX_VARIANTS = 1_000_000

#: Closed-loop figures of a run: (column, description); the column ends with its unit.
CLOSED_LOOP_COLUMNS = (
    ('rms_error_v_mps', 'RMS error v [m/s]'),
    ('rms_error_vn_mps', 'RMS error v_n [m/s]'),
    ('rms_error_omega_radps', 'RMS error omega [rad/s]'),
    ('rms_error_combined_mps', 'RMS |[v, v_n, l*omega]| error [m/s]'),
    ('peak_error_v_mps', 'peak error v [m/s]'),
    ('peak_error_vn_mps', 'peak error v_n [m/s]'),
    ('peak_error_omega_radps', 'peak error omega [rad/s]'),
    ('settling_time_v_s', 'settling time v, worst step [s]'),
    ('settling_time_vn_s', 'settling time v_n, worst step [s]'),
    ('settling_time_omega_s', 'settling time omega, worst step [s]'),
    ('peak_current_A', 'peak current, worst wheel [A]'),
    ('rms_current_A', 'RMS current, worst wheel [A]'),
    ('copper_loss_J', 'copper loss [J]'),
    ('saturated_fraction', 'saturated fraction of the time [1]'),
    ('null_space_rms_radps', 'RMS null-space speed |P w| [rad/s]'),
    ('final_position_error_m', 'final position error [m]'),
    ('final_heading_error_rad', 'final heading error [rad]'),
)
#: Envelope figures of a variant: (column, description).
ENVELOPE_COLUMNS = (
    ('accel_forward_mps2', 'largest acceleration forward, motors [m/s^2]'),
    ('accel_left_mps2', 'largest acceleration left, motors [m/s^2]'),
    ('accel_min_mps2', 'largest acceleration in the worst direction, motors [m/s^2]'),
    ('floor_accel_forward_mps2', 'largest acceleration forward, motors and floor [m/s^2]'),
    ('floor_accel_min_mps2', 'worst direction, motors and floor [m/s^2]'),
    ('angular_accel_radps2', 'largest angular acceleration, motors [rad/s^2]'),
    ('floor_angular_accel_radps2', 'largest angular acceleration, motors and floor [rad/s^2]'),
    ('top_speed_forward_mps', 'top speed forward [m/s]'),
    ('top_speed_min_mps', 'top speed in the worst direction [m/s]'),
    ('top_angular_speed_radps', 'top spin [rad/s]'),
)
ERROR_COLUMN = 'error'

#: (overrides, scenario key): one run; overrides are (dotted name, value) pairs.
Task = Tuple[Tuple[Tuple[str, Any], ...], str]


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


def range_argument(text: str) -> ParamRange:
    """Return :func:`parse_range` of ``text`` for argparse (one-line errors)."""
    try:
        return parse_range(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


#: --points and --jobs: at least one.
positive_int = integer_at_least(1)


# --- variants and their validation ---------------------------------------------------------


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


def variant_params(base: Mapping[str, Any], overrides: Sequence[Tuple[str, Any]]) -> OmniParams:
    """
    Return the validated parameters of ``base`` with ``overrides``, as a run would use them.

    Raises
    ------
    ConfigError
        For an invalid configuration, or a plant rate that is not a whole multiple of the
        control rate (the lockstep runner needs one).

    """
    flat = dict(base)
    flat.update(overrides)
    params = params_from_flat(flat)
    ratio = params.plant.rate_hz / params.controller.rate_hz
    if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError('plant.rate_hz', 'must be a whole multiple of controller.rate_hz '
                          f'({params.controller.rate_hz:g})', params.plant.rate_hz)
    return params


def describe(overrides: Sequence[Tuple[str, Any]]) -> str:
    """Return ``name=value, ...`` of a variant."""
    return ', '.join(f'{name}={value:g}' if isinstance(value, (int, float)) else
                     f'{name}={value}' for name, value in overrides)


def validate(base: Mapping[str, Any], variants: Sequence[Sequence[Tuple[str, Any]]],
             source: str = '', *, scenarios: Sequence[Scenario] = ()) -> None:
    """
    Check every variant before any run; raise ValueError naming the first invalid one.

    A variant is invalid when :func:`variant_params` refuses it, or when one of
    ``scenarios`` lasts less than one of its control periods (the run would be empty).
    """
    for overrides in dict.fromkeys(tuple(item) for item in variants):
        try:
            params = variant_params(base, overrides)
            for scenario in scenarios:
                require_control_steps(scenario, params.controller.rate_hz)
        except (ConfigError, ScenarioError) as error:
            where = f'{source}: ' if source else ''
            raise ValueError(f'{where}variant {describe(overrides) or "(the file)"}: '
                             f'{error}') from None


# --- figures -------------------------------------------------------------------------------


def _worst_settling(report: RunReport, axis: str) -> float:
    """Return the worst settling time of ``axis``: nan without a step, inf if one never settles."""
    times = [step.settling_time for step in report.steps if step.axis == axis]
    if not times:
        return math.nan
    if any(math.isnan(value) for value in times):
        return math.inf
    return float(max(times))


def run_figures(report: RunReport, wheel_distance: float) -> Dict[str, float]:
    """
    Return the closed-loop figures of :data:`CLOSED_LOOP_COLUMNS` of one run.

    ``rms_error_combined_mps`` puts the three axes in one unit: the RMS of
    ``|[e_v, e_vn, l e_omega]|`` with ``l`` the mean wheel distance (a rotation error moves
    the wheels at ``l e_omega``). A settling time is nan when the scenario has no step on
    that axis and inf when a step does not settle within its segment.
    """
    rms_v, rms_vn, rms_omega = report.rms_error
    peak_v, peak_vn, peak_omega = report.peak_error
    return {
        'rms_error_v_mps': rms_v,
        'rms_error_vn_mps': rms_vn,
        'rms_error_omega_radps': rms_omega,
        'rms_error_combined_mps': math.sqrt(rms_v ** 2 + rms_vn ** 2
                                            + (wheel_distance * rms_omega) ** 2),
        'peak_error_v_mps': peak_v,
        'peak_error_vn_mps': peak_vn,
        'peak_error_omega_radps': peak_omega,
        'settling_time_v_s': _worst_settling(report, 'v'),
        'settling_time_vn_s': _worst_settling(report, 'v_n'),
        'settling_time_omega_s': _worst_settling(report, 'omega'),
        'peak_current_A': max(report.peak_current),
        'rms_current_A': max(report.rms_current),
        'copper_loss_J': report.copper_loss,
        'saturated_fraction': report.saturated_fraction,
        'null_space_rms_radps': report.null_space_rms,
        'final_position_error_m': report.final_position_error,
        'final_heading_error_rad': report.final_heading_error,
    }


def envelope_figures(params: OmniParams, mu: float) -> Dict[str, float]:
    """Return the figures of :data:`ENVELOPE_COLUMNS` (every 15 degrees, floor at ``mu``)."""
    envelope = compute_envelope(params, mu=mu, directions=ENVELOPE_DIRECTIONS)
    left = ENVELOPE_DIRECTIONS // 4
    return {
        'accel_forward_mps2': float(envelope.max_acceleration[0]),
        'accel_left_mps2': float(envelope.max_acceleration[left]),
        'accel_min_mps2': float(np.min(envelope.max_acceleration)),
        'floor_accel_forward_mps2': float(envelope.floor_limited_acceleration[0]),
        'floor_accel_min_mps2': float(np.min(envelope.floor_limited_acceleration)),
        'angular_accel_radps2': envelope.max_angular_acceleration,
        'floor_angular_accel_radps2': envelope.floor_limited_angular_acceleration,
        'top_speed_forward_mps': float(envelope.top_speed[0]),
        'top_speed_min_mps': float(np.min(envelope.top_speed)),
        'top_angular_speed_radps': envelope.top_angular_speed,
    }


# --- the engine: worker processes ----------------------------------------------------------


@dataclass(frozen=True)
class Outcome:
    """What one task gave: its report and figures, or the error that stopped it."""

    index: int
    report: Optional[RunReport]
    figures: Dict[str, float]
    error: str = ''


class _Worker:
    """The state of one worker process: the base configuration and the scenarios."""

    def __init__(self, base: Mapping[str, Any], scenarios: Mapping[str, Scenario],
                 mu: Optional[float]):
        self.base = dict(base)
        self.scenarios = dict(scenarios)
        self.mu = mu

    def run(self, index: int, task: Task) -> Outcome:
        overrides, key = task
        try:
            params = variant_params(self.base, overrides)
            scenario = self.scenarios[key]
            require_control_steps(scenario, params.controller.rate_hz)
            report = analyse(run_lockstep(params, scenario), scenario)
            figures = run_figures(report, float(np.mean(params.robot.wheel_distances)))
            if self.mu is not None:
                figures.update(envelope_figures(params, self.mu))
        except (ValueError, RuntimeError, ArithmeticError) as error:
            return Outcome(index, None, {}, f'{error.__class__.__name__}: {error}')
        return Outcome(index, report, figures)


_WORKER: Optional[_Worker] = None


def _start_worker(base, scenarios, mu) -> None:
    global _WORKER
    _WORKER = _Worker(base, scenarios, mu)


def _run_chunk(chunk: Sequence[Tuple[int, Task]]) -> List[Outcome]:
    return [_WORKER.run(index, task) for index, task in chunk]


def loaded_ros_modules() -> List[str]:
    """Return the modules of :data:`ROS_MODULES` this process has imported (none, in a worker)."""
    return sorted(name for name in sys.modules
                  if any(name == ros or name.startswith(ros + '.') for ros in ROS_MODULES))


@contextmanager
def _one_blas_thread() -> Iterator[None]:
    """Set the BLAS thread variables to 1 (unless set) while the fork server starts."""
    saved = {name: os.environ.get(name) for name in BLAS_THREAD_VARIABLES}
    for name, value in saved.items():
        if value is None:
            os.environ[name] = '1'
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)


@contextmanager
def worker_pool(jobs: int, base: Mapping[str, Any], scenarios: Mapping[str, Scenario],
                mu: Optional[float] = None):
    """
    Yield a pool of ``jobs`` worker processes, each holding ``base`` and ``scenarios``.

    The workers fork from a server process that imports only this module (and what it
    imports): no ROS, whatever the calling process has loaded. They are ended on exit.
    """
    context = multiprocessing.get_context('forkserver')
    context.set_forkserver_preload([WORKER_MODULE])
    with _one_blas_thread():
        pool = context.Pool(jobs, initializer=_start_worker,
                            initargs=(dict(base), dict(scenarios), mu))
    try:
        yield pool
    finally:
        pool.terminate()
        pool.join()


def chunks_of(tasks: Sequence[Task], workers: int) -> List[List[Tuple[int, Task]]]:
    """Split ``tasks`` into chunks: about four per worker, at most :data:`MAX_CHUNK` each."""
    size = max(1, min(MAX_CHUNK, math.ceil(len(tasks) / (4 * workers))))
    numbered = list(enumerate(tasks))
    return [numbered[start:start + size] for start in range(0, len(numbered), size)]


def evaluate(base: Mapping[str, Any], scenarios: Mapping[str, Scenario],
             tasks: Sequence[Task], *, jobs: Optional[int] = None, mu: Optional[float] = None,
             progress: Optional[Callable[[int], None]] = None) -> List[Outcome]:
    """
    Run every task in worker processes; return the outcomes in the order of ``tasks``.

    Each task is ``(overrides, scenario key)``:
    :func:`~ssl_omni_sim.studies.lockstep.run_lockstep` and
    :func:`~ssl_omni_sim.studies.report.analyse` of that scenario on ``base`` with the
    overrides (and, with ``mu``, the envelope). ``progress(count)`` is called as chunks finish.
    """
    if not tasks:
        return []
    jobs = jobs or os.cpu_count() or 1
    workers = max(1, min(jobs, len(tasks)))
    chunks = chunks_of(tasks, workers)
    outcomes: List[Outcome] = []
    with worker_pool(min(workers, len(chunks)), base, scenarios, mu) as pool:
        for done in pool.imap_unordered(_run_chunk, chunks):
            outcomes.extend(done)
            if progress is not None:
                progress(len(done))
    outcomes.sort(key=lambda outcome: outcome.index)
    return outcomes


# --- ssl_omni sweep ------------------------------------------------------------------------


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


def _progress_bar(total: int, description: str, quiet: bool):
    # Imported here: only the command line shows a progress bar.
    from tqdm import tqdm

    return tqdm(total=total, desc=description, unit='run', file=sys.stderr, disable=quiet,
                dynamic_ncols=True, mininterval=0.5)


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


def run_sweep_command(arguments: argparse.Namespace) -> int:
    """Run ``ssl_omni sweep``: check everything, run the grid, write the CSV and plot."""
    if len(arguments.param) > 2 and arguments.plot:
        raise ValueError('argument --plot: a plot needs 1 or 2 --param (a heat map for 2)')
    check_output('--out', arguments.out)
    check_output('--plot', arguments.plot, '.png')
    if arguments.out and arguments.plot and \
            os.path.abspath(arguments.out) == os.path.abspath(arguments.plot):
        raise ValueError('arguments --out and --plot must name different files')
    base, _ = load_config(arguments.config)
    scenario = get_scenario(arguments.scenario, seed=arguments.seed)
    variants = grid(arguments.param, arguments.points)
    validate(base, variants, arguments.config, scenarios=(scenario,))
    started = time.perf_counter()
    with _progress_bar(len(variants), 'sweep', arguments.quiet) as bar:
        outcomes = evaluate(base, {scenario.name: scenario},
                            [(overrides, scenario.name) for overrides in variants],
                            jobs=arguments.jobs, mu=arguments.mu, progress=bar.update)
    elapsed = time.perf_counter() - started
    text = csv_text(columns(arguments.param), rows_of(variants, outcomes))
    if arguments.out:
        with open(arguments.out, 'w', encoding='utf-8', newline='') as stream:
            stream.write(text)
    else:
        sys.stdout.write(text)
    if arguments.plot:
        swept = ', '.join(f'{item.name} {item.text}' for item in arguments.param)
        plot_sweep(arguments.plot, arguments.param, variants, outcomes, points=arguments.points,
                   title=f'Sweep of {os.path.basename(arguments.config)}: {swept}; scenario '
                         f'{scenario.name} ({scenario.duration:g} s), floor mu = '
                         f'{arguments.mu:g}')
    failed = [outcome for outcome in outcomes if outcome.error]
    if arguments.out:
        print(f'{len(variants)} variants of {arguments.config} on scenario {scenario.name} '
              f'({scenario.duration:g} s) in {elapsed:.1f} s with {arguments.jobs} jobs: '
              f'{arguments.out}' + (f', plot {arguments.plot}' if arguments.plot else ''))
    for outcome in failed[:5]:
        print(f'ssl_omni sweep: variant {describe(variants[outcome.index])} failed: '
              f'{outcome.error}', file=sys.stderr)
    if len(failed) > 5:
        print(f'ssl_omni sweep: {len(failed) - 5} more variants failed (column error)',
              file=sys.stderr)
    return 0


def add_parser(commands) -> argparse.ArgumentParser:
    """Register ``ssl_omni sweep`` in the subparsers ``commands`` of ``ssl_omni``."""
    parser = commands.add_parser(
        'sweep', help='envelope and closed-loop figures over a grid of parameters',
        description='For each value of --param (the grid of all combinations for several), '
                    'the envelope figures and the tracking report of one closed-loop run of '
                    'the scenario; one CSV row per variant.')
    parser.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    parser.add_argument('--param', required=True, action='append', type=range_argument,
                        metavar='NAME=LO:HI[:STEP]',
                        help='numeric parameter of the schema and its range (repeatable: '
                             f'grid); without STEP, --points values (default {DEFAULT_POINTS})')
    parser.add_argument('--points', type=positive_int, default=DEFAULT_POINTS, metavar='N',
                        help='values of a LO:HI range without a step')
    parser.add_argument('--scenario', default='step', metavar='NAME',
                        help='built-in scenario or .yaml file (default step)')
    parser.add_argument('--seed', type=int, default=None, metavar='N',
                        help='seed of the random scenario (default 0)')
    parser.add_argument('--mu', type=finite_positive, default=DEFAULT_MU, metavar='MU',
                        help=f'floor friction of the envelope figures (default {DEFAULT_MU:g})')
    parser.add_argument('--out', metavar='FILE.csv',
                        help='write the CSV there (default: standard output)')
    parser.add_argument('--plot', metavar='OUT.png',
                        help='figures against the parameter (a heat map for 2 parameters)')
    parser.add_argument('--jobs', type=positive_int, default=os.cpu_count() or 1, metavar='N',
                        help='worker processes (default: every core, %(default)s)')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    parser.set_defaults(handler=run_sweep_command)
    return parser
