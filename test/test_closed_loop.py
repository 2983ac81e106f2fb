"""
Closed loop with the plant core, no ROS: steps and a spin-while-driving manoeuvre.

Oracles: the reference is rate-limited, so a step of size S at acceleration limit A cannot
settle before S / A and, with feedforward and integral action, settles right after it; a
robot that translates at 1 m/s in odom while spinning keeps a constant world-frame velocity
(its heading lags the command by the ramp of omega, ½ omega_max² / alpha_max).
"""

import math

from conftest import make_params
import numpy as np
import pytest
from ssl_omni_control.control.controller import OmniController
from ssl_omni_control.model.dynamics import OmniModel, velocity_product_body
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.report import analyse
from ssl_omni_sim.studies.scenarios import get_scenario, Scenario

LAYOUTS = {'report': {}, 'asymmetric': {'robot.wheel_angles_deg': [60.0, 135.0, 225.0, 300.0]}}
LINEAR_ACCELERATION = 4.0
ANGULAR_ACCELERATION = 40.0


def _params(layout, **overrides):
    """
    Return the parameters of ``layout``; the floor's traction limit off unless asked.

    These tests check how the loop follows the reference the acceleration limits shape; the
    floor's own limit is tested in :func:`test_a_forward_step_ramps_at_the_floors_limit`.
    """
    return make_params(**{'controller.traction_limit': False, **LAYOUTS[layout], **overrides})


def _ramp_time(step):
    limit = ANGULAR_ACCELERATION if step.axis == 'omega' else LINEAR_ACCELERATION
    return abs(step.size) / limit


@pytest.mark.parametrize('layout', sorted(LAYOUTS))
@pytest.mark.parametrize('mode', ['lqr', 'siso'])
def test_steps_settle_right_after_the_reference_ramp(mode, layout):
    """Steps in v, v_n and omega settle within 25 ms of the ramp, with no steady error."""
    params = _params(layout, **{'controller.mode': mode})
    scenario = get_scenario('step')
    report = analyse(run_lockstep(params, scenario), scenario)
    assert [step.axis for step in report.steps] == ['v', 'v', 'v_n', 'v_n', 'omega', 'omega']
    for step in report.steps:
        ramp = _ramp_time(step)
        # Inside the 2 % band a sample after 98 % of the ramp, within 25 ms of its end.
        assert ramp * (1 - 0.02) - 0.003 <= step.settling_time <= ramp + 0.025, step
        assert step.steady_state_error < 1e-6, step
        assert step.overshoot < 0.02, step
    assert max(report.rms_error[:2]) < 0.003
    assert report.saturated_fraction == 0.0
    # The reference and feedforward lie in range(M); only the feedback of per-wheel loops
    # with unequal gains (SISO on an asymmetric layout) stirs the null space, a little, and
    # SISO leaves that mode to its own damping.
    assert report.null_space_peak < (1e-9 if (mode, layout) != ('siso', 'asymmetric')
                                     else 0.2)


@pytest.mark.parametrize('layout', sorted(LAYOUTS))
@pytest.mark.parametrize('mode', ['lqr', 'siso'])
def test_spin_while_driving_keeps_the_world_velocity(mode, layout):
    """Driving at 1 m/s in odom while spinning at 3 rad/s: constant world velocity."""
    params = _params(layout, **{'controller.mode': mode})
    scenario = get_scenario('spin_drive')
    record = run_lockstep(params, scenario)
    settled = (record.time > 0.5) & (record.time < 3.0)
    heading = record.pose[settled, 2]
    v, v_n = record.twist[settled, 0], record.twist[settled, 1]
    world = np.column_stack((np.cos(heading) * v - np.sin(heading) * v_n,
                             np.sin(heading) * v + np.cos(heading) * v_n))
    speed = np.hypot(world[:, 0], world[:, 1])
    direction = np.arctan2(world[:, 1], world[:, 0])
    lag = 0.5 * 3.0 ** 2 / ANGULAR_ACCELERATION
    np.testing.assert_allclose(speed, 1.0, atol=0.005)
    # The command, re-sent every 10 ms for the heading it assumes, turns 0.03 rad a step.
    assert np.ptp(direction) < 0.035
    assert -lag - 0.01 < np.mean(direction) < -lag + 0.045
    np.testing.assert_allclose(record.twist[settled, 2], 3.0, atol=0.01)
    report = analyse(record, scenario)
    assert max(report.rms_error) < 0.02


@pytest.mark.parametrize('mode', ['lqr', 'siso'])
def test_integral_action_removes_the_error_of_a_wrong_model(mode):
    """A plant 20% heavier than the controller thinks still reaches the speed exactly."""
    params = _params('report', **{'controller.mode': mode})
    heavy = _params('report', **{'robot.mass': 3.0, 'robot.inertia': 0.0096})
    scenario = get_scenario('step')
    report = analyse(run_lockstep(params, scenario, plant_params=heavy), scenario)
    for step in report.steps:
        assert step.steady_state_error < 1e-4, step
        assert step.settling_time < _ramp_time(step) + 0.06, step


def test_inertia_correction_buys_tracking_without_feedforward():
    """Without feedforward the report's inertia correction halves the error or better."""
    scenario = get_scenario('step')
    errors = {}
    for mode, inertia in (('lqr', 'corrected'), ('siso', 'corrected'),
                          ('siso', 'motor_only')):
        params = _params('report', **{'controller.mode': mode, 'controller.feedforward': False,
                                      'controller.siso.inertia': inertia})
        errors[mode, inertia] = analyse(run_lockstep(params, scenario), scenario).rms_error[0]
    assert errors['siso', 'corrected'] < 0.5 * errors['siso', 'motor_only']
    assert errors['lqr', 'corrected'] < errors['siso', 'corrected']


@pytest.mark.parametrize('mode', ['lqr', 'siso'])
def test_saturation_with_anti_windup_does_not_overshoot(mode):
    """A demand beyond the current limit saturates, and the integrators do not wind up."""
    params = _params('report', **{'controller.mode': mode,
                                  'controller.max_linear_acceleration': 60.0,
                                  'controller.feedforward': False})
    scenario = Scenario('fast step', (0.0,), ((2.0, 0.0, 0.0),), 1.0)
    record = run_lockstep(params, scenario)
    report = analyse(record, scenario)
    assert report.saturated_fraction > 0.01
    assert np.max(np.abs(record.currents)) <= 5.0 + 1e-12
    assert np.max(record.twist[:, 0]) < 2.0 * 1.03
    assert abs(record.twist[-1, 0] - 2.0) < 1e-3


def test_a_forward_step_ramps_at_the_floors_limit():
    """
    With the traction limit, a forward step ramps at what the floor carries, and settles.

    Closed form for the report's square layout with the plain split of eq. (21): each wheel
    pushes m a / (2 sqrt 2); a front wheel's load is m g / 4 - m a h / (4 s), s = l / sqrt 2;
    so a = (mu g / 4) / (1 / (2 sqrt 2) + mu h / (4 s)) = 3.7244 m/s² at mu 0.8, h 0.049 m,
    and 3.4660 m/s² at the controller's default margin of 0.9 (mu 0.72).
    """
    mu, gravity, height, half_side = 0.8, 9.81, 0.049, 0.080 / math.sqrt(2.0)

    def closed_form(mu):
        return (mu * gravity / 4) / (1 / (2 * math.sqrt(2.0)) + mu * height / (4 * half_side))

    assert closed_form(mu) == pytest.approx(3.7244, abs=1e-4)
    limit = closed_form(0.9 * mu)
    assert limit == pytest.approx(3.4660, abs=1e-4)
    params = _params('report', **{'controller.traction_limit': True, 'floor.mu': mu,
                                  'floor.gravity': gravity, 'floor.cm_height': height})
    assert params.controller.traction_margin == 0.9
    scenario = Scenario('forward', (0.0,), ((1.0, 0.0, 0.0),), 0.6)
    record = run_lockstep(params, scenario)
    ramping = (record.reference[:, 0] > 0.05) & (record.reference[:, 0] < 0.95)
    rates = np.diff(record.reference[:, 0]) / np.diff(record.time)
    np.testing.assert_allclose(rates[ramping[1:]], limit, rtol=1e-9)
    report = analyse(record, scenario)
    (step,) = report.steps
    assert step.settling_time <= 1.0 / limit + 0.025, step
    assert step.overshoot < 0.02 and step.steady_state_error < 1e-6, step


def test_an_arc_is_shaped_to_what_the_floor_carries_across_it():
    """
    A steady arc's centripetal acceleration stays within 0.8 of the floor's limit that way.

    The arc (0, 1.5, 3) needs omega x v = 4.5 m/s² backward; the square's floor carries the
    closed form of the forward step backward too (3.4660 m/s² at mu 0.72), less than the 4 m/s²
    limit, so the reference settles on the arc scaled to 0.8 x 3.4660 m/s², and holds it.
    """
    gravity, height, half_side, mu = 9.81, 0.049, 0.080 / math.sqrt(2.0), 0.72
    floor = (mu * gravity / 4) / (1 / (2 * math.sqrt(2.0)) + mu * height / (4 * half_side))
    params = _params('report', **{'controller.traction_limit': True, 'floor.mu': 0.8,
                                  'floor.gravity': gravity, 'floor.cm_height': height})
    assert params.controller.max_linear_acceleration == 4.0
    record = run_lockstep(params, Scenario('arc', (0.0,), ((0.0, 1.5, 3.0),), 2.0))
    v, v_n, omega = record.reference[-1]
    assert abs(omega) * math.hypot(v, v_n) == pytest.approx(0.8 * floor, rel=1e-9)
    assert v == pytest.approx(0.0, abs=1e-9) and omega / v_n == pytest.approx(2.0, rel=1e-9)
    np.testing.assert_allclose(record.twist[-100:], record.reference[-100:], atol=0.01)


@pytest.mark.parametrize('mode', ['lqr', 'siso'])
def test_the_velocity_product_feedforward_leaves_the_integrators_nothing(mode):
    """
    On an arc the rigid body needs (B_eq omega + r (M+)ᵀ c(v)) / k_j; the feedforward gives it.

    A steady arc with the CM off centre on the rigid_body plant: the closed loop settles on the
    currents of that closed form (eq. 21 with the velocity product of MODEL_NOTES E3), in
    range(M), either way; with controller.feedforward_velocity_product the integrators then
    hold round-off, without it they carry the velocity product.
    """
    held = {}
    for on in (False, True):
        params = _params('report', **{'plant.model': 'rigid_body', 'controller.mode': mode,
                                      'robot.com_offset': [0.01, -0.005],
                                      'controller.feedforward_velocity_product': on})
        controller = OmniController(params)
        record = run_lockstep(params, Scenario('arc', (0.0,), ((0.5, 0.2, 2.0),), 2.0),
                              controller=controller)
        model = OmniModel(params)
        twist = record.reference[-1]
        speeds = model.M @ twist / model.wheel_radius
        needed = (model.B_eq * speeds + model.wheel_radius * model.M_pinv.T
                  @ velocity_product_body(twist, params.robot.mass, params.robot.com_offset)
                  ) / model.k_j
        # In range(M): a SISO loop leaves the wheels-fighting mode's currents alone (P2).
        moving = np.eye(model.wheel_count) - model.null_projector
        np.testing.assert_allclose(moving @ record.currents[-1], needed, atol=1e-9)
        held[on] = float(np.max(np.abs(controller.integral)))
    assert held[True] < 1e-12 < 1e-3 < held[False]


def test_voltage_limit_caps_the_reference():
    """A command beyond what the supply allows is scaled whole to the wheel-speed limit."""
    params = _params('report', **{'controller.max_linear_velocity': 10.0})
    scenario = Scenario('too fast', (0.0,), ((8.0, 0.0, 0.0),), 3.0)
    record = run_lockstep(params, scenario)
    top_wheel = 0.9 * 0.120382 * 24.0 / 0.0152953
    expected = top_wheel * 0.028 / math.sqrt(0.5)
    assert record.reference[-1, 0] == pytest.approx(expected, rel=1e-4)
    assert record.twist[-1, 0] == pytest.approx(expected, rel=1e-3)


def test_rigid_body_plant_is_tracked_too():
    """The velocity-product term the controller does not model is rejected by feedback."""
    params = _params('report')
    rigid = _params('report', **{'plant.model': 'rigid_body'})
    scenario = get_scenario('spin_drive')
    report = analyse(run_lockstep(params, scenario, plant_params=rigid), scenario)
    assert max(report.rms_error[:2]) < 0.02


def test_lockstep_is_deterministic_with_noise():
    """The same seed and configuration give the same run to the last digit."""
    params = _params('report', **{'plant.encoder_noise_std': 0.5, 'plant.noise_seed': 7})
    scenario = get_scenario('random', seed=3)
    first = run_lockstep(params, scenario)
    second = run_lockstep(params, scenario)
    np.testing.assert_array_equal(first.twist, second.twist)
    np.testing.assert_array_equal(first.currents, second.currents)
