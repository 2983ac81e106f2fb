"""
``ssl_omni sweep``: the CSV against direct runs, --jobs independence, and every bad input.

The sweeps run in-process through ``ssl_omni_sim.cli.main.main`` (the worker processes are
real) on a 0.7-second scenario written into a temporary folder.
"""

import csv
import io
import itertools
import os
import sys
import time

from conftest import REPORT_CONFIG
from matplotlib.image import imread
import numpy as np
import pytest
from ssl_omni_control.model.envelope import compute_envelope
from ssl_omni_control.model.schema import read_params_file
from ssl_omni_sim.cli.main import main
from ssl_omni_sim.studies import engine, sweep
from ssl_omni_sim.studies.config import params_from_flat
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.report import analyse
from ssl_omni_sim.studies.scenarios import load_scenario_file

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
SHORT_SCENARIO = """duration: 0.7
segments:
  - {t: 0.0, twist: [1.0, 0.0, 0.0]}
  - {t: 0.35, twist: [0.0, 0.0, 3.0]}
"""
GEARS = (3.0, 3.5, 4.0)
INERTIAS = (0.006, 0.01)
GRID = ('--param', 'motor.gear_ratio=3:4:0.5', '--param', 'robot.inertia=0.006:0.01',
        '--points', '2')


@pytest.fixture(scope='module')
def scenario_file(tmp_path_factory):
    """Return the path of the short scenario."""
    path = tmp_path_factory.mktemp('scenario') / 'short.yaml'
    path.write_text(SHORT_SCENARIO, encoding='utf-8')
    return str(path)


def _read_csv(path):
    with open(path, encoding='utf-8', newline='') as stream:
        rows = list(csv.reader(stream))
    return rows[0], rows[1:]


@pytest.fixture(scope='module')
def grid_run(scenario_file, tmp_path_factory):
    """Run the 3 x 2 sweep with --jobs 2, CSV and plot; return paths and the captured text."""
    folder = tmp_path_factory.mktemp('sweep')
    out, plot = str(folder / 'sweep.csv'), str(folder / 'sweep.png')
    capture = pytest.MonkeyPatch()
    stdout, stderr = io.StringIO(), io.StringIO()
    capture.setattr(sys, 'stdout', stdout)
    capture.setattr(sys, 'stderr', stderr)
    try:
        code = main(['sweep', '--config', REPORT_CONFIG, *GRID, '--scenario', scenario_file,
                     '--out', out, '--plot', plot, '--jobs', '2'])
    finally:
        capture.undo()
    return {'code': code, 'out': out, 'plot': plot, 'stdout': stdout.getvalue(),
            'stderr': stderr.getvalue(), 'folder': folder}


def test_csv_has_one_row_per_variant_and_named_columns(grid_run):
    """A 3 x 2 grid gives 6 rows, first parameter slowest; every figure column has a unit."""
    assert grid_run['code'] == 0, grid_run['stderr']
    header, rows = _read_csv(grid_run['out'])
    assert header[:2] == ['motor.gear_ratio', 'robot.inertia']
    assert header[-1] == 'error'
    figures = header[2:-1]
    for name in ('rms_error_v_mps', 'rms_error_vn_mps', 'rms_error_omega_radps',
                 'settling_time_v_s', 'peak_current_A', 'copper_loss_J',
                 'saturated_fraction', 'null_space_rms_radps', 'final_position_error_m',
                 'accel_forward_mps2', 'floor_accel_min_mps2', 'top_speed_forward_mps'):
        assert name in figures
    units = ('_mps', '_radps', '_s', '_A', '_J', '_fraction', '_m', '_rad', '_mps2', '_radps2')
    assert all(name.endswith(units) for name in figures), figures
    assert len(rows) == len(GEARS) * len(INERTIAS)
    assert [(float(row[0]), float(row[1])) for row in rows] == \
        list(itertools.product(GEARS, INERTIAS))
    assert all(row[-1] == '' for row in rows)
    assert all(len(row) == len(header) for row in rows)
    assert '6/6' in grid_run['stderr']          # the progress bar, on stderr
    assert grid_run['out'] in grid_run['stdout']


def test_one_variant_equals_a_direct_run(grid_run, scenario_file):
    """Row (gear 3.5, inertia 0.01) holds the figures of run_lockstep + analyse, exactly."""
    header, rows = _read_csv(grid_run['out'])
    row = dict(zip(header, rows[3]))
    assert (float(row['motor.gear_ratio']), float(row['robot.inertia'])) == (3.5, 0.01)
    flat = read_params_file(REPORT_CONFIG)
    flat.update({'motor.gear_ratio': 3.5, 'robot.inertia': 0.01})
    params = params_from_flat(flat)
    scenario = load_scenario_file(scenario_file)
    report = analyse(run_lockstep(params, scenario), scenario)
    assert float(row['rms_error_v_mps']) == report.rms_error[0]
    assert float(row['rms_error_vn_mps']) == report.rms_error[1]
    assert float(row['rms_error_omega_radps']) == report.rms_error[2]
    assert float(row['peak_error_omega_radps']) == report.peak_error[2]
    assert float(row['peak_current_A']) == max(report.peak_current)
    assert float(row['rms_current_A']) == max(report.rms_current)
    assert float(row['copper_loss_J']) == report.copper_loss
    assert float(row['saturated_fraction']) == report.saturated_fraction
    assert float(row['final_position_error_m']) == report.final_position_error
    settling_v = [step.settling_time for step in report.steps if step.axis == 'v']
    assert float(row['settling_time_v_s']) == max(settling_v)
    assert np.isnan(float(row['settling_time_vn_s']))        # no v_n step in the scenario
    envelope = compute_envelope(params, mu=0.8, directions=24)
    assert float(row['accel_forward_mps2']) == envelope.max_acceleration[0]
    assert float(row['accel_left_mps2']) == envelope.max_acceleration[6]
    assert float(row['floor_accel_min_mps2']) == min(envelope.floor_limited_acceleration)
    assert float(row['top_speed_forward_mps']) == envelope.top_speed[0]


def test_plot_is_a_readable_png(grid_run):
    """The heat-map plot of a 2-parameter sweep is a PNG matplotlib can read."""
    image = imread(grid_run['plot'])
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 300


def test_jobs_1_and_2_give_identical_csv(grid_run, scenario_file):
    """The CSV does not depend on the number of worker processes."""
    out = str(grid_run['folder'] / 'jobs1.csv')
    code = main(['sweep', '--config', REPORT_CONFIG, *GRID, '--scenario', scenario_file,
                 '--out', out, '--jobs', '1', '--quiet'])
    assert code == 0
    with open(out, encoding='utf-8') as one, open(grid_run['out'], encoding='utf-8') as two:
        assert one.read() == two.read()


def test_one_parameter_sweep_plot_and_stdout_csv(scenario_file, tmp_path, capsys):
    """One parameter: figures against it in the PNG; without --out the CSV goes to stdout."""
    plot = str(tmp_path / 'one.png')
    code = main(['sweep', '--config', REPORT_CONFIG, '--param', 'motor.max_current=3:5',
                 '--points', '3', '--scenario', scenario_file, '--plot', plot, '--quiet'])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    lines = captured.out.strip().splitlines()
    assert lines[0].startswith('motor.max_current,accel_forward_mps2,')
    assert [line.split(',')[0] for line in lines[1:]] == ['3.0', '4.0', '5.0']
    assert imread(plot).ndim == 3


def test_workers_import_nothing_of_ros():
    """A worker process has none of the ROS modules, even when this process has them."""
    try:
        import rclpy  # noqa: F401
    except ImportError:
        pass
    assert engine.WORKER_MODULE == engine.__name__      # what the fork server preloads
    assert 'ssl_omni_sim.ros.run' in engine.loaded_ros_modules()   # through the command line
    with engine.worker_pool(1, {}, {}) as pool:
        assert pool.apply(engine.loaded_ros_modules) == []


def test_parse_range_values():
    """LO:HI:STEP includes HI when it falls on the grid; LO:HI gives --points values."""
    assert sweep.parse_range('motor.gear_ratio=2:6:0.25').values() == \
        tuple(2.0 + 0.25 * k for k in range(17))
    assert sweep.parse_range('motor.gear_ratio=2:3:0.4').values() == (2.0, 2.4, 2.8)
    assert sweep.parse_range('robot.inertia=0.004:0.016').values(5) == \
        (0.004, 0.007, 0.01, 0.013, 0.016)
    assert sweep.parse_range('plant.noise_seed=0:4:2').values() == (0, 2, 4)


def test_range_count_is_the_number_of_values_built():
    """count() gives len(values()) without building them; the values are those of before."""
    cases = {
        ('robot.mass=1:2:0.1', 5): (1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0),
        ('robot.mass=0.3:0.9:0.2', 5): (0.3, 0.5, 0.7, 0.9),     # 2.9999999999999996 steps
        ('robot.mass=1:2:0.3', 5): (1.0, 1.3, 1.6, 1.9),
        ('motor.gear_ratio=2:3:0.4', 5): (2.0, 2.4, 2.8),
        ('robot.inertia=0.004:0.016', 3): (0.004, 0.01, 0.016),
        ('plant.noise_seed=0:4:2', 5): (0, 2, 4),
    }
    for (text, points), expected in cases.items():
        item = sweep.parse_range(text)
        assert item.values(points) == expected, text
        assert item.count(points) == len(expected), text


def test_tiny_step_is_refused_before_any_value_is_built():
    """robot.mass=1:2:1e-12 (10^12 values) is refused at once, not after filling the memory."""
    item = sweep.parse_range('robot.mass=1:2:1e-12')
    started = time.perf_counter()
    assert item.count() == 1_000_000_000_002      # the inclusive-end rule of values()
    with pytest.raises(ValueError) as caught:
        sweep.grid([item])
    assert str(caught.value) == 'the grid has 1000000000002 variants, more than 1000000'
    with pytest.raises(ValueError) as caught:
        item.values()
    assert str(caught.value) == ('the range robot.mass=1:2:1e-12 has 1000000000002 values, '
                                 'more than 1000000')
    overflowing = sweep.parse_range('robot.mass=-1e308:1e308:1')
    with pytest.raises(ValueError) as caught:
        sweep.grid([overflowing])
    assert str(caught.value) == ('the range robot.mass=-1e+308:1e+308:1 has more than 1000000 '
                                 'values')
    assert time.perf_counter() - started < 1.0


def test_grid_product_is_checked_before_any_axis_is_built(monkeypatch):
    """Three ranges of 101 values make 1030301 variants: refused without calling values()."""
    def no_values(self, points=sweep.DEFAULT_POINTS):
        raise AssertionError(f'values of {self.name} built')

    ranges = [sweep.parse_range(text) for text in
              ('robot.mass=1:2:0.01', 'robot.inertia=0.004:0.005:0.00001',
               'motor.gear_ratio=2:3:0.01')]
    assert [item.count() for item in ranges] == [101, 101, 101]
    monkeypatch.setattr(sweep.ParamRange, 'values', no_values)
    with pytest.raises(ValueError) as caught:
        sweep.grid(ranges)
    assert str(caught.value) == 'the grid has 1030301 variants, more than 1000000'


def test_grid_of_two_ranges_gives_every_combination():
    """A 3 x 2 grid: the first parameter slowest, the values as the ranges give them."""
    variants = sweep.grid([sweep.parse_range('motor.gear_ratio=3:4:0.5'),
                           sweep.parse_range('robot.inertia=0.006:0.01')], 2)
    assert variants == [(('motor.gear_ratio', gear), ('robot.inertia', inertia))
                        for gear, inertia in itertools.product(GEARS, INERTIAS)]


BAD_INPUTS = {
    'unknown scenario': (['--param', 'motor.gear_ratio=2:3', '--scenario', 'no_such'],
                         "unknown scenario 'no_such'"),
    'unknown parameter': (['--param', 'motor.gear=2:3'], 'not a parameter of the schema'),
    'non-numeric parameter': (['--param', 'plant.model=1:2'], 'not a numeric parameter'),
    'array parameter': (['--param', 'robot.com_offset=0:1'], 'not a numeric parameter'),
    'no range': (['--param', 'motor.gear_ratio'], 'must be NAME=LO:HI'),
    'one number': (['--param', 'motor.gear_ratio=2'], 'must be LO:HI or LO:HI:STEP'),
    'words': (['--param', 'motor.gear_ratio=a:b'], 'must be numbers'),
    'HI below LO': (['--param', 'motor.gear_ratio=6:2'], 'needs HI > LO'),
    'HI equals LO': (['--param', 'motor.gear_ratio=2:2:0.5'], 'needs HI > LO'),
    'zero step': (['--param', 'motor.gear_ratio=2:6:0'], 'needs STEP > 0'),
    'negative step': (['--param', 'motor.gear_ratio=2:6:-1'], 'needs STEP > 0'),
    'too large step': (['--param', 'motor.gear_ratio=2:3:2'], 'STEP <= HI - LO'),
    'not finite': (['--param', 'motor.gear_ratio=2:inf'], 'finite'),
    'integer parameter': (['--param', 'plant.noise_seed=0:1.5'], 'integer parameter'),
    'tiny step': (['--param', 'robot.mass=1:2:1e-12'],
                  'the grid has 1000000000002 variants, more than 1000000'),
    'too many --points': (['--param', 'robot.mass=1:2', '--points', '1000000000'],
                          'the grid has 1000000000 variants, more than 1000000'),
    'grid too large': (['--param', 'robot.mass=1:2:0.001', '--param',
                        'motor.gear_ratio=2:3:0.001'],
                       'the grid has 1002001 variants, more than 1000000'),
    'invalid variant': (['--param', 'motor.gear_ratio=0:2:1'],
                        "variant motor.gear_ratio=0: parameter 'motor.gear_ratio' must be > 0"),
    'invalid variant of a grid': (['--param', 'motor.gear_efficiency=0.5:1.5:0.5', '--param',
                                   'motor.gear_ratio=2:3'],
                                  "parameter 'motor.gear_efficiency' must be in (0, 1]"),
    'plant rate': (['--param', 'plant.rate_hz=1000:1500:500'], 'whole multiple'),
    'same parameter twice': (['--param', 'motor.gear_ratio=2:3', '--param',
                              'motor.gear_ratio=4:5'], 'swept once'),
    'plot of 3 parameters': (['--param', 'motor.gear_ratio=2:3', '--param',
                              'robot.mass=2:3', '--param', 'robot.inertia=0.004:0.01',
                              '--plot', '{tmp}/p.png'], 'needs 1 or 2 --param'),
    'no --param': ([], 'the following arguments are required: --param'),
    'bad --jobs': (['--param', 'motor.gear_ratio=2:3', '--jobs', '0'], 'must be >= 1'),
    'unwritable --out': (['--param', 'motor.gear_ratio=2:3', '--out', '/no/such/dir/x.csv'],
                         'argument --out: must be in an existing directory'),
    '--out a directory': (['--param', 'motor.gear_ratio=2:3', '--out', '{tmp}'],
                          'argument --out: must be a file, not a directory'),
    'unwritable --plot': (['--param', 'motor.gear_ratio=2:3', '--plot', '/no/such/x.png'],
                          'argument --plot: must be in an existing directory'),
    '--plot not png': (['--param', 'motor.gear_ratio=2:3', '--plot', '{tmp}/x.jpg'],
                       'ending in .png'),
    'missing config': (['--param', 'motor.gear_ratio=2:3', '--config', '{tmp}/none.yaml'],
                       "parameter '--config' must name an existing file"),
}


@pytest.mark.parametrize('case', sorted(BAD_INPUTS))
def test_bad_input_exits_2_with_one_line_before_any_work(case, tmp_path, capsys, monkeypatch,
                                                         scenario_file):
    """Each bad input: exit code 2, one stderr line, no run started and no file written."""
    def no_work(*arguments, **keywords):
        raise AssertionError('a run started')

    monkeypatch.setattr(engine, 'worker_pool', no_work)
    arguments, message = BAD_INPUTS[case]
    arguments = [item.replace('{tmp}', str(tmp_path)) for item in arguments]
    if '--config' not in arguments:
        arguments = ['--config', REPORT_CONFIG] + arguments
    if '--scenario' not in arguments:
        arguments += ['--scenario', scenario_file]
    if '--out' not in arguments:
        arguments += ['--out', str(tmp_path / 'out.csv')]
    before = set(os.listdir(tmp_path))
    code = main(['sweep', *arguments])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith('ssl_omni: error: ')
    assert message in lines[0]
    assert captured.out == ''
    assert set(os.listdir(tmp_path)) == before


def test_malformed_scenario_file_exits_2(tmp_path, capsys, monkeypatch):
    """A scenario file that is not valid: exit 2, one line naming the file."""
    monkeypatch.setattr(engine, 'worker_pool', lambda *a, **k: pytest.fail('a run started'))
    bad = tmp_path / 'bad.yaml'
    bad.write_text('segments:\n  - {t: 0.0, twist: [1.0, 0.0]}\n', encoding='utf-8')
    code = main(['sweep', '--config', REPORT_CONFIG, '--param', 'motor.gear_ratio=2:3',
                 '--scenario', str(bad), '--out', str(tmp_path / 'o.csv')])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.err.count('\n') == 1
    assert 'bad.yaml' in captured.err and 'twist needs 3 numbers' in captured.err
    assert not (tmp_path / 'o.csv').exists()


def test_a_failing_variant_gives_nan_figures_and_its_error(scenario_file):
    """A run that raises does not stop the sweep: its row has nan figures and the message."""
    base = read_params_file(REPORT_CONFIG)
    scenario = load_scenario_file(scenario_file)
    worker = engine.Worker(base, {'short': scenario}, None)
    failed = worker.run(0, ((('plant.rate_hz', 1500.0),), 'short'))
    assert failed.report is None and 'whole multiple' in failed.error
    good = worker.run(1, ((('motor.gear_ratio', 3.5),), 'short'))
    assert good.error == '' and good.report is not None
    rows = sweep.rows_of([(('plant.rate_hz', 1500.0),), (('motor.gear_ratio', 3.5),)],
                         [failed, good])
    assert rows[0][0] == 1500.0 and all(np.isnan(value) for value in rows[0][1:-1])
    assert 'whole multiple' in rows[0][-1] and rows[1][-1] == ''
