"""
The controller core: designs against independent oracles, limits, timeouts, bad input.

Closed-loop runs with the plant core are in test_closed_loop.py.
"""

import math

from conftest import default_flat, make_params
import control
import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.linalg import expm, null_space

from ssl_omni_control.control.controller import design_loop, OmniController, prepare_setup
from ssl_omni_control.control.reference import limit_velocity, ReferenceLimits, ReferenceShaper
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.studies.config import params_from_flat

LAYOUTS = {
    'report': {},
    'asymmetric': {'robot.wheel_angles_deg': [60.0, 135.0, 225.0, 300.0]},
    'three_wheel': {'robot.wheel_angles_deg': [0.0, 120.0, 240.0],
                    'robot.wheel_betas_deg': [0.0, 0.0, 0.0]},
}
PERIOD = 1e-3


def make(**overrides):
    """Return (params, model) of the defaults with dotted-name overrides."""
    params = make_params(**overrides)
    return params, OmniModel(params)


def _design_model(model, delay):
    """Build the delay-augmented design model here, from eq. (21) and expm alone."""
    count = model.wheel_count
    a = -np.linalg.solve(model.H_j, model.C_j)
    b = model.k_j * np.linalg.inv(model.H_j)
    block = expm(np.block([[a, b], [np.zeros((count, 2 * count))]]) * PERIOD)
    a_d, b_d = block[:count, :count], block[:count, count:]
    size = (2 + delay) * count
    a_aug, b_aug = np.zeros((size, size)), np.zeros((size, count))
    a_aug[:count, :count] = a_d
    a_aug[count:2 * count, :count] = -PERIOD * np.eye(count)
    a_aug[count:2 * count, count:2 * count] = np.eye(count)
    if delay == 0:
        b_aug[:count] = b_d
    else:
        # The plant gets the command of `delay` periods ago; the newest enters the register.
        a_aug[:count, size - count:] = b_d
        b_aug[2 * count:3 * count] = np.eye(count)
        for slot in range(1, delay):
            a_aug[(2 + slot) * count:(3 + slot) * count,
                  (1 + slot) * count:(2 + slot) * count] = np.eye(count)
    return a_aug, b_aug


@pytest.mark.parametrize('delay', [0, 2])
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_lqr_gain_against_python_control(layout, delay):
    """K equals python-control's dlqr on a design model rebuilt here from eq. (21)."""
    params, model = make(**LAYOUTS[layout], **{'controller.lqr.delay_steps': delay,
                                               'controller.lqr.feedback': 'full'})
    gains = design_loop(params, model)
    count = model.wheel_count
    a_aug, b_aug = _design_model(model, delay)
    lqr = params.controller.lqr
    q = np.diag([lqr.q_speed] * count + [lqr.q_integral] * count + [0.0] * (delay * count))
    r = lqr.r_current * np.eye(count)
    oracle, _, poles = control.dlqr(a_aug, b_aug, q, r)
    assert_allclose(np.hstack((gains.proportional, -gains.integral, gains.delay)), oracle,
                    rtol=1e-7, atol=1e-9)
    assert_allclose(gains.details['K'], oracle, rtol=1e-7, atol=1e-9)
    assert_allclose(gains.details['A'], a_aug, rtol=1e-10, atol=1e-14)
    assert np.all(np.abs(poles) < 1.0)
    # The delay states add poles at the origin, known only to about 1e-8.
    assert_allclose(sorted(gains.details['closed_loop_poles']['magnitude']),
                    sorted(np.abs(poles)), rtol=1e-8, atol=1e-6)


@pytest.mark.parametrize('delay', [0, 2])
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_body_consistent_lqr_is_the_range_block_of_the_full_design(layout, delay):
    """
    The default LQR equals python-control's full dlqr projected on range(M), block by block.

    The model is block diagonal in range(M) and null(Mᵀ) (H_r vanishes on null(Mᵀ)), and Q,
    R are multiples of I, so the full design is the range design plus a null design; the
    default keeps the first: K = E K_full E per block, E = M M⁺. For 3 wheels E = I.
    """
    params, model = make(**LAYOUTS[layout], **{'controller.lqr.delay_steps': delay})
    assert params.controller.lqr.feedback == 'body_consistent'
    gains = design_loop(params, model)
    count = model.wheel_count
    a_aug, b_aug = _design_model(model, delay)
    lqr = params.controller.lqr
    q = np.diag([lqr.q_speed] * count + [lqr.q_integral] * count + [0.0] * (delay * count))
    oracle, _, _ = control.dlqr(a_aug, b_aug, q, lqr.r_current * np.eye(count))
    projector = model.M @ np.linalg.pinv(model.M)
    projected = np.hstack([projector @ oracle[:, i * count:(i + 1) * count] @ projector
                           for i in range(2 + delay)])
    assert_allclose(np.hstack((gains.proportional, -gains.integral, gains.delay)), projected,
                    rtol=1e-7, atol=1e-9)
    assert_allclose(gains.error_map, projector, atol=1e-12)
    # No current into the fighting mode, whatever the state.
    assert_allclose(model.null_projector @ np.hstack((gains.proportional, gains.integral,
                                                      gains.delay)), 0.0, atol=1e-12)
    if count == 3:
        assert_allclose(projected, oracle, atol=1e-12)


@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_body_consistent_siso_tolerates_loop_delay(layout):
    """SISO on M M⁺ omega stays stable to 3 periods of delay; on raw speeds it fails at 2."""
    from ssl_omni_control.control.loop import closed_loop_poles
    params, model = make(**LAYOUTS[layout], **{'controller.mode': 'siso'})
    consistent = design_loop(params, model)
    projector = np.eye(model.wheel_count) - model.null_projector
    assert_allclose(consistent.error_map, projector, atol=1e-12)
    # Three wheels have no wheels-fighting mode; their light rotation mode limits them to 2.
    tolerated = 3 if model.wheel_count > 3 else 2
    for plant_delay in range(tolerated + 1):
        assert max(np.abs(closed_loop_poles(model, consistent, plant_delay))) < 1.0
    params, model = make(**LAYOUTS[layout], **{'controller.mode': 'siso',
                                               'controller.siso.feedback': 'raw'})
    raw = design_loop(params, model)
    assert_allclose(raw.error_map, np.eye(model.wheel_count), atol=0)
    assert max(np.abs(closed_loop_poles(model, raw, 0))) < 1.0
    if model.wheel_count > 3:  # with three wheels there is no wheels-fighting mode
        assert max(np.abs(closed_loop_poles(model, raw, 2))) > 1.0


@pytest.mark.parametrize('feedback, margin', [('full', (4, 2)), ('body_consistent', (5, 4))])
def test_delay_compensation_keeps_the_loop_stable_over_a_network(feedback, margin):
    """
    A design for 2 periods of delay is stable up to more delay than one without it.

    Full feedback: to 4 periods against 2; on range(M) alone, without the light fighting
    mode: to 5 against 4.
    """
    from ssl_omni_control.control.loop import closed_loop_poles
    compensated_margin, naive_margin = margin
    params, model = make(**{'controller.lqr.delay_steps': 2, 'controller.lqr.feedback': feedback})
    compensated = design_loop(params, model)
    for plant_delay in range(compensated_margin + 1):
        assert max(np.abs(closed_loop_poles(model, compensated, plant_delay))) < 1.0
    assert max(np.abs(closed_loop_poles(model, compensated, compensated_margin + 1))) > 1.0
    params, model = make(**{'controller.lqr.delay_steps': 0, 'controller.lqr.feedback': feedback})
    naive = design_loop(params, model)
    assert max(np.abs(closed_loop_poles(model, naive, naive_margin))) < 1.0
    assert max(np.abs(closed_loop_poles(model, naive, naive_margin + 1))) > 1.0


@pytest.mark.parametrize('feedback, saturated', [('full', True), ('body_consistent', False)])
def test_lqr_on_a_starved_loop(feedback, saturated):
    """
    A loop stepped every third plant period with two periods of feedback delay and noise.

    What a CPU-starved controller does (found over DDS under load): with full feedback the
    wheels-fighting mode rings at the current limit while the robot stands still; on
    range(M) alone there is no such mode to ring.
    """
    from ssl_omni_sim.plant.omni_plant import OmniPlant
    params, model = make(**{'controller.lqr.feedback': feedback})
    plant, controller = OmniPlant(params), OmniController(params, model=model)
    rng = np.random.default_rng(0)
    sample = plant.reset()
    delayed = [sample.measured_wheel_speeds] * 3
    limited = steps = 0
    fighting = 0.0
    for k in range(3000):
        time_now = k * PERIOD
        controller.set_command((0.5, 0.0, 0.0) if time_now < 1.0 else (0.0, 0.0, 0.0),
                               time_now)
        if k % 3 == 0:
            controller.set_feedback(delayed[0] + rng.normal(0.0, 0.01, 4), time_now)
            output = controller.step(time_now)
            plant.command(output.currents)
            if time_now > 2.0:
                steps += 1
                limited += output.saturated
        sample = plant.step()
        delayed = delayed[1:] + [sample.measured_wheel_speeds]
        if time_now > 2.0:
            fighting = max(fighting, sample.null_space_speed)
    assert (limited / steps > 0.5) == saturated
    assert (fighting > 5.0) == saturated
    if not saturated:
        assert limited == 0 and fighting < 0.1


@pytest.mark.parametrize('mode', ['lqr', 'siso'])
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_closed_loop_poles_inside_unit_circle(mode, layout):
    """Both designs are stable on the coupled discrete model."""
    params, model = make(**LAYOUTS[layout], **{'controller.mode': mode})
    details = design_loop(params, model).details
    poles = details['closed_loop_poles' if mode == 'lqr' else 'closed_loop_poles_coupled']
    assert max(poles['magnitude']) < 1.0


@pytest.mark.parametrize('inertia', ['corrected', 'motor_only'])
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_siso_gains_place_the_design_poles(inertia, layout):
    """The PI gains put the roots of I s² + (B + k Kp) s + k Ki at the design poles."""
    params, model = make(**LAYOUTS[layout], **{'controller.mode': 'siso',
                                               'controller.siso.inertia': inertia,
                                               'controller.siso.bandwidth_hz': 12.0,
                                               'controller.siso.damping': 0.7})
    gains = design_loop(params, model)
    natural = 2 * math.pi * 12.0
    expected = np.sort_complex(np.roots([1.0, 2 * 0.7 * natural, natural ** 2]))
    diagonal = np.diag(model.H_j) if inertia == 'corrected' else [model.J_eq] * model.wheel_count
    for wheel, design_inertia in enumerate(diagonal):
        kp = gains.proportional[wheel, wheel]
        ki = gains.integral[wheel, wheel]
        roots = np.roots([design_inertia, model.B_eq + model.k_j * kp, model.k_j * ki])
        assert_allclose(np.sort_complex(roots), expected, rtol=1e-9)
    assert np.count_nonzero(gains.proportional - np.diag(np.diag(gains.proportional))) == 0


@pytest.mark.parametrize('damping', [0.7, 1.0, 1.5])
def test_siso_reports_the_design_poles_it_places(damping):
    """The reported poles are the roots of s² + 2 zeta w_n s + w_n², real ones above zeta 1."""
    params, model = make(**{'controller.mode': 'siso', 'controller.siso.bandwidth_hz': 12.0,
                            'controller.siso.damping': damping})
    reported = design_loop(params, model).details['design_poles_continuous']
    natural = 2 * math.pi * 12.0
    expected = np.sort_complex(np.roots([1.0, 2 * damping * natural, natural ** 2]))
    assert_allclose(np.sort_complex([complex(*pole) for pole in reported]), expected,
                    rtol=1e-7, atol=1e-6)


def test_siso_hand_set_gains_override():
    """Hand-set Kp and Ki replace the design."""
    params, model = make(**{'controller.mode': 'siso', 'controller.siso.kp': [0.5],
                            'controller.siso.ki': [10, 11, 12, 13]})
    gains = design_loop(params, model)
    assert_allclose(np.diag(gains.proportional), [0.5] * 4)
    assert_allclose(np.diag(gains.integral), [10, 11, 12, 13])
    assert gains.details['source'] == 'hand-set'


def test_motor_only_ignores_the_robot():
    """``motor_only`` designs every wheel for J_eq; ``corrected`` for I'_d (eq. 22)."""
    params, model = make(**{'controller.mode': 'siso', 'controller.siso.inertia': 'motor_only'})
    assert_allclose(design_loop(params, model).details['design_inertia'], [model.J_eq] * 4)


def _limits(model, **changes):
    values = dict(max_linear_velocity=2.0, max_angular_velocity=6.0,
                  max_linear_acceleration=4.0, max_angular_acceleration=30.0,
                  max_wheel_speed=1e6)
    values.update(changes)
    return ReferenceLimits(**values)


def test_linear_velocity_limit_keeps_direction():
    """|[v, v_n]| is clamped by scaling, so the direction of travel is kept."""
    _, model = make()
    limits = _limits(model, max_linear_acceleration=1e3)    # no centripetal limit here
    limited = limit_velocity(np.array([3.0, 4.0, 10.0]), limits, model)
    assert_allclose(limited, [1.2, 1.6, 6.0], rtol=1e-12)


def test_centripetal_limit_scales_a_steady_arc():
    """An arc at 3 m/s and 10 rad/s asks 30 m/s² of the floor: scaled whole to 0.8 A."""
    _, model = make()
    limits = _limits(model, max_linear_velocity=4.0, max_angular_velocity=12.0)
    limited = limit_velocity(np.array([3.0, 0.0, 10.0]), limits, model)
    assert_allclose(limited, np.array([3.0, 0.0, 10.0]) * math.sqrt(3.2 / 30.0), rtol=1e-12)
    assert abs(limited[2]) * np.hypot(*limited[:2]) == pytest.approx(3.2, rel=1e-12)


def test_wheel_speed_limit_scales_the_whole_twist():
    """A twist too fast for the wheels is scaled whole: no wheel beyond the limit."""
    _, model = make()
    twist = np.array([1.5, 0.5, 5.0])
    limit = 50.0
    limited = limit_velocity(twist, _limits(model, max_wheel_speed=limit,
                                            max_linear_acceleration=1e3), model)
    fastest = np.max(np.abs(model.M @ twist)) / 0.028
    assert_allclose(limited, twist * limit / fastest, rtol=1e-12)
    assert np.max(np.abs(model.wheel_speeds(limited))) == pytest.approx(limit, rel=1e-12)


def test_supply_wheel_speed_limit_from_eq_25():
    """The default wheel-speed limit is the margin times k_v V / (C_v)_ii of eq. (25)."""
    params, model = make()
    limits = ReferenceLimits.from_params(params, model)
    motor = params.motor
    back_emf = motor.gear_ratio ** 2 * motor.gear_efficiency * motor.torque_constant ** 2 / 0.942
    top = model.k_v * 24.0 / (model.B_eq + back_emf)
    assert limits.max_wheel_speed == pytest.approx(0.9 * top, rel=1e-12)


def test_a_supply_voltage_retune_moves_the_wheel_speed_limit():
    """A battery at 12 V instead of 24 V halves the wheel-speed limit (eq. 25 is linear in V)."""
    params, model = make()
    controller = OmniController(params, model=model)
    before = controller.setup.limits.max_wheel_speed
    sagged = make_params(**{'motor.supply_voltage': 12.0})
    controller.apply(prepare_setup(sagged, model))
    assert controller.setup.limits.max_wheel_speed == pytest.approx(before / 2.0, rel=1e-12)
    assert before == pytest.approx(0.9 * model.free_speed_limit(), rel=1e-12)


@pytest.mark.parametrize('command,ramp', [((0.6, 0.8, 0.0), (2.4, 3.2, 0.0)),
                                          ((0.0, 0.0, 6.0), (0.0, 0.0, 30.0))])
def test_acceleration_limit_ramps(command, ramp):
    """Without turning, the reference ramps at the linear (by magnitude) or angular limit."""
    _, model = make()
    shaper = ReferenceShaper(model, _limits(model))
    command = np.array(command)
    for _ in range(100):
        sample = shaper.step(command, PERIOD)
    assert_allclose(sample.twist, np.array(ramp) * 0.1, rtol=1e-9)
    assert_allclose(sample.twist_rate, ramp, rtol=1e-9)
    assert_allclose(sample.wheel_speeds, model.M @ sample.twist / 0.028, rtol=1e-12)
    for _ in range(1000):
        sample = shaper.step(command, PERIOD)
    assert_allclose(sample.twist, command, rtol=1e-12)
    assert_allclose(sample.twist_rate, 0.0, atol=1e-9)


def test_ground_acceleration_stays_within_the_limit_while_turning():
    """
    Driving and spinning up at once: the world-frame acceleration of base_link stays <= A.

    Oracle: the reference twists integrated in the world frame (heading by the trapezoid rule),
    the world velocity differenced: |d(R(psi) [v, v_n]) / dt| <= A up to the O(T) of the
    differences.
    """
    _, model = make()
    limits = _limits(model, max_linear_velocity=3.0, max_angular_velocity=6.0)
    shaper = ReferenceShaper(model, limits)
    command = np.array([1.0, 0.3, 3.5])
    heading, velocities = 0.0, []
    previous = shaper.twist
    for _ in range(2000):
        twist, _ = shaper.step_twist(tuple(command), PERIOD)
        heading += 0.5 * (previous[2] + twist[2]) * PERIOD
        cos, sin = math.cos(heading), math.sin(heading)
        velocities.append((cos * twist[0] - sin * twist[1], sin * twist[0] + cos * twist[1]))
        previous = np.array(twist)
    world = np.diff(np.array(velocities), axis=0) / PERIOD
    assert np.max(np.linalg.norm(world, axis=1)) <= 4.0 * (1 + 0.01)
    assert np.max(np.linalg.norm(world, axis=1)) >= 4.0 * 0.99     # the limit was used
    steady = np.array(shaper.twist)
    assert abs(steady[2]) * np.hypot(*steady[:2]) <= 3.2 * (1 + 1e-12)
    assert_allclose(steady, limit_velocity(command, limits, model), rtol=1e-9)   # on the arc


def _controller(**overrides):
    params, model = make(**overrides)
    return OmniController(params, model=model), model


def test_feedforward_is_eq_21_and_in_range_of_m():
    """With the wheels on the reference, the current is (H_j w' + C_j w)/k_j, in range(M)."""
    controller, model = _controller(**{'controller.mode': 'siso'})
    controller.set_feedback(np.zeros(4), 0.0)
    controller.set_command([1.0, 0.5, 2.0], 0.0)
    first = controller.step(0.0)
    ff = (model.H_j @ first.reference.wheel_accelerations
          + model.C_j @ first.reference.wheel_speeds) / model.k_j
    error = first.reference.wheel_speeds
    assert_allclose(first.currents, ff + controller.setup.gains.proportional @ error,
                    rtol=1e-12)
    controller.set_feedback(first.reference.wheel_speeds, PERIOD)
    second = controller.step(PERIOD)
    ff = (model.H_j @ second.reference.wheel_accelerations
          + model.C_j @ second.reference.wheel_speeds) / model.k_j
    error = second.reference.wheel_speeds - first.reference.wheel_speeds
    integral = PERIOD * first.reference.wheel_speeds
    expected = (ff + controller.setup.gains.proportional @ error
                + controller.setup.gains.integral @ integral)
    assert_allclose(second.currents, expected, rtol=1e-12)
    assert_allclose(model.null_projector @ ff, 0.0, atol=1e-12)


@pytest.mark.parametrize('delay', [0, 2, 4])
def test_lqr_on_the_reference_gives_the_feedforward_alone(delay):
    """
    Wheels one step behind a reference that ramps to a constant: eq. (21)'s current, whole.

    On the reference the error is zero and the integral is the telescoping sum z = T E w of
    the ramp's one-step errors, so u = j - j_ff obeys u = K_i z - (sum of K_delay) u, and
    j = C_j w / k_j + (I + sum K_delay)^-1 K_i z. The delay states hold past deviations u;
    were they the absolute past currents, the feedforward would be divided by
    (I + sum K_delay) too.
    """
    controller, model = _controller(**{'controller.mode': 'lqr',
                                       'controller.lqr.delay_steps': delay})
    twist = np.array([0.3, -0.15, 0.6])
    wheels = model.M @ twist / model.wheel_radius        # eq. (6), the constant reference
    controller.set_feedback(np.zeros(4), 0.0)
    for k in range(1000):                                # the shaper reaches it in 0.5 s
        controller.set_command(twist, k * PERIOD)
        output = controller.step(k * PERIOD)
        controller.set_feedback(output.reference.wheel_speeds, (k + 1) * PERIOD)
    assert_allclose(output.reference.wheel_speeds, wheels, rtol=1e-12)
    assert controller.saturated_steps == 0
    gains = controller.setup.gains
    delay_sum = sum(np.hsplit(gains.delay, delay)) if delay else np.zeros((4, 4))
    integral = gains.integral @ (PERIOD * gains.error_map @ wheels)
    expected = (model.C_j @ wheels / model.k_j
                + np.linalg.solve(np.eye(4) + delay_sum, integral))
    assert_allclose(output.currents, expected, rtol=1e-9)


@pytest.mark.parametrize('mode', ['lqr', 'siso'])
def test_saturation_scales_and_freezes_the_integrator(mode):
    """Currents beyond max_current are scaled as a vector; the integrator does not wind up."""
    controller, model = _controller(**{'controller.mode': mode})
    controller.set_feedback(np.zeros(4), 0.0)
    controller.step(0.0)
    controller.set_feedback(np.array([-200.0, 0.0, 0.0, 0.0]), PERIOD)
    unsaturated_integral = controller.integral
    output = controller.step(PERIOD)
    assert output.saturated
    assert np.max(np.abs(output.currents)) == pytest.approx(5.0, rel=1e-12)
    gains = controller.setup.gains
    error = gains.error_map @ np.array([200.0, 0, 0, 0])
    raw = gains.proportional @ error + gains.integral @ unsaturated_integral
    assert_allclose(output.currents, raw * 5.0 / np.max(np.abs(raw)), rtol=1e-9)
    assert_allclose(controller.integral, unsaturated_integral, atol=0)
    assert controller.saturated_steps == 1


def test_command_timeout_decelerates_to_zero():
    """A cmd_vel older than the timeout brings the reference to zero at the limits."""
    controller, model = _controller(**{'controller.cmd_vel_timeout': 0.2,
                                       'controller.traction_limit': False})
    controller.set_command([1.0, 0.0, 0.0], 0.0)
    peak = None
    for step in range(451):
        time = step * PERIOD
        controller.set_feedback(np.zeros(4), time)
        output = controller.step(time)
        if step == 200:
            peak = output.reference.twist[0]
            assert output.command_fresh
        if step == 300:
            # The reference rises in steps 0..200 (201 of them), then falls for 100.
            assert output.reference.twist[0] == pytest.approx(4.0 * (0.201 - 0.1), abs=1e-9)
            assert output.reference.twist_rate[0] == pytest.approx(-4.0, rel=1e-9)
    assert peak == pytest.approx(4.0 * 0.201, abs=1e-9)
    assert output.command_fresh is False
    assert controller.command_timeouts == 1
    assert output.reference.twist[0] == pytest.approx(0.0, abs=1e-12)
    assert output.reference.twist_rate[0] == pytest.approx(0.0, abs=1e-9)


def test_command_timeout_zero_disables():
    """``cmd_vel_timeout: 0`` keeps the last command forever."""
    controller, _ = _controller(**{'controller.cmd_vel_timeout': 0.0})
    controller.set_command([0.5, 0.0, 0.0], 0.0)
    controller.set_feedback(np.zeros(4), 100.0)
    assert controller.step(100.0).command_fresh


def test_feedback_timeout_zero_current_then_bumpless_restart():
    """Stale wheel_states mean zero current; on return the reference starts at the robot."""
    controller, model = _controller()
    controller.set_command([1.0, 0.0, 0.0], 0.0)
    controller.set_feedback(np.zeros(4), 0.0)
    assert np.any(controller.step(0.0).currents != 0.0)
    output = controller.step(0.051)
    assert not output.feedback_ok
    assert_allclose(output.currents, 0.0, atol=0)
    assert controller.feedback_timeouts == 1
    moving = model.wheel_speeds([0.3, 0.1, 0.0])
    controller.set_command([0.3, 0.1, 0.0], 0.2)
    controller.set_feedback(moving, 0.2)
    output = controller.step(0.2)
    assert output.feedback_ok
    assert_allclose(output.reference.twist, [0.3, 0.1, 0.0], atol=1e-12)


def test_no_feedback_yet_means_zero_current():
    """Before the first wheel_states the controller commands nothing."""
    controller, _ = _controller()
    controller.set_command([1.0, 0.0, 0.0], 0.0)
    assert_allclose(controller.step(0.0).currents, 0.0, atol=0)


@pytest.mark.parametrize('twist', [[float('nan'), 0, 0], [0, float('inf'), 0], [1.0, 2.0]])
def test_bad_command_rejected_state_kept(twist):
    """A non-finite or short twist raises and the last good command stays."""
    controller, _ = _controller()
    controller.set_command([0.5, 0.0, 0.0], 0.0)
    with pytest.raises(ValueError, match='twist must'):
        controller.set_command(twist, 0.001)
    assert_allclose(controller.command, [0.5, 0.0, 0.0])
    assert controller.command_time == 0.0


@pytest.mark.parametrize('speeds', [[0.0] * 3, [0.0, 0.0, float('nan'), 0.0]])
def test_bad_feedback_rejected(speeds):
    """Wheel speeds of the wrong length or non-finite raise; the last good ones stay."""
    controller, _ = _controller()
    controller.set_feedback([1.0, 2.0, 3.0, 4.0], 0.0)
    with pytest.raises(ValueError, match='wheel speeds must'):
        controller.set_feedback(speeds, 0.001)
    assert_allclose(controller.feedback, [1.0, 2.0, 3.0, 4.0])


def test_apply_swaps_gains_and_rejects_structure_changes():
    """A retune swaps gains and limits whole; the rate and the robot are read-only."""
    controller, model = _controller()
    new_params = make_params(**{'controller.mode': 'siso',
                                'controller.max_linear_velocity': 1.0})
    setup = prepare_setup(new_params, model)
    controller.apply(setup)
    assert controller.setup.gains.mode == 'siso'
    assert controller._shaper.limits.max_linear_velocity == 1.0
    with pytest.raises(ValueError, match='rate_hz is read-only'):
        controller.apply(prepare_setup(params_from_flat(
            default_flat(**{'controller.rate_hz': 500.0})), model))
    with pytest.raises(ValueError, match='read-only'):
        prepare_setup(make_params(**{'robot.mass': 3.0}), model)


def test_slip_indicator_is_the_null_space_part_of_the_wheel_speeds():
    """Wheel speeds of a rigid motion read 0; a wheel spinning apart shows as P omega (n > 3)."""
    controller, model = _controller()
    twist = np.array([1.0, -0.4, 2.0])
    controller.set_feedback(model.wheel_speeds(twist), 0.0)
    assert np.max(controller.take_slip_peak()) < 1e-12
    spinning = model.wheel_speeds(twist)
    spinning[1] += 10.0                      # wheel 2 spins 10 rad/s beyond the body's
    controller.set_feedback(spinning, 0.1)
    controller.set_feedback(model.wheel_speeds(twist), 0.2)
    peak = controller.take_slip_peak()
    # Four wheels: null(Mᵀ) is one direction z, P = z zᵀ, so P e_2 10 spreads over all four.
    free = null_space(model.M.T)[:, 0]
    assert_allclose(peak, np.abs(free * free[1] * 10.0), rtol=1e-12)
    assert np.max(peak) > controller.slip_threshold
    assert controller.slip_threshold == pytest.approx(5.0 * 0.01 / 0.028, rel=1e-12)
    assert np.max(controller.take_slip_peak()) == 0.0      # the window restarts


def test_a_wheel_spinning_up_faster_than_the_body_allows_is_named():
    """One wheel gaining 5 rad/s in 1 ms (5000 rad/s², a free wheel at 5 A) is flagged alone."""
    controller, model = _controller()
    bound = controller.spin_up_bound()
    # Hand: 1.5 (|M_i,xy| 2 a + |M_i3| alpha) / r, rows of unit |M_i,xy| and l = 0.08 m.
    assert_allclose(bound, 1.5 * (2 * 4.0 + 0.08 * 40.0) / 0.028, rtol=1e-12)
    speeds = model.wheel_speeds([1.0, 0.0, 0.0])
    ramp = model.wheel_speeds([4.0 * 0.001, 0.0, 0.0])      # the body's own 4 m/s²
    for step in range(5):
        controller.set_feedback(speeds + step * ramp, step * 0.001)
    assert controller.take_spinning_wheels() == []
    speeds = speeds + 4 * ramp
    speeds[2] += 5.0
    controller.set_feedback(speeds, 0.005)
    assert controller.take_spinning_wheels() == [2]
    assert controller.take_spinning_wheels() == []


def test_slip_is_not_observable_with_three_wheels():
    """For n = 3, range(M) is everything: the indicator is zero whatever the wheels do."""
    controller, _ = _controller(**{'robot.wheel_angles_deg': [0.0, 120.0, 240.0],
                                   'robot.wheel_betas_deg': [0.0, 0.0, 0.0]})
    controller.set_feedback(np.array([5.0, -3.0, 40.0]), 0.0)
    assert controller.take_slip_peak().tolist() == [0.0, 0.0, 0.0]


def test_feedforward_carries_the_dry_friction_the_config_gives():
    """With T_c = N eta T_m + T_w > 0 the feedforward adds T_c tanh(w_ref / 0.1) / k_j."""
    controller, model = _controller(**{'controller.mode': 'siso', 'motor.coulomb_friction': 2e-3,
                                       'wheel.coulomb_friction': 1e-3})
    torque = 3.5 * 0.9 * 2e-3 + 1e-3
    controller.set_feedback(np.zeros(4), 0.0)
    controller.set_command([1.0, 0.5, 2.0], 0.0)
    first = controller.step(0.0)
    reference = first.reference.wheel_speeds
    ff = (model.H_j @ first.reference.wheel_accelerations + model.C_j @ reference
          + torque * np.tanh(reference / 0.1)) / model.k_j
    assert_allclose(first.currents, ff + controller.setup.gains.proportional @ reference,
                    rtol=1e-12)
    without, _ = _controller(**{'controller.mode': 'siso', 'controller.feedforward': False,
                                'motor.coulomb_friction': 2e-3})
    without.set_feedback(np.zeros(4), 0.0)
    without.set_command([1.0, 0.5, 2.0], 0.0)
    assert_allclose(without.step(0.0).currents,
                    without.setup.gains.proportional @ reference, rtol=1e-12)


def test_the_shapers_float_velocity_product_is_e3s():
    """The shaper's float c(v_r) equals dynamics.velocity_product_body (with a CM offset)."""
    from ssl_omni_control.model.dynamics import velocity_product_body

    _, model = make(**{'robot.com_offset': [0.01, -0.02]})
    shaper = ReferenceShaper(model, _limits(model))
    for twist in ((1.0, -0.5, 3.0), (0.0, 2.0, -7.0), (-1.2, 0.3, 0.0)):
        assert_allclose(shaper.velocity_product(twist),
                        velocity_product_body(np.array(twist), 2.5, (0.01, -0.02)), rtol=1e-14)
