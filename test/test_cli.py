"""The ``ssl_omni`` command line end to end, run as a user runs it."""

import json
import math
import os
import subprocess
import sys

from conftest import ASYMMETRIC_CONFIG, REPORT_CONFIG
import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.linalg import expm

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
MODEL_KEYS = ('M', 'M_pinv', 'H_r', 'H_j', 'C_j', 'k_j', 'J_eq', 'B_eq', 'I_d_prime', 'H_v',
              'C_v', 'k_v', 'A_current', 'B_current', 'A_voltage', 'B_voltage', 'coupling')
DISCRETE_KEYS = ('A_d_current', 'B_d_current', 'A_d_voltage', 'B_d_voltage')


def run_cli(*arguments):
    """Run ``ssl_omni`` with ``arguments``; return the completed process."""
    return subprocess.run([sys.executable, '-m', 'ssl_omni_sim.cli.main', *arguments],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)


def test_console_script_installed():
    """``ssl_omni`` is a console script beside the interpreter, as ``.venv/bin/ssl_omni``."""
    script = os.path.join(os.path.dirname(sys.executable), 'ssl_omni')
    result = subprocess.run([script, 'model', '--config', REPORT_CONFIG],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert 'H_j [kg*m^2]' in result.stdout


def test_model_json_has_every_key_and_the_report_values():
    """``--json`` holds every matrix; M is eq. (6) and I'_d is eq. (22) for the defaults."""
    result = run_cli('model', '--config', REPORT_CONFIG, '--json')
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    for key in MODEL_KEYS:
        assert key in figures, key
    for key in DISCRETE_KEYS:
        assert key not in figures
    half = math.sqrt(2.0) / 2.0
    length = 0.08
    assert_allclose(figures['M'], [[-half, half, length], [-half, -half, length],
                                   [half, -half, length], [half, half, length]],
                    rtol=0, atol=1e-15)
    mass, inertia, radius = 2.5, 0.008, 0.028
    j_eq = 3.5 ** 2 * 0.9 * 1.35e-5 + 2e-5
    i_d_prime = mass * radius ** 2 / 4 + inertia * radius ** 2 / (16 * length ** 2) + j_eq
    assert_allclose(figures['I_d_prime'], [i_d_prime] * 4, rtol=1e-12)
    assert_allclose(figures['J_eq'], j_eq, rtol=1e-12)
    assert_allclose(figures['k_j'], 3.5 * 0.9 * 0.036, rtol=1e-12)
    assert_allclose(np.diag(figures['C_v']), [5e-5 + 3.5 ** 2 * 0.9 * 7e-6
                                              + 3.5 ** 2 * 0.9 * 0.036 ** 2 / 0.942] * 4,
                    rtol=1e-12)
    assert figures['coupling']['verdict'] == 'strong'
    assert figures['coupling']['max_inertia_ratio'] == pytest.approx(0.595, abs=1e-3)


def test_model_json_with_rate_has_the_exact_discretization():
    """``--rate`` adds A_d, B_d, equal to expm of the augmented continuous model."""
    result = run_cli('model', '--config', ASYMMETRIC_CONFIG, '--json', '--rate', '500')
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    for kind in ('current', 'voltage'):
        a = np.array(figures[f'A_{kind}'])
        b = np.array(figures[f'B_{kind}'])
        augmented = expm(np.block([[a, b], [np.zeros((4, 8))]]) / 500.0)
        assert_allclose(figures[f'A_d_{kind}'], augmented[:4, :4], rtol=1e-12, atol=1e-15)
        assert_allclose(figures[f'B_d_{kind}'], augmented[:4, 4:], rtol=1e-12, atol=1e-15)


def test_model_text_is_named_and_with_units():
    """The text output names every matrix with its unit and equation."""
    result = run_cli('model', '--config', REPORT_CONFIG, '--rate', '1000')
    assert result.returncode == 0, result.stderr
    for line in ('M [rows [1, 1, m]]', 'H_r [kg*m^2]', 'C_v [N*m*s/rad]', 'k_j = 0.1134 [N*m/A]',
                 'A_d_current [1]', 'verdict: strong coupling'):
        assert line in result.stdout


@pytest.mark.parametrize('arguments, message', [
    (('model', '--config', 'missing.yaml'), "parameter '--config' must name an existing file"),
    (('model',), 'the following arguments are required: --config'),
    (('model', '--config', REPORT_CONFIG, '--rate', '-5'), 'must be a finite number > 0'),
    (('model', '--config', REPORT_CONFIG, '--rate', 'fast'), 'must be a number'),
    (('nonsense',), 'invalid choice'),
])
def test_bad_arguments_one_line_exit_2(arguments, message):
    """A bad argument ends with exit code 2 and one line on stderr, no traceback."""
    result = run_cli(*arguments)
    assert result.returncode == 2
    assert result.stdout == ''
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith('ssl_omni: error: ')
    assert message in lines[0]


@pytest.mark.parametrize('old, new, message', [
    ('mass: 2.5 ', 'mas: 2.5 ', "parameter 'robot.mas' is not a known parameter"),
    ('mass: 2.5 ', 'mass: -1.0 ', "parameter 'robot.mass' must be > 0 (got -1.0)"),
    ('      resistance: 0.942 ', '', "parameter 'motor.resistance' is required"),
    ('gear_efficiency: 0.9 ', 'gear_efficiency: 1.5 ', 'must be in (0, 1]'),
    ('[0.0, 0.0, 0.0, 0.0]', '[0.0, 0.0]', "parameter 'robot.wheel_betas_deg' must have one"),
    ('[45.0, 135.0, 225.0, 315.0]', '[0.0, 0.0, 180.0, 180.0]', 'rank(M) = 3'),
    ('ros__parameters:', 'ros__parameters: [', 'must be valid YAML'),
])
def test_bad_config_one_line_exit_2(tmp_path, old, new, message):
    """An invalid configuration names the parameter and the rule, in one line, exit code 2."""
    text = open(REPORT_CONFIG, encoding='utf-8').read()
    assert old in text
    path = tmp_path / 'bad.yaml'
    path.write_text(text.replace(old, new, 1))
    result = run_cli('model', '--config', str(path))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert message in lines[0]
    assert 'Traceback' not in result.stderr


def test_gains_json_lqr_checks_against_an_independent_riccati_solution():
    """The exported A, B, Q, R give back K through scipy's DARE solved here."""
    from scipy.linalg import solve_discrete_are
    result = run_cli('gains', '--config', REPORT_CONFIG, '--mode', 'lqr', '--json')
    assert result.returncode == 0, result.stderr
    design = json.loads(result.stdout)['lqr']
    a, b, q, r = (np.array(design[key]) for key in ('A', 'B', 'Q', 'R'))
    riccati = solve_discrete_are(a, b, q, r)
    gain = np.linalg.solve(r + b.T @ riccati @ b, b.T @ riccati @ a)
    assert_allclose(design['K_design'], gain, rtol=1e-8, atol=1e-10)
    # The default design is on range(M) (3 coordinates), lifted to the 4 wheels block by block.
    basis = np.array(design['U'])
    assert basis.shape == (4, 3)
    assert_allclose(basis.T @ basis, np.eye(3), atol=1e-12)
    lifted = np.hstack([basis @ gain[:, 3 * i:3 * i + 3] @ basis.T
                        for i in range(gain.shape[1] // 3)])
    assert_allclose(design['K'], lifted, rtol=1e-8, atol=1e-10)
    assert design['states'][:2] == ['speed_error_1', 'speed_error_2']
    assert len(design['states']) == 8 + 4 * design['delay_steps']
    assert max(design['closed_loop_poles']['magnitude']) < 1.0


def test_gains_json_siso_closed_form():
    """SISO Kp and Ki per wheel are the closed-form pole placement on I'_d (eq. 22)."""
    result = run_cli('gains', '--config', REPORT_CONFIG, '--mode', 'siso', '--json')
    assert result.returncode == 0, result.stderr
    design = json.loads(result.stdout)['siso']
    model = json.loads(run_cli('model', '--config', REPORT_CONFIG, '--json').stdout)
    natural = 2 * math.pi * 15.0
    inertia = np.array(model['I_d_prime'])
    assert_allclose(design['kp'], (2 * natural * inertia - model['B_eq']) / model['k_j'],
                    rtol=1e-12)
    assert_allclose(design['ki'], natural ** 2 * inertia / model['k_j'], rtol=1e-12)


def test_gains_text_for_firmware():
    """The text output lists K's two parts, the design model and the poles."""
    result = run_cli('gains', '--config', ASYMMETRIC_CONFIG)
    assert result.returncode == 0, result.stderr
    for text in ('K_speed [A*s/rad]', 'K_integral [A/rad]', 'Design model A_aug',
                 'Closed-loop poles:'):
        assert text in result.stdout
    result = run_cli('gains', '--config', ASYMMETRIC_CONFIG, '--mode', 'siso')
    assert 'wheel 4: Kp = ' in result.stdout


def test_gains_bad_mode_exit_2():
    """An unknown mode is a usage error."""
    result = run_cli('gains', '--config', REPORT_CONFIG, '--mode', 'pid')
    assert result.returncode == 2
    assert "invalid choice: 'pid'" in result.stderr
