"""
Tests of the Monte Carlo study (ssl_omni_sim.studies.montecarlo) and ``ssl_omni montecarlo``.

Oracles: the distributions' moments and bounds; the duration-weighted RMS, largest and sum
over scenarios; toy tails where the mean and the p99 disagree; the empirical CDF (k + 1) / N;
the worst sample's params file rerun by the single-robot runner; a parameter the ``seed``
plant and the controller never read gives identical figures for every sample; a mass scale
gives the ordering eq. (21) predicts; the published Wilson interval of 50/100; the batch figures of
one sample against its single-robot run, the floor's slip figures of sampled ``traction`` robots
too (and exactly zero on the no-slip ``seed`` plant).
"""

import json
import os
import subprocess
import sys

import numpy as np
from numpy.testing import assert_allclose
import pytest

from ssl_omni_sim.cli.main import main
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.engine import run_figures
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.montecarlo import (choose_chunk, CONTROLLERS, draw_samples,
                                             FIGURE_NAMES, format_summary, over_scenarios,
                                             paired, parse_variation, recommend, run_study,
                                             sample_params, SLIP_FIGURES, statistics,
                                             summary, TAIL_TIE, wilson_interval,
                                             with_overrides)
from ssl_omni_sim.studies.plots import empirical_cdf, montecarlo_figure
from ssl_omni_sim.studies.report import analyse
from ssl_omni_sim.studies.scenarios import get_scenario, Scenario

CONFIG = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'config',
                      'itandroids_ss.yaml')
OVERRIDES = {'controller.traction_limit': False}
#: The traction plant, the reference without the floor's limit: on mu 0.2-0.6 the wheels slide.
TRACTION = {**OVERRIDES, 'plant.model': 'traction'}
#: Half a second: a forward step then a spin, each beyond what mu 0.2-0.6 carries.
SLIP_SCENARIO = Scenario('slip', (0.0, 0.25), ((1.5, 0.5, 0.0), (0.0, 0.0, 4.0)), 0.5)


def _config():
    return load_config(CONFIG, OVERRIDES)


@pytest.mark.parametrize('text, message', [
    ('robot.mass', 'must be NAME=DIST:NUMBERS'),
    ('robot.nothing=normal:0.1', 'not a parameter of the schema'),
    ('controller.mode=normal:0.1', 'not a real-valued parameter'),
    ('robot.mass=gauss:0.1', 'must be one of normal, uniform'),
    ('robot.mass=normal:0.1:0.2', 'must be normal:S'),
    ('robot.mass=uniform:0.9', 'must be uniform:LO:HI'),
    ('robot.mass=uniform:x:1', 'needs numbers'),
    ('robot.mass=normal:inf', 'finite numbers'),
    ('robot.mass=normal:-0.1', 'must be >= 0'),
    ('robot.mass=uniform_abs:3:2', 'LO < HI'),
    ('robot.mass=normal_abs:2.5:-1', 'must be >= 0'),
])
def test_a_bad_distribution_is_refused_with_the_rule(text, message):
    """Each malformed --vary names what to fix."""
    with pytest.raises(ValueError, match=message):
        parse_variation(text)


def test_the_distributions_have_their_moments_and_bounds():
    """Relative normal: mean m, std s m; relative uniform within [lo m, hi m]; absolute ones."""
    _, base = _config()
    variations = [parse_variation(text) for text in (
        'robot.mass=normal:0.1', 'robot.inertia=uniform:0.8:1.2',
        'motor.torque_constant=normal_abs:0.04:0.002', 'floor.mu=uniform_abs:0.4:0.9')]
    count = 40000
    drawn = draw_samples(variations, base, count, seed=3)
    tolerance = 5.0 / np.sqrt(count)      # five standard errors, in units of the spread
    assert abs(np.mean(drawn['robot.mass']) / 2.5 - 1.0) < 0.1 * tolerance
    assert abs(np.std(drawn['robot.mass']) / 0.25 - 1.0) < 2 * tolerance
    assert drawn['robot.inertia'].min() >= 0.8 * 0.008
    assert drawn['robot.inertia'].max() <= 1.2 * 0.008
    assert abs(np.mean(drawn['robot.inertia']) / 0.008 - 1.0) < 0.4 / np.sqrt(12) * tolerance
    assert abs(np.mean(drawn['motor.torque_constant']) - 0.04) < 0.002 * tolerance
    assert 0.4 <= drawn['floor.mu'].min() and drawn['floor.mu'].max() <= 0.9
    again = draw_samples(variations, base, count, seed=3)
    assert all(np.array_equal(drawn[name], again[name]) for name in drawn)


def test_a_parameter_nothing_reads_gives_every_sample_the_same_figures():
    """floor.mu: the seed plant has no floor and the batch reference no traction limit."""
    flat, base = _config()
    drawn = draw_samples([parse_variation('floor.mu=uniform_abs:0.3:1.0')], base, 4, seed=1)
    samples = sample_params(flat, drawn, OVERRIDES)
    results = run_study(base, samples, ['lqr'], [get_scenario('step')])
    for name, values in results[('step', 'lqr')].items():
        assert np.all(values == values[0]), name
    # No floor, no slip: the slip figures are zero, exactly, and the summary says so.
    for name in SLIP_FIGURES:
        assert np.all(results[('step', 'lqr')][name] == 0.0), name
    document = summary(results, drawn, ['lqr'], [get_scenario('step')], 4, False)
    assert document['controllers']['lqr']['peak_slip_mps']['worst'] == 0.0
    assert 'no wheel slipped' in format_summary(document)
    assert 'peak_slip_mps' not in format_summary(document)


def _single_floor_figures(design, sample, scenario):
    """Return the slip figures of analyse(run_lockstep) of one sample (the oracle)."""
    report = analyse(run_lockstep(design, scenario, plant_params=sample), scenario)
    return {'peak_slip_mps': max(report.peak_slip), 'rms_slip_mps': max(report.rms_slip),
            'sliding_time_s': report.sliding_time, 'odom_drift_m': report.odom_drift,
            'peak_odom_drift_m': report.peak_odom_drift,
            'odom_heading_drift_rad': report.odom_heading_drift}


def test_the_slip_figures_of_sampled_traction_robots_are_their_single_runs():
    """floor.mu ~ U(0.2, 0.6) on traction: each sample's slip figures are analyse's, 1e-9."""
    flat, base = load_config(CONFIG, TRACTION)
    drawn = draw_samples([parse_variation('floor.mu=uniform_abs:0.2:0.6')], base, 5, seed=6)
    samples = sample_params(flat, drawn, TRACTION)
    results = run_study(base, samples, ['lqr'], [SLIP_SCENARIO])[('slip', 'lqr')]
    design = with_overrides(base, CONTROLLERS['lqr'])
    for index, sample in enumerate(samples):
        oracle = _single_floor_figures(design, sample, SLIP_SCENARIO)
        for name in SLIP_FIGURES:
            assert_allclose(results[name][index], oracle[name], rtol=1e-9, atol=1e-12,
                            err_msg=f'sample {index} {name}')
    # Not zeros: every robot slid and drifted; the most slippery floor slid the longest.
    assert np.all(results['peak_slip_mps'] > 0.1) and np.all(results['odom_drift_m'] > 1e-3)
    slippery = np.argmin(drawn['floor.mu'])
    assert results['sliding_time_s'][slippery] == np.max(results['sliding_time_s']) > 0.05
    assert len(set(results['odom_drift_m'])) == len(samples)


def test_the_mass_orders_the_currents_as_eq_21_predicts():
    """Designed for the nominal robot, a heavier plant draws more current (matched: too)."""
    flat, base = _config()
    drawn = draw_samples([parse_variation('robot.mass=uniform_abs:2.0:3.2')], base, 6, seed=2)
    samples = sample_params(flat, drawn, OVERRIDES)
    order = np.argsort(drawn['robot.mass'])
    for matched in (False, True):
        results = run_study(base, samples, ['siso'], [get_scenario('step')], matched=matched)
        current = results[('step', 'siso')]['rms_current_A'][order]
        assert np.all(np.diff(current) > 0.0)


def test_a_sample_has_the_figures_of_its_single_robot_run():
    """The batch figures of each sample are run_figures of analyse() of run_lockstep."""
    flat, base = _config()
    drawn = draw_samples([parse_variation('robot.inertia=uniform:0.7:1.3')], base, 2, seed=4)
    samples = sample_params(flat, drawn, OVERRIDES)
    scenario = get_scenario('step')
    results = run_study(base, samples, ['lqr'], [scenario])[('step', 'lqr')]
    for index, sample in enumerate(samples):
        report = analyse(run_lockstep(base, scenario, plant_params=sample), scenario)
        figures = run_figures(report, float(np.mean(sample.robot.wheel_distances)))
        duration = scenario.duration
        for name, oracle in (('rms_error_mps', figures['rms_error_combined_mps']),
                             ('peak_current_A', figures['peak_current_A']),
                             ('rms_current_A', figures['rms_current_A']),
                             ('copper_loss_J', figures['copper_loss_J']),
                             ('saturated_time_s', figures['saturated_fraction'] * duration),
                             ('null_space_rms_radps', figures['null_space_rms_radps'])):
            assert_allclose(results[name][index], oracle, rtol=1e-9, atol=1e-12,
                            err_msg=name)
        assert_allclose(results['final_position_error_m'][index],
                        figures['final_position_error_m'], rtol=0.0, atol=1e-9)


def test_the_paired_comparison_and_its_intervals():
    """Wilson 50/100 is [0.4038, 0.5962]; a paired shift gives P = 1 and its mean."""
    low, high = wilson_interval(50, 100)
    assert_allclose((low, high), (0.40383, 0.59617), atol=5e-5)
    assert wilson_interval(0, 10)[0] == 0.0
    first = np.linspace(1.0, 2.0, 50)
    result = paired(first, first + 0.1)
    assert result['p_better'] == 1.0
    assert_allclose(result['mean_difference'], -0.1, rtol=1e-12)
    assert_allclose(result['mean_difference_ci95'], [-0.1, -0.1], atol=1e-12)


def test_a_sample_the_schema_refuses_names_itself():
    """A distribution wide enough to draw a negative mass is an error naming the sample."""
    flat, base = _config()
    drawn = {'robot.mass': np.array([2.5, -0.5])}
    with pytest.raises(ValueError, match=r'sample 1 \(robot.mass=-0.5\).*narrow'):
        sample_params(flat, drawn, OVERRIDES)


@pytest.mark.parametrize('arguments, message', [
    (['--samples', '0'], '--samples: must be >= 1'),
    (['--samples', '2', '--vary', 'robot.mass=wide:1'], 'must be one of'),
    (['--samples', '2', '--vary', 'robot.massive=normal:1'], 'not a parameter'),
    (['--samples', '2', '--modes', 'lqr,pid'], 'comma-separated list'),
    (['--samples', '2', '--scenarios', 'nowhere'], "unknown scenario 'nowhere'"),
    (['--samples', '2', '--vary', 'robot.mass=normal_abs:-1:0.1'], 'sample 0'),
    (['--samples', '2', '--out', '/nonexistent/mc.csv'], '--out'),
    (['--samples', '2', '--plot', '/nonexistent/mc.png'], '--plot'),
    (['--samples', '2', '--plot', 'mc.jpg'], 'ending in .png'),
    (['--samples', '2', '--worst-dir', '/nonexistent'], '--worst-dir: must be an existing'),
    (['--samples', '2', '--retries', '-1'], '--retries: must be >= 0'),
    (['--samples', '2', '--jobs', '0'], '--jobs: must be >= 1'),
    (['--samples', '2', '--modes', 'lqr,lqr'], 'each mode once'),
])
def test_bad_input_ends_with_exit_code_2_and_one_line(capsys, arguments, message):
    """Every invalid input: exit code 2, one line on stderr, before any run."""
    code = main(['montecarlo', '--config', CONFIG, *arguments])
    error = capsys.readouterr().err
    assert code == 2
    assert error.count('\n') == 1 and message in error, error


def test_the_command_writes_the_csv_and_the_json_summary(tmp_path, capsys):
    """Paired samples for both controllers: CSV rows per (sample, scenario, mode), JSON tails."""
    out = tmp_path / 'mc.csv'
    code = main(['montecarlo', '--config', CONFIG, '--samples', '3', '--vary',
                 'robot.mass=normal:0.1', '--scenarios', 'step', '--seed', '7', '--out',
                 str(out), '--json'])
    assert code == 0
    document = json.loads(capsys.readouterr().out)
    # The controllers keep the file's traction limit (on by default): the batch takes it.
    assert document['samples'] == 3 and document['traction_limit'] is True
    stats = document['controllers']['lqr']['rms_error_mps']
    assert stats['median'] <= stats['p90'] <= stats['p99'] <= stats['worst']
    assert 'robot.mass' in stats['worst_sample']
    test = document['paired']['lqr_vs_siso']
    assert 0.0 <= test['ci95'][0] <= test['p_better'] <= test['ci95'][1] <= 1.0
    lines = out.read_text().splitlines()
    assert lines[0].startswith('sample,scenario,mode,robot.mass,rms_error_v_mps')
    assert ',rms_error_mps,' in lines[0] and ',saturated_time_s,' in lines[0]
    assert len(lines) == 1 + 3 * 2
    masses = {line.split(',')[3] for line in lines[1:]}
    assert len(masses) == 3          # the same three robots for both controllers


def test_the_command_gives_the_floors_figures_on_a_traction_plant(tmp_path, capsys,
                                                                  monkeypatch):
    """Traction on mu 0.2-0.6: slip columns in the CSV, their tails in the JSON, CDF panels."""
    config = tmp_path / 'traction.yaml'
    with open(CONFIG, encoding='utf-8') as stream:
        config.write_text(stream.read() + '    plant:\n      model: traction\n'
                          '    controller:\n      traction_limit: false\n', encoding='utf-8')
    scenario = tmp_path / 'slip.yaml'
    scenario.write_text('duration: 0.5\nsegments:\n  - {t: 0.0, twist: [1.5, 0.5, 0.0]}\n'
                        '  - {t: 0.25, twist: [0.0, 0.0, 4.0]}\n', encoding='utf-8')
    labels = []

    def keep_labels(path, *, title, panels, worst):
        labels.extend(label for label, _ in panels)

    monkeypatch.setattr('ssl_omni_sim.studies.plots.plot_montecarlo', keep_labels)
    out = tmp_path / 'mc.csv'
    code = main(['montecarlo', '--config', str(config), '--samples', '3', '--vary',
                 'floor.mu=uniform_abs:0.2:0.6', '--modes', 'lqr', '--scenarios', str(scenario),
                 '--out', str(out), '--plot', str(tmp_path / 'mc.png'), '--json'])
    assert code == 0
    document = json.loads(capsys.readouterr().out)
    header, *rows = [line.split(',') for line in out.read_text().splitlines()]
    assert set(SLIP_FIGURES) <= set(header) and len(rows) == 3
    column = {name: np.array([float(row[header.index(name)]) for row in rows])
              for name in SLIP_FIGURES}
    assert np.all(column['peak_slip_mps'] > 0.1) and np.all(column['sliding_time_s'] > 0.0)
    for name in SLIP_FIGURES:
        stats = document['controllers']['lqr'][name]
        assert stats['median'] <= stats['p90'] <= stats['p99'] <= stats['worst']
        assert stats['worst'] == np.max(column[name]), name
        assert 'floor.mu' in stats['worst_sample']
    assert 'not_available' not in document
    assert len(labels) == 8 and labels[-3:] == [
        'peak slip speed, worst wheel [m/s]', 'time any wheel slid [s]',
        'final odometry drift from the true position [m]']
    text = format_summary(document)
    assert 'peak_slip_mps' in text and 'sliding_time_s' in text and 'no wheel slipped' not in text
    assert "reference without the floor's traction limit" in text


def _chunked_and_whole(jobs):
    flat, base = _config()
    drawn = draw_samples([parse_variation('robot.mass=normal:0.1')], base, 5, seed=9)
    samples = sample_params(flat, drawn, OVERRIDES)
    # Half a second of the step scenario's first two segments: each batch is quick.
    scenarios = [Scenario('short', (0.0, 0.25), ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)), 0.5)]
    whole = run_study(base, samples, ['lqr'], scenarios)
    chunked = run_study(base, samples, ['lqr'], scenarios, chunk=2, jobs=jobs)
    assert whole.keys() == chunked.keys()
    for key, figures in whole.items():
        for name, values in figures.items():
            assert np.array_equal(values, chunked[key][name]), (key, name)


def test_the_figures_do_not_depend_on_the_chunks():
    """Batches of 2, 2 and 1 robots give the figures of one batch of 5, to the last bit."""
    _chunked_and_whole(jobs=1)


def test_the_figures_do_not_depend_on_the_workers():
    """The same on 2 worker processes (a fork server: some seconds to start on 2 busy cores)."""
    _chunked_and_whole(jobs=2)


def _toy_results(durations, columns):
    """Results of one mode 'm' on scenarios 'a', 'b', ...: every figure ``columns[s]``."""
    return {(name, 'm'): {**{figure: np.asarray(values, dtype=float) for figure in FIGURE_NAMES},
                          'duration_s': np.full(len(values), duration)}
            for name, duration, values in zip('ab', durations, columns)}


def test_over_the_scenarios_rms_is_duration_weighted_peaks_the_largest_energies_summed():
    """Durations 1 s and 3 s: RMS sqrt((1 x^2 + 3 y^2) / 4), max(x, y), x + y."""
    first, second = [0.1, 0.4], [0.3, 0.2]
    scenarios = [Scenario(name, (0.0,), ((0.0, 0.0, 0.0),), 1.0) for name in 'ab']
    combined = over_scenarios(_toy_results((1.0, 3.0), (first, second)), 'm', scenarios)
    x, y = np.array(first), np.array(second)
    assert_allclose(combined['rms_error_mps'], np.sqrt((x ** 2 + 3 * y ** 2) / 4), rtol=1e-15)
    assert_allclose(combined['rms_current_A'], np.sqrt((x ** 2 + 3 * y ** 2) / 4), rtol=1e-15)
    assert_allclose(combined['peak_current_A'], [0.3, 0.4], rtol=0)
    assert_allclose(combined['electrical_energy_J'], [0.4, 0.6], rtol=1e-15)
    assert_allclose(combined['saturated_time_s'], [0.4, 0.6], rtol=1e-15)
    alone = over_scenarios(_toy_results((2.0,), (first,)), 'm', scenarios[:1])
    for name in FIGURE_NAMES:
        assert_allclose(alone[name], first, rtol=1e-15, err_msg=name)


def _figures_of(error, current):
    drawn = {'robot.mass': np.linspace(2.0, 3.0, len(error))}
    return {'rms_error_mps': statistics(np.asarray(error, dtype=float), drawn),
            'peak_current_A': statistics(np.asarray(current, dtype=float), drawn)}


def test_the_recommendation_follows_the_tail_where_the_mean_disagrees():
    """Light typical error with a heavy tail loses to a steady one; the mean would pick it."""
    heavy = [1.0] * 195 + [10.0] * 5           # mean 1.225, p99 10
    steady = [2.0] * 200                        # mean 2, p99 2
    controllers = {'heavy': _figures_of(heavy, [3.0] * 200),
                   'steady': _figures_of(steady, [3.0] * 200)}
    choice = recommend(controllers, 200)
    assert choice['controller'] == 'steady' and choice['by_mean'] == 'heavy'
    assert choice['tails'] == {'heavy': 10.0, 'steady': 2.0}
    assert 'the mean alone would pick heavy' in choice['reason']
    assert choice['samples_beyond_tail'] == 2
    assert 'interpolation' not in choice['reason']
    assert 'interpolation of the worst few' in recommend(controllers, 50)['reason']


def test_even_tails_are_decided_by_the_peak_current():
    """Tails within TAIL_TIE of each other: the lower p99 peak current wins; beyond it: not."""
    inside = 1.0 + 0.5 * TAIL_TIE
    controllers = {'a': _figures_of([1.0] * 100, [4.0] * 100),
                   'b': _figures_of([inside] * 100, [3.0] * 100)}
    choice = recommend(controllers, 100)
    assert choice['controller'] == 'b' and choice['even'] == ['a', 'b']
    outside = 1.0 + 2.0 * TAIL_TIE
    controllers['b'] = _figures_of([outside] * 100, [3.0] * 100)
    assert recommend(controllers, 100)['controller'] == 'a'


def test_the_summary_has_the_shape_of_the_issue():
    """controllers.MODE.FIGURE.{median,p90,p99,worst,worst_sample}; paired.A_vs_B."""
    scenarios = [Scenario(name, (0.0,), ((0.0, 0.0, 0.0),), 1.0) for name in 'ab']
    results = _toy_results((1.0, 1.0), ([0.1, 0.4, 0.2], [0.3, 0.2, 0.1]))
    results.update({(key[0], 'n'): {name: 2.0 * value for name, value in figures.items()}
                    for key, figures in list(results.items())})
    for key in list(results):
        results[key]['duration_s'] = np.ones(3)
    drawn = {'robot.mass': np.array([2.4, 2.5, 2.6])}
    document = summary(results, drawn, ['m', 'n'], scenarios, 3, False)
    assert document['samples'] == 3
    stats = document['controllers']['m']['rms_error_mps']
    assert {'median', 'p90', 'p99', 'worst', 'worst_sample'} <= set(stats)
    # Robot 1 has the largest RMS over both scenarios: sqrt((0.4^2 + 0.2^2) / 2).
    assert_allclose(stats['worst'], np.sqrt((0.16 + 0.04) / 2), rtol=1e-15)
    assert stats['worst_sample'] == {'index': 1, 'robot.mass': 2.5}
    assert {'peak_current_A', 'saturated_time_s', 'electrical_energy_J'} <= \
        set(document['controllers']['m'])
    test = document['paired']['m_vs_n']
    assert test['p_better'] == 1.0
    assert_allclose(test['ci95'], wilson_interval(3, 3), rtol=1e-15)
    assert document['recommendation']['controller'] == 'm'
    assert set(document['by_scenario']) == {'a', 'b'}
    assert document['by_scenario']['a']['controllers']['n']['rms_error_mps']['worst'] == 0.8
    # The floor's figures have the same statistics (the batch records them): none is missing.
    assert 'not_available' not in document
    slip = document['controllers']['m']['sliding_time_s']
    assert slip['worst'] == 0.4 + 0.2 and slip['worst_sample']['index'] == 1   # times add up
    assert document['controllers']['m']['peak_slip_mps']['worst'] == 0.4       # peaks: max


def test_the_controllers_are_those_of_the_validated_configuration():
    """with_overrides of a mode equals building the file with its parameters set."""
    flat, base = _config()
    for mode, overrides in CONTROLLERS.items():
        built = load_config(CONFIG, {**OVERRIDES, **dict(overrides)})[1]
        assert with_overrides(base, overrides).controller == built.controller, mode
    assert with_overrides(base, CONTROLLERS['siso_motor_only']).controller.siso.inertia == \
        'motor_only'


@pytest.mark.parametrize('samples, groups, workers, chunk', [
    (1000, 4, 1, 1000), (5000, 1, 1, 2000), (1000, 1, 4, 250), (4000, 1, 4, 500),
    (1000, 2, 2, 500), (10, 4, 8, 10), (3, 1, 1, 3),
])
def test_the_chunk_gives_every_worker_two_batches_within_bounds(samples, groups, workers,
                                                                chunk):
    """At most 2000 robots a batch, 2 batches a worker if that leaves >= 250 robots each."""
    assert choose_chunk(samples, groups, workers) == chunk


def test_the_empirical_cdf_and_the_plotted_lines():
    """CDF of (3, 1, 2) is (1, 2, 3) at (1/3, 2/3, 1); the figure plots exactly those."""
    x, p = empirical_cdf([3.0, 1.0, 2.0])
    assert_allclose(x, [1.0, 2.0, 3.0], rtol=0)
    assert_allclose(p, [1 / 3, 2 / 3, 1.0], rtol=1e-15)
    values = {'lqr': np.array([0.4, 0.1, 0.3, 0.2]), 'siso': np.array([0.5, 0.6])}
    figure = montecarlo_figure(title='t', panels=[('error', values)],
                               worst={'lqr': {'robot.mass': (2.75, 2.5)}})
    lines = figure.axes[0].lines
    steps = [line for line in lines if line.get_label() in values]
    assert [line.get_label() for line in steps] == ['lqr', 'siso']
    assert_allclose(steps[0].get_xdata(), [0.1, 0.2, 0.3, 0.4], rtol=0)
    assert_allclose(steps[0].get_ydata(), [0.25, 0.5, 0.75, 1.0], rtol=1e-15)
    assert_allclose(steps[1].get_ydata(), [0.5, 1.0], rtol=1e-15)
    bars = figure.axes[1].patches
    assert len(bars) == 1
    assert_allclose((bars[0].get_y(), bars[0].get_height()), (1.0, 0.1), rtol=1e-12)
    nothing = montecarlo_figure(title='t', panels=[('error', values)], worst={'lqr': {}})
    assert [text.get_text() for text in nothing.axes[1].texts] == ['no parameter varied']


def test_the_plot_and_the_worst_samples_params_files(tmp_path, capsys):
    """--plot writes a PNG; worst_<mode>.yaml reruns the worst sample to its figures."""
    plot = tmp_path / 'mc.png'
    code = main(['montecarlo', '--config', CONFIG, '--samples', '3', '--vary',
                 'robot.mass=normal:0.2', '--modes', 'siso_motor_only', '--seed', '5',
                 '--plot', str(plot), '--worst-dir', str(tmp_path), '--json'])
    assert code == 0
    document = json.loads(capsys.readouterr().out)
    assert plot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    rerun = document['rerun']['siso_motor_only']
    assert rerun['commands'] == [f'ssl_omni run --config {rerun["config"]} --scenario step']
    controller = load_config(rerun['config'], node_name='omni_controller')[1]
    plant = load_config(rerun['config'], node_name='omni_plant')[1]
    stats = document['controllers']['siso_motor_only']['rms_error_mps']
    assert plant.robot.mass == stats['worst_sample']['robot.mass']
    assert controller.robot.mass == 2.5 and controller.controller.siso.inertia == 'motor_only'
    assert controller.controller.traction_limit is True
    scenario = get_scenario('step')
    # ssl_omni run re-sends the command at 1 kHz (test_run): the same for this scenario.
    report = analyse(run_lockstep(controller, scenario, plant_params=plant,
                                  command_rate_hz=1000.0), scenario)
    figures = run_figures(report, float(np.mean(plant.robot.wheel_distances)))
    assert_allclose(figures['rms_error_combined_mps'], stats['worst'], rtol=1e-9)


@pytest.mark.ros
@pytest.mark.slow
def test_ssl_omni_run_reruns_the_worst_sample_over_dds(tmp_path, capsys):
    """``ssl_omni run --config worst_lqr.yaml`` (the nodes over DDS) prints the study's worst."""
    scenario = tmp_path / 'short.yaml'
    scenario.write_text('duration: 0.4\nsegments:\n  - {t: 0.0, twist: [1.0, 0.0, 0.0]}\n'
                        '  - {t: 0.2, twist: [0.0, 0.5, 3.0]}\n')
    assert main(['montecarlo', '--config', CONFIG, '--samples', '4', '--vary',
                 'robot.mass=normal:0.2', 'robot.inertia=uniform:0.7:1.3', '--modes', 'lqr',
                 '--scenarios', str(scenario), '--worst-dir', str(tmp_path), '--json']) == 0
    document = json.loads(capsys.readouterr().out)
    command = document['rerun']['lqr']['commands'][0].split()
    assert command[:2] == ['ssl_omni', 'run']
    result = subprocess.run([sys.executable, '-m', 'ssl_omni_sim.cli.main', *command[1:],
                             '--json'], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    error = json.loads(result.stdout)['rms_error']
    plant = load_config(document['rerun']['lqr']['config'], node_name='omni_plant')[1]
    distance = float(np.mean(plant.robot.wheel_distances))
    combined = np.sqrt(error[0] ** 2 + error[1] ** 2 + (distance * error[2]) ** 2)
    assert_allclose(combined, document['controllers']['lqr']['rms_error_mps']['worst'],
                    rtol=1e-9)
