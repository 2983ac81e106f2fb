"""
The batch controller's traction limit, torque vectoring and feedforward, pinned to the single.

The oracle is :class:`~ssl_omni_control.control.controller.OmniController`: each robot's
single controller runs a traction-limited scenario (a forward step the floor limits, an arc
whose centripetal acceleration the floor limits, a spinning diagonal, a feedback dropout
that restarts the reference while moving, a stop) on feedback from a first-order wheel
model with noise; the batch controller is fed the same commands and the same feedback, and
its currents, reference and rate, integrators and saturation flags must be the single's.
Four wheels with the CM off centre on a non-symmetric layout (plain split, torque vectoring
with and without the limit, SISO with a low current limit, one robot without a floor), and
three wheels. :class:`~ssl_omni_sim.batch.traction_limit.BatchFloor` is checked against
:class:`~ssl_omni_control.model.floor.FloorModel` on random wrenches.
"""

from dataclasses import replace
import os

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest

from ssl_omni_control.control.controller import OmniController
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.floor import _plane_program, FloorModel
from ssl_omni_sim.batch import controller as batch_controller
from ssl_omni_sim.batch.controller import BatchController
from ssl_omni_sim.batch.lockstep import run_batch
from ssl_omni_sim.batch.traction_limit import _plane_programs, BatchFloor
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.scenarios import get_scenario, Scenario

CONFIG = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'config',
                      'itandroids_ss.yaml')
#: Agreement with the single controller, relative to each signal's largest value. The
#: formulas are the single's, term by term; what differs is round-off in matrix products
#: (measured: below 1e-13).
RELATIVE = 1e-9
#: A sabotaged batch must miss the single by more than this (relative), far above RELATIVE.
BROKEN = 1e-4
FOUR = [60.0, 135.0, 225.0, 300.0]      # grSim's layout: not symmetric front to back
THREE = [30.0, 150.0, 270.0]
#: (start [s], twist): a forward step, an arc, a spinning diagonal, a stop.
COMMANDS = ((0.0, (2.0, 0.0, 0.0)), (0.6, (2.0, 0.0, 5.0)), (1.2, (-1.2, 1.5, -3.0)),
            (1.8, (0.0, 0.0, 0.0)))
#: No feedback in this window [s]: the outputs go to zero, then the reference restarts.
DROPOUT = (1.40, 1.45)
STEPS = 2100


def _params(angles, **overrides):
    values = {'robot.wheel_angles_deg': angles, 'robot.wheel_betas_deg': [0.0] * len(angles),
              'robot.com_offset': [0.012, -0.007], 'controller.max_linear_velocity': 3.0,
              'controller.max_linear_acceleration': 8.0,
              'controller.feedforward_velocity_product': True,
              'motor.coulomb_friction': 0.002, 'wheel.coulomb_friction': 0.001}
    values.update(overrides)
    return load_config(CONFIG, values)[1]


BATCHES = {
    'four': [
        _params(FOUR),
        _params(FOUR, **{'controller.traction_allocation': True}),
        _params(FOUR, **{'controller.traction_allocation': True,
                         'controller.traction_limit': False}),
        _params(FOUR, **{'controller.mode': 'siso', 'motor.max_current': 2.0,
                         'controller.lqr.delay_steps': 0}),
        _params(FOUR, **{'controller.traction_limit': False}),
    ],
    'three': [
        _params(THREE),
        _params(THREE, **{'controller.mode': 'siso', 'controller.traction_allocation': True,
                          'controller.feedforward_velocity_product': False}),
    ],
}


def _command_at(time):
    return [twist for start, twist in COMMANDS if time >= start][-1]


def _run_singles(params, steps=STEPS):
    """Run each robot's single controller; return its commands, feedback and outputs."""
    controllers = [OmniController(p) for p in params]
    period = controllers[0].period
    speeds = np.zeros((len(params), params[0].robot.wheel_count))
    generator = np.random.default_rng(3)
    record = {name: [] for name in ('feedback', 'currents', 'reference', 'integral',
                                    'saturated')}
    for step in range(steps):
        time = step * period
        fed = not DROPOUT[0] <= time < DROPOUT[1]
        outputs = []
        for index, controller in enumerate(controllers):
            controller.set_command(_command_at(time), time)
            if fed:
                controller.set_feedback(speeds[index].copy(), time)
            outputs.append(controller.step(time))
        record['feedback'].append(speeds.copy() if fed else None)
        currents = np.array([o.currents for o in outputs])
        record['currents'].append(currents)
        record['reference'].append([np.concatenate((o.reference.twist, o.reference.twist_rate))
                                    for o in outputs])
        record['integral'].append([c.integral for c in controllers])
        record['saturated'].append([o.saturated for o in outputs])
        # The wheels lag the reference (20 ms), the currents push them, the encoders are noisy.
        wheels = np.array([o.reference.wheel_speeds for o in outputs])
        speeds = speeds + 0.05 * (wheels - speeds) + 0.02 * currents \
            + generator.normal(0.0, 0.3, speeds.shape)
    return {name: (values if name == 'feedback' else np.array(values))
            for name, values in record.items()}


def _replay(batch, singles):
    """Feed the batch the singles' commands and feedback; return its outputs the same way."""
    record = {name: [] for name in ('currents', 'reference', 'integral', 'saturated')}
    for step, feedback in enumerate(singles['feedback'][:len(singles['currents'])]):
        time = step * batch.period
        batch.set_command(_command_at(time), time)
        if feedback is not None:
            batch.set_feedback(feedback, time)
        output = batch.step(time)
        record['currents'].append(output.currents.copy())
        record['reference'].append(np.hstack((output.reference, output.reference_rate)))
        record['integral'].append(batch.integral)
        record['saturated'].append(output.saturated.copy())
    return {name: np.array(values) for name, values in record.items()}


def _disagreement(batch, singles) -> float:
    """Return the largest difference of currents, reference or integrators, relative."""
    return max(float(np.max(np.abs(batch[name] - singles[name]))
                     / np.max(np.abs(singles[name])))
               for name in ('currents', 'reference', 'integral'))


def _assert_pinned(batch, singles):
    for name in ('currents', 'reference', 'integral'):
        expected = singles[name]
        for index in range(expected.shape[1]):
            scale = np.max(np.abs(expected[:, index]))
            assert scale > 0.0
            assert_allclose(batch[name][:, index], expected[:, index], rtol=0.0,
                            atol=RELATIVE * scale, err_msg=f'{name}, robot {index}')
    assert_array_equal(batch['saturated'], singles['saturated'])


@pytest.fixture(scope='module', params=sorted(BATCHES))
def pinned(request):
    """Return a batch's parameters, its singles' run and the batch's replay of it."""
    params = BATCHES[request.param]
    singles = _run_singles(params)
    return params, singles, _replay(BatchController(params), singles)


def test_the_batch_is_the_single_controller(pinned):
    """Currents, reference, rate, integrators, saturation: the single's within 1e-9."""
    _, singles, batch = pinned
    _assert_pinned(batch, singles)
    assert _disagreement(batch, singles) < 1e-12
    # The scenario saturates some robots' currents and restarts every reference.
    assert 0.01 < np.mean(singles['saturated']) < 0.9


@pytest.mark.parametrize('name', sorted(BATCHES))
def test_the_floor_limits_the_step_and_the_arc(name):
    """The step ramps at the floor's forward limit; the arc settles at its sideways one."""
    params = BATCHES[name][:2]
    batch = BatchController(params)
    rates, arcs = [], []
    for step in range(3000):
        time = step * batch.period
        batch.set_command((2.0, 0.0, 0.0) if time < 0.6 else (2.0, 0.0, 5.0), time)
        batch.set_feedback(np.zeros((2, batch.wheel_count)), time)
        output = batch.step(time)
        rates.append(output.reference_rate[:, 0].copy())
        twist = output.reference
        arcs.append(np.abs(twist[:, 2]) * np.hypot(twist[:, 0], twist[:, 1]))
    for index, robot in enumerate(params):
        floor = FloorModel(OmniModel(robot),
                           mu=robot.controller.traction_margin * robot.floor.mu)
        vectoring = robot.controller.traction_allocation
        forward = floor.translation_limit((1.0, 0.0), 8.0, vectoring=vectoring)
        # From rest, straight ahead (no spin, so no velocity product): the floor's limit.
        assert forward < 0.7 * 8.0
        assert_allclose(rates[1][index], forward, rtol=1e-12)
        assert_allclose(rates[300][index], forward, rtol=1e-12)
        # The steady arc's centripetal acceleration is the share (0.8) of what the floor
        # carries toward the centre (to the left), not of the 8 m/s² ceiling.
        sideways = floor.translation_limit((0.0, 1.0), 8.0, vectoring=vectoring)
        assert sideways < 0.7 * 8.0
        assert_allclose(arcs[-1][index], 0.8 * sideways, rtol=1e-9)
    if name == 'four':
        # Torque vectoring lets the loaded wheels push more: a faster forward ramp.
        assert rates[1][1] > 1.1 * rates[1][0]


SABOTAGE = {
    # The pin sees each feature: without it the batch leaves the single.
    'no step 5': ('traction_scale', lambda self, per_unit, *args, **kw: np.ones(len(per_unit))),
    'no arc limit': ('translation_limit', lambda self, direction, ceiling, *args: ceiling),
    'no vectoring': ('free_shift', lambda self, wrench, rows=None: np.zeros(
        (len(wrench), self.wheel_count))),
}


@pytest.mark.parametrize('sabotage', sorted(SABOTAGE) + ['no velocity product', 'no dry'])
def test_the_pin_can_fail(pinned, sabotage, monkeypatch):
    """A batch without the traction limit, the vectoring or a feedforward term is caught."""
    params, singles, _ = pinned
    if sabotage in SABOTAGE:
        method, replacement = SABOTAGE[sabotage]
        if sabotage == 'no vectoring' and params[0].robot.wheel_count == 3:
            pytest.skip('three wheels have no free forces')
        monkeypatch.setattr(BatchFloor, method, replacement)
    elif sabotage == 'no velocity product':
        monkeypatch.setattr(batch_controller, 'velocity_products',
                            lambda twist, *args: np.zeros_like(twist))
    else:
        params = [p.replace(motor=replace(p.motor, coulomb_friction=0.0),
                            wheel=replace(p.wheel, coulomb_friction=0.0)) for p in params]
    # The step, the arc and its velocity products are within the first 1.25 s.
    singles = {name: values[:1250] for name, values in singles.items()}
    batch = _replay(BatchController(params), singles)
    assert _disagreement(batch, singles) > BROKEN
    with pytest.raises(AssertionError):
        _assert_pinned(batch, singles)


@pytest.mark.parametrize('angles', [FOUR, THREE, [0.0, 72.0, 144.0, 216.0, 288.0]],
                         ids=['four', 'three', 'five'])
def test_the_batch_floor_is_the_floor_model(angles):
    """Carries and the plain scale to the bit; vectoring, shifts and limits to round-off."""
    model = OmniModel(_params(angles, **{'floor.cm_height': 0.07}))
    floors = [FloorModel(model, mu=0.72), FloorModel(model)]
    generator = np.random.default_rng(11)
    count = 300 if len(angles) < 5 else 60     # five wheels: the single's LP is slow
    owner = generator.integers(0, 2, count)
    batch = BatchFloor([floors[i] for i in owner])
    per_unit = generator.normal(0.0, 1.0, (count, 3)) * [15.0, 15.0, 1.5]
    fixed = generator.normal(0.0, 1.0, (count, 3)) * [3.0, 3.0, 0.3]
    fixed[:10] = 0.0
    per_unit[10:20] *= 1e-3                     # carried whole
    fixed[20:30] *= 30.0                        # not carried even at s = 0
    vectoring = generator.integers(0, 2, count).astype(bool)
    single = [floors[i] for i in owner]
    assert_array_equal(batch.carries(per_unit + fixed),
                       [f.carries((w1 + w0).tolist())
                        for f, w1, w0 in zip(single, per_unit, fixed)])
    plain = batch.plain_scale(per_unit, fixed)
    assert_array_equal(plain, [f._plain_scale(w1.tolist(), w0.tolist())
                               for f, w1, w0 in zip(single, per_unit, fixed)])
    scale = batch.traction_scale(per_unit, fixed, vectoring)
    expected = [f.traction_scale(w1, w0, vectoring=bool(v))
                for f, w1, w0, v in zip(single, per_unit, fixed, vectoring)]
    assert_allclose(scale, expected, rtol=1e-12, atol=1e-15)
    assert np.sum(scale == 1.0) >= 10 and np.sum(scale == 0.0) >= 5
    if len(angles) > 3:
        assert np.sum(scale > plain + 1e-3) > count // 10     # vectoring carries more
    shift = batch.free_shift(per_unit)
    assert_allclose(shift, [f.free_shift(w) for f, w in zip(single, per_unit)],
                    rtol=0.0, atol=1e-12 * np.max(np.abs(shift) + 1.0))
    direction = generator.normal(0.0, 1.0, (count, 2))
    ceiling = generator.uniform(1.0, 9.0, count)
    assert_allclose(batch.translation_limit(direction, ceiling, vectoring),
                    [f.translation_limit(d, c, vectoring=bool(v))
                     for f, d, c, v in zip(single, direction, ceiling, vectoring)],
                    rtol=1e-12)
    # A subset of the robots, by their rows.
    rows = np.arange(0, count, 7)
    assert_allclose(batch.traction_scale(per_unit[rows], fixed[rows], vectoring[rows], rows),
                    np.array(expected)[rows], rtol=1e-12, atol=1e-15)


def test_the_plane_program_is_the_single_vertex_program():
    """With t eliminated, the optimum of the single's vertex search (a still wheel too)."""
    generator = np.random.default_rng(2)
    count, wheels = 2000, 4
    f1 = generator.normal(0.0, 10.0, (count, wheels))
    f0 = generator.normal(0.0, 3.0, (count, wheels))
    c1 = generator.normal(0.0, 3.0, (count, wheels))
    c0 = generator.uniform(0.0, 8.0, (count, wheels))
    free = generator.normal(0.0, 1.0, (count, wheels))
    free[:200, 1] = 0.0                          # a wheel the free direction does not move
    best = _plane_programs(f1, f0, c1, c0, free)
    for index in range(count):
        rows = np.vstack((np.column_stack((f1[index] - c1[index], free[index])),
                          np.column_stack((-f1[index] - c1[index], -free[index]))))
        bounds = np.concatenate((c0[index] - f0[index], c0[index] + f0[index]))
        expected = _plane_program(rows, bounds)
        if expected is None:
            assert np.isnan(best[index]), index
        else:
            assert_allclose(best[index], expected, rtol=1e-9, atol=1e-12, err_msg=str(index))
    found = ~np.isnan(best)
    assert 0.3 < np.mean(found) < 0.9 and np.any(found[:200])
    assert np.sum((best > 1e-3) & (best < 1.0 - 1e-3)) > 100


def test_many_designs_each_with_its_own_floor():
    """Ten designs (the stacked law), masses and CM heights apart: each robot's own floor."""
    params = [_params(FOUR, **{'robot.mass': 2.0 + 0.1 * k, 'floor.cm_height': 0.04 + 0.005 * k,
                               'controller.traction_allocation': k % 2 == 0})
              for k in range(10)]
    singles = _run_singles(params, steps=700)
    batch = BatchController(params)
    assert batch.design_count == 10 > batch_controller.STACKED_DESIGNS
    _assert_pinned(_replay(batch, singles), singles)


def test_a_command_whose_speed_overflows_keeps_its_direction():
    """|[v, v_n]| = inf for finite components: the single's direction and speed limit."""
    params = BATCHES['four'][:2]
    batch = BatchController(params)
    singles = [OmniController(p) for p in params]
    for step in range(5):
        time = step * batch.period
        batch.set_command((1.7e308, -1.7e308, 0.0), time)
        batch.set_feedback(np.zeros((2, 4)), time)
        output = batch.step(time)
        for index, single in enumerate(singles):
            single.set_command((1.7e308, -1.7e308, 0.0), time)
            single.set_feedback(np.zeros(4), time)
            expected = single.step(time).reference.twist
            assert_allclose(output.reference[index], expected, rtol=1e-12, atol=1e-15)
    assert output.reference[0, 0] > 0.0 > output.reference[0, 1]


def test_five_wheels_vector_robot_by_robot():
    """Two free directions: the single's linear program per robot, the same outputs."""
    params = [_params([0.0, 72.0, 144.0, 216.0, 288.0], **{'controller.traction_allocation': v})
              for v in (True, False)]
    singles = _run_singles(params, steps=150)
    batch = _replay(BatchController(params), singles)
    _assert_pinned(batch, singles)


def test_the_closed_loop_with_the_traction_limit_is_run_lockstep():
    """run_batch on the seed plant with the floor's limit: run_lockstep's traces."""
    base = load_config(CONFIG, {'controller.feedforward_velocity_product': True,
                                'robot.com_offset': [0.01, 0.005]})[1]
    variants = [base, load_config(CONFIG, {'controller.traction_allocation': True,
                                           'robot.wheel_angles_deg': FOUR})[1]]
    random = get_scenario('random', seed=4)
    times = tuple(t for t in random.times if t < 2.0)
    scenario = Scenario('random(seed=4) for 2 s', times, random.twists[:len(times)], 2.0)
    record = run_batch(variants, scenario, traces=True)
    for index, params in enumerate(variants):
        single = run_lockstep(params, scenario)
        for name in ('reference', 'currents', 'twist', 'pose'):
            expected = getattr(single, name)
            assert_allclose(record.traces[name][:, index], expected, rtol=0.0,
                            atol=RELATIVE * np.max(np.abs(expected)), err_msg=name)
    # The floor limits this scenario: without its limit the reference is another.
    free = run_lockstep(base.replace(controller=replace(base.controller, traction_limit=False)),
                        scenario)
    assert np.max(np.abs(free.reference - record.traces['reference'][:, 0])) > 0.1
