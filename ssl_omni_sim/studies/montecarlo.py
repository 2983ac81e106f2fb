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
scenarios or chunking. Every controller runs on the same sampled robots (a paired
comparison): by default designed for the configuration's nominal robot (what a team knows)
and run on the sampled plant; with ``matched`` designed for each sample. The runs are
:func:`~ssl_omni_sim.batch.lockstep.run_batch`, so the figures are those of
:func:`~ssl_omni_sim.studies.report.analyse` for each robot. The batch has no traction limit
of the reference yet: the study sets ``controller.traction_limit`` false and says so.
"""

from dataclasses import dataclass, replace
import math
import multiprocessing
from typing import Any, Dict, List, Mapping, Sequence, Tuple

import numpy as np
from ssl_omni_control.model.schema import ConfigError, DOUBLE, OmniParams
from ssl_omni_sim.batch.lockstep import run_batch
from ssl_omni_sim.batch.plant import BatchError
from ssl_omni_sim.studies.config import params_from_flat, STUDY_SCHEMA
from ssl_omni_sim.studies.engine import one_blas_thread
from ssl_omni_sim.studies.report import commanded_path_points
from ssl_omni_sim.studies.scenarios import Scenario

DISTRIBUTIONS = {'normal': 1, 'uniform': 2, 'normal_abs': 2, 'uniform_abs': 2}
#: Robots per batch run: bounds the memory (about 3 kB per robot) and the work per run.
DEFAULT_CHUNK = 2000
#: Per-sample figures: (column, description), units in the names.
FIGURES = (
    ('rms_error_v_mps', 'RMS error v'),
    ('rms_error_vn_mps', 'RMS error v_n'),
    ('rms_error_omega_radps', 'RMS error omega'),
    ('rms_error_combined_mps', 'RMS |[e_v, e_vn, l e_omega]|'),
    ('peak_error_v_mps', 'peak error v'),
    ('peak_error_vn_mps', 'peak error v_n'),
    ('peak_error_omega_radps', 'peak error omega'),
    ('peak_current_A', 'peak current, worst wheel'),
    ('rms_current_A', 'RMS current, worst wheel'),
    ('copper_loss_J', 'copper loss'),
    ('electrical_energy_J', 'electrical energy'),
    ('saturated_fraction', 'saturated fraction of the time'),
    ('null_space_rms_radps', 'RMS null-space speed |P w|'),
    ('final_position_error_m', 'final position error against the commanded path'),
)
#: The figure the paired comparison and the recommendation are argued on.
PAIRED_FIGURE = 'rms_error_combined_mps'
#: Two-sided 95 % quantile of the standard normal.
Z95 = 1.959963984540054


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


def _figures(record, scenario: Scenario, plants: Sequence[OmniParams]) -> Dict[str, np.ndarray]:
    """Return the per-robot :data:`FIGURES` of a batch record."""
    target = commanded_path_points(scenario, record.period, max(record.steps, 1))[-1]
    distance = np.array([float(np.mean(p.robot.wheel_distances)) for p in plants])
    rms, peak = record.rms_error, record.peak_error
    return {
        'rms_error_v_mps': rms[:, 0], 'rms_error_vn_mps': rms[:, 1],
        'rms_error_omega_radps': rms[:, 2],
        'rms_error_combined_mps': np.sqrt(rms[:, 0] ** 2 + rms[:, 1] ** 2
                                          + (distance * rms[:, 2]) ** 2),
        'peak_error_v_mps': peak[:, 0], 'peak_error_vn_mps': peak[:, 1],
        'peak_error_omega_radps': peak[:, 2],
        'peak_current_A': record.peak_current.max(axis=1),
        'rms_current_A': record.rms_current.max(axis=1),
        'copper_loss_J': record.copper_loss, 'electrical_energy_J': record.electrical_energy,
        'saturated_fraction': record.saturated_fraction,
        'null_space_rms_radps': record.null_space_rms,
        'final_position_error_m': np.hypot(record.final_pose[:, 0] - target[0],
                                           record.final_pose[:, 1] - target[1]),
    }


def _run_chunk(task) -> Dict[str, np.ndarray]:
    """Run one batch (designs, plants, scenario, label); return its figures."""
    designs, plants, scenario, label = task
    try:
        record = run_batch(designs, scenario, plant_params=plants)
    except BatchError as error:
        raise ValueError(f'{label}: {error}') from None
    return _figures(record, scenario, plants)


def run_study(base: OmniParams, samples: Sequence[OmniParams], modes: Sequence[str],
              scenarios: Sequence[Scenario], *, matched: bool = False,
              chunk: int = DEFAULT_CHUNK,
              jobs: int = 1) -> Dict[Tuple[str, str], Dict[str, np.ndarray]]:
    """
    Run every mode on every scenario for all samples; return figures per (scenario, mode).

    The controller of a mode is designed for ``base`` (or, ``matched``, for each sample) and
    runs on each sample's plant; samples go in chunks of ``chunk`` robots per batch, the
    batches on ``jobs`` worker processes. Every robot's run is independent and
    deterministic, so the figures do not depend on ``chunk`` or ``jobs``.
    """
    keys, tasks = [], []
    for scenario in scenarios:
        for mode in modes:
            for start in range(0, len(samples), chunk):
                plants = list(samples[start:start + chunk])
                designs = [_with_mode(p if matched else base, mode) for p in plants]
                keys.append((scenario.name, mode))
                tasks.append((designs, plants, scenario, f'{mode} on {scenario.name}'))
    if jobs > 1 and len(tasks) > 1:
        context = multiprocessing.get_context('forkserver')
        context.set_forkserver_preload([__name__])
        with one_blas_thread():
            pool = context.Pool(min(jobs, len(tasks)))
        with pool:
            outputs = pool.map(_run_chunk, tasks, chunksize=1)
    else:
        outputs = [_run_chunk(task) for task in tasks]
    results: Dict[Tuple[str, str], Dict[str, List[np.ndarray]]] = {}
    for key, figures in zip(keys, outputs):
        columns = results.setdefault(key, {name: [] for name, _ in FIGURES})
        for name, value in figures.items():
            columns[name].append(value)
    return {key: {name: np.concatenate(parts) for name, parts in columns.items()}
            for key, columns in results.items()}


def _with_mode(params: OmniParams, mode: str) -> OmniParams:
    return params.replace(controller=replace(params.controller, mode=mode))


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


def summary(results, drawn: Mapping[str, np.ndarray], modes: Sequence[str],
            scenarios: Sequence[Scenario], samples: int, matched: bool) -> Dict[str, Any]:
    """Return the JSON-ready summary: per controller and scenario, and the paired tests."""
    controllers = {mode: {scenario.name: {name: statistics(results[(scenario.name, mode)][name],
                                                           drawn)
                                          for name, _ in FIGURES}
                          for scenario in scenarios} for mode in modes}
    pairs = {}
    for index, first in enumerate(modes):
        for second in modes[index + 1:]:
            pairs[f'{first}_vs_{second}'] = {
                scenario.name: paired(results[(scenario.name, first)][PAIRED_FIGURE],
                                      results[(scenario.name, second)][PAIRED_FIGURE])
                for scenario in scenarios}
    return {'samples': samples, 'scenarios': [scenario.name for scenario in scenarios],
            'design': 'matched' if matched else 'nominal', 'traction_limit': False,
            'paired_figure': PAIRED_FIGURE, 'controllers': controllers, 'paired': pairs}


def csv_rows(results, drawn: Mapping[str, np.ndarray], modes: Sequence[str],
             scenarios: Sequence[Scenario]) -> Tuple[List[str], List[List[Any]]]:
    """Return the header and one row per (sample, scenario, mode)."""
    header = ['sample', 'scenario', 'mode', *drawn, *(name for name, _ in FIGURES)]
    rows = []
    for scenario in scenarios:
        for mode in modes:
            figures = results[(scenario.name, mode)]
            count = len(figures[PAIRED_FIGURE])
            for index in range(count):
                rows.append([index, scenario.name, mode,
                             *(float(column[index]) for column in drawn.values()),
                             *(float(figures[name][index]) for name, _ in FIGURES)])
    return header, rows


def format_summary(document: Mapping[str, Any]) -> str:
    """Return the summary as text: the tails per controller and the paired comparisons."""
    lines = [f"{document['samples']} sampled robots, controllers designed for the "
             f"{document['design']} robot; reference without the floor's traction limit "
             '(not batched yet)']
    for mode, by_scenario in document['controllers'].items():
        for scenario, figures in by_scenario.items():
            lines.append(f'{mode} on {scenario}:')
            lines.append(f'    {"figure":26s} {"median":>11s} {"p90":>11s} {"p99":>11s} '
                         f'{"worst":>11s}  worst sample')
            for name in (PAIRED_FIGURE, 'peak_current_A', 'rms_current_A',
                         'saturated_fraction', 'copper_loss_J', 'final_position_error_m'):
                stats = figures[name]
                worst = stats['worst_sample']
                where = ', '.join(f'{key}={value:.4g}' for key, value in worst.items()
                                  if key != 'index')
                lines.append(f"    {name:26s} {stats['median']:11.4g} {stats['p90']:11.4g} "
                             f"{stats['p99']:11.4g} {stats['worst']:11.4g}  #{worst['index']}"
                             + (f' ({where})' if where else ''))
    for pair, by_scenario in document['paired'].items():
        first, second = pair.split('_vs_')
        for scenario, test in by_scenario.items():
            low, high = test['ci95']
            lines.append(f'{first} beats {second} on {scenario} ({PAIRED_FIGURE}): '
                         f"P = {test['p_better']:.3f} [95% {low:.3f}, {high:.3f}]; mean "
                         f"difference {test['mean_difference']:+.4g} "
                         f"[{test['mean_difference_ci95'][0]:+.4g}, "
                         f"{test['mean_difference_ci95'][1]:+.4g}]")
            tails = {mode: document['controllers'][mode][scenario][PAIRED_FIGURE]['p99']
                     for mode in (first, second)}
            best = min(tails, key=tails.get)
            lines.append(f'    by the tail (p99 of {PAIRED_FIGURE}): {best} '
                         f'({tails[first]:.4g} against {tails[second]:.4g})')
    return '\n'.join(lines)
