"""
Tests of the batch's general integrator (dry friction, ``rigid_body``) against the single plant.

The oracle is :func:`~ssl_omni_sim.studies.lockstep.run_lockstep` with :class:`OmniPlant`,
whose general integrator (integrating-factor RK4, Lawson) the batch runs vectorised: the
same scheme, stages and sub-steps, so every recorded signal agrees within 1e-9 relative (the
difference is the order of the floating-point operations; measured below 2e-12). The
remainder N(omega) is checked against the plant's own effects through H_j⁻¹.
"""

from dataclasses import replace

from batch_helpers import (assert_pinned, base_params, robot, run_both, SCENARIO,
                           SIGNALS, variants)
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.batch.lockstep import run_batch
from ssl_omni_sim.batch.plant import BatchPlant
from ssl_omni_sim.plant.effects import plant_effects
from ssl_omni_sim.plant.omni_plant import OmniPlant
from ssl_omni_sim.plant.system import EffectSum
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.scenarios import random_scenario

#: Agreement with the single plant, relative to each signal's largest value: the same
#: integrator; what differs is round-off.
RELATIVE = 1e-9


@pytest.fixture(scope='module', params=['seed', 'rigid_body'])
def pinned(request):
    """Return the plants, the batch run with traces and the single runs of one model."""
    controllers, plants = variants(request.param)
    record, singles = run_both(controllers, plants)
    return plants, record, singles


def test_every_recorded_signal_is_the_single_plants(pinned):
    """Each trace, the saturation flags and the energy books agree within 1e-9 relative."""
    _, record, singles = pinned
    assert_pinned(record, singles, SIGNALS, RELATIVE)
    for index, single in enumerate(singles):
        assert_allclose(record.traces['null_space_speed'][:, index], single.null_space_speed,
                        rtol=0.0, atol=RELATIVE * np.max(np.abs(single.wheel_speeds)))
        # No slip: zero slip figures, the true pose is the odometry's.
        assert np.all(record.peak_slip[index] == 0.0) and record.sliding_time[index] == 0.0
        assert_array_equal(record.final_true_pose[index], record.final_pose[index])
    # The voltage limit's possible switches went to the single integrator.
    assert record.located_steps > 0
    assert record.saturated_fraction[-1] > 0.1


def test_the_sub_steps_are_the_single_integrators(pinned):
    """The stiff regularisation takes six sub-steps, the others one (per robot, as OmniPlant)."""
    plants, _, _ = pinned
    counts = BatchPlant(plants).general.substeps
    assert_array_equal(counts, [round(1e-3 / OmniPlant(p).substep) for p in plants])
    assert counts.tolist() == [1, 6, 1, 1, 2]


def test_dry_friction_and_the_velocity_product_change_the_motion():
    """
    The pins are not vacuous: friction costs its work, E3 moves the pose (MODEL_NOTES E3).

    The supply pays for the dry friction's work, about ``T_c ∫ Σ |omega_i| dt`` (tanh is the
    sign beyond a few ``coulomb_speed``), and a little copper loss on top.
    """
    base = base_params()
    # One batch of both models, with and without friction (any parameter per robot).
    robots = [robot(base, model, driver='ideal_current', motor_friction=friction)
              for model in ('seed', 'rigid_body') for friction in (0.0, 0.004)]
    record = run_batch(robots, SCENARIO, traces=True)
    motor = base.motor
    torque = motor.gear_ratio * motor.gear_efficiency * 0.004                     # T_c
    work = torque * np.abs(record.traces['wheel_speeds'][:, 0]).sum() * record.period
    extra = record.electrical_energy[1] - record.electrical_energy[0]
    assert 0.95 * work < extra < 1.4 * work
    drift = record.final_pose[2, :2] - record.final_pose[0, :2]
    assert np.hypot(*drift) > 1e-3


@pytest.mark.parametrize('model', ['seed', 'rigid_body'])
def test_the_remainder_is_the_plants_effects(model):
    """N(omega) = H_j⁻¹ Σ F_e of the single plant's nonlinear effects, for random speeds."""
    _, plants = variants(model)
    plant = BatchPlant(plants)
    speeds = np.random.default_rng(3).normal(0.0, 50.0, (len(plants), 4))
    remainder = plant.general.remainder(speeds)
    for index, params in enumerate(plants):
        system = EffectSum(*plant_effects(OmniModel(params)))
        state = system.layout.zeros()
        state[:4] = speeds[index]
        forces = system.forces(system.nonlinear_effects, state, np.zeros(4),
                               system.initial_mode())
        expected = system.base.inverse_inertia @ forces[:4]
        assert_allclose(remainder[index], expected, rtol=1e-12,
                        atol=1e-12 * np.max(np.abs(expected)) + 1e-300)
    if model == 'seed':
        assert np.all(remainder[3] == 0.0)    # no dry friction, no E3: the exact ZOH


@pytest.mark.parametrize('model', ['rigid_body', 'traction'])
def test_a_faster_plant_and_its_watchdog_are_the_single_plants(model):
    """Plant at 2 kHz, watchdog tripping on the second plant step of each control period."""
    base = robot(base_params(), model, motor_friction=0.002)
    params = base.replace(plant=replace(base.plant, rate_hz=2000.0, command_timeout=0.0005))
    scenario = random_scenario(2, segments=1, hold=0.3)
    record = run_batch([params, params], scenario, traces=True)
    single = run_lockstep(params, scenario)
    for name in SIGNALS:
        expected = getattr(single, name)
        assert_allclose(record.traces[name][:, 1], expected, rtol=0.0,
                        atol=RELATIVE * np.max(np.abs(expected)), err_msg=name)
    # The recorded (second) plant step ran without current, yet the robot moved.
    assert np.all(record.traces['applied_currents'] == 0.0)
    assert np.max(np.abs(record.traces['twist'][:, :, 0])) > 0.01
