"""
Identification of ``floor.mu`` (issue 11): recordings of the traction plant with a hidden mu.

Oracles: the hidden ``floor.mu`` of a ``traction`` plant whose wheels slide part of the time
(the controller's traction limit off, hard steps), and the plant's own wheel equivalents for
the noise-free check of the force fit; a plant that never slides, and a recording without
ground truth, for "not identifiable".
"""

from dataclasses import replace
import json
import math

from conftest import REPORT_CONFIG
import numpy as np
import pytest
from ssl_omni_sim.cli.main import main
from ssl_omni_sim.ros.joint_state_bag import joint_state, odometry, write_joint_states
from ssl_omni_sim.studies import identify as ident
from ssl_omni_sim.studies.config import load_config, load_params, params_from_flat
from ssl_omni_sim.studies.excite import excite_scenario
from ssl_omni_sim.studies.identify_floor import fit_floor, SLIDING_FACTOR, slip_speeds
from ssl_omni_sim.studies.recordings import align_truth, simulate_recording
from ssl_omni_sim.studies.scenarios import get_scenario, Scenario

#: The hidden floor and robot: mu 0.5 where the config says 0.8. Ideal rollers: their drag
#: (floor.roller_mu) is a force eq. (21) does not have.
MU = 0.5
HIDDEN = {'floor.mu': MU, 'floor.roller_mu': 0.0, 'plant.model': 'traction',
          'robot.mass': 2.8, 'wheel.inertia': 3.0e-5, 'wheel.coulomb_friction': 2.0e-3}
#: Encoder noise of the noisy recording [rad/s].
NOISE = 0.05


def _config():
    return load_config(REPORT_CONFIG)


def _scenario(mu, seconds=6.0):
    """Return an excitation within a floor of ``mu``, then the hard steps of 'step'."""
    flat, _ = _config()
    excite = excite_scenario(params_from_flat({**flat, 'floor.mu': mu}), seconds=seconds,
                             seed=0)
    step = get_scenario('step')
    times = tuple(excite.times) + tuple(excite.duration + t for t in step.times)
    return Scenario('slide', times, tuple(excite.twists) + tuple(step.twists),
                    excite.duration + step.duration)


def _sliding_recording(noise=0.0):
    flat, _ = _config()
    controller = params_from_flat({**flat, 'controller.traction_limit': False})
    plant = params_from_flat({**flat, **HIDDEN, 'plant.encoder_noise_std': noise,
                              'plant.noise_seed': 1})
    return simulate_recording(controller, plant, _scenario(MU), ground_truth=True), plant


@pytest.fixture(scope='module')
def sliding():
    """Return the noise-free sliding recording, the hidden plant and the identification."""
    recording, plant = _sliding_recording()
    return recording, plant, ident.identify(_config()[1], recording)


def test_the_recording_slides(sliding):
    """The oracle's premise: wheels slide (|s| > 5 slip_velocity) for a good part of it."""
    recording, plant, _ = sliding
    slip = np.abs(slip_speeds(plant, recording))
    assert 0.03 < np.mean(np.any(slip > SLIDING_FACTOR * 0.01, axis=1)) < 0.5
    assert slip.max() > 20 * 0.01


def test_force_fit_is_exact_with_the_true_wheel(sliding):
    """With the plant's own J_eq, B_eq, T_c and mass, mu equals the truth to 1e-4."""
    recording, plant, _ = sliding
    theta, _ = ident._prior(plant)
    geometry = ident.Geometry.of(plant)
    fit = fit_floor(plant, theta, np.zeros((7, 7)), recording, window=ident.DEFAULT_WINDOW,
                    current_gain=geometry.current_gain, coulomb_speed=geometry.coulomb_speed)
    assert fit.identifiable and fit.sliding_intervals > 1000
    assert fit.estimate == pytest.approx(MU, rel=1e-4)


def test_noise_free_mu_within_its_interval(sliding):
    """Identified end to end: mu within its 95 % interval, to 1 %; its s.e. honest."""
    _, _, result = sliding
    mu = result.parameters['floor.mu']
    assert mu.identifiable, mu.reason
    low, high = mu.ci95
    assert low <= MU <= high
    assert mu.estimate == pytest.approx(MU, rel=0.01)
    assert result.relative_errors['floor.mu'] < 0.02
    assert result.params.floor.mu == mu.estimate


def _z(result, name, truth):
    estimate = result.parameters[name]
    return (estimate.estimate - truth) / estimate.std_error


def test_sliding_samples_are_left_out_of_eq_21(sliding):
    """With the slip known, eq. (21) drops the sliding samples: the others stay honest."""
    recording, _, result = sliding
    assert result.fit['slip_excluded_samples'] > 300
    truths = {'robot.mass': 2.8, 'wheel.inertia': 3.0e-5, 'wheel.coulomb_friction': 2.0e-3}
    for name, truth in truths.items():
        assert result.parameters[name].identifiable, name
        assert abs(_z(result, name, truth)) < 3.29, (name, _z(result, name, truth))
    # The same samples without ground truth: eq. (21) is fitted through the sliding too.
    blind = ident.identify(_config()[1], replace(recording, true_twist=None))
    assert blind.fit['slip_excluded_samples'] == 0
    wrong = [name for name, truth in truths.items()
             if not blind.parameters[name].identifiable or abs(_z(blind, name, truth)) > 3.29]
    assert wrong, {name: blind.parameters[name] for name in truths}
    assert not blind.parameters['floor.mu'].identifiable
    assert 'no ground truth' in blind.parameters['floor.mu'].reason
    assert math.isnan(blind.parameters['floor.mu'].estimate)


def test_noisy_mu_within_its_interval():
    """Encoder noise 0.05 rad/s: mu within 3.3 standard errors, to about 2 %."""
    recording, _ = _sliding_recording(noise=NOISE)
    result = ident.identify(_config()[1], recording, validate=False)
    assert result.parameters['floor.mu'].identifiable
    assert abs(_z(result, 'floor.mu', MU)) < 3.29
    assert result.relative_errors['floor.mu'] < 0.05


def test_no_slide_mu_not_identifiable():
    """The config's floor and its traction limit: no wheel slides, mu not identifiable."""
    flat, params = _config()
    plant = params_from_flat({**flat, **HIDDEN, 'floor.mu': 0.8})
    scenario = excite_scenario(params, seconds=5.0, seed=2)
    recording = simulate_recording(params, plant, scenario, ground_truth=True)
    result = ident.identify(params, recording, validate=False)
    mu = result.parameters['floor.mu']
    assert not mu.identifiable and math.isnan(mu.estimate)
    assert 'never limited' in mu.reason
    assert result.fit['slip_excluded_samples'] == 0
    assert result.params.floor.mu == 0.8


def _write(path, recording, *, mutate_truth=None):
    names = [f'wheel_{index + 1}' for index in range(recording.wheel_count)]
    states, truth = [], []
    for index, time in enumerate(recording.time):
        stamp = int(round(time * 1e9))
        states.append((stamp, joint_state(stamp, names, recording.speeds[index],
                                          recording.currents[index])))
        twist = list(recording.true_twist[index])
        if mutate_truth is not None:
            mutate_truth(index, twist)
        truth.append((stamp, odometry(stamp, twist)))
    write_joint_states(str(path), states, ground_truth=truth)


def test_identify_command_carries_floor_mu(sliding, tmp_path, capsys):
    """--json and --out: floor.mu under its params-file name, with its interval."""
    recording, _, result = sliding
    bag, out = tmp_path / 'slide.mcap', tmp_path / 'identified.yaml'
    _write(bag, recording)
    assert main(['identify', '--recording', str(bag), '--config', REPORT_CONFIG, '--out',
                 str(out), '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    mu = report['parameters']['floor.mu']
    assert mu['identifiable'] and mu['ci95'][0] <= MU <= mu['ci95'][1]
    assert mu['estimate'] == pytest.approx(result.parameters['floor.mu'].estimate, rel=1e-9)
    assert 0.0 < mu['relative_std_error'] < 0.02 and mu['config_value'] == 0.8
    assert report['floor']['sliding_intervals'] > 1000
    text = out.read_text()
    assert 'floor:' in text and 'slide.mcap: 95 % CI [' in text.split('floor:')[1]
    assert load_params(str(out)).floor.mu == pytest.approx(mu['estimate'], rel=1e-12)
    # Text report; then without the ground truth: not identifiable, JSON null, config kept.
    assert main(['identify', '--recording', str(bag), '--config', REPORT_CONFIG]) == 0
    assert 'floor.mu from' in capsys.readouterr().out
    assert main(['identify', '--recording', str(bag), '--config', REPORT_CONFIG, '--out',
                 str(out), '--json', '--ground-truth-topic', '']) == 0
    mu = json.loads(capsys.readouterr().out)['parameters']['floor.mu']
    assert mu['estimate'] is None and not mu['identifiable']
    assert 'no ground truth' in mu['reason']
    assert 'floor.mu: not identifiable (no ground truth' in out.read_text()
    assert load_params(str(out)).floor.mu == 0.8


def test_non_finite_ground_truth_exits_2(sliding, tmp_path, capsys):
    """A NaN in the ground truth: exit 2 and one line naming it."""
    recording = sliding[0]
    bag = tmp_path / 'bad.mcap'

    def poison(index, twist):
        if index == 50:
            twist[2] = float('nan')
    _write(bag, recording._part(0, 600), mutate_truth=poison)
    code = main(['identify', '--recording', str(bag), '--config', REPORT_CONFIG])
    error = capsys.readouterr().err
    assert code == 2 and len(error.strip().splitlines()) == 1
    assert 'non-finite ground-truth' in error and 'Traceback' not in error


def test_ground_truth_at_another_rate_is_interpolated_not_across_gaps():
    """Truth at 100 Hz onto 1 kHz stamps: a linear twist exactly; NaN outside and in gaps."""
    stamps = np.arange(0.0, 1.0, 0.001)
    truth_stamps = np.concatenate((0.01 * np.arange(50), 0.6 + 0.01 * np.arange(30)))
    twists = np.column_stack((truth_stamps, -2.0 * truth_stamps, np.full_like(truth_stamps, 3.0)))
    aligned = align_truth('x', stamps, truth_stamps, twists)
    inside = (stamps <= 0.49) | ((stamps >= 0.6) & (stamps <= 0.89 + 1e-9))
    np.testing.assert_allclose(aligned[inside, 0], stamps[inside], atol=1e-12)
    np.testing.assert_allclose(aligned[inside, 1], -2.0 * stamps[inside], atol=1e-12)
    assert np.all(np.isnan(aligned[(stamps > 0.491) & (stamps < 0.599)]))
    assert np.all(np.isnan(aligned[stamps > 0.891]))
