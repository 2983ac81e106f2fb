"""
Tests of the batched core (ssl_omni_sim.batch) against the single-robot classes and closed forms.

The main oracle is :func:`~ssl_omni_sim.studies.lockstep.run_lockstep` with
:class:`OmniController` and :class:`OmniPlant`, run once per variant: the batch must give the
same signals within 1e-9 relative (both integrate ``seed`` exactly, per driver mode; what
differs is the order of the floating-point operations). The ZOH is checked against the
closed form of eq. (26) through the eigen-decomposition of A, the pose update against
:func:`se2.advance_pose`.
"""

from dataclasses import replace
import os

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from scipy.linalg import expm

from ssl_omni_control.model import se2
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.batch.controller import BatchController
from ssl_omni_sim.batch.lockstep import run_batch
from ssl_omni_sim.batch.plant import (advance_poses, batched_augmented_zoh, BatchError,
                                      BatchPlant, wheel_state_space)
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.report import analyse
from ssl_omni_sim.studies.scenarios import get_scenario

CONFIG = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'config',
                      'itandroids_ss.yaml')
#: Agreement of the batch with the single classes, relative to each signal's largest value:
#: both integrate exactly; the difference is round-off (measured: below 3e-12).
RELATIVE = 1e-9


def _base():
    return load_config(CONFIG, {'controller.traction_limit': False})[1]


def _variant(base, *, mass=2.5, inertia=0.008, radius=0.028, constant=0.036, mode='lqr',
             driver='voltage_limited', noise=0.0, supply=24.0, delay=2):
    return base.replace(
        robot=replace(base.robot, mass=mass, inertia=inertia, wheel_radius=radius),
        motor=replace(base.motor, torque_constant=constant, supply_voltage=supply),
        controller=replace(base.controller, mode=mode, max_linear_velocity=3.5,
                           max_linear_acceleration=12.0,
                           lqr=replace(base.controller.lqr, delay_steps=delay)),
        plant=replace(base.plant, driver=driver, encoder_noise_std=noise,
                      noise_seed=int(mass * 100)))


@pytest.fixture(scope='module')
def pinned():
    """Return the variants, their batch run with traces, and their single runs."""
    base = _base()
    controllers = [
        _variant(base),
        _variant(base, mass=3.0, inertia=0.0095, mode='siso', noise=0.5),
        _variant(base, mass=2.0, radius=0.025, constant=0.04, driver='ideal_current',
                 noise=0.2, delay=1),
        _variant(base, mass=2.8, mode='siso', driver='ideal_current'),
        _variant(base, mass=2.6),
    ]
    # The last plant has half the voltage its controller expects: its drivers saturate, so
    # the batch hands those steps to the single plant's located integrator.
    plants = list(controllers)
    plants[-1] = _variant(base, mass=2.6, supply=6.0)
    scenario = get_scenario('random', seed=1)
    record = run_batch(controllers, scenario, plant_params=plants, traces=True)
    singles = [run_lockstep(c, scenario, plant_params=p) for c, p in zip(controllers, plants)]
    return controllers, plants, scenario, record, singles


SIGNALS = ('reference', 'twist', 'pose', 'currents', 'applied_currents', 'wheel_speeds')


@pytest.mark.parametrize('name', SIGNALS)
def test_every_recorded_signal_is_the_single_robots(pinned, name):
    """LQR and SISO, both drivers, noise, model error: each trace within 1e-9 relative."""
    _, _, _, record, singles = pinned
    for index, single in enumerate(singles):
        expected = getattr(single, name)
        scale = np.max(np.abs(expected))
        assert scale > 0.0
        assert_allclose(record.traces[name][:, index], expected, rtol=0.0,
                        atol=RELATIVE * scale, err_msg=f'robot {index}')


def test_saturation_and_null_space_speed_are_the_single_robots(pinned):
    """The saturated flags agree exactly; |P w| (round-off sized) within 1e-9 of the speeds."""
    _, _, _, record, singles = pinned
    for index, single in enumerate(singles):
        assert_array_equal(record.traces['saturated'][:, index], single.saturated)
        assert_allclose(record.traces['null_space_speed'][:, index], single.null_space_speed,
                        rtol=0.0, atol=RELATIVE * np.max(np.abs(single.wheel_speeds)))
    # The comparison covers the current limit, the voltage limit and its located switches.
    assert record.located_steps > 0
    assert record.saturated_fraction[-1] > 0.1


def test_the_running_figures_are_the_reports(pinned):
    """RMS and peak errors, currents, energy and saturation equal analyse() of each run."""
    _, _, scenario, record, singles = pinned
    for index, single in enumerate(singles):
        report = analyse(single, scenario)
        assert_allclose(record.rms_error[index], report.rms_error, rtol=RELATIVE)
        assert_allclose(record.peak_error[index], report.peak_error, rtol=RELATIVE)
        assert_allclose(record.peak_current[index], report.peak_current, rtol=RELATIVE)
        assert_allclose(record.rms_current[index], report.rms_current, rtol=RELATIVE)
        assert_allclose(record.copper_loss[index], report.copper_loss, rtol=RELATIVE)
        assert_allclose(record.electrical_energy[index], single.electrical_energy,
                        rtol=RELATIVE)
        assert record.saturated_fraction[index] == report.saturated_fraction
        assert_allclose(record.final_pose[index], single.pose[-1], rtol=0.0,
                        atol=RELATIVE * np.max(np.abs(single.pose)))


def test_the_summary_record_holds_no_trace_and_grows_with_the_robots_only():
    """Without traces the record is O(N): the same shapes for a short and a long scenario."""
    base = _base()
    variants = [_variant(base, mass=m) for m in (2.3, 2.5, 2.7)]
    short = run_batch(variants, get_scenario('step'))
    assert short.traces is None
    assert short.rms_error.shape == (3, 3) and short.peak_current.shape == (3, 4)
    # Heavier robots need more current for the same reference (eq. 21, feedforward of H_j).
    assert np.all(np.diff(short.rms_current.max(axis=1)) > 0.0)


def test_the_zoh_is_the_closed_form_of_eq_26():
    """G = [[e^Ah, A⁻¹(e^Ah - I)B], [A⁻¹(e^Ah - I), A⁻²(e^Ah - I - Ah)B]] per robot."""
    base = _base()
    models = [OmniModel(_variant(base, mass=m, inertia=i))
              for m, i in ((2.5, 0.008), (1.5, 0.012))]
    state, inputs = wheel_state_space(models)
    period = 1e-3
    flow = batched_augmented_zoh(state, inputs, period)
    for index, model in enumerate(models):
        a = -np.linalg.solve(model.H_j, model.C_j)
        b = model.k_j * np.linalg.inv(model.H_j)
        identity = np.eye(model.wheel_count)
        exponential = expm(a * period)
        inverse = np.linalg.inv(a)
        expected = np.block([
            [exponential, inverse @ (exponential - identity) @ b],
            [inverse @ (exponential - identity),
             inverse @ inverse @ (exponential - identity - a * period) @ b]])
        assert_allclose(flow[index], expected, rtol=1e-7, atol=1e-12)


def test_the_poses_are_se2_advance_pose():
    """Arcs of every size (series and closed form) and twists that vary over the step."""
    generator = np.random.default_rng(5)
    count = 200
    pose = generator.uniform(-3.0, 3.0, (count, 3))
    travel = generator.normal(0.0, 0.01, (count, 3))
    travel[:50, 2] = generator.uniform(-1e-4, 1e-4, 50)         # the series branch
    start, end = generator.normal(0.0, 2.0, (count, 3)), generator.normal(0.0, 2.0, (count, 3))
    result = advance_poses(pose, travel, start, end, 1e-3)
    for index in range(count):
        expected = se2.advance_pose(tuple(pose[index]), *travel[index], tuple(start[index]),
                                    tuple(end[index]), 1e-3)
        assert_allclose(result[index], expected, rtol=0.0, atol=1e-14)


def test_mixed_wheel_counts_are_refused():
    """One wheel count per batch (the traction limit is pinned in test_batch_controller.py)."""
    base = _base()
    three = load_config(CONFIG, {'controller.traction_limit': False,
                                 'robot.wheel_angles_deg': [30.0, 150.0, 270.0],
                                 'robot.wheel_betas_deg': [0.0, 0.0, 0.0]})[1]
    with pytest.raises(BatchError, match='same wheel count'):
        BatchPlant([base, three])
    with pytest.raises(BatchError, match='same wheel count'):
        BatchController([base, three])
    with pytest.raises(BatchError, match='at least one robot'):
        BatchPlant([])


def test_timeouts_and_plant_substeps_are_the_single_robots():
    """A stale cmd_vel decays at the limits; a plant at 2 kHz whose watchdog trips in between."""
    base = _base()
    slow = base.replace(plant=replace(base.plant, rate_hz=2000.0, command_timeout=0.0005))
    variants = [_variant(base, mode='siso').replace(
        plant=replace(slow.plant, command_timeout=1.0)), _variant(base).replace(plant=slow.plant)]
    variants[1] = variants[1].replace(controller=replace(variants[1].controller,
                                                         cmd_vel_timeout=0.2))
    scenario = get_scenario('step')
    record = run_batch(variants, scenario, command_rate_hz=1.5, traces=True)
    for index, params in enumerate(variants):
        single = run_lockstep(params, scenario, command_rate_hz=1.5)
        for name in ('reference', 'twist', 'currents', 'applied_currents', 'pose'):
            expected = getattr(single, name)
            assert_allclose(record.traces[name][:, index], expected, rtol=0.0,
                            atol=RELATIVE * np.max(np.abs(expected)), err_msg=name)
    # The command went stale between re-sends: the reference fell back to zero at times.
    reference = record.traces['reference'][:, 1, 0]
    assert np.any((record.traces['command'][:, 1, 0] == 1.0) & (np.abs(reference) < 1e-12))
    # The watchdog zeroes the second plant step of each control period, the one recorded
    # (as run_lockstep records the last sample): no current there, yet the robot moved.
    assert np.all(record.traces['applied_currents'][:, 1] == 0.0)
    assert np.max(np.abs(record.traces['currents'][:, 1])) > 1.0
    assert np.max(np.abs(record.traces['twist'][:, 1, 0])) > 0.5
