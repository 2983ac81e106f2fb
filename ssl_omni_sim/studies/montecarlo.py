"""
Monte Carlo robustness of the controllers: sampled robots, one batch run per controller.

Each ``--vary NAME=DIST`` draws a numeric parameter of the study schema per sample:

================================ ==================================================
``normal:S``                     relative: ``value (1 + S z)``, z standard normal
``uniform:LO:HI``                relative: ``value U(LO, HI)``
``normal_abs:MEAN:STD``          absolute: ``MEAN + STD z``
``uniform_abs:LO:HI``            absolute: ``U(LO, HI)``
================================ ==================================================

``value`` is the parameter in the configuration. The draws come from one seeded generator
in the order of the variations, so a seed gives the same robots whatever the controllers,
scenarios or chunking. Every controller (:data:`CONTROLLERS`) runs on the same sampled robots
(a paired comparison): by default designed for the configuration's nominal robot (what a team
knows) and run on the sampled plant; with ``matched`` designed for each sample. The runs are
:func:`~ssl_omni_sim.batch.lockstep.run_batch`, so the figures are those of
:func:`~ssl_omni_sim.studies.report.analyse` for each robot, the floor's traction limit of
the reference as the configuration sets it (``traction_limit`` in the summary). The floor's
figures are the batch record's slip figures (peak and RMS slip speed, the time any wheel slid,
the wheel odometry's drift from the true pose): non-zero on ``plant.model: traction``, zero
on the no-slip plants (:data:`SLIP_FIGURES`).

A robot's figure over the scenario set (:func:`over_scenarios`) is the duration-weighted RMS
of its RMS figures, the largest of its peaks and the sum of its energies and saturated times.
The recommendation (:func:`recommend`) is argued from the tail of those, not the mean.

The batches are independent and deterministic, so where they run changes nothing: in this
process, on a local pool of worker processes (a batch whose process died is run again), or
on a Dask distributed cluster (``scheduler``; a failed batch is retried by Dask) give the same
numbers to the last digit.
"""

import asyncio
from concurrent.futures import as_completed, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
import math
import multiprocessing
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from ssl_omni_control.model.schema import ConfigError, DOUBLE, OmniParams
from ssl_omni_sim.batch.lockstep import run_batch
from ssl_omni_sim.batch.plant import BatchError
from ssl_omni_sim.studies.config import params_from_flat, STUDY_SCHEMA
from ssl_omni_sim.studies.engine import one_blas_thread
from ssl_omni_sim.studies.report import commanded_path_points, ROUND_OFF_SLIP
from ssl_omni_sim.studies.scenarios import Scenario
import yaml

DISTRIBUTIONS = {'normal': 1, 'uniform': 2, 'normal_abs': 2, 'uniform_abs': 2}
#: The controllers a study can run, and the parameters that select each (on top of the file).
#: ``siso`` is the file's SISO design (``controller.siso.inertia``, corrected by default).
CONTROLLERS: Dict[str, Tuple[Tuple[str, Any], ...]] = {
    'lqr': (('controller.mode', 'lqr'),),
    'siso': (('controller.mode', 'siso'),),
    'siso_corrected': (('controller.mode', 'siso'), ('controller.siso.inertia', 'corrected')),
    'siso_motor_only': (('controller.mode', 'siso'),
                        ('controller.siso.inertia', 'motor_only')),
}
#: Most robots per batch run: bounds the memory (about 3 kB per robot) and a batch's work
#: (a batch costs about 1.3 ms per control step whatever its size up to a few thousand
#: robots, so 2000 robots over a 4 s scenario at 1 kHz is some seconds).
DEFAULT_CHUNK = 2000
#: Fewest robots per batch when the samples are split so that every worker has work.
MIN_CHUNK = 250
#: Times a failed batch is run again (Dask ``retries``; local: times the pool is rebuilt).
DEFAULT_RETRIES = 2
#: Seconds to wait for a Dask scheduler before giving up.
SCHEDULER_TIMEOUT_S = 3.0
#: Per-sample figures: (column, description, how it combines over the scenario set: ``rms``
#: duration-weighted RMS, ``max`` the largest, ``sum`` the total), units in the names.
FIGURES = (
    ('rms_error_v_mps', 'RMS error v', 'rms'),
    ('rms_error_vn_mps', 'RMS error v_n', 'rms'),
    ('rms_error_omega_radps', 'RMS error omega', 'rms'),
    ('rms_error_mps', 'RMS |[e_v, e_vn, l e_omega]|', 'rms'),
    ('peak_error_v_mps', 'peak error v', 'max'),
    ('peak_error_vn_mps', 'peak error v_n', 'max'),
    ('peak_error_omega_radps', 'peak error omega', 'max'),
    ('peak_current_A', 'peak current, worst wheel', 'max'),
    ('rms_current_A', 'RMS current, worst wheel', 'rms'),
    ('copper_loss_J', 'copper loss', 'sum'),
    ('electrical_energy_J', 'electrical energy', 'sum'),
    ('saturated_time_s', 'time saturated', 'sum'),
    ('null_space_rms_radps', 'RMS null-space speed |P w|', 'rms'),
    ('final_position_error_m', 'final position error against the commanded path', 'max'),
    ('peak_slip_mps', 'peak slip speed |s_i|, worst wheel', 'max'),
    ('rms_slip_mps', 'RMS slip speed, worst wheel', 'rms'),
    ('sliding_time_s', 'time any wheel slid (|s_i| > 5 floor.slip_velocity)', 'sum'),
    ('odom_drift_m', 'final wheel odometry drift from the true position', 'max'),
    ('peak_odom_drift_m', 'peak wheel odometry drift from the true position', 'max'),
    ('odom_heading_drift_rad', 'final wheel odometry heading drift', 'max'),
)
FIGURE_NAMES = tuple(name for name, _, _ in FIGURES)
#: The figure the paired comparison and the recommendation are argued on.
PAIRED_FIGURE = 'rms_error_mps'
#: The tail the recommendation is argued from, and the relative gap under which two tails are
#: even (then the lower p99 peak current decides: the same tracking for less motor stress).
TAIL = 'p99'
TAIL_TIE = 0.02
#: The figures of the text summary and of the plot.
SHOWN_FIGURES = ('rms_error_mps', 'peak_current_A', 'saturated_time_s', 'electrical_energy_J',
                 'copper_loss_J', 'final_position_error_m')
#: The floor's figures (zero on the no-slip plants): the summary and the plot show those of
#: :data:`SHOWN_SLIP_FIGURES` when a robot slipped (:func:`slipped`).
SLIP_FIGURES = ('peak_slip_mps', 'rms_slip_mps', 'sliding_time_s', 'odom_drift_m',
                'peak_odom_drift_m', 'odom_heading_drift_rad')
SHOWN_SLIP_FIGURES = ('peak_slip_mps', 'sliding_time_s', 'odom_drift_m')
#: Two-sided 95 % quantile of the standard normal.
Z95 = 1.959963984540054


class StudyRunError(ValueError):
    """A batch that could not be run: its worker died too often, or no cluster answered."""


@dataclass(frozen=True)
class Variation:
    """One parameter's distribution: ``kind`` of :data:`DISTRIBUTIONS`, its numbers."""

    name: str
    kind: str
    numbers: Tuple[float, ...]

    @property
    def text(self) -> str:
        """Return ``NAME=KIND:...`` as given."""
        return f'{self.name}={self.kind}:' + ':'.join(f'{x:g}' for x in self.numbers)

    def draw(self, value: float, generator: np.random.Generator, count: int) -> np.ndarray:
        """Return ``count`` draws around the configuration's ``value``."""
        if self.kind == 'normal':
            return value * (1.0 + self.numbers[0] * generator.standard_normal(count))
        if self.kind == 'uniform':
            return value * generator.uniform(self.numbers[0], self.numbers[1], count)
        if self.kind == 'normal_abs':
            return self.numbers[0] + self.numbers[1] * generator.standard_normal(count)
        return generator.uniform(self.numbers[0], self.numbers[1], count)


def parse_variation(text: str) -> Variation:
    """
    Return the :class:`Variation` of ``NAME=KIND:NUMBERS`` (see the module).

    Raises
    ------
    ValueError
        For a name the schema does not know or that is not a real number, an unknown
        distribution, the wrong count of numbers, numbers that are not finite, a negative
        spread or LO >= HI.

    """
    name, equals, spec = text.partition('=')
    name = name.strip()
    if not equals or not name:
        raise ValueError(f'must be NAME=DIST:NUMBERS (e.g. robot.mass=normal:0.1), got {text!r}')
    schema = STUDY_SCHEMA.by_name.get(name)
    if schema is None:
        raise ValueError(f'{name!r} is not a parameter of the schema')
    if schema.kind != DOUBLE:
        raise ValueError(f'{name!r} is not a real-valued parameter ({schema.kind}): only '
                         'real numbers can be sampled')
    kind, _, rest = spec.partition(':')
    if kind not in DISTRIBUTIONS:
        raise ValueError(f'the distribution of {name} must be one of '
                         f'{", ".join(DISTRIBUTIONS)}, got {kind!r}')
    parts = rest.split(':') if rest else []
    if len(parts) != DISTRIBUTIONS[kind]:
        form = 'S' if kind == 'normal' else ('MEAN:STD' if kind == 'normal_abs' else 'LO:HI')
        raise ValueError(f'the distribution of {name} must be {kind}:{form}, got {spec!r}')
    try:
        numbers = tuple(float(part) for part in parts)
    except ValueError:
        raise ValueError(f'the distribution of {name} needs numbers, got {spec!r}') from None
    if not all(math.isfinite(x) for x in numbers):
        raise ValueError(f'the distribution of {name} needs finite numbers, got {spec!r}')
    if kind == 'normal' and numbers[0] < 0.0 or kind == 'normal_abs' and numbers[1] < 0.0:
        raise ValueError(f'the spread of {name} must be >= 0, got {spec!r}')
    if kind in ('uniform', 'uniform_abs') and not numbers[1] > numbers[0]:
        raise ValueError(f'the distribution of {name} needs LO < HI, got {spec!r}')
    return Variation(name, kind, numbers)


def configured_value(params: OmniParams, name: str) -> float:
    """Return the value of the dotted ``name`` in ``params`` (``robot.mass`` ...)."""
    section, _, field = name.partition('.')
    return float(getattr(getattr(params, section), field))


def draw_samples(variations: Sequence[Variation], base: OmniParams, samples: int,
                 seed: int) -> Dict[str, np.ndarray]:
    """Return each varied parameter's ``samples`` values (one generator, in order)."""
    if samples < 1:
        raise ValueError(f'--samples must be >= 1, got {samples}')
    names = [variation.name for variation in variations]
    if len(set(names)) != len(names):
        raise ValueError('each parameter may be varied once, got ' + ', '.join(names))
    generator = np.random.default_rng(seed)
    return {variation.name: variation.draw(configured_value(base, variation.name), generator,
                                           samples) for variation in variations}


def sample_params(flat: Mapping[str, Any], values: Mapping[str, np.ndarray],
                  overrides: Mapping[str, Any]) -> List[OmniParams]:
    """
    Return the validated parameters of every sample.

    Raises
    ------
    ValueError
        Naming the first sample the schema refuses, its values and the rule.

    """
    count = len(next(iter(values.values()))) if values else 1
    result = []
    for index in range(count):
        sample = dict(flat)
        sample.update(overrides)
        sample.update({name: float(column[index]) for name, column in values.items()})
        try:
            result.append(params_from_flat(sample))
        except ConfigError as error:
            drawn = ', '.join(f'{name}={column[index]:.6g}' for name, column in values.items())
            raise ValueError(f'sample {index} ({drawn}): {error}; narrow the distribution')\
                from None
    return result


def with_overrides(params: OmniParams, overrides: Sequence[Tuple[str, Any]]) -> OmniParams:
    """Return ``params`` with the dotted ``overrides`` (``controller.siso.inertia`` ...) set."""
    for name, value in overrides:
        section, *path = name.split('.')
        params = params.replace(**{section: _replaced(getattr(params, section), path, value)})
    return params


def _replaced(node, path: Sequence[str], value: Any):
    if len(path) == 1:
        return replace(node, **{path[0]: value})
    return replace(node, **{path[0]: _replaced(getattr(node, path[0]), path[1:], value)})


def _figures(record, scenario: Scenario, plants: Sequence[OmniParams]) -> Dict[str, np.ndarray]:
    """Return the per-robot :data:`FIGURES` of a batch record, and ``duration_s``."""
    target = commanded_path_points(scenario, record.period, max(record.steps, 1))[-1]
    distance = np.array([float(np.mean(p.robot.wheel_distances)) for p in plants])
    duration = record.steps * record.period
    rms, peak = record.rms_error, record.peak_error
    return {
        'rms_error_v_mps': rms[:, 0], 'rms_error_vn_mps': rms[:, 1],
        'rms_error_omega_radps': rms[:, 2],
        'rms_error_mps': np.sqrt(rms[:, 0] ** 2 + rms[:, 1] ** 2 + (distance * rms[:, 2]) ** 2),
        'peak_error_v_mps': peak[:, 0], 'peak_error_vn_mps': peak[:, 1],
        'peak_error_omega_radps': peak[:, 2],
        'peak_current_A': record.peak_current.max(axis=1),
        'rms_current_A': record.rms_current.max(axis=1),
        'copper_loss_J': record.copper_loss, 'electrical_energy_J': record.electrical_energy,
        'saturated_time_s': record.saturated_fraction * duration,
        'null_space_rms_radps': record.null_space_rms,
        'final_position_error_m': np.hypot(record.final_pose[:, 0] - target[0],
                                           record.final_pose[:, 1] - target[1]),
        'peak_slip_mps': record.peak_slip.max(axis=1),
        'rms_slip_mps': record.rms_slip.max(axis=1),
        'sliding_time_s': record.sliding_time, 'odom_drift_m': record.odom_drift,
        'peak_odom_drift_m': record.peak_odom_drift,
        'odom_heading_drift_rad': record.odom_heading_drift,
        'duration_s': np.full(len(plants), duration),
    }


@dataclass(frozen=True)
class Chunk:
    """One batch of the study: robot ``start`` on, their designs and plants, a scenario."""

    index: int
    start: int
    designs: Tuple[OmniParams, ...]
    plants: Tuple[OmniParams, ...]
    scenario: Scenario
    mode: str

    @property
    def label(self) -> str:
        """Return what the batch runs, for messages."""
        return (f'batch {self.index} ({self.mode} on {self.scenario.name}, samples '
                f'{self.start}-{self.start + len(self.plants) - 1})')


def run_chunk(chunk: Chunk, fault: Optional[Callable[[int], None]] = None
              ) -> Dict[str, np.ndarray]:
    """
    Run one batch; return its figures (what a worker process or a Dask worker runs).

    ``fault(chunk.index)``, when given, runs first: the hook the tests inject a worker's
    death or a failure through.
    """
    if fault is not None:
        fault(chunk.index)
    try:
        record = run_batch(chunk.designs, chunk.scenario, plant_params=chunk.plants)
    except BatchError as error:
        raise ValueError(f'{chunk.mode} on {chunk.scenario.name}: {error}') from None
    return _figures(record, chunk.scenario, chunk.plants)


def choose_chunk(samples: int, groups: int, workers: int) -> int:
    """
    Return the robots per batch.

    :data:`DEFAULT_CHUNK`, or fewer so that ``workers`` each get two batches of the
    ``groups`` (controller, scenario) pairs, but no fewer than :data:`MIN_CHUNK` (a batch's
    cost is mostly per step, not per robot), and no more than ``samples``.
    """
    wanted_batches = math.ceil(2 * workers / max(groups, 1))
    return max(1, min(DEFAULT_CHUNK, max(MIN_CHUNK, math.ceil(samples / wanted_batches)),
                      samples))


def make_chunks(base: OmniParams, samples: Sequence[OmniParams], modes: Sequence[str],
                scenarios: Sequence[Scenario], *, matched: bool, chunk: int) -> List[Chunk]:
    """Return the batches of the study, scenario by scenario, mode by mode, then samples."""
    chunks = []
    for scenario in scenarios:
        for mode in modes:
            nominal = with_overrides(base, CONTROLLERS[mode])
            for start in range(0, len(samples), chunk):
                plants = tuple(samples[start:start + chunk])
                designs = tuple(with_overrides(p, CONTROLLERS[mode]) for p in plants) \
                    if matched else (nominal,) * len(plants)
                chunks.append(Chunk(len(chunks), start, designs, plants, scenario, mode))
    return chunks


def run_study(base: OmniParams, samples: Sequence[OmniParams], modes: Sequence[str],
              scenarios: Sequence[Scenario], *, matched: bool = False,
              chunk: Optional[int] = None, jobs: int = 1, scheduler: Optional[str] = None,
              retries: int = DEFAULT_RETRIES,
              fault: Optional[Callable[[int], None]] = None,
              ) -> Dict[Tuple[str, str], Dict[str, np.ndarray]]:
    """
    Run every mode on every scenario for all samples; return figures per (scenario, mode).

    The controller of a mode is designed for ``base`` (or, ``matched``, for each sample) and
    runs on each sample's plant; samples go in batches of ``chunk`` robots (default
    :func:`choose_chunk`), the batches on a Dask cluster at ``scheduler``, or on ``jobs``
    local worker processes. Every robot's run is independent and deterministic, so the
    figures do not depend on ``chunk``, ``jobs`` or the scheduler.

    Raises
    ------
    StudyRunError
        If no Dask scheduler answers at ``scheduler`` within :data:`SCHEDULER_TIMEOUT_S`, or
        a batch failed more than ``retries`` times.
    ValueError
        For a batch the batched core refuses (a plant model it does not have ...).

    """
    client = connect(scheduler) if scheduler else None
    try:
        workers = len(client.scheduler_info()['workers']) if client is not None else jobs
        size = chunk or choose_chunk(len(samples), len(modes) * len(scenarios), workers)
        chunks = make_chunks(base, samples, modes, scenarios, matched=matched, chunk=size)
        if client is not None:
            outputs = run_on_cluster(client, chunks, retries=retries, fault=fault)
        elif jobs > 1 and len(chunks) > 1:
            outputs = run_on_pool(chunks, jobs, retries=retries, fault=fault)
        else:
            outputs = [run_chunk(item, fault) for item in chunks]
    finally:
        if client is not None:
            client.close()
    results: Dict[Tuple[str, str], Dict[str, List[np.ndarray]]] = {}
    for item, figures in zip(chunks, outputs):
        columns = results.setdefault((item.scenario.name, item.mode), {})
        for name, value in figures.items():
            columns.setdefault(name, []).append(value)
    return {key: {name: np.concatenate(parts) for name, parts in columns.items()}
            for key, columns in results.items()}


def run_on_pool(chunks: Sequence[Chunk], jobs: int, *, retries: int = DEFAULT_RETRIES,
                fault: Optional[Callable[[int], None]] = None) -> List[Dict[str, np.ndarray]]:
    """
    Return :func:`run_chunk` of every batch, run on ``jobs`` local worker processes.

    A worker process that dies (killed, out of memory) breaks the pool: the batches finished
    are kept, the pool is rebuilt and the others run again, up to ``retries`` times.

    Raises
    ------
    StudyRunError
        If the pool broke more than ``retries`` times.

    """
    outputs: List[Optional[Dict[str, np.ndarray]]] = [None] * len(chunks)
    pending = list(range(len(chunks)))
    context = multiprocessing.get_context('forkserver')
    context.set_forkserver_preload([__name__])
    for attempt in range(retries + 1):
        lost = []
        with one_blas_thread():
            executor = ProcessPoolExecutor(min(jobs, len(pending)), mp_context=context)
            try:
                futures = {executor.submit(run_chunk, chunks[index], fault): index
                           for index in pending}
                for future in as_completed(futures):
                    try:
                        outputs[futures[future]] = future.result()
                    except BrokenProcessPool:
                        lost.append(futures[future])
            finally:
                executor.shutdown(wait=True, cancel_futures=True)
        if not lost:
            return outputs
        pending = sorted(lost)
    raise StudyRunError(f'a worker process died {retries + 1} times; '
                        f'{chunks[pending[0]].label} and {len(pending) - 1} other batches '
                        'did not finish')


def connect(address: str):
    """
    Return a Dask ``distributed.Client`` of the scheduler at ``address`` (``tcp://host:8786``).

    Raises
    ------
    StudyRunError
        If the package is missing or no scheduler answers within :data:`SCHEDULER_TIMEOUT_S`.

    """
    try:
        from distributed import Client
    except ImportError:
        raise StudyRunError('--scheduler needs the distributed package '
                            '(pip install -r requirements.txt)') from None
    try:
        asyncio.run(_handshake(address))
    except (ValueError, TypeError) as error:
        raise StudyRunError(f'--scheduler: {address!r} is not a Dask scheduler address '
                            f'({error})') from None
    except (OSError, asyncio.TimeoutError):
        raise StudyRunError(f'--scheduler: no Dask scheduler answered at {address} within '
                            f'{SCHEDULER_TIMEOUT_S:g} s') from None
    return Client(address, timeout=SCHEDULER_TIMEOUT_S, set_as_default=False)


async def _handshake(address: str) -> None:
    """Open and close a Dask connection to ``address`` within the timeout."""
    # A Client waits for ever on a port that accepts and never answers, and a failed one
    # leaves a background loop that complains at exit: this bounded probe fails first.
    from distributed.comm import connect as open_comm

    comm = await asyncio.wait_for(open_comm(address, timeout=SCHEDULER_TIMEOUT_S),
                                  SCHEDULER_TIMEOUT_S)
    comm.abort()


def run_on_cluster(client, chunks: Sequence[Chunk], *, retries: int = DEFAULT_RETRIES,
                   fault: Optional[Callable[[int], None]] = None
                   ) -> List[Dict[str, np.ndarray]]:
    """
    Return :func:`run_chunk` of every batch, run on the Dask cluster of ``client``.

    A batch that raises is retried ``retries`` times (``submit(retries=...)``); one whose
    worker died is rescheduled by Dask on another worker. The results come back in the
    batches' order, whatever order they finished in.

    Raises
    ------
    StudyRunError
        If a batch still failed.

    """
    from distributed import KilledWorker

    futures = [client.submit(run_chunk, item, fault, retries=retries, pure=False)
               for item in chunks]
    try:
        return client.gather(futures)
    except KilledWorker as error:
        raise StudyRunError(f'the Dask workers running a batch died too often ({error})') \
            from None
    except ValueError:
        raise
    except Exception as error:   # a batch that failed retries + 1 times, on a worker
        label = next((item.label for item, future in zip(chunks, futures)
                      if future.status == 'error'), 'a batch')
        raise StudyRunError(f'{label} failed {retries + 1} times on the cluster: '
                            f'{type(error).__name__}: {error}') from None
    finally:
        client.cancel(futures)


def over_scenarios(results, mode: str, scenarios: Sequence[Scenario]) -> Dict[str, np.ndarray]:
    """
    Return each robot's :data:`FIGURES` of ``mode`` over the scenario set.

    ``rms`` figures: sqrt(sum_s T_s f_s^2 / sum_s T_s), T_s the scenario's duration; ``max``:
    the largest over the scenarios; ``sum``: the total. One scenario: its own figures.
    """
    parts = [results[(scenario.name, mode)] for scenario in scenarios]
    durations = np.stack([part['duration_s'] for part in parts])
    combined = {}
    for name, _, how in FIGURES:
        values = np.stack([part[name] for part in parts])
        if how == 'rms':
            combined[name] = np.sqrt(np.sum(durations * values ** 2, axis=0)
                                     / np.sum(durations, axis=0))
        elif how == 'max':
            combined[name] = np.max(values, axis=0)
        else:
            combined[name] = np.sum(values, axis=0)
    return combined


def statistics(values: np.ndarray, drawn: Mapping[str, np.ndarray]) -> Dict[str, Any]:
    """Return mean, median, p90, p99, worst (largest) and the worst sample's parameters."""
    worst = int(np.argmax(values))
    return {'mean': float(np.mean(values)), 'median': float(np.median(values)),
            'p90': float(np.percentile(values, 90)), 'p99': float(np.percentile(values, 99)),
            'worst': float(values[worst]),
            'worst_sample': {'index': worst,
                             **{name: float(column[worst]) for name, column in drawn.items()}}}


def wilson_interval(successes: int, count: int) -> Tuple[float, float]:
    """Return the 95 % Wilson score interval of a proportion ``successes / count``."""
    share = successes / count
    denominator = 1.0 + Z95 ** 2 / count
    centre = (share + Z95 ** 2 / (2 * count)) / denominator
    half = Z95 * math.sqrt(share * (1 - share) / count + Z95 ** 2 / (4 * count ** 2)) \
        / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def paired(first: np.ndarray, second: np.ndarray) -> Dict[str, Any]:
    """
    Return the paired comparison of two controllers' figures on the same robots.

    ``p_better``: the share of robots where ``first`` is lower, with its 95 % Wilson
    interval ``ci95``; ``mean_difference`` of first - second with its 95 % normal interval.
    """
    difference = first - second
    count = difference.size
    better = int(np.count_nonzero(difference < 0.0))
    mean = float(np.mean(difference))
    spread = float(np.std(difference, ddof=1)) if count > 1 else math.inf
    half = Z95 * spread / math.sqrt(count)
    return {'p_better': better / count, 'ci95': list(wilson_interval(better, count)),
            'mean_difference': mean, 'mean_difference_ci95': [mean - half, mean + half]}


def recommend(controllers: Mapping[str, Mapping[str, Mapping[str, Any]]],
              samples: int) -> Dict[str, Any]:
    """
    Return the controller the tail of :data:`PAIRED_FIGURE` recommends, and why.

    The controller with the lowest :data:`TAIL` (p99) of the error over the scenario set
    wins; within :data:`TAIL_TIE` of the best, the lowest p99 of ``peak_current_A`` decides.
    The mean's choice is given beside it: where the two differ, the tail is what a team
    meets on its worst robots, the mean what it meets on a typical one.
    """
    tails = {mode: figures[PAIRED_FIGURE][TAIL] for mode, figures in controllers.items()}
    lowest = min(tails.values())
    even = [mode for mode, tail in tails.items() if tail <= lowest * (1.0 + TAIL_TIE)]
    currents = {mode: controllers[mode]['peak_current_A'][TAIL] for mode in even}
    best = min(even, key=currents.get) if len(even) > 1 else even[0]
    means = {mode: figures[PAIRED_FIGURE]['mean'] for mode, figures in controllers.items()}
    by_mean = min(means, key=means.get)
    others = ', '.join(f'{mode} {tail:.4g}' for mode, tail in tails.items() if mode != best)
    reason = (f'{best}: the lowest {TAIL} of {PAIRED_FIGURE} over the scenario set, '
              f'{tails[best]:.4g} m/s' + (f' (against {others})' if others else ''))
    if len(even) > 1:
        reason += (f'; within {TAIL_TIE:.0%} of ' + ', '.join(m for m in even if m != best)
                   + f', and the lower {TAIL} peak current ({currents[best]:.3g} A)')
    if by_mean != best:
        reason += (f'; the mean alone would pick {by_mean} ({means[by_mean]:.4g} against '
                   f'{means[best]:.4g} m/s), but its tail is longer')
    beyond = math.ceil(0.01 * samples)
    if samples < 100:
        reason += (f'; with {samples} samples the {TAIL} is an interpolation of the worst '
                   'few: use >= 1000 for a tail to argue from')
    return {'controller': best, 'figure': PAIRED_FIGURE, 'tail': TAIL, 'tails': tails,
            'tie_within': TAIL_TIE, 'even': even, 'by_mean': by_mean,
            'samples_beyond_tail': beyond, 'reason': reason}


def _paired_tests(figures: Mapping[str, Mapping[str, np.ndarray]],
                  modes: Sequence[str]) -> Dict[str, Any]:
    tests = {}
    for index, first in enumerate(modes):
        for second in modes[index + 1:]:
            tests[f'{first}_vs_{second}'] = paired(figures[first][PAIRED_FIGURE],
                                                   figures[second][PAIRED_FIGURE])
    return tests


def summary(results, drawn: Mapping[str, np.ndarray], modes: Sequence[str],
            scenarios: Sequence[Scenario], samples: int, matched: bool) -> Dict[str, Any]:
    """
    Return the JSON-ready summary.

    ``controllers[mode][figure]``: the statistics of each robot's figure over the scenario
    set (:func:`over_scenarios`); ``paired['a_vs_b']``: :func:`paired` on the same robots;
    ``recommendation``: :func:`recommend`; ``by_scenario[scenario]``: the same
    ``controllers`` and ``paired`` for each scenario alone.
    """
    combined = {mode: over_scenarios(results, mode, scenarios) for mode in modes}
    controllers = {mode: {name: statistics(combined[mode][name], drawn)
                          for name in FIGURE_NAMES} for mode in modes}
    by_scenario = {}
    for scenario in scenarios:
        alone = {mode: results[(scenario.name, mode)] for mode in modes}
        by_scenario[scenario.name] = {
            'controllers': {mode: {name: statistics(alone[mode][name], drawn)
                                   for name in FIGURE_NAMES} for mode in modes},
            'paired': _paired_tests(alone, modes)}
    return {'samples': samples, 'scenarios': [scenario.name for scenario in scenarios],
            'design': 'matched' if matched else 'nominal', 'paired_figure': PAIRED_FIGURE,
            'controllers': controllers, 'paired': _paired_tests(combined, modes),
            'recommendation': recommend(controllers, samples), 'by_scenario': by_scenario}


def csv_rows(results, drawn: Mapping[str, np.ndarray], modes: Sequence[str],
             scenarios: Sequence[Scenario]) -> Tuple[List[str], List[List[Any]]]:
    """Return the header and one row per (sample, scenario, mode)."""
    header = ['sample', 'scenario', 'mode', *drawn, *FIGURE_NAMES]
    rows = []
    for scenario in scenarios:
        for mode in modes:
            figures = results[(scenario.name, mode)]
            for index in range(len(figures[PAIRED_FIGURE])):
                rows.append([index, scenario.name, mode,
                             *(float(column[index]) for column in drawn.values()),
                             *(float(figures[name][index]) for name in FIGURE_NAMES)])
    return header, rows


def worst_config(flat: Mapping[str, Any], overrides: Mapping[str, Any], mode: str,
                 sample: Mapping[str, float], *, matched: bool, comment: str) -> str:
    """
    Return a params file that reruns one sample with ``ssl_omni run --config FILE``.

    ``/**`` holds the configuration, ``overrides`` and the controller of ``mode`` (and, with
    ``matched``, the sample's values too); ``omni_plant`` the sample's values, so the
    controller node is designed as in the study and the plant node is the sampled robot.
    """
    common = {**flat, **overrides, **dict(CONTROLLERS[mode])}
    if matched:
        common.update(sample)
    document = {'/**': {'ros__parameters': _nested(common)}}
    if sample:
        document['omni_plant'] = {'ros__parameters': _nested(sample)}
    lines = ''.join(f'# {line}\n' for line in comment.splitlines())
    return lines + yaml.safe_dump(document, sort_keys=False, default_flow_style=None)


def _nested(flat: Mapping[str, Any]) -> Dict[str, Any]:
    tree: Dict[str, Any] = {}
    for name, value in flat.items():
        *sections, key = name.split('.')
        node = tree
        for section in sections:
            node = node.setdefault(section, {})
        node[key] = list(value) if isinstance(value, tuple) else value
    return tree


def slipped(controllers: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> bool:
    """
    Return whether any robot of the summary's ``controllers`` slipped or its odometry drifted.

    Beyond the report's round-off (:data:`~ssl_omni_sim.studies.report.ROUND_OFF_SLIP`): on
    the no-slip plants every slip figure is zero and the summary and plot leave them out.
    """
    return any(figures[name]['worst'] > ROUND_OFF_SLIP for figures in controllers.values()
               for name in ('peak_slip_mps', 'peak_odom_drift_m'))


def format_summary(document: Mapping[str, Any]) -> str:
    """Return the summary as text: the tails per controller, the paired tests, the choice."""
    limit = document.get('traction_limit')
    reference = '' if limit is None else \
        f"; reference {'with' if limit else 'without'} the floor's traction limit"
    slip = slipped(document['controllers'])
    shown = SHOWN_FIGURES + (SHOWN_SLIP_FIGURES if slip else ())
    lines = [f"{document['samples']} sampled robots, controllers designed for the "
             f"{document['design']} robot{reference}"
             + ('' if slip else '; no wheel slipped (the slip figures are zero)'),
             'over the scenario set (' + ', '.join(document['scenarios']) + '):']
    for mode, figures in document['controllers'].items():
        lines += _format_tails(mode, figures, shown)
    for pair, test in document['paired'].items():
        lines.append(_format_pair(pair, test, 'the scenario set'))
    if len(document['scenarios']) > 1:
        for scenario, alone in document['by_scenario'].items():
            lines.append(f'on {scenario} alone:')
            for mode, figures in alone['controllers'].items():
                lines += _format_tails(mode, figures, (PAIRED_FIGURE, 'peak_current_A'))
            for pair, test in alone['paired'].items():
                lines.append(_format_pair(pair, test, scenario))
    lines.append('recommendation (from the tail, not the mean): '
                 + document['recommendation']['reason'])
    return '\n'.join(lines)


def _format_tails(mode: str, figures: Mapping[str, Any],
                  names: Sequence[str] = SHOWN_FIGURES) -> List[str]:
    lines = [f'  {mode}:', f'    {"figure":24s} {"median":>11s} {"p90":>11s} {"p99":>11s} '
             f'{"worst":>11s}  worst sample']
    for name in names:
        stats = figures[name]
        worst = stats['worst_sample']
        where = ', '.join(f'{key}={value:.6g}' for key, value in worst.items() if key != 'index')
        lines.append(f"    {name:24s} {stats['median']:11.4g} {stats['p90']:11.4g} "
                     f"{stats['p99']:11.4g} {stats['worst']:11.4g}  #{worst['index']}"
                     + (f' ({where})' if where else ''))
    return lines


def _format_pair(pair: str, test: Mapping[str, Any], where: str) -> str:
    first, second = pair.split('_vs_')
    low, high = test['ci95']
    mean_low, mean_high = test['mean_difference_ci95']
    return (f'  {first} beats {second} on the same robot over {where} ({PAIRED_FIGURE}): '
            f"P = {test['p_better']:.3f} [95% {low:.3f}, {high:.3f}]; mean difference "
            f"{test['mean_difference']:+.4g} [{mean_low:+.4g}, {mean_high:+.4g}] m/s")
