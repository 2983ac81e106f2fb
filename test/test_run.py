"""``ssl_omni run`` end to end: the nodes over DDS in lockstep, against the headless run."""

import json
import os
import subprocess
import sys

from conftest import make_params, REPORT_CONFIG
from matplotlib.image import imread
from mcap_ros2.reader import read_ros2_messages
import numpy as np
import pytest
from ssl_omni_sim.ros.run import LoopPace, REALTIME_STEPS_PER_COMMAND, run_domain
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.report import analyse
from ssl_omni_sim.studies.scenarios import load_scenario_file

pytestmark = pytest.mark.ros

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
SCENARIO = """\
duration: 0.6
segments:
  - {t: 0.0, twist: [0.8, 0.3, 0.0]}
  - {t: 0.3, twist: [0.0, 0.0, 3.0]}
"""


def _run(*arguments):
    return subprocess.run([sys.executable, '-m', 'ssl_omni_sim.cli.main', 'run', *arguments],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    """Run the short scenario twice over DDS, once with a plot and a recording."""
    folder = tmp_path_factory.mktemp('run')
    scenario = folder / 'short.yaml'
    scenario.write_text(SCENARIO)
    first = _run('--config', REPORT_CONFIG, '--scenario', str(scenario), '--json',
                 '--plot', str(folder / 'run.png'), '--record', str(folder / 'run.mcap'))
    second = _run('--config', REPORT_CONFIG, '--scenario', str(scenario), '--json')
    return folder, scenario, first, second


def test_report_equals_the_headless_run(runs):
    """Every figure of the DDS run equals the headless lockstep run of the same classes."""
    _, scenario_path, first, _ = runs
    assert first.returncode == 0, first.stderr
    report = json.loads(first.stdout)
    scenario = load_scenario_file(str(scenario_path))
    headless = analyse(run_lockstep(make_params(), scenario,
                                    command_rate_hz=1000.0), scenario).as_dict()
    assert set(report) == set(headless)
    for key in ('rms_error', 'peak_error', 'peak_current', 'rms_current', 'copper_loss',
                'saturated_fraction', 'null_space_rms', 'final_position_error',
                'final_heading_error'):
        np.testing.assert_allclose(report[key], headless[key], rtol=1e-9, atol=1e-12,
                                   err_msg=key)
    assert [step['axis'] for step in report['steps']] == \
        [step['axis'] for step in headless['steps']]


def test_deterministic_to_the_last_digit(runs):
    """Two runs of the same configuration print the same report."""
    _, _, first, second = runs
    assert second.returncode == 0, second.stderr
    assert first.stdout == second.stdout


def test_plot_is_a_png(runs):
    """--plot writes a readable PNG."""
    folder = runs[0]
    image = imread(str(folder / 'run.png'))
    assert image.shape[0] > 400 and image.shape[1] > 600


def test_recording_opens_with_an_independent_reader(runs):
    """--record writes MCAP that mcap-ros2's reader decodes, every topic, every step."""
    folder = runs[0]
    counts = {}
    with open(folder / 'run.mcap', 'rb') as stream:
        for message in read_ros2_messages(stream):
            counts[message.channel.topic] = counts.get(message.channel.topic, 0) + 1
            if message.channel.topic == '/odom':
                assert message.ros_msg.child_frame_id == 'base_link'
    steps = 600
    assert counts['/cmd_vel'] == steps
    assert counts['/wheel_current_commands'] == steps
    assert counts['/reference_twist'] == steps
    assert counts['/clock'] >= steps + 1
    assert counts['/wheel_states'] >= steps + 1
    assert counts['/odom'] >= steps + 1


@pytest.mark.parametrize('arguments, message', [
    (('--scenario', 'zigzag'), "unknown scenario 'zigzag'"),
    (('--scenario', 'step', '--plot', '/nonexistent/folder/x.png'),
     'argument --plot: must be in an existing directory'),
    (('--scenario', 'step', '--record', '/nonexistent/x.mcap'),
     'argument --record: must be in an existing directory'),
    (('--scenario', 'step', '--record', 'run.txt'), 'must be a file name ending in .mcap'),
])
def test_bad_input_exit_2_before_work(arguments, message):
    """An unknown scenario or an unwritable output: exit 2, one line, nothing started."""
    result = _run('--config', REPORT_CONFIG, *arguments)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr


def test_malformed_scenario_file(tmp_path):
    """A scenario file with a bad segment is named with the problem."""
    path = tmp_path / 'bad.yaml'
    path.write_text('segments:\n  - {t: 0.0, twist: [1.0, 0.0]}\n')
    result = _run('--config', REPORT_CONFIG, '--scenario', str(path))
    assert result.returncode == 2
    assert 'twist needs 3 numbers' in result.stderr


@pytest.mark.parametrize('text, message', [
    ('duration: .inf\nsegments:\n  - {t: 0.0, twist: [1, 0, 0]}\n',
     "scenario 'endless': duration must be a finite number > 0, got inf"),
    ('duration: 1.0\nsegments:\n  - {t: .nan, twist: [1, 0, 0]}\n',
     "scenario 'endless': segment 0: start time t must be a finite number >= 0, got nan"),
])
def test_scenario_file_that_would_never_end_is_refused(tmp_path, text, message):
    """An infinite duration or a nan start: exit 2 with one line before any node starts."""
    path = tmp_path / 'endless.yaml'
    path.write_text(text)
    result = _run('--config', REPORT_CONFIG, '--scenario', str(path))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].endswith(f'{path}: {message}'), result.stderr


#: The issue's scenario: 0.3 m/s forward for 1 s, then stop. Before the fix a real-time run
#: of it on the 2-core VM rang in rotation (omega RMS 2.3-2.5 rad/s, commanded 0) with the
#: currents at the limit 60-70 % of the time; in lockstep it tracks (v RMS 1.1e-3 m/s).
GENTLE_SCENARIO = """\
duration: 2.0
segments:
  - {t: 0.0, twist: [0.3, 0.0, 0.0]}
  - {t: 1.0, twist: [0.0, 0.0, 0.0]}
"""
#: A real-time run may track a little worse than lockstep (the loop has a period or two more
#: of delay, and the plant may take two steps on a command): bounds on top of lockstep's.
REALTIME_EXTRA_LINEAR_RMS = 0.01      # m/s
REALTIME_EXTRA_ANGULAR_RMS = 0.01     # rad/s
REALTIME_EXTRA_SATURATED = 0.02       # share of the steps


def _check_pace(pace, steps_per_command):
    """Check that the pace report adds up and no command drove more steps than allowed."""
    assert pace['plant_steps'] >= pace['answered_steps'] > 0
    assert pace['control_steps'] >= pace['fresh_feedback_steps'] > 0
    assert 0.0 < pace['real_time_fraction'] <= 1.05
    # Before its first command the plant takes steps_per_command steps on none.
    assert pace['plant_steps'] <= steps_per_command * (pace['answered_steps'] + 1)


def test_realtime_run_tracks(tmp_path):
    """--realtime runs the nodes on their timers, paced to the wall clock, and still tracks."""
    scenario = tmp_path / 'short.yaml'
    scenario.write_text(SCENARIO)
    result = _run('--config', REPORT_CONFIG, '--scenario', str(scenario), '--json',
                  '--realtime')
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report['duration'] == pytest.approx(0.6)
    # Over DDS in real time the loop has a few periods of delay and loses samples now and
    # then: the tracking is looser than in lockstep, but the robot follows.
    assert max(report['rms_error'][:2]) < 0.05, report['realtime']
    assert report['saturated_fraction'] < 0.05, report['realtime']
    _check_pace(report['realtime'], REALTIME_STEPS_PER_COMMAND)


def test_realtime_run_tracks_as_the_lockstep_run_does(tmp_path):
    """
    The issue's gentle scenario in real time tracks within a little of the same run in lockstep.

    However slowly this machine serves the three nodes' callbacks (the run reports how far
    simulated time fell behind the wall clock, and warns), no command drives the plant for
    more than REALTIME_STEPS_PER_COMMAND steps, so the loop is the design's.
    """
    scenario = tmp_path / 'gentle.yaml'
    scenario.write_text(GENTLE_SCENARIO)
    lockstep = _run('--config', REPORT_CONFIG, '--scenario', str(scenario), '--json')
    realtime = _run('--config', REPORT_CONFIG, '--scenario', str(scenario), '--json',
                    '--realtime')
    assert lockstep.returncode == 0, lockstep.stderr
    assert realtime.returncode == 0, realtime.stderr
    baseline, report = json.loads(lockstep.stdout), json.loads(realtime.stdout)
    pace = report['realtime']
    figures = (f"real time: {report['rms_error']}, saturated {report['saturated_fraction']}; "
               f"lockstep: {baseline['rms_error']}; pace {pace}")
    assert report['rms_error'][0] < baseline['rms_error'][0] + REALTIME_EXTRA_LINEAR_RMS, \
        figures
    assert report['rms_error'][2] < baseline['rms_error'][2] + REALTIME_EXTRA_ANGULAR_RMS, \
        figures
    assert report['saturated_fraction'] < \
        baseline['saturated_fraction'] + REALTIME_EXTRA_SATURATED, figures
    _check_pace(pace, REALTIME_STEPS_PER_COMMAND)
    if not pace['kept_pace']:
        assert 'warning: the loop did not keep its pace' in realtime.stderr


def _with_plant_block(tmp_path, block):
    """Write the short scenario and the report config with an ``omni_plant:`` block."""
    scenario_path = tmp_path / 'short.yaml'
    scenario_path.write_text(SCENARIO)
    text = open(REPORT_CONFIG, encoding='utf-8').read()
    config = tmp_path / 'plant_block.yaml'
    config.write_text(text + f'omni_plant:\n  ros__parameters:\n    {block}\n')
    return scenario_path, config


def test_plant_block_gives_the_plant_other_robot_values(tmp_path):
    """An omni_plant: block in the file gives the plant its own mass, as --params-file does."""
    scenario_path, config = _with_plant_block(tmp_path, 'robot:\n      mass: 3.5')
    result = _run('--config', str(config), '--scenario', str(scenario_path), '--json')
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    scenario = load_scenario_file(str(scenario_path))
    heavy = make_params(**{'robot.mass': 3.5})
    headless = analyse(run_lockstep(make_params(), scenario,
                                    plant_params=heavy, command_rate_hz=1000.0),
                       scenario).as_dict()
    np.testing.assert_allclose(report['rms_error'], headless['rms_error'], rtol=1e-9)


def _config_with_blocks(tmp_path, controller_rate, plant_rate):
    text = open(REPORT_CONFIG, encoding='utf-8').read()
    text += (f'omni_controller:\n  ros__parameters:\n    controller:\n'
             f'      rate_hz: {controller_rate}\n'
             f'omni_plant:\n  ros__parameters:\n    plant:\n      rate_hz: {plant_rate}\n')
    config = tmp_path / 'rates.yaml'
    config.write_text(text)
    return str(config)


def test_a_rate_whose_period_is_no_whole_nanosecond_count(tmp_path):
    """At 1500 Hz (666 666.67 ns a step) the run keeps every step and equals the headless run."""
    scenario_path = tmp_path / 'short.yaml'
    scenario_path.write_text(SCENARIO)
    result = _run('--config', _config_with_blocks(tmp_path, 1500.0, 1500.0),
                  '--scenario', str(scenario_path), '--json')
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    scenario = load_scenario_file(str(scenario_path))
    params = make_params(**{'controller.rate_hz': 1500.0,
                            'plant.rate_hz': 1500.0})
    headless = analyse(run_lockstep(params, scenario, command_rate_hz=1500.0),
                       scenario).as_dict()
    np.testing.assert_allclose(report['rms_error'], headless['rms_error'], rtol=1e-9)


def test_lockstep_needs_equal_plant_and_controller_rates(tmp_path):
    """A plant at 2 kHz under a 1 kHz controller is refused before anything starts."""
    result = _run('--config', _config_with_blocks(tmp_path, 1000.0, 2000.0),
                  '--scenario', 'step')
    assert result.returncode == 2
    assert result.stderr.strip() == (
        "ssl_omni: error: parameter 'plant.rate_hz' must equal controller.rate_hz (1000 Hz) "
        'in a lockstep run; --realtime runs them at different rates (got 2000.0)')


def test_a_run_takes_a_domain_of_its_own(monkeypatch):
    """By default never the ROS_DOMAIN_ID of the shell (the team's robots); --domain-id wins."""
    own = 1 + os.getpid() % 100
    monkeypatch.setenv('ROS_DOMAIN_ID', '0')
    assert run_domain() == own
    monkeypatch.setenv('ROS_DOMAIN_ID', str(own))
    assert run_domain() == own + 1
    assert run_domain(7) == 7


def test_domain_id_out_of_range_is_refused():
    """--domain-id 300 is refused by the parser, exit 2, naming the range."""
    result = _run('--config', REPORT_CONFIG, '--domain-id', '300')
    assert result.returncode == 2
    assert 'must be a ROS domain id in [0, 232]' in result.stderr


def test_scenario_shorter_than_a_control_period_is_refused(tmp_path):
    """0.4 ms at 1 kHz has no control step: refused with one line before anything starts."""
    path = tmp_path / 'tiny.yaml'
    path.write_text('duration: 0.0004\nsegments:\n  - {t: 0.0, twist: [0.5, 0.0, 0.0]}\n')
    result = _run('--config', REPORT_CONFIG, '--scenario', str(path))
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1
    assert 'duration must be at least one control period' in result.stderr


def test_a_traction_run_reports_the_slip_the_headless_run_does(tmp_path):
    """
    On the traction plant the DDS run's slip and drift equal the headless run's.

    Over DDS the slip comes from ground_truth and the measured wheel speeds
    (s = r omega - M v_true), headless from the plant's own samples: two paths, one figure.
    """
    scenario_path, config = _with_plant_block(tmp_path, 'plant:\n      model: traction')
    result = _run('--config', str(config), '--scenario', str(scenario_path), '--json')
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    scenario = load_scenario_file(str(scenario_path))
    headless = analyse(run_lockstep(make_params(), scenario,
                                    plant_params=make_params(**{'plant.model': 'traction'}),
                                    command_rate_hz=1000.0), scenario).as_dict()
    assert max(headless['peak_slip']) > 0.005
    for key in ('peak_slip', 'rms_slip', 'sliding_time', 'odom_drift', 'peak_odom_drift',
                'rms_error'):
        np.testing.assert_allclose(report[key], headless[key], rtol=1e-9, atol=1e-12,
                                   err_msg=key)


def test_the_pace_of_a_run_that_fell_behind_real_time():
    """LoopPace: the fractions from the counts, and a run at half real time did not keep it."""
    slow = LoopPace(wall_seconds=4.0, plant_rate_hz=1000.0, plant_steps=2000,
                    answered_steps=1000, control_steps=1000, fresh_feedback_steps=990,
                    held_steps=2000, executor_rate_hz=4000.0)
    assert slow.real_time_fraction == pytest.approx(0.5)
    assert slow.answered_fraction == pytest.approx(0.5)
    assert slow.fresh_feedback_fraction == pytest.approx(0.99)
    assert slow.callbacks_per_step == pytest.approx(8.0)
    assert not slow.kept_pace
    assert slow._replace(wall_seconds=2.0, answered_steps=1990).kept_pace
    assert json.loads(json.dumps(slow.as_dict()))['kept_pace'] is False
