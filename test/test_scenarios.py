"""
Scenario validation: start times, durations and runs too short for one control period.

A malformed scenario is refused when it is built or loaded, with one line naming the field;
``ssl_omni sweep`` and ``ssl_omni compare`` refuse a scenario without a control step, and
:func:`~ssl_omni_sim.studies.report.analyse` refuses an empty record with a ValueError.
"""

import math
import os

from conftest import REPORT_CONFIG
import pytest
from ssl_omni_control.model.schema import read_params_file
from ssl_omni_sim.cli.main import main
from ssl_omni_sim.studies import engine
from ssl_omni_sim.studies.config import params_from_flat
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.report import analyse
from ssl_omni_sim.studies.scenarios import (load_scenario_file, require_control_steps,
                                            Scenario, ScenarioError)

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
#: At the 1 kHz of REPORT_CONFIG: round(0.4) = 0 control steps.
ZERO_STEP_SCENARIO = 'duration: 0.0004\nsegments:\n  - {t: 0.0, twist: [1.0, 0.0, 0.0]}\n'


def _write(folder, name, text):
    path = folder / name
    path.write_text(text, encoding='utf-8')
    return str(path)


#: Malformed files and the message after the file name (``scenario 'bad': `` when the
#: Scenario refuses the values, nothing when the loader refuses the text).
BAD_SCENARIOS = {
    'infinite duration': ('duration: .inf\nsegments:\n  - {t: 0.0, twist: [1, 0, 0]}\n',
                          'duration must be a finite number > 0, got inf'),
    'nan duration': ('duration: .nan\nsegments:\n  - {t: 0.0, twist: [1, 0, 0]}\n',
                     'duration must be a finite number > 0, got nan'),
    'negative duration': ('duration: -1.0\nsegments:\n  - {t: 0.0, twist: [1, 0, 0]}\n',
                          'duration must be a finite number > 0, got -1.0'),
    'zero duration': ('duration: 0\nsegments:\n  - {t: 0.0, twist: [1, 0, 0]}\n',
                      'duration must be a finite number > 0, got 0.0'),
    'integer duration beyond float': (f'duration: {10 ** 400}\nsegments:\n'
                                      '  - {t: 0.0, twist: [1, 0, 0]}\n',
                                      'duration must be a finite number > 0, got inf'),
    'infinite start': ('duration: 2.0\nsegments:\n  - {t: 0.0, twist: [1, 0, 0]}\n'
                       '  - {t: .inf, twist: [0, 0, 0]}\n',
                       'segment 1: start time t must be a finite number >= 0, got inf'),
    'infinite start, default duration': ('segments:\n  - {t: .inf, twist: [1, 0, 0]}\n',
                                         'segment 0: start time t must be a finite number '
                                         '>= 0, got inf'),
    'nan start': ('duration: 2.0\nsegments:\n  - {t: 0.0, twist: [1, 0, 0]}\n'
                  '  - {t: .nan, twist: [0, 0, 0]}\n',
                  'segment 1: start time t must be a finite number >= 0, got nan'),
    'negative start': ('duration: 2.0\nsegments:\n  - {t: -0.5, twist: [1, 0, 0]}\n',
                       'segment 0: start time t must be a finite number >= 0, got -0.5'),
    'decreasing starts': ('duration: 2.0\nsegments:\n  - {t: 1.0, twist: [1, 0, 0]}\n'
                          '  - {t: 0.5, twist: [0, 0, 0]}\n',
                          'start times must be increasing'),
    'duration before last start': ('duration: 0.5\nsegments:\n  - {t: 0.0, twist: [1, 0, 0]}\n'
                                   '  - {t: 1.0, twist: [0, 0, 0]}\n',
                                   'duration must be after the last segment start'),
    'start beyond float': (f'segments:\n  - {{t: {10 ** 400}, twist: [1, 0, 0]}}\n',
                           'segment 0 must have a number t and three numbers in twist', ''),
}


@pytest.mark.parametrize('case', sorted(BAD_SCENARIOS))
def test_bad_scenario_file_is_refused_naming_the_field(case, tmp_path):
    """Each malformed file raises ScenarioError: one line with the file, field and rule."""
    text, message, *prefix = BAD_SCENARIOS[case]
    prefix = prefix[0] if prefix else "scenario 'bad': "
    path = _write(tmp_path, 'bad.yaml', text)
    with pytest.raises(ScenarioError) as caught:
        load_scenario_file(path)
    assert str(caught.value) == f'scenario file {path}: {prefix}{message}'


@pytest.mark.parametrize('times, duration, message', [
    ((0.0, math.inf), 2.0, 'segment 1: start time t must be a finite number >= 0, got inf'),
    ((math.nan,), 2.0, 'segment 0: start time t must be a finite number >= 0, got nan'),
    ((-1e-9,), 2.0, 'segment 0: start time t must be a finite number >= 0, got -1e-09'),
    ((0.0,), math.inf, 'duration must be a finite number > 0, got inf'),
    ((0.0,), -math.inf, 'duration must be a finite number > 0, got -inf'),
    ((0.0,), math.nan, 'duration must be a finite number > 0, got nan'),
])
def test_scenario_constructor_refuses_non_finite_values(times, duration, message):
    """Built in code, a scenario is checked the same way as one from a file."""
    twists = tuple((1.0, 0.0, 0.0) for _ in times)
    with pytest.raises(ScenarioError) as caught:
        Scenario('made', times, twists, duration)
    assert str(caught.value) == f"scenario 'made': {message}"


def test_require_control_steps_counts_as_the_runner():
    """One period is the shortest scenario; the step count is round(duration * rate)."""
    assert require_control_steps(Scenario('one', (0.0,), ((1.0, 0.0, 0.0),), 0.001),
                                 1000.0) == 1
    assert require_control_steps(Scenario('short', (0.0,), ((1.0, 0.0, 0.0),), 0.7),
                                 1000.0) == 700
    assert require_control_steps(Scenario('half', (0.0,), ((1.0, 0.0, 0.0),), 0.0025),
                                 400.0) == 1
    with pytest.raises(ScenarioError) as caught:
        require_control_steps(Scenario('tiny', (0.0,), ((1.0, 0.0, 0.0),), 0.0004), 1000.0)
    assert str(caught.value) == ("scenario 'tiny': duration must be at least one control "
                                 'period (1/controller.rate_hz = 0.001 s), got 0.0004 s')


def test_analyse_refuses_an_empty_record(tmp_path):
    """A zero-step run gives an empty record; analyse says why instead of an IndexError."""
    scenario = load_scenario_file(_write(tmp_path, 'tiny.yaml', ZERO_STEP_SCENARIO))
    record = run_lockstep(params_from_flat(read_params_file(REPORT_CONFIG)), scenario)
    assert record.time.size == 0
    with pytest.raises(ValueError) as caught:
        analyse(record, scenario)
    assert str(caught.value) == ("the run of scenario 'tiny' has no control steps (duration "
                                 '0.0004 s, control period 0.001 s): nothing to analyse')


def test_sweep_refuses_a_zero_step_scenario_before_any_run(tmp_path, capsys, monkeypatch):
    """ssl_omni sweep: exit 2 with one line, no worker started, no CSV written."""
    monkeypatch.setattr(engine, 'worker_pool', lambda *a, **k: pytest.fail('a run started'))
    path = _write(tmp_path, 'tiny.yaml', ZERO_STEP_SCENARIO)
    out = tmp_path / 'o.csv'
    code = main(['sweep', '--config', REPORT_CONFIG, '--param', 'motor.gear_ratio=2:3',
                 '--points', '2', '--scenario', path, '--out', str(out)])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0] == (f'ssl_omni: error: {REPORT_CONFIG}: variant motor.gear_ratio=2: '
                        "scenario 'tiny': duration must be at least one control period "
                        '(1/controller.rate_hz = 0.001 s), got 0.0004 s')
    assert not out.exists()


def test_sweep_refuses_a_scenario_too_short_for_a_swept_rate(tmp_path, capsys, monkeypatch):
    """Each variant's control rate counts: 1.5 ms is one period at 1 kHz, not at 500 Hz."""
    monkeypatch.setattr(engine, 'worker_pool', lambda *a, **k: pytest.fail('a run started'))
    path = _write(tmp_path, 'short.yaml',
                  'duration: 0.0015\nsegments:\n  - {t: 0.0, twist: [1.0, 0.0, 0.0]}\n')
    code = main(['sweep', '--config', REPORT_CONFIG, '--param', 'controller.rate_hz=500:1000',
                 '--points', '2', '--scenario', path, '--out', str(tmp_path / 'o.csv')])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.err == (f'ssl_omni: error: {REPORT_CONFIG}: variant controller.rate_hz=500: '
                            "scenario 'short': duration must be at least one control period "
                            '(1/controller.rate_hz = 0.002 s), got 0.0015 s\n')


def test_a_zero_step_run_in_a_worker_fails_with_the_reason(tmp_path):
    """The worker checks too (ssl_omni compare validates no scenario): a message, no crash."""
    scenario = load_scenario_file(_write(tmp_path, 'tiny.yaml', ZERO_STEP_SCENARIO))
    worker = engine.Worker(read_params_file(REPORT_CONFIG), {'tiny': scenario}, None)
    outcome = worker.run(0, ((), 'tiny'))
    assert outcome.report is None and outcome.figures == {}
    assert outcome.error == ("ScenarioError: scenario 'tiny': duration must be at least one "
                             'control period (1/controller.rate_hz = 0.001 s), got 0.0004 s')


def test_compare_with_a_zero_step_scenario_ends_with_one_line(tmp_path, capsys):
    """ssl_omni compare: exit 2 with the reason, not a traceback from the report."""
    path = _write(tmp_path, 'tiny.yaml', ZERO_STEP_SCENARIO)
    code = main(['compare', '--config', REPORT_CONFIG, '--scenarios', path, '--feedforward',
                 'off', '--jobs', '1', '--quiet'])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith('ssl_omni: error: the run of ')
    assert lines[0].endswith("failed: ScenarioError: scenario 'tiny': duration must be at "
                             'least one control period (1/controller.rate_hz = 0.001 s), got '
                             '0.0004 s')
    assert captured.out == ''
