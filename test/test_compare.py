"""
``ssl_omni compare``: the study's figures against direct runs, its claims, its outputs.

The study runs in-process through ``ssl_omni_sim.cli.main.main`` (the worker processes are
real) on a 1.2-second scenario written into a temporary folder.
"""

import io
import json
import math
import os
import re
import sys

from conftest import REPORT_CONFIG
from matplotlib.image import imread
import numpy as np
import pytest
from ssl_omni_control.model.coupling import coupling_figures
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.schema import read_params_file
from ssl_omni_sim.cli.main import main
from ssl_omni_sim.studies import compare, engine
from ssl_omni_sim.studies.config import params_from_flat
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.report import analyse
from ssl_omni_sim.studies.scenarios import load_scenario_file

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
SHORT_SCENARIO = """duration: 1.2
segments:
  - {t: 0.0, twist: [1.0, 0.5, 0.0]}
  - {t: 0.4, twist: [0.0, 0.0, 4.0]}
  - {t: 0.8, twist: [-0.5, 1.0, -2.0]}
"""
#: What each controller of the study is, written out here (not taken from the module).
CONTROLLER_PARAMS = {
    'siso_motor_only': {'controller.mode': 'siso', 'controller.siso.inertia': 'motor_only'},
    'siso_corrected': {'controller.mode': 'siso', 'controller.siso.inertia': 'corrected'},
    'lqr': {'controller.mode': 'lqr', 'controller.lqr.delay_steps': 0},
}
JSON_KEYS = {'config', 'plant_model', 'lqr_delay_steps', 'conditions', 'controllers',
             'scenarios', 'figure_units', 'runs', 'summary', 'ratios', 'coupling',
             'recommendation', 'vary', 'plot'}


def _run(arguments):
    """Run ``ssl_omni`` in-process; return (exit code, stdout, stderr)."""
    stdout, stderr = io.StringIO(), io.StringIO()
    patch = pytest.MonkeyPatch()
    patch.setattr(sys, 'stdout', stdout)
    patch.setattr(sys, 'stderr', stderr)
    try:
        code = main(arguments)
    finally:
        patch.undo()
    return code, stdout.getvalue(), stderr.getvalue()


@pytest.fixture(scope='module')
def scenario_file(tmp_path_factory):
    """Return the path of the short scenario."""
    path = tmp_path_factory.mktemp('scenario') / 'short.yaml'
    path.write_text(SHORT_SCENARIO, encoding='utf-8')
    return str(path)


@pytest.fixture(scope='module')
def study(scenario_file, tmp_path_factory):
    """Run both conditions of the study as JSON with a plot; return the document and paths."""
    plot = str(tmp_path_factory.mktemp('compare') / 'compare.png')
    code, out, err = _run(['compare', '--config', REPORT_CONFIG, '--scenarios', scenario_file,
                           '--plot', plot, '--json', '--jobs', '2', '--quiet'])
    assert code == 0, err
    return {'document': json.loads(out), 'plot': plot}


@pytest.fixture(scope='module')
def text_study(scenario_file):
    """Run the study as text, the loop alone only; return the printed text."""
    code, out, err = _run(['compare', '--config', REPORT_CONFIG, '--scenarios', scenario_file,
                           '--feedforward', 'off', '--quiet'])
    assert code == 0, err
    return out


def _direct(scenario_file, controller, feedforward):
    flat = read_params_file(REPORT_CONFIG)
    flat.update(CONTROLLER_PARAMS[controller])
    flat.update({'controller.feedforward': feedforward, 'plant.model': 'rigid_body'})
    scenario = load_scenario_file(scenario_file)
    return analyse(run_lockstep(params_from_flat(flat), scenario), scenario).as_dict()


def _same(reported, direct):
    """Compare a JSON value with a direct one exactly; None stands for nan."""
    if isinstance(direct, dict):
        return reported.keys() == direct.keys() and \
            all(_same(reported[key], direct[key]) for key in direct)
    if isinstance(direct, (list, tuple)):
        return len(reported) == len(direct) and \
            all(_same(a, b) for a, b in zip(reported, direct))
    if isinstance(direct, float) and math.isnan(direct):
        return reported is None
    return reported == direct


@pytest.mark.parametrize('condition, feedforward', [('off', False), ('on', True)])
def test_figures_equal_direct_runs(study, scenario_file, condition, feedforward):
    """Every controller's report equals run_lockstep + analyse of the same configuration."""
    runs = study['document']['runs'][condition][scenario_file]
    assert set(runs) == set(CONTROLLER_PARAMS)
    for controller in CONTROLLER_PARAMS:
        direct = _direct(scenario_file, controller, feedforward)
        assert _same(runs[controller]['report'], direct), controller
        figures = runs[controller]['figures']
        assert figures['rms_error_v_mps'] == direct['rms_error'][0]
        assert figures['copper_loss_J'] == direct['copper_loss']
        assert figures['peak_current_A'] == max(direct['peak_current'])


def test_motor_only_siso_is_worse_than_corrected_without_feedforward(study, scenario_file):
    """The report's claim: designing on J_eq alone tracks worse than on I'_d (eq. 22)."""
    motor_only = _direct(scenario_file, 'siso_motor_only', False)
    corrected = _direct(scenario_file, 'siso_corrected', False)
    assert motor_only['rms_error'][0] > 1.5 * corrected['rms_error'][0]
    assert motor_only['rms_error'][1] > 1.5 * corrected['rms_error'][1]
    summary = study['document']['summary']['off']
    assert summary['siso_motor_only']['rms_error_combined_mps'] > \
        1.5 * summary['siso_corrected']['rms_error_combined_mps']


def test_recommendation_follows_the_numbers(study):
    """The recommended controller and the ratio in its sentence agree with the summary."""
    document = study['document']
    summary = document['summary']['off']
    gap = (summary['siso_corrected']['rms_error_combined_mps']
           / summary['lqr']['rms_error_combined_mps'])
    recommendation = document['recommendation']
    assert recommendation['deciding_condition'] == 'off'
    assert recommendation['gaps']['off'] == pytest.approx(gap, rel=1e-12)
    text = recommendation['text']
    if gap >= 1.1:
        assert recommendation['controller'] == 'lqr'
        assert text.startswith(f'LQR tracks {gap:.2f}x better')
        assert text.endswith('recommend LQR')
    else:
        assert recommendation['controller'] == 'siso_corrected'
        assert text.endswith('recommend inertia-corrected SISO')
    coupling = document['coupling']
    assert f"coupling is {coupling['verdict']}" in text
    low = min(coupling['relative_mode_inertia_corrected'])
    assert f'modes at {low:.2f}-' in text


def test_recommend_rules():
    """Gaps above, inside and below 10% give LQR, 'enough' SISO and SISO."""
    coupling = {'verdict': 'strong', 'mode_inertia_min': 0.23, 'mode_inertia_max': 1.6,
                'max_inertia_ratio': 0.6}

    def summary(siso, lqr):
        figures = {'rms_error_v_mps': 1.0, 'rms_error_vn_mps': 1.0,
                   'rms_error_omega_radps': 1.0}
        return {'off': {'siso_motor_only': dict(figures, rms_error_combined_mps=3.0 * siso),
                        'siso_corrected': dict(figures, rms_error_combined_mps=siso),
                        'lqr': dict(figures, rms_error_combined_mps=lqr)}}

    strong = compare.recommend(summary(2.3, 1.0), coupling, ['step'])
    assert strong.controller == 'lqr'
    assert strong.text.startswith('LQR tracks 2.30x better than inertia-corrected SISO')
    assert "modes at 0.23-1.60 of I'_d" in strong.text
    small = compare.recommend(summary(1.05, 1.0), coupling, ['step'])
    assert small.controller == 'siso_corrected'
    assert small.text.startswith('the gap is under 10%')
    assert 'simpler for the FPGA' in small.text
    worse = compare.recommend(summary(1.0, 1.5), coupling, ['step'])
    assert worse.controller == 'siso_corrected'
    assert worse.text.startswith('inertia-corrected SISO tracks 1.50x better than LQR')


def test_text_output_has_the_table_coupling_and_recommendation(text_study):
    """The text names the condition, has one column per controller, coupling and advice."""
    assert 'Plant: plant.model rigid_body' in text_study
    assert 'LQR designed for controller.lqr.delay_steps = 0' in text_study
    assert 'feedforward off (the loop alone)' in text_study
    assert 'feedforward on' not in text_study.split('\n\n')[0].split('Conditions:')[1]
    header = [line for line in text_study.splitlines() if line.startswith('figure')][0]
    assert header.split()[1:] == ['motor-only', 'corrected', 'LQR']
    for label in ('RMS error v [m/s]', 'settling v, worst [s]', 'peak current, worst wheel',
                  'RMS current, worst wheel', 'copper loss [J]', 'saturated [fraction]',
                  'null-space speed RMS', 'final position error [m]'):
        assert label in text_study
    assert 'largest off-diagonal H_j[i,k]/H_j[i,i]: 0.595' in text_study
    match = re.search(r'^Recommendation: (.*)\.$', text_study, re.MULTILINE)
    assert match and 'recommend' in match.group(1)


def test_plot_is_a_readable_png(study):
    """The plot is a PNG matplotlib can read."""
    image = imread(study['plot'])
    assert image.ndim == 3 and image.shape[0] > 400 and image.shape[1] > 400
    assert study['document']['plot'] == study['plot']


def test_json_keys(study, scenario_file):
    """The JSON object has every part of the study."""
    document = study['document']
    assert set(document) == JSON_KEYS
    assert [item['key'] for item in document['conditions']] == ['off', 'on']
    assert [item['key'] for item in document['controllers']] == list(CONTROLLER_PARAMS)
    assert document['plant_model'] == 'rigid_body'
    assert document['scenarios'][0]['key'] == scenario_file
    assert document['vary'] is None
    for condition in ('off', 'on'):
        assert set(document['summary'][condition]) == set(CONTROLLER_PARAMS)
        assert set(document['ratios'][condition]) == {'siso_corrected_over_lqr',
                                                      'motor_only_over_corrected'}
    assert document['coupling']['verdict'] == 'strong'
    assert set(document['recommendation']) >= {'controller', 'text', 'gaps', 'notes'}


def test_vary_follows_the_coupling(scenario_file):
    """--vary repeats the study per value, with that variant's coupling figures."""
    code, out, err = _run(['compare', '--config', REPORT_CONFIG, '--scenarios', scenario_file,
                           '--feedforward', 'off', '--vary', 'robot.inertia=0.004:0.016',
                           '--points', '2', '--json', '--quiet'])
    assert code == 0, err
    vary = json.loads(out)['vary']
    assert vary['parameter'] == 'robot.inertia' and vary['unit'] == 'kg*m^2'
    assert [point['value'] for point in vary['points']] == [0.004, 0.016]
    flat = read_params_file(REPORT_CONFIG)
    for point in vary['points']:
        flat['robot.inertia'] = point['value']
        figures = coupling_figures(OmniModel(params_from_flat(flat)))
        assert point['max_inertia_ratio'] == pytest.approx(figures.max_inertia_ratio)
        assert point['mode_deviation'] == pytest.approx(
            np.max(np.abs(figures.relative_inertia_corrected - 1.0)))
        assert set(point['errors']['off']) == set(CONTROLLER_PARAMS)
    # A heavier body weights the rotation mode less against I'_d: the ratio figure falls.
    assert vary['points'][1]['max_inertia_ratio'] < vary['points'][0]['max_inertia_ratio']


BAD_INPUTS = {
    'unknown scenario': (['--scenarios', 'step', 'nowhere'], "unknown scenario 'nowhere'"),
    'scenario twice': (['--scenarios', 'step', 'step'], 'listed once'),
    'unknown --vary parameter': (['--vary', 'robot.inertial=0.004:0.016'],
                                 'not a parameter of the schema'),
    'non-numeric --vary': (['--vary', 'controller.mode=1:2'], 'not a numeric parameter'),
    'malformed --vary': (['--vary', 'robot.inertia=0.004'], 'LO:HI or LO:HI:STEP'),
    '--vary HI below LO': (['--vary', 'robot.inertia=0.016:0.004'], 'needs HI > LO'),
    '--vary zero step': (['--vary', 'robot.inertia=0.004:0.016:0'], 'needs STEP > 0'),
    '--vary invalid variant': (['--vary', 'motor.gear_ratio=0:4'],
                               'variant motor.gear_ratio=0'),
    '--points 1': (['--vary', 'robot.inertia=0.004:0.016', '--points', '1'],
                   'at least 2'),
    'unwritable --plot': (['--plot', '/no/such/dir/p.png'], 'must be in an existing directory'),
    '--plot a directory': (['--plot', '{tmp}'], 'ending in .png'),
    'bad --feedforward': (['--feedforward', 'maybe'], 'invalid choice'),
    'bad --lqr-delay-steps': (['--lqr-delay-steps', '-1'], 'must be >= 0'),
    'missing config': (['--config', '{tmp}/none.yaml'], 'must name an existing file'),
}


@pytest.mark.parametrize('case', sorted(BAD_INPUTS))
def test_bad_input_exits_2_with_one_line_before_any_work(case, tmp_path, monkeypatch, capsys):
    """Each bad input: exit code 2, one stderr line, no run started and no plot written."""
    monkeypatch.setattr(engine, 'worker_pool', lambda *a, **k: pytest.fail('a run started'))
    arguments, message = BAD_INPUTS[case]
    arguments = [item.replace('{tmp}', str(tmp_path)) for item in arguments]
    if '--config' not in arguments:
        arguments = ['--config', REPORT_CONFIG] + arguments
    if '--plot' not in arguments:
        arguments += ['--plot', str(tmp_path / 'plot.png')]
    code = main(['compare', *arguments])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith('ssl_omni: error: ') and message in lines[0], lines[0]
    assert captured.out == ''
    assert os.listdir(tmp_path) == []


def test_malformed_scenario_file_exits_2(tmp_path, monkeypatch, capsys):
    """A scenario file that does not parse: exit 2 and one line naming it."""
    monkeypatch.setattr(engine, 'worker_pool', lambda *a, **k: pytest.fail('a run started'))
    bad = tmp_path / 'broken.yaml'
    bad.write_text('segments: [\n', encoding='utf-8')
    code = main(['compare', '--config', REPORT_CONFIG, '--scenarios', str(bad)])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.err.count('\n') == 1
    assert 'broken.yaml' in captured.err and 'not valid YAML' in captured.err


def test_the_study_runs_on_the_traction_plant(tmp_path):
    """--plant-model traction: the study runs on wheels that slip and still recommends."""
    scenario = tmp_path / 'short.yaml'
    scenario.write_text('duration: 0.4\nsegments:\n  - {t: 0.0, twist: [1.0, 0.0, 0.0]}\n')
    code, out, err = _run(['compare', '--config', REPORT_CONFIG, '--plant-model', 'traction',
                           '--scenarios', str(scenario), '--quiet', '--json'])
    assert code == 0, err
    study = json.loads(out)
    assert study['plant_model'] == 'traction'
    assert study['recommendation']['controller'] == 'lqr'      # 1.3x better, as on rigid_body
