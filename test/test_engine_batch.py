"""
The studies' batched engine: the same figures as the single-robot engine, and its fallback.

The oracle is the single engine (:func:`~ssl_omni_sim.studies.lockstep.run_lockstep` and
``analyse`` per variant, which ``test_sweep.py`` pins to direct runs exactly). On ``seed``
plants both engines integrate exactly (the batch is pinned to the single classes by
``test_batch.py``), so every closed-loop figure agrees within :data:`RELATIVE` of itself;
figures that are zero in exact arithmetic (the null-space speed of a symmetric robot, a
steady-state error of a settled step) agree within :data:`ROUND_OFF` in their own unit
(measured: below 2e-12 relative and 2e-13 absolute). Settling times, step counts and modes
are equal. On ``traction`` plants on a slippery floor (and ``rigid_body`` with dry friction)
the batch steps each robot as the single plant does (pinned by ``test_batch_traction.py``
and ``test_batch_general.py``), and the floor's figures (peak and RMS slip, sliding time,
odometry drift) agree within the same :data:`RELATIVE`. The runs go through real worker
processes on a 0.7-second scenario.
"""

import contextlib
import csv
import io
import itertools
import json
import math

from conftest import REPORT_CONFIG
import numpy as np
from numpy.testing import assert_allclose
import pytest
from ssl_omni_control.model.schema import read_params_file
from ssl_omni_sim.batch.lockstep import run_batch
from ssl_omni_sim.cli.main import main
from ssl_omni_sim.studies import engine
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.report import analyse
from ssl_omni_sim.studies.scenarios import load_scenario_file, Scenario

#: Agreement of the batched and single engines, relative to each figure.
RELATIVE = 1e-9
#: Agreement of figures that are zero but for round-off, in their own unit.
ROUND_OFF = 1e-9
SHORT_SCENARIO = """duration: 0.7
segments:
  - {t: 0.0, twist: [1.0, 0.5, 0.0]}
  - {t: 0.35, twist: [0.0, 0.0, 3.0]}
"""
#: The report's robot without the floor's traction limit: the reference asks more than a
#: slippery floor gives, so the traction grid's wheels slide.
NO_TRACTION_LIMIT = {'controller.traction_limit': False}
CLOSED_LOOP = [name for name, _ in engine.CLOSED_LOOP_COLUMNS]
SETTLING = [name for name in CLOSED_LOOP if name.startswith('settling_time')]


@pytest.fixture(scope='module')
def study_files(tmp_path_factory):
    """Write the short scenario and the report's robot without the traction limit."""
    folder = tmp_path_factory.mktemp('study')
    (folder / 'short.yaml').write_text(SHORT_SCENARIO, encoding='utf-8')
    with open(REPORT_CONFIG, encoding='utf-8') as stream:
        text = stream.read()
    (folder / 'no_traction_limit.yaml').write_text(
        text + '    controller:\n      traction_limit: false\n', encoding='utf-8')
    return {'scenario': str(folder / 'short.yaml'),
            'config': str(folder / 'no_traction_limit.yaml')}


@pytest.fixture(scope='module')
def scenario_file(study_files):
    """Return the path of the short scenario."""
    return study_files['scenario']


@pytest.fixture(scope='module')
def config_file(study_files):
    """Return a params file: the report's robot with controller.traction_limit false."""
    return study_files['config']


def _base():
    base = read_params_file(REPORT_CONFIG)
    base.update(NO_TRACTION_LIMIT)
    return base


#: A grid of seed-plant variants: robot, motor and both controllers, both drivers, noise.
GRID_TASKS = [tuple(overrides) for overrides in itertools.product(
    [('motor.gear_ratio', 3.0), ('motor.gear_ratio', 4.5)],
    [('robot.inertia', 0.006), ('robot.inertia', 0.011)],
    [('controller.mode', 'lqr'), ('controller.mode', 'siso')],
    [('plant.driver', 'voltage_limited'), ('plant.driver', 'ideal_current')])]
GRID_TASKS[3] += (('plant.encoder_noise_std', 0.3),)
GRID_TASKS[6] += (('motor.max_current', 1.5),)         # saturates: the limit is exercised
#: A slippery floor (mu 0.3, half the report's): traction plants whose wheels slide, with
#: and without the reference's traction limit, both controllers, torque vectoring and the
#: velocity-product feedforward on one each.
SLIPPERY = (('plant.model', 'traction'), ('floor.mu', 0.3))
TRACTION_TASKS = [SLIPPERY + tuple(overrides) for overrides in itertools.product(
    [('controller.mode', 'lqr'), ('controller.mode', 'siso')],
    [('robot.mass', 2.2), ('robot.mass', 2.8)],
    [('controller.traction_limit', False), ('controller.traction_limit', True)])]
TRACTION_TASKS[3] += (('controller.traction_allocation', True),)
TRACTION_TASKS[4] += (('controller.feedforward_velocity_product', True),)
#: rigid_body with and without dry friction: the general integrator, a group of its own.
GENERAL_TASKS = [(('plant.model', 'rigid_body'), ('floor.mu', 0.3), *overrides)
                 for overrides in itertools.product(
                     [('motor.coulomb_friction', 0.0), ('motor.coulomb_friction', 0.002)],
                     [('controller.mode', 'lqr'), ('controller.mode', 'siso')])]
#: The floor's figures of the report, beside the sweep's columns.
FLOOR_REPORT = ('peak_slip', 'rms_slip', 'sliding_time', 'odom_drift', 'odom_heading_drift',
                'peak_odom_drift')


def assert_same_figures(batched, single, label=''):
    """Assert two outcomes' closed-loop figures agree (see the module)."""
    for name in CLOSED_LOOP:
        mine, theirs = batched.figures[name], single.figures[name]
        if name in SETTLING:
            assert mine == theirs or (math.isnan(mine) and math.isnan(theirs)), \
                f'{label} {name}: {mine} != {theirs}'
        else:
            assert_allclose(mine, theirs, rtol=RELATIVE, atol=ROUND_OFF,
                            err_msg=f'{label} {name}')


@pytest.fixture(scope='module')
def grid_outcomes(scenario_file):
    """Return the grid's outcomes on the batched and on the single engine (2 jobs)."""
    scenarios = {'short': load_scenario_file(scenario_file)}
    tasks = [(overrides, 'short') for overrides in GRID_TASKS]
    return {name: engine.evaluate(_base(), scenarios, tasks, jobs=2, engine=name)
            for name in ('batch', 'single')}


def test_the_batched_grid_has_the_single_engines_figures(grid_outcomes):
    """16 seed variants: every closed-loop figure within 1e-9 relative, settling times equal."""
    batched, single = grid_outcomes['batch'], grid_outcomes['single']
    assert [outcome.engine for outcome in batched] == ['batch'] * len(GRID_TASKS)
    assert [outcome.engine for outcome in single] == ['single'] * len(GRID_TASKS)
    assert all(outcome.error == '' and outcome.fallback == '' for outcome in batched + single)
    for task, mine, theirs in zip(GRID_TASKS, batched, single):
        assert_same_figures(mine, theirs, engine.describe(task))
    # The grid is not trivial: saturation, a settling step and distinct errors per variant.
    assert batched[6].figures['saturated_fraction'] > 0.1
    assert batched[0].figures['saturated_fraction'] < batched[6].figures['saturated_fraction']
    assert math.isfinite(batched[0].figures['settling_time_v_s'])
    assert len({outcome.figures['rms_error_v_mps'] for outcome in batched}) >= 8


def test_the_batched_reports_are_the_single_ones(grid_outcomes):
    """The whole report (each step's figures, modes) agrees, not only the sweep's columns."""
    for mine, theirs in zip(grid_outcomes['batch'], grid_outcomes['single']):
        assert mine.report.mode == theirs.report.mode
        assert mine.report.duration == theirs.report.duration
        assert len(mine.report.steps) == len(theirs.report.steps) > 0
        for step, other in zip(mine.report.steps, theirs.report.steps):
            assert (step.axis, step.start, step.settling_time) == \
                (other.axis, other.start, other.settling_time)
            assert_allclose([step.size, step.rise_time, step.overshoot],
                            [other.size, other.rise_time, other.overshoot],
                            rtol=RELATIVE, atol=ROUND_OFF)
        assert_allclose(mine.report.peak_current, theirs.report.peak_current, rtol=RELATIVE)
        assert mine.report.peak_slip == theirs.report.peak_slip == (0.0,) * 4


@pytest.fixture(scope='module')
def slip_outcomes(scenario_file):
    """Return the traction and rigid_body grids' outcomes on each engine (2 jobs)."""
    scenarios = {'short': load_scenario_file(scenario_file)}
    tasks = [(overrides, 'short') for overrides in TRACTION_TASKS + GENERAL_TASKS]
    return {name: engine.evaluate(_base(), scenarios, tasks, jobs=2, engine=name)
            for name in ('batch', 'single')}


def test_the_batched_traction_grid_has_the_single_engines_slip_figures(slip_outcomes):
    """Traction on mu 0.3 and rigid_body: every column, the floor's too, within 1e-9."""
    batched, single = slip_outcomes['batch'], slip_outcomes['single']
    tasks = TRACTION_TASKS + GENERAL_TASKS
    assert [outcome.engine for outcome in batched] == ['batch'] * len(tasks)
    assert all(outcome.error == '' and outcome.fallback == '' for outcome in batched + single)
    for task, mine, theirs in zip(tasks, batched, single):
        assert_same_figures(mine, theirs, engine.describe(task))
        for name in FLOOR_REPORT:
            assert_allclose(getattr(mine.report, name), getattr(theirs.report, name),
                            rtol=RELATIVE, atol=ROUND_OFF,
                            err_msg=f'{engine.describe(task)} {name}')
    # The floor's figures are not zeros: every traction robot slid and its odometry drifted,
    # the traction limit slid less; the no-slip rigid_body has none.
    traction = [outcome.figures for outcome in batched[:len(TRACTION_TASKS)]]
    assert all(figures['peak_slip_mps'] > 0.05 and figures['sliding_time_s'] > 0.05
               and figures['odom_drift_m'] > 1e-3 for figures in traction)
    assert traction[0]['sliding_time_s'] > 4 * traction[1]['sliding_time_s']
    assert len({figures['odom_drift_m'] for figures in traction}) == len(traction)
    for outcome in batched[len(TRACTION_TASKS):]:
        assert outcome.figures['peak_slip_mps'] == outcome.figures['odom_drift_m'] == 0.0


def test_a_run_record_of_the_batch_is_the_single_runs(scenario_file):
    """batch_run_records gives run_lockstep's arrays for each robot, slip too, within 1e-9."""
    scenario = load_scenario_file(scenario_file)
    params = [engine.variant_params(_base(), task)
              for task in GRID_TASKS[:3] + [TRACTION_TASKS[0]]]
    records = engine.batch_run_records(run_batch(params, scenario, traces=True), params)
    for robot, record in zip(params, records):
        single = run_lockstep(robot, scenario)
        assert record.mode == single.mode and record.max_current == single.max_current
        assert np.array_equal(record.time, single.time)
        assert np.array_equal(record.saturated, single.saturated)
        for name in ('command', 'reference', 'twist', 'pose', 'currents', 'applied_currents',
                     'wheel_speeds', 'true_twist', 'true_pose', 'slip_speeds'):
            expected = getattr(single, name)
            assert getattr(record, name).shape == expected.shape, name
            assert_allclose(getattr(record, name), expected, rtol=0.0,
                            atol=RELATIVE * max(1.0, np.max(np.abs(expected))), err_msg=name)
        assert_allclose(record.copper_loss, single.copper_loss, rtol=RELATIVE)
        assert record.slip_velocity == single.slip_velocity
    # The traction robot slid, and its odometry left the truth: the arrays are not zeros.
    assert np.max(np.abs(records[3].slip_speeds)) > 0.1
    assert np.max(np.abs(records[3].pose - records[3].true_pose)) > 1e-3
    assert np.max(np.abs(records[0].slip_speeds)) == 0.0


def test_batch_run_records_refuses_a_record_it_cannot_split(scenario_file):
    """Without traces, or with params of another length: ValueError naming the problem."""
    scenario = load_scenario_file(scenario_file)
    params = [engine.variant_params(_base(), ())] * 2
    with pytest.raises(ValueError, match='traces=True'):
        engine.batch_run_records(run_batch(params, scenario), params)
    record = run_batch(params, scenario, traces=True)
    with pytest.raises(ValueError, match=r'one entry per robot of the batch \(2\), got 1'):
        engine.batch_run_records(record, params[:1])


#: A design the single controller refuses too (an overflow in the SISO design, which is
#: designed in either mode): what is left for the batch to refuse.
REFUSED_DESIGN = ('controller.siso.damping', 1e308)


@pytest.mark.parametrize('overrides, reason', [
    ({}, ''),
    ({'controller.traction_limit': True}, ''),
    ({'controller.traction_allocation': True}, ''),
    ({'plant.model': 'rigid_body'}, ''),
    ({'plant.model': 'traction'}, ''),
    ({'plant.model': 'traction', 'motor.coulomb_friction': 0.001}, ''),
    ({'motor.coulomb_friction': 0.001}, ''),
    ({'controller.feedforward_velocity_product': True}, ''),
    (dict([REFUSED_DESIGN]), 'the siso design fails: OverflowError'),
])
def test_batch_refusal_names_what_the_batch_does_not_take(overrides, reason):
    """Every plant model is batched: only a design the controller refuses, without 'robot 0:'."""
    refusal = engine.batch_refusal(engine.variant_params(_base(), tuple(overrides.items())))
    if reason:
        assert reason in refusal and not refusal.startswith('robot 0')
    else:
        assert refusal == ''


def test_a_refused_variant_falls_back_to_the_single_engine(scenario_file):
    """A refused design runs single (and fails there with its reason); the rest batched."""
    scenarios = {'short': load_scenario_file(scenario_file)}
    dampings = (1.0, REFUSED_DESIGN[1], 0.8, REFUSED_DESIGN[1])
    tasks = [((('controller.siso.damping', value), ('robot.mass', 2.0 + k)), 'short')
             for k, value in enumerate(dampings)]
    outcomes = engine.evaluate(_base(), scenarios, tasks, jobs=1, engine='batch')
    assert [outcome.engine for outcome in outcomes] == ['batch', 'single', 'batch', 'single']
    assert outcomes[1].fallback.startswith('the siso design fails: OverflowError')
    assert outcomes[0].fallback == ''
    for (overrides, _), outcome in zip(tasks, outcomes):
        params = engine.variant_params(_base(), overrides)
        if outcome.engine == 'single':
            with pytest.raises(ValueError) as refused:
                run_lockstep(params, scenarios['short'])
            assert outcome.error == f'ValueError: {refused.value}' and outcome.report is None
        else:
            report = analyse(run_lockstep(params, scenarios['short']), scenarios['short'])
            assert outcome.error == ''
            assert_allclose(outcome.report.rms_error, report.rms_error, rtol=RELATIVE)
    note = engine.engine_note(outcomes, 'variants')
    assert note.startswith('2 of 4 variants on the batched core, 2 on the single-robot '
                           'engine (2: the siso design fails')


def test_a_failed_batch_run_leaves_each_variant_to_single(monkeypatch, scenario_file):
    """Any other error of the batch run: every variant of the batch runs single, with why."""
    scenario = load_scenario_file(scenario_file)
    worker = engine.Worker(_base(), {'short': scenario}, None)

    def broken(*arguments, **keywords):
        raise ArithmeticError('overflow')

    monkeypatch.setattr(engine, 'run_batch', broken)
    chunk = [(0, ((), 'short')), (1, ((('robot.mass', 3.0),), 'short'))]
    outcomes, refused = worker.run_batch(chunk)
    assert outcomes == []
    assert [(index, reason) for index, _, reason in refused] == \
        [(0, 'the batch run failed (overflow)'), (1, 'the batch run failed (overflow)')]


def test_the_plan_groups_by_scenario_plant_and_rates_and_cuts_equal_batches():
    """Groups in task order; equal batches under batch_size; auto leaves small groups single."""
    scenarios = {'short': Scenario('short', (0.0,), ((1.0, 0.0, 0.0),), 0.5),
                 'long': Scenario('long', (0.0,), ((1.0, 0.0, 0.0),), 10.0)}
    tasks = [((('robot.mass', 2.0 + 0.01 * k),), 'short') for k in range(300)]
    tasks += [((('controller.rate_hz', 500.0),), 'short')] * 3
    tasks += [((), 'long')] * 200
    tasks += [((('motor.gear_ratio', -1.0),), 'short')]
    tasks += [((('plant.model', 'traction'),), 'short')] * 10
    tasks += [((('motor.coulomb_friction', 0.001),), 'short')] * 8
    batches, single = engine.batch_plan(_base(), scenarios, tasks, 'auto')
    # 0.5 s at 1 kHz: 128 robots a batch at most, 300 in 3 equal batches; 10 s: the traces'
    # budget, 256 MiB / (2 x 10 000 steps x (8 x 39 + 1) B), gives 42; 200 in 5 of 40.
    assert engine.batch_size(500, 4) == engine.MAX_BATCH == 128
    assert engine.batch_size(10000, 4) == 42
    assert [len(batch) for batch in batches] == [100, 100, 100] + [40] * 5 + [8]
    assert [index for index, _ in batches[0]] == list(range(100))
    # Dry friction is a group of its own (the general integrator), after the traction ones.
    assert [index for index, _ in batches[-1]] == list(range(514, 522))
    assert [index for index, _, _ in single] == [300, 301, 302, 503] + list(range(504, 514))
    assert 'too few to batch (3 of one scenario, plant and rates, fewer than 8)' in single[0][2]
    assert single[3][2].startswith('invalid (') and 'gear_ratio' in single[3][2]
    assert single[4][2] == ('too few to batch (10 of one scenario, plant and rates, fewer '
                            f'than {engine.MIN_TRACTION_BATCH})')
    batches, single = engine.batch_plan(_base(), scenarios, tasks, 'batch')
    assert [len(batch) for batch in batches] == [100, 100, 100, 3] + [40] * 5 + [10, 8]
    assert [index for index, _ in batches[-2]] == list(range(504, 514))
    assert [index for index, _, _ in single] == [503]
    batches, single = engine.batch_plan(_base(), scenarios, tasks, 'single')
    assert batches == [] and len(single) == len(tasks)
    with pytest.raises(ValueError, match="engine must be one of auto, batch, single, got 'x'"):
        engine.batch_plan(_base(), scenarios, tasks, 'x')


def _run(command, arguments):
    """Run ``ssl_omni COMMAND ...`` in-process; return (exit code, stdout, stderr)."""
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main([command, *arguments])
    return code, stdout.getvalue(), stderr.getvalue()


def _sweep(arguments):
    return _run('sweep', arguments)


def _rows(path):
    with open(path, encoding='utf-8', newline='') as stream:
        rows = list(csv.reader(stream))
    return rows[0], rows[1:]


SWEEP_GRID = ['--param', 'motor.gear_ratio=3:4:0.5', '--param', 'robot.inertia=0.006:0.012',
              '--points', '3']


@pytest.fixture(scope='module')
def sweeps(config_file, scenario_file, tmp_path_factory):
    """Run the 3 x 3 sweep with each engine (and the batch with 1 job); return the CSVs."""
    folder = tmp_path_factory.mktemp('sweeps')
    result = {}
    for name, jobs in (('batch', '2'), ('single', '2'), ('batch_1', '1')):
        out = str(folder / f'{name}.csv')
        code, stdout, stderr = _sweep(['--config', config_file, *SWEEP_GRID, '--scenario',
                                       scenario_file, '--out', out, '--jobs', jobs,
                                       '--engine', name.split('_')[0], '--quiet'])
        assert code == 0, stderr
        result[name] = {'out': out, 'stdout': stdout, 'stderr': stderr}
    return result


def test_the_batched_sweeps_csv_is_the_single_ones(sweeps):
    """Same header, parameters and envelope; closed-loop columns within 1e-9 relative."""
    header, batched = _rows(sweeps['batch']['out'])
    other, single = _rows(sweeps['single']['out'])
    assert header == other and len(batched) == len(single) == 9
    envelope = {name for name, _ in engine.ENVELOPE_COLUMNS}
    envelope |= {'motor.gear_ratio', 'robot.inertia', 'error'}
    for mine, theirs in zip(batched, single):
        for name, a, b in zip(header, mine, theirs):
            if name in envelope or name in SETTLING:
                assert a == b, name
            else:
                assert_allclose(float(a), float(b), rtol=RELATIVE, atol=ROUND_OFF,
                                err_msg=name)
    assert '9 on the batched core' in sweeps['batch']['stdout']
    assert '0 on the batched core' in sweeps['single']['stdout']
    assert sweeps['batch']['stderr'] == sweeps['single']['stderr'] == ''


def test_the_batched_sweep_does_not_depend_on_jobs(sweeps):
    """--jobs 1 and 2 give the same batches, so the same CSV to the bit."""
    with open(sweeps['batch']['out'], encoding='utf-8') as two, \
            open(sweeps['batch_1']['out'], encoding='utf-8') as one:
        assert two.read() == one.read()


def test_the_sweep_says_which_variants_ran_single(scenario_file, tmp_path):
    """A design the batch refuses runs single: said once with the reason, then its failure."""
    out = str(tmp_path / 'fallback.csv')
    code, stdout, stderr = _sweep(['--config', REPORT_CONFIG, '--param',
                                   f'controller.siso.damping=1:{REFUSED_DESIGN[1]:g}',
                                   '--points', '2', '--scenario', scenario_file, '--out', out,
                                   '--engine', 'batch', '--quiet'])
    assert code == 0, stderr
    lines = stderr.splitlines()
    assert len(lines) == 2, stderr
    assert lines[0].startswith('ssl_omni sweep: 1 of 2 variants on the batched core, 1 on the '
                               'single-robot engine (1: the siso design fails: OverflowError')
    assert lines[1].startswith('ssl_omni sweep: variant controller.siso.damping=1e+308 '
                               'failed: ValueError: the siso design fails')
    header, rows = _rows(out)
    assert len(rows) == 2 and rows[0][-1] == '' and 'siso design fails' in rows[1][-1]


def test_a_bad_engine_exits_2_with_one_line(scenario_file, capsys, monkeypatch):
    """--engine of another name: exit 2, one line, no run."""
    monkeypatch.setattr(engine, 'worker_pool', lambda *a, **k: pytest.fail('a run started'))
    code = main(['sweep', '--config', REPORT_CONFIG, '--param', 'motor.gear_ratio=3:4',
                 '--scenario', scenario_file, '--engine', 'fast'])
    captured = capsys.readouterr()
    assert code == 2 and captured.out == ''
    assert captured.err.count('\n') == 1 and "invalid choice: 'fast'" in captured.err


def test_compare_vary_on_the_batch_has_the_single_engines_study(config_file, scenario_file):
    """Compare --vary on seed: the batched study's JSON is the single one's, within 1e-9."""
    documents = {}
    for name in ('batch', 'single'):
        code, stdout, stderr = _run('compare', [
            '--config', config_file, '--scenarios', scenario_file, '--plant-model', 'seed',
            '--feedforward', 'off', '--vary', 'robot.inertia=0.004:0.016', '--points', '2',
            '--json', '--quiet', '--engine', name, '--jobs', '2'])
        assert code == 0 and stderr == '', stderr
        documents[name] = json.loads(stdout)
    _assert_close_documents(documents['batch'], documents['single'], 'compare')
    assert documents['batch']['recommendation']['controller'] == \
        documents['single']['recommendation']['controller']


def _assert_close_documents(mine, theirs, path):
    """Assert two JSON values are equal, floats within RELATIVE (ROUND_OFF near zero)."""
    if isinstance(theirs, dict):
        assert mine.keys() == theirs.keys(), path
        for key in theirs:
            _assert_close_documents(mine[key], theirs[key], f'{path}/{key}')
    elif isinstance(theirs, list):
        assert len(mine) == len(theirs), path
        for index, (a, b) in enumerate(zip(mine, theirs)):
            _assert_close_documents(a, b, f'{path}[{index}]')
    elif isinstance(theirs, float) and isinstance(mine, float):
        assert_allclose(mine, theirs, rtol=RELATIVE, atol=ROUND_OFF, err_msg=path)
    else:
        assert mine == theirs, path
