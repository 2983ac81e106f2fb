"""
Tests of the Monte Carlo study (ssl_omni_sim.studies.montecarlo) and ``ssl_omni montecarlo``.

Oracles: the distributions' moments and bounds; a parameter the ``seed`` plant and the
controller never read gives identical figures for every sample; a mass scale gives the
ordering eq. (21) predicts; the published Wilson interval of 50/100; the batch figures of
one sample against its single-robot run.
"""

import json
import os

import numpy as np
from numpy.testing import assert_allclose
import pytest

from ssl_omni_sim.cli.main import main
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.engine import run_figures
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.montecarlo import (draw_samples, paired, parse_variation, run_study,
                                             sample_params, wilson_interval)
from ssl_omni_sim.studies.report import analyse
from ssl_omni_sim.studies.scenarios import get_scenario

CONFIG = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'config',
                      'itandroids_ss.yaml')
OVERRIDES = {'controller.traction_limit': False}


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
        for name in ('rms_error_combined_mps', 'peak_current_A', 'rms_current_A',
                     'copper_loss_J', 'saturated_fraction', 'null_space_rms_radps'):
            assert_allclose(results[name][index], figures[name], rtol=1e-9, atol=1e-12,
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
    assert document['samples'] == 3 and document['traction_limit'] is False
    stats = document['controllers']['lqr']['step']['rms_error_combined_mps']
    assert stats['median'] <= stats['p90'] <= stats['p99'] <= stats['worst']
    assert 'robot.mass' in stats['worst_sample']
    test = document['paired']['lqr_vs_siso']['step']
    assert 0.0 <= test['ci95'][0] <= test['p_better'] <= test['ci95'][1] <= 1.0
    lines = out.read_text().splitlines()
    assert lines[0].startswith('sample,scenario,mode,robot.mass,rms_error_v_mps')
    assert len(lines) == 1 + 3 * 2
    masses = {line.split(',')[3] for line in lines[1:]}
    assert len(masses) == 3          # the same three robots for both controllers


def _chunked_and_whole(jobs):
    flat, base = _config()
    drawn = draw_samples([parse_variation('robot.mass=normal:0.1')], base, 5, seed=9)
    samples = sample_params(flat, drawn, OVERRIDES)
    scenarios = [get_scenario('step')]
    whole = run_study(base, samples, ['lqr'], scenarios)
    chunked = run_study(base, samples, ['lqr'], scenarios, chunk=2, jobs=jobs)
    assert whole.keys() == chunked.keys()
    for key, figures in whole.items():
        for name, values in figures.items():
            assert np.array_equal(values, chunked[key][name]), (key, name)


def test_the_figures_do_not_depend_on_the_chunks():
    """Batches of 2, 2 and 1 robots give the figures of one batch of 5, to the last bit."""
    _chunked_and_whole(jobs=1)


@pytest.mark.slow
def test_the_figures_do_not_depend_on_the_workers():
    """The same on 2 worker processes (a fork server: about 20 s to start on 2 busy cores)."""
    _chunked_and_whole(jobs=2)
