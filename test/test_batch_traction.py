"""
Tests of the batch's ``traction`` plant against the single plant and closed forms.

The oracle is the single plant: :func:`~ssl_omni_sim.studies.lockstep.run_lockstep` and
:class:`OmniPlant` stepped alone. The batch runs the same ROS2 integrator on the same fused
law with the same adaptive decisions per robot (sub-step proposals, rejections, Jacobian
reuse), so the signals agree to round-off: measured below 1e-13 relative; allowed 1e-9. A
decision taken exactly at its threshold (an error estimate at 1, a Jacobian drift at the
limit) could go the other way under other round-off; the result would then move by about
the integrator's local tolerance, ``DEFAULT_TOLERANCE`` (1 %) of ``floor.slip_velocity``
per sub-step, and this test would say so rather than hide it.
"""

from dataclasses import replace

from batch_helpers import (assert_pinned, base_params, robot, run_both, SCENARIO,
                           SIGNALS, variants)
import numpy as np
from numpy.testing import assert_allclose
import pytest

from ssl_omni_sim.batch.lockstep import run_batch
from ssl_omni_sim.batch.plant import BatchPlant
from ssl_omni_sim.plant.effects import ContactError
from ssl_omni_sim.plant.omni_plant import OmniPlant
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.report import analyse

#: Agreement with the single plant, relative to each signal's largest value (see the module).
RELATIVE = 1e-9


def _floors():
    """Return robots on three floors: slippery, a high CM, a higher one that lifts wheels."""
    base = robot(base_params(), 'traction', driver='ideal_current')
    base = base.replace(controller=replace(base.controller, max_linear_acceleration=30.0))
    return [base.replace(floor=replace(base.floor, mu=0.4)),
            base.replace(floor=replace(base.floor, cm_height=0.08, mu=0.9)),
            base.replace(floor=replace(base.floor, cm_height=0.085, mu=0.9))]


@pytest.fixture(scope='module')
def pinned():
    """Return the robots, their batch run with traces and their single runs."""
    controllers, plants = variants('traction')
    floors = _floors()
    controllers, plants = controllers + floors, plants + floors
    record, singles = run_both(controllers, plants)
    return plants, record, singles


def test_every_recorded_signal_is_the_single_plants(pinned):
    """Dry friction, both drivers, noise, saturation, sliding, lift-off: within 1e-9."""
    _, record, singles = pinned
    assert_pinned(record, singles, SIGNALS + ('slip_speeds', 'true_twist', 'true_pose'),
                  RELATIVE)
    assert record.saturated_fraction[4] > 0.1          # the half-supply plant


def test_the_slip_figures_are_the_reports(pinned):
    """Peak and RMS slip, sliding time and odometry drift equal analyse() of each run."""
    _, record, singles = pinned
    for index, single in enumerate(singles):
        report = analyse(single, SCENARIO)
        assert_allclose(record.peak_slip[index], report.peak_slip, rtol=RELATIVE)
        assert_allclose(record.rms_slip[index], report.rms_slip, rtol=RELATIVE)
        assert record.sliding_time[index] == pytest.approx(report.sliding_time, abs=1e-12)
        assert_allclose(record.odom_drift[index], report.odom_drift, rtol=1e-7)
        assert_allclose(record.peak_odom_drift[index], report.peak_odom_drift, rtol=1e-7)
        assert_allclose(record.odom_heading_drift[index], report.odom_heading_drift,
                        rtol=1e-6, atol=1e-12)
        assert_allclose(record.final_true_pose[index], single.true_pose[-1], rtol=0.0,
                        atol=RELATIVE * np.max(np.abs(single.true_pose)))
    # The figures are not zero: the robots slid and the odometry drifted.
    assert np.all(record.sliding_time > 0.1) and np.all(record.odom_drift > 0.01)


def test_the_loads_balance_the_weight_and_lift_off_is_clamped(pinned):
    """Σ N_i = m g while every wheel is down (the least-norm loads); a lifted wheel has 0."""
    plants, record, _ = pinned
    loads = record.traces['normal_loads']
    weight = np.array([p.robot.mass * p.floor.gravity for p in plants])
    down = np.all(loads > 0.0, axis=2)
    assert down.mean() > 0.5
    assert_allclose(np.where(down, loads.sum(axis=2), weight), np.broadcast_to(
        weight, down.shape), rtol=1e-12)
    assert record.lifted_steps[-1] > 10 and np.all(record.lifted_steps[:-1] == 0)
    assert np.all(loads >= 0.0) and np.any(loads[:, -1] == 0.0)


def test_the_plant_samples_are_the_single_plants_step_by_step():
    """Loads, lifted wheels, slip and the true pose of each step, under random currents."""
    plants = _floors()
    batch = BatchPlant(plants)
    singles = [OmniPlant(p) for p in plants]
    for single in singles:
        single.reset()
    batch.reset()
    generator = np.random.default_rng(7)
    lifted = 0
    for step in range(300):
        if step % 20 == 0:
            currents = generator.uniform(-5.0, 5.0, (len(plants), 4))
            batch.command(currents)
            for single, row in zip(singles, currents):
                single.command(row)
        sample = batch.step()
        for index, single in enumerate(singles):
            expected = single.step()
            for name in ('normal_loads', 'slip_speeds', 'true_twist', 'true_pose',
                         'wheel_speeds', 'pose', 'applied_currents'):
                assert_allclose(getattr(sample, name)[index], getattr(expected, name),
                                rtol=0.0, atol=1e-9 * (1.0 + np.max(np.abs(
                                    getattr(expected, name)))), err_msg=f'{step} {name}')
            assert sample.lifted_wheels[index] == expected.lifted_wheels
            lifted += expected.lifted_wheels
    assert lifted > 0


def test_a_tipping_floor_is_refused():
    """A floor that would tip the robot raises as the single plant does, naming the robot."""
    tipping = _floors()[2]
    tipping = tipping.replace(floor=replace(tipping.floor, cm_height=0.1, mu=1.0))
    with pytest.raises(ContactError, match='tip the robot over'):
        run_lockstep(tipping, SCENARIO)
    with pytest.raises(ContactError, match='robot 1: the floor forces would tip'):
        run_batch([_floors()[0], tipping], SCENARIO)


def test_a_mixed_batch_is_its_two_batches(pinned):
    """
    A traction robot beside seed and rigid_body ones has its own batch's traces.

    Within 1e-12 of each signal's scale, not bit for bit: a vectorised operation over
    another number of robots may sum in another order.
    """
    plants, record, _ = pinned
    traction_designs = variants('traction')[0]
    designs, others = variants('rigid_body')
    seed = robot(base_params(), 'seed')
    mixed = [plants[0], others[1], plants[5], seed]
    both = run_batch([traction_designs[0], designs[1], plants[5], seed], SCENARIO,
                     plant_params=mixed, traces=True)
    wheel_state = run_batch([designs[1], seed], SCENARIO, plant_params=mixed[1::2],
                            traces=True)
    for name in ('twist', 'pose', 'applied_currents', 'slip_speeds', 'true_pose',
                 'wheel_speeds'):
        for columns, expected in (([0, 2], record.traces[name][:, [0, 5]]),
                                  ([1, 3], wheel_state.traces[name])):
            assert_allclose(both.traces[name][:, columns], expected, rtol=0.0,
                            atol=1e-12 * (1.0 + np.max(np.abs(expected))), err_msg=name)
    loads = both.traces['normal_loads']
    assert np.all(np.isnan(loads[:, [1, 3]])) and np.all(loads[:, [0, 2]] >= 0.0)
    assert both.located_steps == wheel_state.located_steps
