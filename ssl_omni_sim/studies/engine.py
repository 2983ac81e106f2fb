"""
The engine of the studies: closed-loop runs of configuration variants in worker processes.

A task is ``(overrides, scenario key)``: the base configuration (a flat mapping of dotted
names) with some parameters set, validated by :func:`variant_params`, and one scenario. Its
run is :func:`~ssl_omni_sim.studies.lockstep.run_lockstep`, the controller and plant of the
configuration as the nodes run them, and its figures are :func:`run_figures` of the tracking
report of :func:`~ssl_omni_sim.studies.report.analyse` (:data:`CLOSED_LOOP_COLUMNS`), with
optionally the envelope of :mod:`ssl_omni_control.model.envelope`
(:func:`envelope_figures`, :data:`ENVELOPE_COLUMNS`). :func:`evaluate` runs the tasks of
``ssl_omni sweep`` (:mod:`ssl_omni_sim.studies.sweep`) and ``ssl_omni compare``
(:mod:`ssl_omni_sim.studies.compare`).

Two engines run the closed loops (``engine`` of :func:`evaluate`, :data:`ENGINES`):

- ``single``: each task alone, :func:`~ssl_omni_sim.studies.lockstep.run_lockstep`;
- ``batch``: the tasks of one scenario that share a wheel count, plant and control rate and
  a plant integrator (what :class:`~ssl_omni_sim.batch.plant.BatchPlant` needs in common, and
  what it steps alike: :func:`batch_group`) go in batches of up to :data:`MAX_BATCH` robots
  through :func:`~ssl_omni_sim.batch.lockstep.run_batch` with its traces, and each robot's
  traces, slip speeds and true pose too, become the :class:`RunRecord` that ``analyse`` reads
  (:func:`batch_run_records`): the same report, the same figures. A variant the batch refuses
  (:class:`~ssl_omni_sim.batch.plant.BatchError`: today only a controller design the single
  controller refuses too) runs on the single engine, and its :class:`Outcome` says why
  (:func:`engine_note`);
- ``auto`` (the default): ``batch``, but groups of fewer than :data:`MIN_BATCH` variants
  (:data:`MIN_TRACTION_BATCH` on ``traction`` plants) run on the single engine, which is
  faster for them.

The batch integrates every plant model as the single plant does (``seed`` with the same
exact ZOH, dry friction and ``rigid_body`` with the same Lawson RK4, ``traction`` with the
same ROS2 step and adaptive sub-steps; pinned within 1e-9 by ``test/test_batch.py``,
``test_batch_general.py`` and ``test_batch_traction.py``), so the two engines' figures agree
to round-off, the floor's too (``test/test_engine_batch.py``).

Runs are spread over worker processes, chunks of tasks (or one batch) at a time. The workers
fork from a server that imports this module (numpy, scipy, the model, controller and plant;
nothing of ROS), with one BLAS thread each: the matrices are 4x4 to 8x8, where more BLAS
threads only fight the workers for the cores. Every run is deterministic and the batches are
formed from the tasks alone (never from the number of workers), so the outcomes do not depend
on the number of workers.
"""

from contextlib import contextmanager
from dataclasses import dataclass, replace
import math
import multiprocessing
import os
import sys
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from ssl_omni_control.model.dynamics import coulomb_torque
from ssl_omni_control.model.envelope import compute_envelope
from ssl_omni_control.model.schema import ConfigError, OmniParams
from ssl_omni_sim.batch.controller import BatchController
from ssl_omni_sim.batch.lockstep import BatchRecord, run_batch
from ssl_omni_sim.batch.plant import BatchError, BatchPlant
from ssl_omni_sim.studies.config import params_from_flat
from ssl_omni_sim.studies.lockstep import run_lockstep, RunRecord
from ssl_omni_sim.studies.report import analyse, RunReport
from ssl_omni_sim.studies.scenarios import require_control_steps, Scenario, ScenarioError

#: This module's name: what the fork server of the workers imports.
WORKER_MODULE = 'ssl_omni_sim.studies.engine'
#: Modules of ROS 2 (top-level packages, and this package's ROS edge) that a worker process
#: must never have imported.
ROS_MODULES = ('rclpy', 'rcl_interfaces', 'rosidl_runtime_py', 'rosidl_parser', 'rpyutils',
               'builtin_interfaces', 'std_msgs', 'geometry_msgs', 'sensor_msgs', 'nav_msgs',
               'msg_adapters', 'ssl_omni_control.ros', 'ssl_omni_sim.ros')
#: Environment variables that set the thread count of the BLAS libraries numpy may use.
BLAS_THREAD_VARIABLES = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')
#: Largest number of tasks one worker takes at a time.
MAX_CHUNK = 16
#: Directions of the envelope of each variant: every 15 degrees.
ENVELOPE_DIRECTIONS = 24
#: The engines of :func:`evaluate` (see the module).
ENGINES = ('auto', 'batch', 'single')
#: Most robots in one batch run.
MAX_BATCH = 128
#: Memory the traces of one batch may take [bytes] (twice the kept arrays: the lists of
#: steps and the stacked arrays exist together for a moment).
BATCH_TRACE_BUDGET = 256 * 2 ** 20
#: With ``auto``, a group of fewer variants than this runs on the single engine: one robot
#: runs about 5 x slower in a batch than in run_lockstep, 16 about 2 x faster, 128 about 11 x
#: (a 4.5 s scenario at 1 kHz, 2 cores, 2026-12-22).
MIN_BATCH = 8
#: The same for ``traction`` plants, whose batch step costs more and whose robots each build
#: their contact rates: 8 robots took 0.8-1.8 x the single engine's time, 16 0.5-0.8 x, 64
#: 0.25-0.33 x (1 s scenario at 1 kHz, floor.mu 0.3 and 0.8, set-up included, 2 busy cores,
#: 2026-12-22).
MIN_TRACTION_BATCH = 16
#: The traces of a run that become a robot's :class:`RunRecord` (:func:`batch_run_records`).
RECORD_TRACES = ('command', 'reference', 'twist', 'pose', 'currents', 'applied_currents',
                 'wheel_speeds', 'saturated', 'null_space_speed', 'slip_speeds', 'true_twist',
                 'true_pose')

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
    ('peak_slip_mps', 'peak slip speed, worst wheel [m/s]'),
    ('sliding_time_s', 'time any wheel slid [s]'),
    ('odom_drift_m', 'final odom drift from the true pose [m]'),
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

#: (overrides, scenario key): one run; overrides are (dotted name, value) pairs.
Task = Tuple[Tuple[Tuple[str, Any], ...], str]


# --- variants and their validation ---------------------------------------------------------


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
        'peak_slip_mps': max(report.peak_slip),
        'sliding_time_s': report.sliding_time,
        'odom_drift_m': report.odom_drift,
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


# --- worker processes ----------------------------------------------------------------------


@dataclass(frozen=True)
class Outcome:
    """What one task gave: its report and figures, or the error that stopped it."""

    index: int
    report: Optional[RunReport]
    figures: Dict[str, float]
    error: str = ''
    #: The engine that ran it: ``batch`` or ``single``.
    engine: str = 'single'
    #: Why the single engine ran it although the batch was asked for ('' otherwise).
    fallback: str = ''


class Worker:
    """
    One worker of the engine: the base configuration and the scenarios, and a task run.

    Each worker process holds one; :meth:`run` evaluates one task and :meth:`run_batch` one
    batch of tasks; neither raises for a variant that fails (its error goes into the
    :class:`Outcome`).
    """

    def __init__(self, base: Mapping[str, Any], scenarios: Mapping[str, Scenario],
                 mu: Optional[float]):
        self.base = dict(base)
        self.scenarios = dict(scenarios)
        self.mu = mu

    def run(self, index: int, task: Task) -> Outcome:
        """Return the :class:`Outcome` of ``task`` (overrides, scenario), numbered ``index``."""
        overrides, key = task
        try:
            params = variant_params(self.base, overrides)
            scenario = self.scenarios[key]
            require_control_steps(scenario, params.controller.rate_hz)
            report = analyse(run_lockstep(params, scenario), scenario)
            figures = self._figures(params, report)
        except (ValueError, RuntimeError, ArithmeticError) as error:
            return Outcome(index, None, {}, f'{error.__class__.__name__}: {error}')
        return Outcome(index, report, figures)

    def _figures(self, params: OmniParams, report: RunReport) -> Dict[str, float]:
        figures = run_figures(report, float(np.mean(params.robot.wheel_distances)))
        if self.mu is not None:
            figures.update(envelope_figures(params, self.mu))
        return figures

    def _batched(self, chunk: Sequence[Tuple[int, Task]], params: Sequence[OmniParams],
                 scenario: Scenario) -> List[Outcome]:
        """Run ``chunk`` as one batch; raise BatchError if the batch refuses it."""
        records = batch_run_records(run_batch(params, scenario, traces=True), params)
        outcomes = []
        for (index, _), robot, record in zip(chunk, params, records):
            try:
                report = analyse(record, scenario)
                figures = self._figures(robot, report)
            except (ValueError, RuntimeError, ArithmeticError) as error:
                outcomes.append(Outcome(index, None, {}, f'{error.__class__.__name__}: '
                                        f'{error}', 'batch'))
                continue
            outcomes.append(Outcome(index, report, figures, engine='batch'))
        return outcomes

    def run_batch(self, chunk: Sequence[Tuple[int, Task]]
                  ) -> Tuple[List[Outcome], List[Tuple[int, Task, str]]]:
        """
        Run the tasks of ``chunk`` (one scenario) as one batch.

        Returns
        -------
        outcomes : list of Outcome
            Those of the tasks the batch ran.
        refused : list of (index, task, reason)
            The tasks the batch refuses (or that failed to build), for the single engine.

        """
        scenario = self.scenarios[chunk[0][1][1]]
        try:
            params = [variant_params(self.base, overrides) for _, (overrides, _) in chunk]
            return self._batched(chunk, params, scenario), []
        except BatchError as error:
            reason = str(error)
        except (ValueError, RuntimeError, ArithmeticError) as error:
            # Not a refusal: the single engine reports each variant's own error.
            return [], [(index, task, f'the batch run failed ({error})')
                        for index, task in chunk]
        reasons = [batch_refusal(variant_params(self.base, overrides))
                   for _, (overrides, _) in chunk]
        accepted = [item for item, why in zip(chunk, reasons) if not why]
        refused = [(index, task, why) for (index, task), why in zip(chunk, reasons) if why]
        if not refused:      # every robot alone is accepted, the mix is not
            return [], [(index, task, reason) for index, task in chunk]
        if not accepted:
            return [], refused
        outcomes, more = self.run_batch(accepted)
        return outcomes, refused + more


def batch_refusal(params: OmniParams) -> str:
    """
    Return why the batch cannot run ``params`` ('' if it can).

    The batch's own checks decide (a plant and a controller of one robot are built), so a
    feature the batch learns is used as soon as it is there. Every plant model and every
    controller option is batched: what is left is a design the single controller refuses
    too (then the single engine reports that variant's error).
    """
    try:
        BatchPlant([params])
        BatchController([params])
    except BatchError as error:
        return str(error).removeprefix('robot 0: ')
    return ''


def batch_group(params: OmniParams) -> Tuple[str, bool, int, float, float]:
    """
    Return what the robots of one batch share: plant integrator, wheel count and rates.

    ``(plant.model, dry friction, wheel count, plant.rate_hz, controller.rate_hz)``.
    :class:`~ssl_omni_sim.batch.plant.BatchPlant` needs the count and the plant rate in
    common and steps a batch with any ``rigid_body`` or dry-friction robot on the general
    integrator and its ``traction`` robots as a batch of their own, so robots of one model
    and friction go together: a ``seed`` robot keeps its exact step, and a batch has no
    ``traction`` part of a few robots (whose cost is per step, not per robot).
    """
    dry = coulomb_torque(params.motor, params.wheel) > 0.0
    return (params.plant.model, bool(dry), params.robot.wheel_count, params.plant.rate_hz,
            params.controller.rate_hz)


def batch_run_records(record: BatchRecord, params: Sequence[OmniParams]) -> List[RunRecord]:
    """
    Return each robot's :class:`RunRecord` of a batch run with ``traces=True``.

    The traces (steps, N, ...) of robot ``i`` become the arrays (steps, ...) of
    :func:`~ssl_omni_sim.studies.lockstep.run_lockstep`'s record: the odometry's twist and
    pose, and the floor's slip speeds and the true twist and pose (zero slip and the
    odometry itself on the no-slip models, as on the single plants).

    Raises
    ------
    ValueError
        For a record without traces, or ``params`` of another length than the batch.

    """
    traces = record.traces
    if traces is None:
        raise ValueError('batch_run_records needs a run_batch record with traces=True')
    if len(params) != len(record.modes):
        raise ValueError(f'params must have one entry per robot of the batch '
                         f'({len(record.modes)}), got {len(params)}')
    records = []
    for index, robot in enumerate(params):
        trace = {name: traces[name][:, index] for name in RECORD_TRACES}
        records.append(RunRecord(
            scenario=record.scenario, mode=record.modes[index], period=record.period,
            time=traces['time'], command=trace['command'], reference=trace['reference'],
            twist=trace['twist'], pose=trace['pose'], currents=trace['currents'],
            applied_currents=trace['applied_currents'], wheel_speeds=trace['wheel_speeds'],
            saturated=trace['saturated'].astype(bool),
            null_space_speed=trace['null_space_speed'],
            copper_loss=float(record.copper_loss[index]),
            electrical_energy=float(record.electrical_energy[index]),
            max_current=robot.motor.max_current, slip_speeds=trace['slip_speeds'],
            true_twist=trace['true_twist'], true_pose=trace['true_pose'],
            slip_velocity=robot.floor.slip_velocity))
    return records


_WORKER: Optional[Worker] = None


def _start_worker(base, scenarios, mu) -> None:
    global _WORKER
    _WORKER = Worker(base, scenarios, mu)


def _run_chunk(chunk: Sequence[Tuple[int, Task]]) -> List[Outcome]:
    return [_WORKER.run(index, task) for index, task in chunk]


def _run_batch_chunk(chunk: Sequence[Tuple[int, Task]]
                     ) -> Tuple[List[Outcome], List[Tuple[int, Task, str]]]:
    return _WORKER.run_batch(chunk)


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


#: The same, for other studies' pools (``montecarlo``; batch increment, issue 13).
one_blas_thread = _one_blas_thread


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
    return _single_chunks(list(enumerate(tasks)), workers)


def _single_chunks(numbered: Sequence[Tuple[int, Task]], workers: int
                   ) -> List[List[Tuple[int, Task]]]:
    size = max(1, min(MAX_CHUNK, math.ceil(len(numbered) / (4 * workers))))
    return [list(numbered[start:start + size]) for start in range(0, len(numbered), size)]


def batch_size(steps: int, wheel_count: int) -> int:
    """
    Return the most robots of one batch: :data:`MAX_BATCH`, fewer for long scenarios.

    Each robot keeps ``steps`` rows of 6 x 3 + 5 n + 1 numbers and a flag as traces (the
    command, reference, twist, pose, true twist and true pose; currents, applied currents,
    wheel speeds, slip speeds and normal loads; the null-space speed); the batch stays within
    :data:`BATCH_TRACE_BUDGET`.
    """
    per_robot = 2 * max(steps, 1) * (8 * (18 + 5 * wheel_count + 1) + 1)
    return max(1, min(MAX_BATCH, BATCH_TRACE_BUDGET // per_robot))


def batch_plan(base: Mapping[str, Any], scenarios: Mapping[str, Scenario],
               tasks: Sequence[Task], engine: str = 'auto'
               ) -> Tuple[List[List[Tuple[int, Task]]], List[Tuple[int, Task, str]]]:
    """
    Return the batches of ``tasks`` and the tasks for the single engine (see the module).

    Tasks of one scenario and :func:`batch_group` (plant model and dry friction, wheel count,
    plant and control rate) form a group, in the order of ``tasks``; a group is cut into
    equal batches of at most :func:`batch_size` robots. The batches depend on the tasks
    alone. A task whose configuration is invalid, and with ``auto`` every task of a group
    under :data:`MIN_BATCH` (:data:`MIN_TRACTION_BATCH`), goes to the single engine with the
    reason.

    Raises
    ------
    ValueError
        For an engine not in :data:`ENGINES`.

    """
    if engine not in ENGINES:
        raise ValueError(f'engine must be one of {", ".join(ENGINES)}, got {engine!r}')
    if engine == 'single':
        return [], [(index, task, '') for index, task in enumerate(tasks)]
    groups: Dict[Tuple, List[Tuple[int, Task]]] = {}
    single: List[Tuple[int, Task, str]] = []
    for index, task in enumerate(tasks):
        overrides, key = task
        try:
            params = variant_params(base, overrides)
        except ValueError as error:
            single.append((index, task, f'invalid ({error})'))
            continue
        groups.setdefault((key, *batch_group(params)), []).append((index, task))
    batches = []
    for (key, model, _, wheel_count, _, control_rate), members in groups.items():
        least = MIN_TRACTION_BATCH if model == 'traction' else MIN_BATCH
        if engine == 'auto' and len(members) < least:
            single += [(index, task, f'too few to batch ({len(members)} of one scenario, '
                        f'plant and rates, fewer than {least})') for index, task in members]
            continue
        steps = int(round(scenarios[key].duration * control_rate))
        count = math.ceil(len(members) / batch_size(steps, wheel_count))
        size = math.ceil(len(members) / count)
        batches += [members[start:start + size] for start in range(0, len(members), size)]
    return batches, sorted(single, key=lambda item: item[0])


def evaluate(base: Mapping[str, Any], scenarios: Mapping[str, Scenario],
             tasks: Sequence[Task], *, jobs: Optional[int] = None, mu: Optional[float] = None,
             progress: Optional[Callable[[int], None]] = None,
             engine: str = 'auto') -> List[Outcome]:
    """
    Run every task in worker processes; return the outcomes in the order of ``tasks``.

    Each task is ``(overrides, scenario key)``:
    :func:`~ssl_omni_sim.studies.lockstep.run_lockstep` (or a batch of
    :func:`~ssl_omni_sim.batch.lockstep.run_batch`, ``engine`` of :data:`ENGINES`, see the
    module) and :func:`~ssl_omni_sim.studies.report.analyse` of that scenario on ``base``
    with the overrides (and, with ``mu``, the envelope). ``progress(count)`` is called as
    chunks finish.

    Raises
    ------
    ValueError
        For an engine not in :data:`ENGINES`.

    """
    batches, single = batch_plan(base, scenarios, tasks, engine)
    if not tasks:
        return []
    jobs = jobs or os.cpu_count() or 1
    outcomes: List[Outcome] = []
    with worker_pool(max(1, min(jobs, len(tasks))), base, scenarios, mu) as pool:
        for done, refused in pool.imap_unordered(_run_batch_chunk, batches):
            outcomes.extend(done)
            single += refused
            if progress is not None and done:
                progress(len(done))
        reasons = {index: reason for index, _, reason in single}
        numbered = sorted((index, task) for index, task, _ in single)
        for done in pool.imap_unordered(_run_chunk, _single_chunks(numbered, jobs)):
            outcomes.extend(replace(outcome, fallback=reasons[outcome.index])
                            for outcome in done)
            if progress is not None:
                progress(len(done))
    outcomes.sort(key=lambda outcome: outcome.index)
    return outcomes


def engine_note(outcomes: Sequence[Outcome], what: str = 'runs') -> str:
    """
    Return one line on the engines that ran ``outcomes``, and why the batch did not run some.

    Empty when one engine ran everything as asked (every outcome batched, or the single
    engine asked for).
    """
    batched = sum(outcome.engine == 'batch' for outcome in outcomes)
    reasons: Dict[str, int] = {}
    for outcome in outcomes:
        if outcome.engine == 'single' and outcome.fallback:
            reasons[outcome.fallback] = reasons.get(outcome.fallback, 0) + 1
    if not reasons:
        return ''
    fallen = sum(reasons.values())
    shown = '; '.join(f'{count}: {reason}' for reason, count in list(reasons.items())[:3])
    more = f'; {len(reasons) - 3} more reasons' if len(reasons) > 3 else ''
    return (f'{batched} of {len(outcomes)} {what} on the batched core, {fallen} on the '
            f'single-robot engine ({shown}{more})')
