"""
The SISO-versus-MIMO study that the report's §6 recommends, which ``ssl_omni compare`` runs.

Three wheel-speed loops on the same robot, with designed gains (hand-set
``controller.siso.kp``/``ki`` of the file are ignored):

- ``siso_motor_only``: one PI loop per wheel designed on J_eq alone (``controller.mode siso``,
  ``controller.siso.inertia motor_only``), what the report says the RoboCup teams do;
- ``siso_corrected``: the same loops designed on I'_d of eq. (22) (``inertia corrected``), the
  report's recommendation for weak coupling;
- ``lqr``: the discrete LQR with integral action on the coupled model (21).

The condition, chosen so that the loops are exposed honestly: with the feedforward and a
perfect model every controller tracks almost perfectly, so each runs on a plant that is *not*
its model, ``plant.model rigid_body`` (the velocity-product term of MODEL_NOTES E3, which no
controller models), and both with the feedforward off (the feedback loop alone: the
comparison of the loop designs, which decides the recommendation) and on (what is deployed;
the feedforward is the same for all three). ``--feedforward on|off`` runs one of them only,
``--plant-model seed`` the controllers' own model. The runs are those of
:func:`~ssl_omni_sim.studies.lockstep.run_lockstep`, whose loop closes within one control
period (as on the robot's own board), so the LQR is designed for
``controller.lqr.delay_steps`` 0 (the default of 2 is for a loop over DDS;
``--lqr-delay-steps`` sets it).

The figures of each run are those of :func:`ssl_omni_sim.studies.report.analyse` (see
:data:`ssl_omni_sim.studies.engine.CLOSED_LOOP_COLUMNS`); over the scenario set they are
aggregated as the RMS over all samples (duration-weighted). The recommendation compares the
aggregate ``|[v, v_n, l*omega]|`` error of inertia-corrected SISO and LQR: a gap under
:data:`GAP_THRESHOLD` means corrected SISO is enough. With ``--vary NAME=LO:HI`` the study is
repeated over the range to show how the gap follows the coupling figures of
:mod:`ssl_omni_control.model.coupling`.
"""

from dataclasses import dataclass
import math
import textwrap
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from ssl_omni_control.model.coupling import coupling_figures, CouplingFigures
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.studies.config import STUDY_SCHEMA
from ssl_omni_sim.studies.engine import (CLOSED_LOOP_COLUMNS, describe, evaluate, Outcome,
                                         validate, variant_params)
from ssl_omni_sim.studies.scenarios import Scenario
from ssl_omni_sim.studies.sweep import DEFAULT_POINTS, ParamRange

#: Below this relative gap between corrected SISO and LQR, corrected SISO is enough.
GAP_THRESHOLD = 0.10
#: Scenarios of the study, by default.
DEFAULT_SCENARIOS = ('step', 'spin_drive', 'random')
#: Resolution of the plot [dots per inch].
DPI = 110
#: The plant of the study, by default: not the controllers' model.
DEFAULT_PLANT_MODEL = 'rigid_body'
#: The loop delay the LQR of the study is designed for, by default: the lockstep loop (and
#: the robot's own) closes within one control period.
DEFAULT_LQR_DELAY_STEPS = 0


@dataclass(frozen=True)
class Controller:
    """One controller of the study and the parameters that select it."""

    key: str
    label: str
    description: str
    overrides: Tuple[Tuple[str, Any], ...]


@dataclass(frozen=True)
class Condition:
    """Feedforward on or off."""

    key: str
    feedforward: bool
    label: str


CONTROLLERS = (
    Controller('siso_motor_only', 'SISO motor-only', 'SISO PI per wheel designed on J_eq',
               (('controller.mode', 'siso'), ('controller.siso.inertia', 'motor_only'))),
    Controller('siso_corrected', 'SISO corrected',
               "SISO PI per wheel designed on I'_d (eq. 22)",
               (('controller.mode', 'siso'), ('controller.siso.inertia', 'corrected'))),
    Controller('lqr', 'LQR', 'discrete LQR with integral action on eq. (21)',
               (('controller.mode', 'lqr'),)),
)
CONTROLLERS_BY_KEY = {controller.key: controller for controller in CONTROLLERS}
CONDITIONS = {
    'off': Condition('off', False, 'feedforward off (the loop alone)'),
    'on': Condition('on', True, 'feedforward on (as deployed)'),
}
#: What ``--feedforward`` selects, in the order they are run and shown.
FEEDFORWARD_CHOICES = {'both': ('off', 'on'), 'off': ('off',), 'on': ('on',)}
#: Designed gains for every SISO controller of the study.
DESIGNED_GAINS = (('controller.siso.kp', ()), ('controller.siso.ki', ()))
#: Rows of the table: (figure column, label).
TABLE_ROWS = (
    ('rms_error_v_mps', 'RMS error v [m/s]'),
    ('rms_error_vn_mps', 'RMS error v_n [m/s]'),
    ('rms_error_omega_radps', 'RMS error omega [rad/s]'),
    ('rms_error_combined_mps', 'RMS |[v,v_n,l*omega]| err [m/s]'),
    ('settling_time_v_s', 'settling v, worst [s]'),
    ('settling_time_vn_s', 'settling v_n, worst [s]'),
    ('settling_time_omega_s', 'settling omega, worst [s]'),
    ('peak_current_A', 'peak current, worst wheel [A]'),
    ('rms_current_A', 'RMS current, worst wheel [A]'),
    ('copper_loss_J', 'copper loss [J]'),
    ('saturated_fraction', 'saturated [fraction]'),
    ('null_space_rms_radps', 'null-space speed RMS [rad/s]'),
    ('final_position_error_m', 'final position error [m]'),
    ('final_heading_error_rad', 'final heading error [rad]'),
    ('peak_slip_mps', 'peak slip, worst wheel [m/s]'),
    ('sliding_time_s', 'time sliding [s]'),
    ('odom_drift_m', 'odom drift at the end [m]'),
)
#: Rows of the summary over the scenario set.
SUMMARY_ROWS = (
    ('rms_error_v_mps', 'RMS error v [m/s]'),
    ('rms_error_vn_mps', 'RMS error v_n [m/s]'),
    ('rms_error_omega_radps', 'RMS error omega [rad/s]'),
    ('rms_error_combined_mps', 'RMS |[v,v_n,l*omega]| err [m/s]'),
    ('peak_current_A', 'peak current, worst wheel [A]'),
    ('copper_loss_J', 'copper loss, total [J]'),
    ('saturated_fraction', 'saturated [fraction]'),
)
_RMS_FIGURES = ('rms_error_v_mps', 'rms_error_vn_mps', 'rms_error_omega_radps',
                'rms_error_combined_mps', 'rms_current_A', 'null_space_rms_radps')
_COLOURS = {'siso_motor_only': '#b0b0b0', 'siso_corrected': '#6fa8dc', 'lqr': '#d9661f'}


@dataclass(frozen=True)
class Setting:
    """The plant and the LQR's delay model of the study: the same for every run."""

    plant_model: str = DEFAULT_PLANT_MODEL
    lqr_delay_steps: int = DEFAULT_LQR_DELAY_STEPS


def run_overrides(controller: Controller, condition: Condition, setting: Setting = Setting(),
                  extra: Sequence[Tuple[str, Any]] = ()) -> Tuple[Tuple[str, Any], ...]:
    """Return the parameter overrides of one run of the study."""
    delay = ((('controller.lqr.delay_steps', setting.lqr_delay_steps),)
             if controller.key == 'lqr' else ())
    return (DESIGNED_GAINS + controller.overrides + delay
            + (('controller.feedforward', condition.feedforward),
               ('plant.model', setting.plant_model)) + tuple(extra))


def aggregate(figures: Sequence[Mapping[str, float]], durations: Sequence[float]
              ) -> Dict[str, float]:
    """
    Return figures over a scenario set: RMS over all samples, totals and worst values.

    RMS figures combine as ``sqrt(sum(d_s x_s^2) / sum(d_s))`` (every scenario at the same
    control rate: the RMS over all samples), the copper loss adds up, the saturated fraction
    is duration-weighted and the peak current is the largest.
    """
    weights = np.asarray(durations, dtype=float)
    total = float(np.sum(weights))
    result = {}
    for name in _RMS_FIGURES:
        values = np.array([item[name] for item in figures])
        result[name] = float(math.sqrt(np.sum(weights * values ** 2) / total))
    result['copper_loss_J'] = float(sum(item['copper_loss_J'] for item in figures))
    result['peak_current_A'] = float(max(item['peak_current_A'] for item in figures))
    result['saturated_fraction'] = float(np.sum(weights * np.array(
        [item['saturated_fraction'] for item in figures])) / total)
    return result


def ratios(summary: Mapping[str, Mapping[str, float]], numerator: str, denominator: str
           ) -> Dict[str, float]:
    """Return error ratios numerator / denominator per axis and combined (nan if 0 / 0)."""
    result = {}
    for name, axis in (('rms_error_v_mps', 'v'), ('rms_error_vn_mps', 'v_n'),
                       ('rms_error_omega_radps', 'omega'), ('rms_error_combined_mps',
                                                            'combined')):
        top, bottom = summary[numerator][name], summary[denominator][name]
        result[axis] = top / bottom if bottom > 0.0 else (math.nan if top == 0.0 else math.inf)
    return result


def coupling_summary(figures: CouplingFigures) -> Dict[str, Any]:
    """Return the coupling figures the study cites (the spread of the mode inertias)."""
    relative = np.asarray(figures.relative_inertia_corrected)
    return {
        'verdict': figures.verdict,
        'max_inertia_ratio': float(figures.max_inertia_ratio),
        'mode_inertia_min': float(np.min(relative)),
        'mode_inertia_max': float(np.max(relative)),
        'mode_deviation': float(np.max(np.abs(relative - 1.0))),
    }


@dataclass(frozen=True)
class Recommendation:
    """The controller the study recommends, the sentence that says so, and the gaps."""

    controller: str
    text: str
    deciding_condition: str
    gaps: Dict[str, float]
    notes: Tuple[str, ...]

    def as_dict(self) -> dict:
        """Return the recommendation as JSON-ready values."""
        return {'controller': self.controller, 'text': self.text,
                'deciding_condition': self.deciding_condition, 'gaps': dict(self.gaps),
                'notes': list(self.notes), 'gap_threshold': GAP_THRESHOLD}


def _times(value: float) -> str:
    return f'{value:.2f}x' if math.isfinite(value) else 'n/a'


def recommend(summary: Mapping[str, Mapping[str, Mapping[str, float]]],
              coupling: Mapping[str, Any], scenario_names: Sequence[str]) -> Recommendation:
    """
    Return the recommendation from the aggregate figures of each condition.

    The deciding condition is the loop alone (feedforward off) when it was run: the
    feedforward is the same for every controller, so the loops' designs are compared there;
    otherwise the one condition run. The gap is the aggregate ``|[v, v_n, l*omega]|`` error
    of inertia-corrected SISO over LQR's: at least ``1 + GAP_THRESHOLD`` recommends LQR, at
    most ``1 / (1 + GAP_THRESHOLD)`` or in between inertia-corrected SISO.
    """
    deciding = 'off' if 'off' in summary else next(iter(summary))
    gaps = {key: ratios(values, 'siso_corrected', 'lqr')['combined']
            for key, values in summary.items()}
    axes = ratios(summary[deciding], 'siso_corrected', 'lqr')
    errors = summary[deciding]
    siso_error = errors['siso_corrected']['rms_error_combined_mps']
    lqr_error = errors['lqr']['rms_error_combined_mps']
    gap = gaps[deciding]
    others = ''.join(f'; with the {CONDITIONS[key].label} {_times(value)}'
                     for key, value in gaps.items() if key != deciding)
    numbers = (f'with the {CONDITIONS[deciding].label} over {", ".join(scenario_names)}: '
               f'RMS |[v, v_n, l*omega]| error {1e3 * lqr_error:.3g} vs {1e3 * siso_error:.3g}'
               f' mm/s, v {_times(axes["v"])}, v_n {_times(axes["v_n"])}, omega '
               f'{_times(axes["omega"])}{others}')
    modes = (f"coupling is {coupling['verdict']} (modes at {coupling['mode_inertia_min']:.2f}-"
             f"{coupling['mode_inertia_max']:.2f} of I'_d, largest H_ik/H_ii "
             f"{coupling['max_inertia_ratio']:.2f})")
    if gap >= 1.0 + GAP_THRESHOLD:
        choice = 'lqr'
        text = (f'LQR tracks {gap:.2f}x better than inertia-corrected SISO on this robot '
                f'({numbers}); {modes}; recommend LQR')
    elif gap <= 1.0 / (1.0 + GAP_THRESHOLD):
        choice = 'siso_corrected'
        text = (f'inertia-corrected SISO tracks {1.0 / gap:.2f}x better than LQR on this robot '
                f'({numbers}); {modes}; recommend inertia-corrected SISO')
    else:
        choice = 'siso_corrected'
        text = (f'the gap is under {100 * GAP_THRESHOLD:.0f}%: LQR tracks only '
                f'{_times(gap)} better than inertia-corrected SISO ({numbers}); {modes}; '
                'inertia-corrected SISO is enough and simpler for the FPGA; recommend '
                'inertia-corrected SISO')
    if deciding == 'off':
        notes = ['decided with the feedforward off: all three add the same feedforward, so the '
                 'loop designs are compared without it']
    else:
        notes = [f'decided on the only condition run, {CONDITIONS[deciding].label}']
    deployed = gaps.get('on')
    if deciding == 'off' and deployed is not None and choice == 'lqr' and \
            deployed < 1.0 + GAP_THRESHOLD:
        notes.append(f'with the feedforward on the gap shrinks to {_times(deployed)}: '
                     'inertia-corrected SISO plus the feedforward is acceptable while the '
                     'model (H_j, C_j) is accurate')
    for key, values in summary.items():
        inertia = ratios(values, 'siso_motor_only', 'siso_corrected')['combined']
        verdict = ('the inertia correction of report §6 matters' if inertia >= 1.0 +
                   GAP_THRESHOLD else 'the inertia correction changes little here')
        notes.append(f'{CONDITIONS[key].label}: motor-only SISO has {_times(inertia)} the error '
                     f'of inertia-corrected SISO ({verdict})')
    return Recommendation(choice, text, deciding, gaps, tuple(notes))


# --- the study ------------------------------------------------------------------------------


@dataclass(frozen=True)
class StudyPoint:
    """The study at one configuration: runs, aggregates and coupling figures."""

    value: Optional[float]
    runs: Dict[str, Dict[str, Dict[str, Outcome]]]
    summary: Dict[str, Dict[str, Dict[str, float]]]
    coupling: CouplingFigures
    wheel_distance: float


def _check_outcomes(outcomes: Sequence[Outcome], tasks) -> None:
    for outcome in outcomes:
        if outcome.error:
            overrides, scenario = tasks[outcome.index]
            raise ValueError(f'the run of {scenario} with {describe(overrides)} failed: '
                             f'{outcome.error}')


@dataclass(frozen=True)
class StudyPlan:
    """Every run of a study, validated: the configurations, the tasks and where they go."""

    base: Dict[str, Any]
    scenarios: Dict[str, Scenario]
    vary: Optional[ParamRange]
    values: Tuple[Optional[float], ...]
    tasks: Tuple[Any, ...]
    keys: Tuple[Tuple[int, str, str, str], ...]


def plan_study(base: Mapping[str, Any], scenarios: Mapping[str, Scenario], *,
               conditions: Sequence[str] = ('off', 'on'),
               setting: Setting = Setting(), vary: Optional[ParamRange] = None,
               points: int = DEFAULT_POINTS, source: str = '') -> StudyPlan:
    """
    Return the runs of the study on ``base`` (a flat configuration), every one validated.

    The first configuration is the file's own (value None); with ``vary``, one per value of
    the range follows. Each has every condition x scenario x controller.

    Raises
    ------
    ValueError
        For a range that gives no valid values or an invalid configuration of any run.

    """
    values: List[Optional[float]] = [None]
    if vary is not None:
        values += list(vary.values(points))
    validate(base, [() if value is None else ((vary.name, value),) for value in values], source)
    tasks = []
    keys = []
    for index, value in enumerate(values):
        extra = () if value is None else ((vary.name, value),)
        for condition in conditions:
            for scenario in scenarios:
                for controller in CONTROLLERS:
                    tasks.append((run_overrides(controller, CONDITIONS[condition],
                                                setting, extra), scenario))
                    keys.append((index, condition, scenario, controller.key))
    validate(base, [overrides for overrides, _ in tasks], source)
    return StudyPlan(dict(base), dict(scenarios), vary, tuple(values), tuple(tasks),
                     tuple(keys))


def run_study(plan: StudyPlan, *, jobs: Optional[int] = None, progress=None,
              engine: str = 'auto') -> List[StudyPoint]:
    """
    Run a planned study; return one :class:`StudyPoint` per configuration.

    ``engine`` is that of :func:`~ssl_omni_sim.studies.engine.evaluate`: the runs of one
    scenario go through the batched core together (every configuration, condition and
    controller) where it takes them.

    Raises
    ------
    ValueError
        If a run fails.

    """
    outcomes = evaluate(plan.base, plan.scenarios, plan.tasks, jobs=jobs, progress=progress,
                        engine=engine)
    _check_outcomes(outcomes, plan.tasks)
    study = []
    for index, value in enumerate(plan.values):
        runs: Dict[str, Dict[str, Dict[str, Outcome]]] = {}
        for key, outcome in zip(plan.keys, outcomes):
            if key[0] == index:
                runs.setdefault(key[1], {}).setdefault(key[2], {})[key[3]] = outcome
        summary = {}
        for condition, by_scenario in runs.items():
            summary[condition] = {}
            for controller in CONTROLLERS:
                done = [by_scenario[scenario][controller.key] for scenario in plan.scenarios]
                summary[condition][controller.key] = aggregate(
                    [outcome.figures for outcome in done],
                    [outcome.report.duration for outcome in done])
        extra = () if value is None else ((plan.vary.name, value),)
        params = variant_params(plan.base, extra)
        study.append(StudyPoint(value, runs, summary, coupling_figures(OmniModel(params)),
                                float(np.mean(params.robot.wheel_distances))))
    return study


def study_outcomes(study: Sequence[StudyPoint]) -> List[Outcome]:
    """Return every run's :class:`Outcome` of a study (for the engines' note)."""
    return [outcome for point in study for by_scenario in point.runs.values()
            for by_controller in by_scenario.values() for outcome in by_controller.values()]


# --- output ---------------------------------------------------------------------------------


def _cell(value: float) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return '-'
    if math.isinf(value):
        return 'n/s'
    return f'{value:.4g}'


def _table_header(conditions: Sequence[str], width: int) -> List[str]:
    groups = [f'{CONDITIONS[key].label:^{3 * 11}s}' for key in conditions]
    names = ''.join(f'{controller.label.replace("SISO ", ""):>11s}' for controller in CONTROLLERS)
    return [' ' * width + '  '.join(groups).rstrip(),
            f'{"figure":{width}s}' + '  '.join([names] * len(conditions))]


def setting_text(setting: Setting, base: Mapping[str, Any]) -> List[str]:
    """Return the sentences that say which plant and LQR delay model the study used."""
    spec = STUDY_SCHEMA.by_name['controller.lqr.delay_steps']
    in_file = base.get(spec.name, spec.default)
    plant = {
        'rigid_body': 'plant.model rigid_body: the velocity-product term of MODEL_NOTES E3, '
                      'which no controller models',
        'traction': 'plant.model traction: wheels that slip on the floor (floor.mu, '
                    'floor.slip_velocity), which no controller models',
    }.get(setting.plant_model, f"plant.model {setting.plant_model}: the controllers' own model")
    delay = (f'LQR designed for controller.lqr.delay_steps = {setting.lqr_delay_steps}'
             + (' (the lockstep loop closes within one period, as on the robot)'
                if setting.lqr_delay_steps == 0 else '')
             + (f'; the file has {in_file}' if in_file != setting.lqr_delay_steps else '')
             + ' (--lqr-delay-steps).')
    return [f'Plant: {plant} (--plant-model).', delay]


def format_study(study: Sequence[StudyPoint], scenarios: Mapping[str, Scenario],
                 recommendation: Recommendation, *, config: str,
                 setting: Sequence[str] = (), vary: Optional[ParamRange] = None) -> str:
    """Return the text of ``ssl_omni compare``: the table, the coupling, the recommendation."""
    point = study[0]
    conditions = list(point.runs)
    width = 33
    lines = [f'Controller study of {config} (report §6), designed gains.', *setting,
             'Conditions: ' + '; '.join(CONDITIONS[key].label for key in conditions)
             + ('. The loop alone decides: the feedforward is the same for every controller.'
                if 'off' in conditions and len(conditions) > 1 else '.'),
             'Controllers: ' + '; '.join(f'{controller.label}: {controller.description}'
                                         for controller in CONTROLLERS) + '.',
             'Settling: - no step on that axis, n/s a step that does not settle in its segment.',
             '']
    lines += _table_header(conditions, width)
    for key, scenario in scenarios.items():
        lines.append(f'{scenario.name} ({scenario.duration:g} s)')
        for column, label in TABLE_ROWS:
            cells = '  '.join(''.join(
                f'{_cell(point.runs[condition][key][controller.key].figures[column]):>11s}'
                for controller in CONTROLLERS) for condition in conditions)
            lines.append(f'  {label:{width - 2}s}{cells}')
    lines.append('all scenarios (RMS over all samples)')
    for column, label in SUMMARY_ROWS:
        cells = '  '.join(''.join(
            f'{_cell(point.summary[condition][controller.key][column]):>11s}'
            for controller in CONTROLLERS) for condition in conditions)
        lines.append(f'  {label:{width - 2}s}{cells}')
    for condition in conditions:
        gap = ratios(point.summary[condition], 'siso_corrected', 'lqr')
        inertia = ratios(point.summary[condition], 'siso_motor_only', 'siso_corrected')
        lines.append(f'  {CONDITIONS[condition].label}: error of SISO corrected / LQR: v '
                     f'{_times(gap["v"])}, v_n {_times(gap["v_n"])}, omega '
                     f'{_times(gap["omega"])}, combined {_times(gap["combined"])};')
        lines.append(f'    of SISO motor-only / corrected: combined {_times(inertia["combined"])}')
    coupling = point.coupling
    relative = ', '.join(f'{name} {value:.3f}' for name, value in
                         zip(coupling.mode_names, coupling.relative_inertia_corrected))
    lines += ['', 'Coupling of the model (ssl_omni model):',
              f'  largest off-diagonal H_j[i,k]/H_j[i,i]: {coupling.max_inertia_ratio:.3f}',
              f"  mode inertias relative to I'_d: {relative}",
              f'  largest |RGA - I| up to {coupling.frequencies_hz[-1]:g} Hz: '
              f'{coupling.rga_max_deviation:.3f}; verdict: {coupling.verdict} coupling']
    if vary is not None:
        lines += [''] + _format_vary(study, vary)
    lines += ['', 'Recommendation: ' + recommendation.text + '.']
    lines += [f'  ({note})' for note in recommendation.notes]
    return '\n'.join(lines)


def vary_rows(study: Sequence[StudyPoint]) -> List[Dict[str, Any]]:
    """Return, per point of a ``--vary`` study, the coupling figures and aggregate errors."""
    rows = []
    for point in study[1:]:
        row = {'value': point.value, **coupling_summary(point.coupling), 'errors': {},
               'gap': {}}
        for condition, summary in point.summary.items():
            row['errors'][condition] = {key: values['rms_error_combined_mps']
                                        for key, values in summary.items()}
            row['gap'][condition] = ratios(summary, 'siso_corrected', 'lqr')['combined']
        rows.append(row)
    return rows


def _format_vary(study: Sequence[StudyPoint], vary: ParamRange) -> List[str]:
    rows = vary_rows(study)
    lines = [f'How the gap follows the coupling over {vary.name} = {vary.text} '
             f'[{vary.unit}] (RMS |[v, v_n, l*omega]| error [m/s] over the scenarios):']
    for condition in study[0].summary:
        lines.append(f'  {CONDITIONS[condition].label}')
        lines.append(f"  {vary.name:>20s}  max H_ik/H_ii  modes of I'_d  "
                     '|lambda-1|  motor-only  corrected        LQR  corr/LQR')
        for row in rows:
            errors = row['errors'][condition]
            lines.append(f'  {row["value"]:>20.6g}  {row["max_inertia_ratio"]:13.3f}  '
                         f'{row["mode_inertia_min"]:6.3f}-{row["mode_inertia_max"]:<6.3f}  '
                         f'{row["mode_deviation"]:10.3f}  '
                         + ''.join(f'{_cell(errors[key]):>11s}' for key in CONTROLLERS_BY_KEY)
                         + f'  {_times(row["gap"][condition]):>8s}')
        first, last = rows[0], rows[-1]
        lines.append(f'  the gap goes from {_times(first["gap"][condition])} to '
                     f'{_times(last["gap"][condition])} as the largest H_ik/H_ii goes '
                     f'from {first["max_inertia_ratio"]:.3f} to '
                     f'{last["max_inertia_ratio"]:.3f}')
    return lines


def _plain(value):
    """Return ``value`` as JSON-ready values; non-finite numbers become None."""
    if isinstance(value, dict):
        return {str(key): _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def study_json(study: Sequence[StudyPoint], scenarios: Mapping[str, Scenario],
               recommendation: Recommendation, *, config: str, setting: Setting = Setting(),
               vary: Optional[ParamRange] = None, plot: Optional[str] = None) -> Dict[str, Any]:
    """Return the JSON object of ``ssl_omni compare --json`` (non-finite numbers: null)."""
    point = study[0]
    runs = {condition: {key: {controller: {'report': outcome.report.as_dict(),
                                           'figures': outcome.figures}
                              for controller, outcome in by_controller.items()}
                        for key, by_controller in by_scenario.items()}
            for condition, by_scenario in point.runs.items()}
    document = {
        'config': config,
        'plant_model': setting.plant_model,
        'lqr_delay_steps': setting.lqr_delay_steps,
        'conditions': [{'key': key, 'feedforward': CONDITIONS[key].feedforward,
                        'label': CONDITIONS[key].label} for key in point.runs],
        'controllers': [{'key': controller.key, 'label': controller.label,
                         'description': controller.description,
                         'overrides': dict(DESIGNED_GAINS + controller.overrides)}
                        for controller in CONTROLLERS],
        'scenarios': [{'key': key, 'name': scenario.name, 'duration': scenario.duration}
                      for key, scenario in scenarios.items()],
        'figure_units': {name: description for name, description in CLOSED_LOOP_COLUMNS},
        'runs': runs,
        'summary': point.summary,
        'ratios': {condition: {'siso_corrected_over_lqr': ratios(summary, 'siso_corrected',
                                                                 'lqr'),
                               'motor_only_over_corrected': ratios(summary, 'siso_motor_only',
                                                                   'siso_corrected')}
                   for condition, summary in point.summary.items()},
        'coupling': point.coupling.as_dict(),
        'recommendation': recommendation.as_dict(),
        'vary': None if vary is None else {
            'parameter': vary.name, 'unit': vary.unit, 'range': vary.text,
            'points': vary_rows(study)},
        'plot': plot,
    }
    return _plain(document)


def plot_study(path: str, study: Sequence[StudyPoint], scenarios: Mapping[str, Scenario],
               recommendation: Recommendation, *, title: str,
               vary: Optional[ParamRange] = None) -> None:
    """
    Write the study's plot (PNG): errors per scenario and per axis, and the ``--vary`` curves.

    One column per condition. Row 1: the RMS ``|[v, v_n, l*omega]|`` error per scenario and
    over all; row 2: the aggregate error per axis (omega as rim speed l*omega); row 3 (with
    ``vary``): each controller's error against the parameter, the largest mode-inertia
    deviation on the top axis.
    """
    # Imported here: matplotlib is slow to import and the workers never plot.
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    point = study[0]
    conditions = list(point.runs)
    rows = 3 if vary is not None else 2
    figure = Figure(figsize=(6.0 * len(conditions) + 1.0, 3.6 * rows + 1.6),
                    layout='constrained')
    figure.suptitle(title, fontsize=10)
    grid = figure.subplots(rows, len(conditions), squeeze=False)
    width = 0.8 / len(CONTROLLERS)
    names = [scenario.name for scenario in scenarios.values()] + ['all']
    for column, condition in enumerate(conditions):
        by_scenario = point.runs[condition]
        axes = grid[0, column]
        for offset, controller in enumerate(CONTROLLERS):
            values = [by_scenario[key][controller.key].figures['rms_error_combined_mps']
                      for key in scenarios]
            values.append(point.summary[condition][controller.key]['rms_error_combined_mps'])
            axes.bar(np.arange(len(names)) + (offset - 1) * width, np.array(values) * 1e3,
                     width, label=controller.label, color=_COLOURS[controller.key])
        axes.set_xticks(np.arange(len(names)), names, fontsize=8)
        axes.set_ylabel('RMS |[v, v_n, l*omega]| error [mm/s]')
        axes.set_title(CONDITIONS[condition].label, fontsize=9)
        axes.grid(True, axis='y', alpha=0.4)
        axes.legend(fontsize=7)
        axes = grid[1, column]
        distance = point.wheel_distance
        for offset, controller in enumerate(CONTROLLERS):
            summary = point.summary[condition][controller.key]
            values = [summary['rms_error_v_mps'], summary['rms_error_vn_mps'],
                      distance * summary['rms_error_omega_radps']]
            axes.bar(np.arange(3) + (offset - 1) * width, np.array(values) * 1e3, width,
                     label=controller.label, color=_COLOURS[controller.key])
        axes.set_xticks(np.arange(3), ['v', 'v_n', 'l*omega'])
        axes.set_ylabel('RMS error over all scenarios [mm/s]')
        axes.grid(True, axis='y', alpha=0.4)
        if vary is not None:
            axes = grid[2, column]
            varied = vary_rows(study)
            x_values = np.array([row['value'] for row in varied], dtype=float)
            for controller in CONTROLLERS:
                axes.plot(x_values, [1e3 * row['errors'][condition][controller.key]
                                     for row in varied], marker='o', label=controller.label,
                          color=_COLOURS[controller.key])
            axes.set_xlabel(f'{vary.name} [{vary.unit}]')
            axes.set_ylabel('RMS |[v, v_n, l*omega]| error [mm/s]')
            axes.set_yscale('log')
            plain = FuncFormatter(lambda value, _: f'{value:g}')
            axes.yaxis.set_major_formatter(plain)
            axes.yaxis.set_minor_formatter(plain)
            axes.grid(True, which='both', alpha=0.4)
            axes.legend(fontsize=7)
            top = axes.twiny()
            top.set_xlim(axes.get_xlim())
            top.set_xticks(x_values, [f'{row["max_inertia_ratio"]:.2f}\n'
                                      f'{row["mode_deviation"]:.2f}' for row in varied],
                           fontsize=7)
            top.set_xlabel('coupling: largest H_ik/H_ii (upper), largest mode-inertia '
                           "deviation |lambda - 1| of I'_d (lower)", fontsize=8)
    coupling = point.coupling
    modes = ', '.join(f'{value:.2f}' for value in coupling.relative_inertia_corrected)
    footer = (f'Coupling: largest H_ik/H_ii {coupling.max_inertia_ratio:.2f}; mode inertias '
              f"{modes} of I'_d; largest |RGA - I| {coupling.rga_max_deviation:.2f}; "
              f'{coupling.verdict}.\nRecommendation: {recommendation.text}.')
    wrapped = '\n'.join(textwrap.fill(line, width=60 + 55 * len(conditions))
                        for line in footer.splitlines())
    figure.text(0.5, 0.0, wrapped, ha='center', va='bottom', fontsize=8)
    height = figure.get_figheight() * DPI
    bottom = (wrapped.count('\n') + 1.6) * 12.0 / height
    figure.get_layout_engine().set(rect=(0.0, bottom, 1.0, 1.0 - bottom))
    figure.savefig(path, format='png', dpi=DPI)
