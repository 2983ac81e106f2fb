"""
The tracking report of a closed-loop run: the figures an SSL engineer reads first.

From a :class:`~ssl_omni_sim.studies.lockstep.RunRecord`: RMS and peak body-velocity error per axis
against the limited reference; rise (10-90 %) and settling (2 % band) time of each step of the
command; peak and RMS current per wheel; copper-loss energy; the fraction of time any wheel
saturated; the null-space speed (MODEL_NOTES P2); the final pose error against the path
the commanded twist itself would give (integrated exactly, arc by arc); and the floor: each
wheel's peak and RMS slip speed, the time any wheel slid (|s_i| beyond
:data:`SLIDING_FACTOR` times ``floor.slip_velocity``), and how far the wheel odometry drifted
from the true pose (zero on the no-slip plants).
"""

from dataclasses import asdict, dataclass
import functools
import math
from typing import List, Tuple

import numpy as np
from ssl_omni_control.control.controller import SLIP_FLAG_FACTOR
from ssl_omni_control.model import se2
from ssl_omni_sim.studies.lockstep import RunRecord
from ssl_omni_sim.studies.scenarios import Scenario

AXES = ('v', 'v_n', 'omega')
UNITS = ('m/s', 'm/s', 'rad/s')
#: A change of the command counts as a step when it is at least this large (per axis unit).
STEP_THRESHOLD = 0.2
#: Segments shorter than this are not analysed as steps [s].
MIN_STEP_SEGMENT = 0.3
#: Settling band, as a fraction of the step size.
SETTLING_BAND = 0.02
#: A wheel slides when |s_i| exceeds this many floor.slip_velocity: its contact force is then
#: within 1e-4 of mu N_i (tanh 5), the floor gives no more, and asking more only spins the
#: wheel (the controller's slip flag: the same factor, one constant).
SLIDING_FACTOR = SLIP_FLAG_FACTOR
#: Slip [m/s] and drift [m] below this are round-off (over DDS a no-slip plant's slip is
#: r (omega - M M+ omega), about 1e-13): the report prints the floor's lines only above it.
ROUND_OFF_SLIP = 1e-9


@dataclass(frozen=True)
class StepFigures:
    """One step of one axis: size, rise and settling time, overshoot, final error."""

    axis: str
    start: float
    size: float
    rise_time: float
    settling_time: float
    overshoot: float
    steady_state_error: float


@dataclass(frozen=True)
class RunReport:
    """The figures of one run; see the module docstring."""

    scenario: str
    mode: str
    duration: float
    rms_error: Tuple[float, float, float]
    peak_error: Tuple[float, float, float]
    steps: Tuple[StepFigures, ...]
    peak_current: Tuple[float, ...]
    rms_current: Tuple[float, ...]
    copper_loss: float
    saturated_fraction: float
    null_space_rms: float
    null_space_peak: float
    final_position_error: float
    final_heading_error: float
    #: Per wheel, the peak and RMS of |s_i| [m/s] (zero on the no-slip plants).
    peak_slip: Tuple[float, ...]
    rms_slip: Tuple[float, ...]
    #: Time any wheel's |s_i| exceeded SLIDING_FACTOR slip_velocity [s].
    sliding_time: float
    #: Wheel odometry against the true pose: position at the end and its peak [m], heading
    #: at the end [rad].
    odom_drift: float
    odom_heading_drift: float
    peak_odom_drift: float

    def as_dict(self) -> dict:
        """Return the report as JSON-ready values."""
        return asdict(self)


def commanded_path_points(scenario: Scenario, period: float, steps: int) -> np.ndarray:
    """
    Return the poses [x, y, psi] (shape (steps, 3), read-only) the commanded twist gives.

    Each period's twist is integrated exactly (the SE(2) arc), from the origin. The path
    depends on the scenario alone, so the last few are kept: the robots of a batch or a
    sweep share it (it cost 87 % of analysing each one of a batch).
    """
    return _commanded_path(scenario, float(period), int(steps))


@functools.lru_cache(maxsize=16)
def _commanded_path(scenario: Scenario, period: float, steps: int) -> np.ndarray:
    pose = (0.0, 0.0, 0.0)
    points = np.empty((steps, 3))
    for step in range(steps):
        twist = scenario.command_at(step * period)
        pose = se2.advance_pose(pose, twist[0] * period, twist[1] * period, twist[2] * period,
                                twist, twist, period)
        points[step] = pose
    points.flags.writeable = False
    return points


def _crossing(time: np.ndarray, value: np.ndarray, level: float, rising: bool) -> float:
    hits = np.nonzero(value >= level if rising else value <= level)[0]
    return float(time[hits[0]]) if hits.size else math.nan


def _step_figures(record: RunRecord, scenario: Scenario) -> List[StepFigures]:
    figures = []
    previous = np.zeros(3)
    for start, end, twist in scenario.segments():
        target = np.array(twist)
        if end - start >= MIN_STEP_SEGMENT:
            window = (record.time >= start) & (record.time < end)
            time = record.time[window] - start
            for axis in range(3):
                before = _final_reference(record, start, axis)
                after = record.reference[window][-1, axis]
                size = after - before
                if abs(target[axis] - previous[axis]) < STEP_THRESHOLD or \
                        abs(size) < STEP_THRESHOLD:
                    continue
                actual = (record.twist[window][:, axis] - before) / size
                rise = (_crossing(time, actual, 0.9, True) - _crossing(time, actual, 0.1, True))
                outside = np.nonzero(np.abs(actual - 1.0) > SETTLING_BAND)[0]
                if outside.size == 0:
                    settling = 0.0
                elif outside[-1] + 1 < time.size:
                    settling = float(time[outside[-1] + 1])
                else:
                    settling = math.nan
                tail = max(1, time.size // 10)
                figures.append(StepFigures(
                    axis=AXES[axis], start=start, size=float(size), rise_time=float(rise),
                    settling_time=settling, overshoot=float(max(0.0, np.max(actual) - 1.0)),
                    steady_state_error=float(np.mean(np.abs(
                        record.twist[window][-tail:, axis] - after)))))
        previous = target
    return figures


def _final_reference(record: RunRecord, time: float, axis: int) -> float:
    before = np.nonzero(record.time < time)[0]
    return float(record.reference[before[-1], axis]) if before.size else 0.0


def analyse(record: RunRecord, scenario: Scenario) -> RunReport:
    """
    Return the report of ``record``, a run of ``scenario``.

    Raises
    ------
    ValueError
        For a record without a control step (a scenario shorter than one control period).

    """
    if record.time.size == 0:
        raise ValueError(f'the run of scenario {record.scenario!r} has no control steps '
                         f'(duration {scenario.duration:g} s, control period '
                         f'{record.period:g} s): nothing to analyse')
    error = record.twist - record.reference
    target = commanded_path_points(scenario, record.period, record.time.size)[-1]
    final = record.pose[-1]
    slip = np.abs(record.slip_speeds)
    sliding = np.any(slip > SLIDING_FACTOR * record.slip_velocity, axis=1)
    drift = np.hypot(*(record.pose[:, :2] - record.true_pose[:, :2]).T)
    return RunReport(
        scenario=record.scenario, mode=record.mode,
        duration=float(record.time.size * record.period),
        rms_error=tuple(float(x) for x in np.sqrt(np.mean(error ** 2, axis=0))),
        peak_error=tuple(float(x) for x in np.max(np.abs(error), axis=0)),
        steps=tuple(_step_figures(record, scenario)),
        peak_current=tuple(float(x) for x in np.max(np.abs(record.applied_currents), axis=0)),
        rms_current=tuple(float(x) for x in np.sqrt(np.mean(record.applied_currents ** 2,
                                                            axis=0))),
        copper_loss=record.copper_loss,
        saturated_fraction=float(np.mean(record.saturated)),
        null_space_rms=float(np.sqrt(np.mean(record.null_space_speed ** 2))),
        null_space_peak=float(np.max(record.null_space_speed)),
        final_position_error=float(np.hypot(*(final[:2] - target[:2]))),
        final_heading_error=float(abs(math.remainder(final[2] - target[2], 2 * math.pi))),
        peak_slip=tuple(float(x) for x in np.max(slip, axis=0)),
        rms_slip=tuple(float(x) for x in np.sqrt(np.mean(slip ** 2, axis=0))),
        sliding_time=float(np.count_nonzero(sliding) * record.period),
        odom_drift=float(drift[-1]),
        odom_heading_drift=float(abs(math.remainder(final[2] - record.true_pose[-1, 2],
                                                    2 * math.pi))),
        peak_odom_drift=float(np.max(drift)))


def format_report(report: RunReport) -> str:
    """Return the report as text a person reads."""
    lines = [f'{report.scenario} with {report.mode}, {report.duration:.3f} s simulated',
             '  body-velocity error against the limited reference:']
    for axis, unit, rms, peak in zip(AXES, UNITS, report.rms_error, report.peak_error):
        lines.append(f'    {axis:6s} RMS {rms:.4f} {unit:6s} peak {peak:.4f} {unit}')
    if report.steps:
        lines.append('  steps:      axis     size    rise [s]  settle [s]  overshoot  '
                     'steady error')
        for step in report.steps:
            lines.append(f'    t={step.start:5.2f}  {step.axis:6s} {step.size:+7.3f}  '
                         f'{step.rise_time:9.4f}  {step.settling_time:10.4f}  '
                         f'{100 * step.overshoot:8.2f}%  {step.steady_state_error:.2e}')
    peaks = ', '.join(f'{x:.2f}' for x in report.peak_current)
    rms = ', '.join(f'{x:.2f}' for x in report.rms_current)
    lines += [f'  current per wheel [A]: peak {peaks}; RMS {rms}',
              f'  copper loss: {report.copper_loss:.3f} J;  saturated '
              f'{100 * report.saturated_fraction:.1f}% of the time',
              f'  null-space speed |P w| (P2): RMS {report.null_space_rms:.3g} rad/s, peak '
              f'{report.null_space_peak:.3g} rad/s',
              f'  final pose against the commanded path: {report.final_position_error:.4f} m, '
              f'{report.final_heading_error:.4f} rad']
    if max(report.peak_slip) > ROUND_OFF_SLIP or report.peak_odom_drift > ROUND_OFF_SLIP:
        peaks = ', '.join(f'{x:.3f}' for x in report.peak_slip)
        rms = ', '.join(f'{x:.3f}' for x in report.rms_slip)
        lines += [f'  slip per wheel [m/s]: peak {peaks}; RMS {rms}',
                  f'  sliding (|s| > {SLIDING_FACTOR:g} slip_velocity): '
                  f'{report.sliding_time:.3f} s;  odom drift from the truth: '
                  f'{report.odom_drift:.4f} m (peak {report.peak_odom_drift:.4f} m), '
                  f'{report.odom_heading_drift:.4f} rad at the end']
    return '\n'.join(lines)
