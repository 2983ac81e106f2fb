"""
Identification (issue 11): the regressor, the estimates, their intervals, the files.

Oracles: a symbolic Newton-Euler equation with CM offset (sympy) for the regressor; the
hidden values of a ``rigid_body`` plant for the estimates; the plant itself for the
validation's simulation; the schema's loader for the params file.
"""

from dataclasses import replace
import json
import math
import os

from conftest import REPORT_CONFIG
from matplotlib.image import imread
import numpy as np
import pytest
from ssl_omni_control.control.schema import CONTROLLER_SCHEMA
from ssl_omni_sim.cli.main import main
from ssl_omni_sim.plant.schema import PLANT_SCHEMA
from ssl_omni_sim.ros.joint_state_bag import joint_state, write_joint_states
from ssl_omni_sim.studies import identify as ident
from ssl_omni_sim.studies.config import load_config, load_params, params_from_flat
from ssl_omni_sim.studies.excite import COAST_SECONDS, excitation_limits, excite_scenario, USE
from ssl_omni_sim.studies.identify_report import params_file_text
from ssl_omni_sim.studies.recordings import (read_mcap, recording_from_samples, RecordingError,
                                             simulate_recording)
from ssl_omni_sim.studies.scenarios import load_scenario_file, Scenario
import sympy

#: The hidden robot: every identified value differs from the shipped config.
HIDDEN = {'robot.mass': 2.8, 'robot.inertia': 0.0095, 'robot.com_offset': [0.006, -0.004],
          'wheel.inertia': 3.0e-5, 'wheel.viscous_friction': 8.0e-5,
          'wheel.coulomb_friction': 2.0e-3, 'plant.model': 'rigid_body'}
NAMES = ('robot.mass', 'robot.inertia', 'robot.com_offset[0]', 'robot.com_offset[1]',
         'wheel.inertia', 'wheel.viscous_friction', 'wheel.coulomb_friction')
TRUTH = (2.8, 0.0095, 0.006, -0.004, 3.0e-5, 8.0e-5, 2.0e-3)
#: Noise of the encoders in the noisy recordings [rad/s].
NOISE = 0.05
SECONDS = 10.0


def _config():
    return load_config(REPORT_CONFIG)


def _hidden(**extra):
    flat, _ = _config()
    return params_from_flat({**flat, **HIDDEN, **extra})


def _recording(seconds=SECONDS, seed=0, noise=0.0, scenario=None):
    _, params = _config()
    plant = _hidden(**{'plant.encoder_noise_std': noise, 'plant.noise_seed': seed})
    scenario = scenario or excite_scenario(params, seconds=seconds, seed=seed)
    return simulate_recording(params, plant, scenario)


@pytest.fixture(scope='module')
def noise_free():
    """Return a noise-free 10 s excitation of the hidden robot and its identification."""
    recording = _recording()
    return recording, ident.identify(_config()[1], recording)


def test_regressor_is_the_newton_euler_equation_symbolically():
    """Regressor times theta equals H_j w' + P^T c(P w) + B w + T_c s of MODEL_NOTES E3."""
    n = 4
    P = sympy.Matrix(3, n, lambda i, j: sympy.Symbol(f'p{i}{j}'))
    w = sympy.Matrix(sympy.symbols('w1:5'))
    a = sympy.Matrix(sympy.symbols('a1:5'))
    s = sympy.Matrix(sympy.symbols('s1:5'))        # tanh(w / c_s), a symbol of its own
    m, x, y, inertia, J, B, T = sympy.symbols('m x y I J B T')
    D = sympy.Matrix([[m, 0, -m * y], [0, m, m * x],
                      [-m * y, m * x, inertia + m * (x ** 2 + y ** 2)]])
    v, v_n, omega = P * w
    c = sympy.Matrix([-m * omega * (v_n + omega * x), m * omega * (v - omega * y),
                      m * omega * (x * v + y * v_n)])
    newton_euler = P.T * D * P * a + P.T * c + J * a + B * w + T * s
    # The module's own basis functions, called on symbols.
    theta = [m, m * x, m * y, inertia + m * (x ** 2 + y ** 2), J, B, T]
    basis_d = [sympy.Matrix(matrix.tolist()) for matrix in ident._D_BASIS]
    symbols = sympy.symbols('v v_n omega')
    basis_c = ident.velocity_product_basis(np.array([symbols], dtype=object))
    body = dict(zip(symbols, P * w))
    products = [sympy.Matrix(list(basis_c[k, 0])).subs(body) for k in range(3)]
    columns = [P.T * (basis_d[k] * P * a + (products[k] if k < 3 else sympy.zeros(3, 1)))
               for k in range(4)] + [a, w, s]
    regression = sum((theta[k] * columns[k] for k in range(7)), sympy.zeros(n, 1))
    assert sympy.expand(regression - newton_euler) == sympy.zeros(n, 1)


def test_regressor_matches_the_plant_rates():
    """The model rates of :func:`wheel_rates` at the truth equal the plant's own right side."""
    plant_params = _hidden(**{'plant.driver': 'ideal_current'})
    from ssl_omni_sim.plant.omni_plant import OmniPlant
    plant = OmniPlant(plant_params)
    speeds, currents = np.array([12.0, -7.0, 3.0, 20.0]), np.array([1.0, -0.5, 0.3, 2.0])
    state = plant.layout.zeros()
    state[plant.layout['wheel_speeds']] = speeds
    system = plant._system
    force = system.rate(state, currents, system.classify(state, currents))
    theta, _ = ident._prior(plant_params)
    rates = ident.wheel_rates(ident.Geometry.of(plant_params), theta, speeds[None],
                              currents[None])[0]
    np.testing.assert_allclose(rates, force[plant.layout['wheel_speeds']], rtol=1e-12)


def test_noise_free_estimates_equal_the_truth(noise_free):
    """Noise-free: every estimate equals the hidden value to 1e-6 relative."""
    _, result = noise_free
    for name, truth in zip(NAMES, TRUTH):
        estimate = result.parameters[name]
        assert estimate.identifiable, name
        assert estimate.estimate == pytest.approx(truth, rel=1e-6), name


def test_validation_simulates_the_plant(noise_free):
    """Held-out: the identified model on the recorded currents predicts the plant exactly."""
    _, result = noise_free
    validation = result.validation
    assert validation['samples'] == round(0.3 * (SECONDS * 1000 + 1))
    assert max(validation['rms_error_rad_s']) < 1e-6
    assert validation['fraction_explained'] > 1.0 - 1e-12
    assert not validation['diverged']


def test_duplicates_and_gaps_are_tolerated(noise_free):
    """A bag with 17 repeated states and 3 gaps, out of order: the same estimates."""
    recording, _ = noise_free
    generator = np.random.default_rng(3)
    keep = np.ones(len(recording.time), dtype=bool)
    for start in (1500, 4000, 6100):
        keep[start:start + 25] = False
    again = generator.choice(np.flatnonzero(keep), 17, replace=False)
    rows = np.concatenate((np.flatnonzero(keep), again))
    generator.shuffle(rows)
    bag = recording_from_samples('bag', recording.time[rows], recording.speeds[rows],
                                 recording.currents[rows])
    assert bag.duplicates == 17 and bag.gaps == 3
    result = ident.identify(_config()[1], bag)
    for name, truth in zip(NAMES, TRUTH):
        assert result.parameters[name].estimate == pytest.approx(truth, rel=1e-6), name


def _z_scores(result):
    return {name: (result.parameters[name].estimate - truth) / result.parameters[name].std_error
            for name, truth in zip(NAMES, TRUTH)}


def test_noisy_estimates_within_their_intervals():
    """Encoder noise 0.05 rad/s: every estimate within 3.3 standard errors (99.9 %)."""
    result = ident.identify(_config()[1], _recording(noise=NOISE, seed=1), validate=False)
    for name, z in _z_scores(result).items():
        assert result.parameters[name].identifiable, name
        assert abs(z) < 3.29, (name, z)
    # 10 s at 0.05 rad/s: the body's values to about 1 %, the wheel's to about 10 %.
    assert result.relative_errors['robot.mass'] < 0.01
    assert result.relative_errors['wheel.inertia'] < 0.2


@pytest.mark.slow
def test_intervals_are_honest_over_20_seeds():
    """Over 20 noise seeds each 95 % interval holds the truth in at least 17."""
    hits = {name: 0 for name in NAMES}
    for seed in range(20):
        result = ident.identify(_config()[1], _recording(noise=NOISE, seed=seed, seconds=8.0),
                                validate=False)
        for name, z in _z_scores(result).items():
            hits[name] += abs(z) <= ident.Z95
    print(hits)
    assert min(hits.values()) >= 17, hits


def test_no_rotation_leaves_the_inertia_unidentifiable():
    """Translation only: robot.inertia is reported not identifiable; the config value stays."""
    _, params = _config()
    times = tuple(0.02 * k for k in range(400))
    twists = tuple((0.6 * math.sin(1.3 * t) + 0.3 * math.sin(4.1 * t),
                    0.5 * math.sin(0.9 * t + 1.0) + 0.3 * math.sin(3.3 * t), 0.0)
                   for t in times)
    scenario = Scenario('translate', times, twists, 8.0)
    result = ident.identify(params, _recording(noise=NOISE, scenario=scenario))
    inertia = result.parameters['robot.inertia']
    assert not inertia.identifiable
    assert 'not determined' in inertia.reason or 'relative standard error' in inertia.reason
    assert result.params.robot.inertia == params.robot.inertia
    assert result.parameters['robot.mass'].identifiable
    assert result.parameters['robot.mass'].estimate == pytest.approx(2.8, rel=0.02)


def _write_mcap(path, recording, *, names=None, topic='/wheel_states', mutate=None):
    names = names or [f'wheel_{index + 1}' for index in range(recording.wheel_count)]
    messages = []
    for index, time in enumerate(recording.time):
        stamp = int(round(time * 1e9))
        message = joint_state(stamp, names, recording.speeds[index], recording.currents[index])
        if mutate is not None:
            mutate(index, message)
        messages.append((stamp, message))
    write_joint_states(str(path), messages, topic=topic)


@pytest.fixture(scope='module')
def bag(noise_free, tmp_path_factory):
    """Return the noise-free recording as an MCAP file, as ssl_omni run --record writes."""
    path = tmp_path_factory.mktemp('bag') / 'robot.mcap'
    _write_mcap(path, noise_free[0])
    return path


def test_mcap_reader_gives_the_samples_back(noise_free, bag, tmp_path):
    """read_mcap returns every sample; joints in another order are put in wheel order."""
    recording = noise_free[0]
    read = read_mcap(str(bag), joint_names=[f'wheel_{k}' for k in range(1, 5)])
    np.testing.assert_allclose(read.time, recording.time, atol=1e-9)
    np.testing.assert_array_equal(read.speeds, recording.speeds)
    np.testing.assert_array_equal(read.currents, recording.currents)
    shuffled = tmp_path / 'shuffled.mcap'
    order = [2, 0, 3, 1]

    def reorder(index, message):
        for key in ('velocity', 'effort'):
            message[key] = [message[key][k] for k in order]
        message['name'] = [f'fl_{k + 1}' for k in order]
    _write_mcap(shuffled, recording, mutate=reorder)
    again = read_mcap(str(shuffled), joint_names=[f'fl_{k}' for k in range(1, 5)])
    np.testing.assert_array_equal(again.speeds, recording.speeds)


def test_identify_command_writes_a_params_file_the_loaders_accept(bag, tmp_path, capsys):
    """--out: /** ros__parameters, the truth in place with its interval; --json; --plot."""
    out, plot = tmp_path / 'identified.yaml', tmp_path / 'fit.png'
    code = main(['identify', '--recording', str(bag), '--config', REPORT_CONFIG, '--out',
                 str(out), '--plot', str(plot), '--json'])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) >= {'parameters', 'fit', 'validation'}
    mass = report['parameters']['robot.mass']
    assert set(mass) >= {'estimate', 'ci95', 'relative_std_error', 'identifiable'}
    assert mass['ci95'][0] <= mass['estimate'] <= mass['ci95'][1]
    assert set(NAMES) <= set(report['parameters'])
    text = out.read_text()
    assert text.splitlines()[text.splitlines().index('/**:') + 1] == '  ros__parameters:'
    assert 'mass: 2.8' in text and 'robot.mcap: 95 % CI [' in text
    params = load_params(str(out))
    assert params.robot.mass == pytest.approx(2.8, rel=1e-6)
    assert params.wheel.coulomb_friction == pytest.approx(2e-3, rel=1e-6)
    assert params.robot.com_offset == pytest.approx((0.006, -0.004), rel=1e-6)
    for schema in (PLANT_SCHEMA, CONTROLLER_SCHEMA):
        schema.load(str(out))
    assert imread(str(plot)).shape[0] > 500
    assert main(['gains', '--config', str(out)]) == 0


def test_params_file_keeps_what_is_not_identifiable(noise_free, tmp_path):
    """A value held at the config is written as the config's, commented as such."""
    recording, result = noise_free
    held = ident.Estimate('robot.inertia', 'kg*m^2', 1.0, 5.0, 0.008, False, 'wide')
    parameters = {**result.parameters, 'robot.inertia': held}
    usable = np.array([parameters[name].identifiable for name in NAMES])
    values = np.array([parameters[name].estimate for name in NAMES])
    new_params, _ = ident.identified_params(_config()[1], values, usable)
    changed = replace(result, parameters=parameters, params=new_params)
    path = tmp_path / 'kept.yaml'
    path.write_text(params_file_text(changed, REPORT_CONFIG))
    assert 'inertia: 0.008  # robot.mcap: not identifiable, config value kept' in \
        path.read_text().replace(recording.name, 'robot.mcap')
    assert load_params(str(path)).robot.inertia == 0.008


def _bad(tmp_path, capsys, recording, **options):
    path = tmp_path / 'bad.mcap'
    _write_mcap(path, recording, **options)
    return _identify_error(path, capsys)


def _identify_error(path, capsys, *extra):
    code = main(['identify', '--recording', str(path), '--config', REPORT_CONFIG, *extra])
    error = capsys.readouterr().err
    assert code == 2
    assert len(error.strip().splitlines()) == 1 and 'Traceback' not in error
    return error


def test_bad_recordings_exit_2_with_one_line(noise_free, tmp_path, capsys):
    """Missing topic, too few samples, non-finite values, joint names, not MCAP: exit 2."""
    recording = noise_free[0]
    assert 'no /wheel_states messages' in _bad(tmp_path, capsys, recording, topic='/other')
    few = recording._part(0, 150)
    assert 'at least 200' in _bad(tmp_path, capsys, few)

    def poison(index, message):
        if index == 100:
            message['velocity'][2] = float('nan')
    assert 'non-finite wheel speeds' in _bad(tmp_path, capsys, recording, mutate=poison)

    def no_effort(index, message):
        message['effort'] = []
    assert 'needs a velocity and an effort' in _bad(tmp_path, capsys, recording,
                                                    mutate=no_effort)
    assert "not ['wheel_1'" in _bad(tmp_path, capsys, recording,
                                    names=['a', 'b', 'c', 'd'])
    text = tmp_path / 'text.mcap'
    text.write_text('not an mcap file')
    assert 'not a readable MCAP recording' in _identify_error(text, capsys)
    assert 'no such file' in _identify_error(tmp_path / 'none.mcap', capsys)
    assert '--joint-names: 2 names' in _identify_error(text, capsys, '--joint-names', 'a', 'b')


def test_a_recording_that_never_moves_is_refused(noise_free, capsys, tmp_path):
    """A robot at rest gives no equation: exit 2 naming the need for motion."""
    recording = noise_free[0]
    still = recording_from_samples('still', recording.time, np.zeros_like(recording.speeds),
                                   np.zeros_like(recording.currents))
    with pytest.raises(ident.IdentificationError, match='needs more motion'):
        ident.identify(_config()[1], still)
    with pytest.raises(RecordingError, match='do not agree'):
        recording_from_samples('x', recording.time, recording.speeds, recording.currents[:, :3])


def test_excitation_stays_within_the_limits(tmp_path, capsys):
    """Peaks within USE of every limit; coast-downs; a file ssl_omni run reads."""
    _, params = _config()
    scenario = excite_scenario(params, seconds=20.0, seed=5)
    limits = excitation_limits(params)
    twists = np.array(scenario.twists)
    assert np.max(np.hypot(twists[:, 0], twists[:, 1])) <= USE * limits['linear_velocity']
    assert np.max(np.abs(twists[:, 2])) <= USE * limits['angular_velocity']
    times = np.array(scenario.times)
    changes = np.diff(twists, axis=0) / np.diff(times)[:, None]
    assert np.max(np.hypot(changes[:, 0], changes[:, 1])) <= \
        1.05 * USE * limits['linear_acceleration']
    assert limits['linear_acceleration'] < params.controller.max_linear_acceleration  # floor
    zero = [start for start, twist in zip(times, twists) if not np.any(twist)]
    assert len(zero) >= 4 and zero[-1] == pytest.approx(20.0 - COAST_SECONDS)
    assert scenario.command_at(19.5) == (0.0, 0.0, 0.0)
    path = tmp_path / 'excite.yaml'
    assert main(['excite', '--config', REPORT_CONFIG, '--seconds', '20', '--seed', '5',
                 '--out', str(path)]) == 0
    loaded = load_scenario_file(str(path))
    np.testing.assert_allclose(np.array(loaded.twists), twists, atol=1e-6)
    assert '0.1-2 Hz' in path.read_text()
    assert main(['excite', '--config', REPORT_CONFIG, '--seconds', '1']) == 2
    assert 'must be a finite number >= 2' in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.ros
def test_end_to_end_identified_controller_tracks_better(tmp_path):
    """Run excite, run --record (hidden plant), identify --out, gains, compare; track."""
    import subprocess
    import sys
    from ssl_omni_sim.studies.lockstep import run_lockstep
    from ssl_omni_sim.studies.report import analyse
    from ssl_omni_sim.studies.scenarios import get_scenario
    hidden = tmp_path / 'hidden.yaml'
    hidden.write_text(open(REPORT_CONFIG).read().replace('mass: 2.5 ', 'mass: 3.4 ').replace(
        'inertia: 0.008 ', 'inertia: 0.0115').replace(
        'com_offset: [0.0, 0.0]', 'com_offset: [0.01, -0.006]').replace(
        'inertia: 2.0e-5 ', 'inertia: 5.0e-5 ').replace(
        'viscous_friction: 5.0e-5', 'viscous_friction: 1.5e-4') + (
        '      coulomb_friction: 8.0e-3\n    plant:\n      model: rigid_body\n'
        '      encoder_noise_std: 0.05\n      noise_seed: 4\n'))
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def ssl_omni(*arguments):
        result = subprocess.run([sys.executable, '-m', 'ssl_omni_sim.cli.main', *arguments],
                                capture_output=True, text=True, timeout=900, cwd=root)
        assert result.returncode == 0, result.stderr
        return result.stdout
    excite, record, out = tmp_path / 'excite.yaml', tmp_path / 'run.mcap', tmp_path / 'id.yaml'
    ssl_omni('excite', '--config', REPORT_CONFIG, '--seconds', '10', '--out', str(excite))
    ssl_omni('run', '--config', REPORT_CONFIG, '--plant-config', str(hidden), '--scenario',
             str(excite), '--record', str(record))
    report = json.loads(ssl_omni('identify', '--recording', str(record), '--config',
                                 REPORT_CONFIG, '--out', str(out), '--json'))
    truth = {'robot.mass': 3.4, 'robot.inertia': 0.0115, 'wheel.inertia': 5e-5,
             'wheel.coulomb_friction': 8e-3}
    for name, value in truth.items():
        low, high = report['parameters'][name]['ci95']
        assert low - 3 * (high - low) < value < high + 3 * (high - low), name
    ssl_omni('gains', '--config', str(out))
    ssl_omni('compare', '--config', str(out), '--scenarios', 'step', '--feedforward', 'on',
             '--jobs', '1', '--quiet')
    plant = load_params(str(hidden), node_name='omni_plant')
    plant = plant.replace(plant=replace(plant.plant, encoder_noise_std=0.0))
    figures = {}
    for name in ('step', 'square'):
        scenario = get_scenario(name)
        for label, path in (('shipped', REPORT_CONFIG), ('identified', str(out))):
            params = load_params(path, node_name='omni_controller')
            errors = analyse(run_lockstep(params, scenario, plant_params=plant),
                             scenario).rms_error
            figures[name, label] = float(np.linalg.norm(errors * np.array([1.0, 1.0, 0.08])))
    print(figures)
    for name in ('step', 'square'):
        assert figures[name, 'identified'] < 0.97 * figures[name, 'shipped'], figures


def test_instrumental_variables_remove_the_bias_of_noisy_speeds():
    """At 0.5 rad/s least squares puts J_eq 6 s.e. low; instrumental variables within 3.3."""
    _, params = _config()
    recording = _recording(noise=0.5, seed=1, seconds=20.0)
    geometry, (prior, scale) = ident.Geometry.of(params), ident._prior(params)
    truth, _ = ident._prior(_hidden())
    z = {}
    for instrumental in (False, True):
        _, free_fit = ident.fit_linear(geometry, recording, prior, scale,
                                       instrumental=instrumental)
        z[instrumental] = (free_fit.theta - truth) / np.sqrt(np.diag(free_fit.covariance))
    assert z[False][4] < -3.29                       # J_eq, least squares
    assert np.all(np.abs(z[True]) < 3.29), z[True]
    result = ident.identify(params, recording, validate=False, estimator='instrumental')
    assert result.fit['estimator'] == 'instrumental variables'


def test_hausman_test_rejects_a_difference_beyond_the_spread():
    """Estimates 5 s.e. apart: p < 1e-5; the same estimates: p = 1."""
    free = np.ones(2, dtype=bool)
    equations = None

    def fit(theta, variance):
        return ident.LinearFit(np.array(theta), np.diag(variance), free, np.ones(2),
                               np.zeros(1), equations)
    ordinary = fit([1.0, 2.0], [0.01, 0.01])
    assert ident.hausman_test(ordinary, fit([1.5, 2.0], [0.02, 0.02])) < 1e-5
    assert ident.hausman_test(ordinary, fit([1.0, 2.0], [0.02, 0.02])) == pytest.approx(1.0)


def test_a_seed_recording_is_fitted_without_the_velocity_product():
    """
    The seed plant is eq. (21) without E3: 'auto' keeps that equation and finds its robot.

    There J_eq cannot be told from m and I (in range(M) both are the same form, MODEL_NOTES
    E3's point), so it is held at the config and reported so; m and I, with J_eq at its
    true value, come out exact. The rigid_body recording keeps E3; forced to 'eq21' it fits
    worse by orders of magnitude.
    """
    _, params = _config()
    seed = _hidden(**{'plant.model': 'seed', 'wheel.inertia': 2.0e-5,
                      'wheel.coulomb_friction': 0.0})
    recording = simulate_recording(params, seed, excite_scenario(params, seconds=SECONDS))
    result = ident.identify(params, recording)
    residuals = result.fit['model_residuals']
    assert result.fit['model'] == 'eq21'
    assert residuals['eq21'] < 1e-12 * residuals['e3']
    assert not result.parameters['wheel.inertia'].identifiable
    for name, truth in (('robot.mass', 2.8), ('robot.inertia', 0.0095),
                        ('wheel.viscous_friction', 8.0e-5)):
        assert result.parameters[name].identifiable, name
        assert result.parameters[name].estimate == pytest.approx(truth, rel=1e-6), name
    assert max(result.validation['rms_error_rad_s']) < 1e-6
    rigid_recording = _recording(seconds=4.0)
    chosen = ident.identify(params, rigid_recording)
    assert chosen.fit['model'] == 'e3'
    assert chosen.fit['model_residuals']['e3'] < 1e-6 * chosen.fit['model_residuals']['eq21']
    forced = ident.identify(params, rigid_recording, model='eq21')
    assert list(forced.fit['model_residuals']) == ['eq21']
    assert forced.fit['fraction_explained'] < chosen.fit['fraction_explained'] - 1e-6
