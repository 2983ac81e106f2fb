"""
Numerical tests of the robot model (report eqs. 1-26, MODEL_NOTES errata E1-E3, P1-P2).

Every expected value is an independent oracle: a closed form written out by hand here (from
the report's printed equations or MODEL_NOTES), numpy's SVD pseudoinverse, python-control's
``c2d``, or an eigendecomposition. The function under test is never its own reference.
"""

import math

from conftest import default_flat, layout_flat, LAYOUTS, make_model, make_params, REPORT_CONFIG
import control
import numpy as np
import pytest
import scipy.linalg

from ssl_omni_control.model.coupling import (coupling_figures, frequency_response, mode_inertias,
                                             relative_gain_array)
from ssl_omni_control.model.dynamics import OmniModel, velocity_product_body
from ssl_omni_control.model.kinematics import wheel_matrix_pinv
from ssl_omni_sim.studies.config import load_params, params_from_flat

RTOL = 1e-10
S2 = math.sqrt(2.0) / 2.0
S4 = math.sqrt(2.0) / 4.0
OFFSETS = [(0.0, 0.0), (0.012, -0.007), (-0.02, 0.015)]
GEAR_RATIOS = [1.0, 2.0, 3.5, 60.0 / 17.0]


def model_of(flat):
    """Return the OmniModel of a flat configuration."""
    return OmniModel(params_from_flat(flat))


def hand_wheel_matrix(flat):
    """Return M of eq. (2) from the flat configuration (angles in degrees), written out."""
    count = len(flat['robot.wheel_angles_deg'])
    betas = flat.get('robot.wheel_betas_deg') or [0.0] * count
    dists = flat.get('robot.wheel_distances') or [flat['robot.wheel_distance']] * count
    rows = []
    for alpha, beta, dist in zip(flat['robot.wheel_angles_deg'], betas, dists):
        a, b = math.radians(alpha), math.radians(beta)
        rows.append([-math.sin(a + b), math.cos(a + b), dist * math.cos(b)])
    return np.array(rows)


def hand_body_inertia(flat):
    """Return D of MODEL_NOTES (T = ½ v_rᵀ D v_r) from eqs. (10), (11)."""
    m, moment = flat['robot.mass'], flat['robot.inertia']
    x, y = flat['robot.com_offset']
    return np.array([[m, 0.0, -m * y], [0.0, m, m * x],
                     [-m * y, m * x, moment + m * (x * x + y * y)]])


def hand_h_r(flat):
    """Return H_r = r² (M⁺)ᵀ D M⁺ with numpy's SVD pseudoinverse of the hand-built M."""
    pinv = np.linalg.pinv(hand_wheel_matrix(flat))
    radius = flat['robot.wheel_radius']
    return radius**2 * pinv.T @ hand_body_inertia(flat) @ pinv


def hand_motor(flat):
    """Return J_eq, B_eq, k_j, k_v, corrected and printed C_v diagonals (eqs. 17-25, E2)."""
    n_gear, eta = flat['motor.gear_ratio'], flat['motor.gear_efficiency']
    k_t, res = flat['motor.torque_constant'], flat['motor.resistance']
    j_eq = n_gear**2 * eta * flat['motor.rotor_inertia'] + flat['wheel.inertia']
    b_eq = n_gear**2 * eta * flat['motor.viscous_friction'] + flat['wheel.viscous_friction']
    return {'J_eq': j_eq, 'B_eq': b_eq, 'k_j': n_gear * eta * k_t,
            'k_v': n_gear * eta * k_t / res,
            'c_v': b_eq + n_gear**2 * eta * k_t**2 / res,
            'c_v_printed': b_eq + n_gear * eta * k_t**2 / res}


def hand_c(twist, mass, offset):
    """Return c(v_r) of MODEL_NOTES E3, written out."""
    v, v_n, w = twist
    x, y = offset
    return np.array([-mass * w * (v_n + w * x), mass * w * (v - w * y),
                     mass * w * (x * v + y * v_n)])


def test_fixture_defaults_are_the_report_config():
    """model_fixtures.default_flat gives the same robot, motor and wheel as the shipped file."""
    shipped = load_params(REPORT_CONFIG)
    ours = make_params()
    assert ours.robot == shipped.robot
    assert ours.motor == shipped.motor
    assert ours.wheel == shipped.wheel


# --- Kinematics, eqs. (1)-(7) ------------------------------------------------------------


def test_wheel_matrix_is_eq_6():
    """M of the report's layout is the printed matrix of eq. (6); its column 3 is l (E1)."""
    model = make_model()
    dist = 0.080
    printed = np.array([[-S2, S2, dist], [-S2, -S2, dist], [S2, -S2, dist], [S2, S2, dist]])
    np.testing.assert_allclose(model.M, printed, rtol=RTOL, atol=1e-15)
    # E1: cos(beta) = 1, not the 0 printed in Table 1.
    np.testing.assert_allclose(model.M[:, 2], np.full(4, dist), rtol=0.0, atol=1e-17)


def test_wheel_matrix_pinv_is_eq_7():
    """M⁺ of the report's layout is the printed matrix of eq. (7)."""
    model = make_model()
    quarter_l = 1.0 / (4.0 * 0.080)
    printed = np.array([[-S4, -S4, S4, S4], [S4, -S4, -S4, S4], [quarter_l] * 4])
    np.testing.assert_allclose(model.M_pinv, printed, rtol=RTOL, atol=1e-14)


def test_wheel_speeds_are_eq_6_and_twist_is_eq_12():
    """omega_w = (1/r) M v_r (eq. 6) and v_r = r M⁺ omega_w in the scalar form of eq. (12)."""
    model = make_model()
    r, dist = 0.028, 0.080
    v, v_n, w = 1.3, -0.4, 5.0
    expected = np.array([-S2 * v + S2 * v_n + dist * w, -S2 * v - S2 * v_n + dist * w,
                         S2 * v - S2 * v_n + dist * w, S2 * v + S2 * v_n + dist * w]) / r
    speeds = model.wheel_speeds([v, v_n, w])
    np.testing.assert_allclose(speeds, expected, rtol=RTOL)
    w1, w2, w3, w4 = speeds
    eq_12 = [r * math.sqrt(2.0) / 4.0 * (w3 + w4 - w1 - w2),
             r * math.sqrt(2.0) / 4.0 * (w1 + w4 - w2 - w3),
             r / (4.0 * dist) * (w1 + w2 + w3 + w4)]
    np.testing.assert_allclose(model.body_twist(speeds), eq_12, rtol=RTOL)
    np.testing.assert_allclose(eq_12, [v, v_n, w], rtol=RTOL)


@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_pinv_is_left_inverse(layout):
    """M is eq. (2) row by row; M⁺ M = I_3 and M⁺ is the SVD pseudoinverse, any layout."""
    flat = layout_flat(layout)
    model = model_of(flat)
    np.testing.assert_allclose(model.M, hand_wheel_matrix(flat), rtol=RTOL, atol=1e-15)
    np.testing.assert_allclose(model.M_pinv @ model.M, np.eye(3), rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(model.M_pinv, np.linalg.pinv(hand_wheel_matrix(flat)),
                               rtol=1e-9, atol=1e-12)
    rng = np.random.default_rng(1)
    twist = rng.normal(size=3)
    np.testing.assert_allclose(model.body_twist(model.wheel_speeds(twist)), twist,
                               rtol=1e-10, atol=1e-12)


def test_pinv_rejects_rank_deficient_matrix():
    """wheel_matrix_pinv refuses an M of rank < 3 (all wheels parallel), eq. (5)."""
    parallel = np.array([[0.0, 1.0, 0.08], [0.0, 1.0, 0.08], [0.0, 1.0, 0.08],
                         [0.0, 1.0, 0.08]])
    with pytest.raises(ValueError):
        wheel_matrix_pinv(parallel)


# --- Robot inertia, eqs. (10)-(16) --------------------------------------------------------


def test_h_r_is_eqs_13_to_16():
    """H_r for x_cm = y_cm = 0 on the report's layout is eq. (13) with (14)-(16)."""
    model = make_model()
    m, moment, r, dist = 2.5, 0.008, 0.028, 0.080
    i_d = m * r**2 / 4.0 + moment * r**2 / (16.0 * dist**2)
    i_wc = moment * r**2 / (16.0 * dist**2)
    i_sc = moment * r**2 / (16.0 * dist**2) - m * r**2 / 4.0
    printed = np.array([[i_d, i_wc, i_sc, i_wc], [i_wc, i_d, i_wc, i_sc],
                        [i_sc, i_wc, i_d, i_wc], [i_wc, i_sc, i_wc, i_d]])
    np.testing.assert_allclose(model.H_r, printed, rtol=RTOL, atol=1e-16)
    # The numbers: I_d = 5.5125e-4, I_wc = 6.125e-5, I_sc = -4.2875e-4 kg m².
    np.testing.assert_allclose([i_d, i_wc, i_sc], [5.5125e-4, 6.125e-5, -4.2875e-4], rtol=1e-12)


@pytest.mark.parametrize('offset', OFFSETS)
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_body_inertia_and_h_r_with_offset(layout, offset):
    """D is the matrix of MODEL_NOTES and H_r = r² (M⁺)ᵀ D M⁺ with a CM offset."""
    flat = layout_flat(layout, **{'robot.com_offset': list(offset)})
    model = model_of(flat)
    np.testing.assert_allclose(model.D, hand_body_inertia(flat), rtol=RTOL, atol=1e-17)
    np.testing.assert_allclose(model.H_r, hand_h_r(flat), rtol=1e-9, atol=1e-15)


# --- Motor and wheel, eqs. (17)-(22) ------------------------------------------------------


def test_i_d_prime_is_eq_22():
    """I'_d = m r²/4 + I_cm r²/(16 l²) + N² eta J_m + J_w ≈ 7.20e-4 (report layout)."""
    model = make_model()
    m, moment, r, dist = 2.5, 0.008, 0.028, 0.080
    expected = m * r**2 / 4 + moment * r**2 / (16 * dist**2) + 3.5**2 * 0.9 * 1.35e-5 + 2e-5
    np.testing.assert_allclose(model.I_d_prime, np.full(4, expected), rtol=RTOL)
    np.testing.assert_allclose(expected, 7.200875e-4, rtol=1e-12)
    assert model.I_d_prime[0] == pytest.approx(7.20e-4, rel=2e-3)


def test_off_diagonal_ratios_of_h_j():
    """H_j off-diagonals relative to the diagonal are ≈ +0.085 (neighbours), -0.60 (opposite)."""
    model = make_model()
    ratios = model.H_j / np.diag(model.H_j)[:, None]
    i_d_prime = 7.200875e-4
    neighbour, opposite = 6.125e-5 / i_d_prime, -4.2875e-4 / i_d_prime
    expected = np.array([[1.0, neighbour, opposite, neighbour],
                         [neighbour, 1.0, neighbour, opposite],
                         [opposite, neighbour, 1.0, neighbour],
                         [neighbour, opposite, neighbour, 1.0]])
    np.testing.assert_allclose(ratios, expected, rtol=1e-9)
    assert neighbour == pytest.approx(0.085, abs=5e-4)
    assert opposite == pytest.approx(-0.60, abs=6e-3)


def test_motor_constants_by_hand():
    """J_eq, B_eq, k_j of eq. (20) for the defaults, worked out to the digit."""
    model = make_model()
    assert model.J_eq == pytest.approx(3.5**2 * 0.9 * 1.35e-5 + 2e-5, rel=1e-14)
    assert model.J_eq == pytest.approx(1.688375e-4, rel=1e-12)
    assert model.B_eq == pytest.approx(3.5**2 * 0.9 * 7e-6 + 5e-5, rel=1e-14)
    assert model.B_eq == pytest.approx(1.27175e-4, rel=1e-12)
    assert model.k_j == pytest.approx(3.5 * 0.9 * 0.036, rel=1e-14)
    assert model.k_j == pytest.approx(0.1134, rel=1e-12)
    assert model.k_v == pytest.approx(0.1134 / 0.942, rel=1e-12)


@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_h_j_and_c_j_are_eq_21(layout):
    """H_j = H_r + J_eq I and C_j = B_eq I (eq. 21); H_v = H_j (eq. 25)."""
    flat = layout_flat(layout, **{'robot.com_offset': [0.01, -0.004],
                                  'motor.gear_ratio': 4.2, 'wheel.viscous_friction': 3e-5})
    model = model_of(flat)
    hand = hand_motor(flat)
    count = len(flat['robot.wheel_angles_deg'])
    assert model.J_eq == pytest.approx(hand['J_eq'], rel=1e-14)
    assert model.B_eq == pytest.approx(hand['B_eq'], rel=1e-14)
    assert model.k_j == pytest.approx(hand['k_j'], rel=1e-14)
    np.testing.assert_allclose(model.H_j, hand_h_r(flat) + hand['J_eq'] * np.eye(count),
                               rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(model.C_j, hand['B_eq'] * np.eye(count), rtol=1e-14, atol=0.0)
    np.testing.assert_array_equal(model.H_v, model.H_j)
    np.testing.assert_allclose(model.I_d_prime, np.diag(model.H_j), rtol=1e-15)


# --- Voltage input, eqs. (23)-(25) and erratum E2 -----------------------------------------


@pytest.mark.parametrize('gear', GEAR_RATIOS)
def test_c_v_back_emf_is_n_times_printed(gear):
    """C_v = (B_eq + N² eta K²/R) I: the printed N eta K²/R back-EMF part times exactly N."""
    flat = default_flat(**{'motor.gear_ratio': gear})
    model = model_of(flat)
    hand = hand_motor(flat)
    np.testing.assert_allclose(model.C_v, hand['c_v'] * np.eye(4), rtol=1e-13, atol=0.0)
    printed_emf = gear * 0.9 * 0.036**2 / 0.942
    model_emf = model.C_v[0, 0] - hand['B_eq']
    assert model_emf / printed_emf == pytest.approx(gear, rel=1e-10)
    assert model.k_v == pytest.approx(gear * 0.9 * 0.036 / 0.942, rel=1e-14)


def test_c_v_printed_and_corrected_agree_for_n_1():
    """For N = 1 the printed eq. (25) and the corrected C_v are the same matrix."""
    flat = default_flat(**{'motor.gear_ratio': 1.0})
    model = model_of(flat)
    printed = (hand_motor(flat)['B_eq'] + 1.0 * 0.9 * 0.036**2 / 0.942) * np.eye(4)
    np.testing.assert_allclose(model.C_v, printed, rtol=1e-14, atol=0.0)


def test_c_v_printed_and_corrected_differ_for_default_gear():
    """For N = 3.5 the printed C_v is not the model's: the model uses N² (E2)."""
    flat = default_flat()
    model = model_of(flat)
    hand = hand_motor(flat)
    assert not np.isclose(model.C_v[0, 0], hand['c_v_printed'], rtol=1e-3)
    assert model.C_v[0, 0] == pytest.approx(hand['c_v'], rel=1e-13)


@pytest.mark.parametrize('layout', ['report', 'asymmetric', 'three_wheel'])
def test_voltage_steady_state_puts_motor_at_no_load_speed(layout):
    """
    At steady state the MOTOR, not the wheel, turns at about V/K (E2).

    Wheel speed k_v V / c_v with c_v = B_eq + N² eta K²/R; so N omega_w = (V/K) / (1 + B_eq R /
    (N² eta K²)), within 2% of maxon's 6250 rpm at 24 V. The printed C_v would put the wheel
    there instead, about N times too fast.
    """
    flat = layout_flat(layout)
    model = model_of(flat)
    hand = hand_motor(flat)
    count = len(flat['robot.wheel_angles_deg'])
    volts = 24.0
    wheel = hand['k_v'] * volts / hand['c_v']
    steady = -np.linalg.solve(model.A_voltage, model.B_voltage @ np.full(count, volts))
    np.testing.assert_allclose(steady, np.full(count, wheel), rtol=1e-9)
    # Any voltage vector: C_v is a multiple of I, so omega = k_v V / c_v wheel by wheel.
    rng = np.random.default_rng(3)
    volts_vector = rng.uniform(-24.0, 24.0, size=count)
    steady = -np.linalg.solve(model.A_voltage, model.B_voltage @ volts_vector)
    np.testing.assert_allclose(steady, hand['k_v'] * volts_vector / hand['c_v'], rtol=1e-9,
                               atol=1e-9)
    motor = 3.5 * wheel
    no_load = volts / 0.036
    friction = hand['B_eq'] * 0.942 / (3.5**2 * 0.9 * 0.036**2)
    assert motor == pytest.approx(no_load / (1.0 + friction), rel=1e-12)
    assert motor == pytest.approx(6250.0 * 2.0 * math.pi / 60.0, rel=0.02)
    printed_wheel = hand['k_v'] * volts / hand['c_v_printed']
    assert printed_wheel == pytest.approx(no_load, rel=0.03)
    assert printed_wheel / wheel > 3.0
    assert model.free_speed_limit() == pytest.approx(wheel, rel=1e-12)


# --- State space and discretization, eq. (26) ---------------------------------------------


def hand_state_space(flat, kind):
    """Return A = -H⁻¹ C and B = k H⁻¹ of eq. (26), from hand-built H, C and k."""
    hand = hand_motor(flat)
    count = len(flat['robot.wheel_angles_deg'])
    inertia = hand_h_r(flat) + hand['J_eq'] * np.eye(count)
    damping, gain = ((hand['B_eq'], hand['k_j']) if kind == 'current'
                     else (hand['c_v'], hand['k_v']))
    state = -scipy.linalg.solve(inertia, damping * np.eye(count), assume_a='pos')
    inputs = gain * scipy.linalg.solve(inertia, np.eye(count), assume_a='pos')
    return state, inputs


@pytest.mark.parametrize('kind', ['current', 'voltage'])
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_state_space_is_eq_26(layout, kind):
    """A_current, B_current, A_voltage, B_voltage equal -H⁻¹C and k H⁻¹ by hand."""
    flat = layout_flat(layout, **{'robot.com_offset': [0.008, 0.005]})
    model = model_of(flat)
    state, inputs = hand_state_space(flat, kind)
    np.testing.assert_allclose(getattr(model, f'A_{kind}'), state, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(getattr(model, f'B_{kind}'), inputs, rtol=1e-8, atol=1e-8)


def test_forward_acceleration_at_max_current():
    """
    From rest, 5 A per motor pushing forward gives a = (4 (√2/2) k_j j / r) / (m + 2 J_eq/r²).

    That is 19.5 m/s² with the wheels' and rotors' inertia; MODEL_NOTES' "about 23 m/s²" is the
    same force over m alone (22.9 m/s²).
    """
    model = make_model()
    r, mass, current = 0.028, 2.5, 5.0
    force = 4.0 * S2 * 0.1134 * current / r
    expected = force / (mass + 2.0 * 1.688375e-4 / r**2)
    twist_rate = model.body_twist(model.B_current @ (current * np.array([-1.0, -1.0, 1.0, 1.0])))
    np.testing.assert_allclose(twist_rate, [expected, 0.0, 0.0], rtol=1e-9, atol=1e-9)
    assert expected == pytest.approx(19.54, abs=0.01)
    assert force / mass == pytest.approx(22.9, abs=0.05)


@pytest.mark.parametrize('rate', [1000.0, 250.0])
@pytest.mark.parametrize('kind', ['current', 'voltage'])
@pytest.mark.parametrize('layout', ['report', 'asymmetric', 'three_wheel'])
def test_zoh_matches_python_control(layout, kind, rate):
    """OmniModel.discretized equals control.c2d(ss(A, B, I, 0), dt, 'zoh')."""
    flat = layout_flat(layout)
    state, inputs = hand_state_space(flat, kind)
    count = state.shape[0]
    reference = control.c2d(control.ss(state, inputs, np.eye(count), np.zeros((count, count))),
                            1.0 / rate, 'zoh')
    a_d, b_d = model_of(flat).discretized(rate, input_kind=kind)
    np.testing.assert_allclose(a_d, reference.A, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b_d, reference.B, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize('rate', [1000.0, 100.0])
@pytest.mark.parametrize('kind', ['current', 'voltage'])
@pytest.mark.parametrize('layout', ['report', 'asymmetric', 'three_wheel', 'skewed'])
def test_zoh_matches_eigendecomposition(layout, kind, rate):
    """A_d = V e^(Λ dt) V⁻¹ and B_d = A⁻¹ (A_d - I) B, from the eigenvectors of A."""
    flat = layout_flat(layout, **{'robot.com_offset': [-0.01, 0.006]})
    state, inputs = hand_state_space(flat, kind)
    period = 1.0 / rate
    values, vectors = np.linalg.eig(state)
    a_d = np.real(vectors @ np.diag(np.exp(values * period)) @ np.linalg.inv(vectors))
    b_d = np.linalg.solve(state, (a_d - np.eye(state.shape[0])) @ inputs)
    got_a, got_b = model_of(flat).discretized(rate, input_kind=kind)
    np.testing.assert_allclose(got_a, a_d, rtol=1e-8, atol=1e-11)
    np.testing.assert_allclose(got_b, b_d, rtol=1e-8, atol=1e-11)


def test_zoh_without_friction_is_an_integrator():
    """With B_m = B_w = 0, A_current = 0: A_d = I and B_d = dt B exactly (A singular)."""
    flat = default_flat(**{'motor.viscous_friction': 0.0, 'wheel.viscous_friction': 0.0})
    model = model_of(flat)
    np.testing.assert_array_equal(model.A_current, np.zeros((4, 4)))
    a_d, b_d = model.discretized(500.0, input_kind='current')
    _, inputs = hand_state_space(flat, 'current')
    np.testing.assert_allclose(a_d, np.eye(4), rtol=0.0, atol=1e-15)
    np.testing.assert_allclose(b_d, inputs / 500.0, rtol=1e-9, atol=1e-12)


def test_discretized_rejects_bad_arguments():
    """An unknown input kind or a rate <= 0 is a ValueError."""
    model = make_model()
    with pytest.raises(ValueError):
        model.discretized(1000.0, input_kind='torque')
    with pytest.raises(ValueError):
        model.discretized(0.0)


# --- Velocity-product term, MODEL_NOTES E3 ------------------------------------------------


@pytest.mark.parametrize('offset', OFFSETS)
def test_velocity_product_body_closed_form_and_no_work(offset):
    """c(v_r) equals the closed form of E3 and does no work, v_rᵀ c = 0, for random twists."""
    rng = np.random.default_rng(11)
    mass = 2.5
    twists = rng.normal(scale=[2.0, 2.0, 20.0], size=(50, 3))
    for twist in twists:
        c = velocity_product_body(twist, mass, offset)
        np.testing.assert_allclose(c, hand_c(twist, mass, offset), rtol=1e-13, atol=1e-12)
        assert abs(twist @ c) <= 1e-12 * (1.0 + np.linalg.norm(twist) * np.linalg.norm(c))
    batch = velocity_product_body(twists.T, mass, offset)
    np.testing.assert_allclose(batch, np.array([hand_c(t, mass, offset) for t in twists]).T,
                               rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize('offset', OFFSETS)
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_velocity_product_wheel_map(layout, offset):
    """(1/r) Mᵀ velocity_product(omega_w) = c(r M⁺ omega_w), and it does no work on omega_w."""
    flat = layout_flat(layout, **{'robot.com_offset': list(offset)})
    model = model_of(flat)
    matrix = hand_wheel_matrix(flat)
    pinv = np.linalg.pinv(matrix)
    r = flat['robot.wheel_radius']
    rng = np.random.default_rng(5)
    for _ in range(10):
        speeds = rng.normal(scale=200.0, size=matrix.shape[0])
        term = model.velocity_product(speeds)
        expected = hand_c(r * pinv @ speeds, flat['robot.mass'], offset)
        np.testing.assert_allclose(matrix.T @ term / r, expected, rtol=1e-9, atol=1e-9)
        assert abs(speeds @ term) <= 1e-10 * np.linalg.norm(speeds) * np.linalg.norm(term)


@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_wheel_space_with_e3_matches_body_space(layout):
    """
    Eq. (21) plus r (M⁺)ᵀ c gives the body-space acceleration of MODEL_NOTES E3.

    (D + J_eq/r² MᵀM) v_r' + c(v_r) + B_eq/r² MᵀM v_r = (k_j/r) Mᵀ j, for omega_w in range(M).
    """
    flat = layout_flat(layout, **{'robot.com_offset': [0.01, -0.008]})
    model = model_of(flat)
    hand = hand_motor(flat)
    matrix = hand_wheel_matrix(flat)
    r = flat['robot.wheel_radius']
    rng = np.random.default_rng(9)
    twist = np.array([1.2, -0.7, 8.0])
    speeds = matrix @ twist / r
    current = rng.uniform(-5.0, 5.0, size=matrix.shape[0])
    wheel_accel = np.linalg.solve(model.H_j, model.k_j * current - model.C_j @ speeds
                                  - model.velocity_product(speeds))
    gram = matrix.T @ matrix
    lhs = hand_body_inertia(flat) + hand['J_eq'] / r**2 * gram
    rhs = (hand['k_j'] / r * matrix.T @ current - hand_c(twist, flat['robot.mass'],
                                                         flat['robot.com_offset'])
           - hand['B_eq'] / r**2 * gram @ twist)
    np.testing.assert_allclose(model.body_twist(wheel_accel), np.linalg.solve(lhs, rhs),
                               rtol=1e-8, atol=1e-8)


# --- Null space, MODEL_NOTES P2 -----------------------------------------------------------


@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_null_projector_properties(layout):
    """P = I - M M⁺ is idempotent, symmetric, of rank n - 3, and P M = 0."""
    flat = layout_flat(layout)
    model = model_of(flat)
    proj = model.null_projector
    count = len(flat['robot.wheel_angles_deg'])
    np.testing.assert_allclose(proj @ proj, proj, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(proj, proj.T, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(proj @ hand_wheel_matrix(flat), 0.0, rtol=0.0, atol=1e-12)
    assert np.linalg.matrix_rank(proj, tol=1e-9) == count - 3
    assert np.trace(proj) == pytest.approx(count - 3, abs=1e-12)


def test_null_projector_zero_for_three_wheels():
    """With three wheels nothing is forbidden: P = 0 and null_space_speed is 0."""
    model = model_of(layout_flat('three_wheel'))
    np.testing.assert_allclose(model.null_projector, np.zeros((3, 3)), rtol=0.0, atol=1e-12)
    assert model.null_space_speed([10.0, -3.0, 7.0]) == pytest.approx(0.0, abs=1e-10)


def test_null_projector_report_layout_is_wheels_fighting():
    """For the report's layout P projects onto u = [1, -1, 1, -1]/2, which Mᵀ annihilates."""
    model = make_model()
    u = np.array([1.0, -1.0, 1.0, -1.0]) / 2.0
    np.testing.assert_allclose(hand_wheel_matrix(default_flat()).T @ u, 0.0, atol=1e-15)
    np.testing.assert_allclose(model.null_projector, np.outer(u, u), rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(model.null_projector @ u, u, rtol=0.0, atol=1e-12)
    assert model.null_space_speed(3.0 * u + model.wheel_speeds([1.0, 2.0, 3.0])) == \
        pytest.approx(3.0, rel=1e-10)


# --- Coupling figures (coupling.py, report §6) --------------------------------------------


@pytest.mark.parametrize('gain', [
    np.array([[2.0, 0.5], [0.3, 1.5]]),
    np.array([[1.0, -2.0], [3.0, 0.4]]),
    np.array([[1.0 + 2.0j, 0.3 - 0.1j], [-0.5j, 0.7 + 0.2j]]),
])
def test_rga_2x2_closed_form(gain):
    """The RGA of a 2x2 G is [[l, 1 - l], [1 - l, l]], l = 1 / (1 - g12 g21 / (g11 g22))."""
    lam = 1.0 / (1.0 - gain[0, 1] * gain[1, 0] / (gain[0, 0] * gain[1, 1]))
    expected = np.array([[lam, 1.0 - lam], [1.0 - lam, lam]])
    np.testing.assert_allclose(relative_gain_array(gain), expected, rtol=1e-12, atol=1e-14)


def test_rga_rows_and_columns_sum_to_one():
    """Every row and column of an RGA sums to 1: random matrices and G(j 2 pi f) of (21)."""
    rng = np.random.default_rng(2)
    gains = [rng.normal(size=(4, 4)), rng.normal(size=(3, 3)) + 1j * rng.normal(size=(3, 3))]
    model = make_model()
    gains += [frequency_response(model, f) for f in (0.1, 1.0, 20.0)]
    for gain in gains:
        rga = relative_gain_array(gain)
        np.testing.assert_allclose(rga.sum(axis=0), 1.0, rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(rga.sum(axis=1), 1.0, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize('frequency', [0.1, 2.0, 20.0])
def test_frequency_response_matches_python_control(frequency):
    """G(j 2 pi f) = k_j (s H_j + C_j)⁻¹ equals python-control's response of ss(A, B, I, 0)."""
    flat = layout_flat('asymmetric', **{'robot.com_offset': [0.01, 0.0]})
    state, inputs = hand_state_space(flat, 'current')
    system = control.ss(state, inputs, np.eye(4), np.zeros((4, 4)))
    expected = system(2j * math.pi * frequency)
    np.testing.assert_allclose(frequency_response(model_of(flat), frequency), expected,
                               rtol=1e-8, atol=1e-10)


def test_mode_inertias_three_wheel_closed_form():
    """
    Symmetric 3-wheel robot: the relative mode inertias of H_j x = lambda I'_d x.

    M = U S with orthogonal columns of squared norms 3/2, 3/2, 3 l², so H_r has eigenvalues
    2 m r²/3 (twice) and I_cm r²/(3 l²), and its diagonal is (4 m r² + I_cm r²/l²)/9.
    """
    flat = layout_flat('three_wheel')
    model = model_of(flat)
    m, moment, r, dist = 2.5, 0.008, 0.028, 0.09
    j_eq = hand_motor(flat)['J_eq']
    i_d_prime = (4.0 * m * r**2 + moment * r**2 / dist**2) / 9.0 + j_eq
    np.testing.assert_allclose(model.I_d_prime, np.full(3, i_d_prime), rtol=1e-10)
    translation = 2.0 * m * r**2 / 3.0 + j_eq
    rotation = moment * r**2 / (3.0 * dist**2) + j_eq
    expected = np.sort([translation, translation, rotation])
    modes = mode_inertias(model, model.I_d_prime)
    np.testing.assert_allclose(np.sort(modes['relative_inertia']), expected / i_d_prime,
                               rtol=1e-9)
    np.testing.assert_allclose(modes['null_share'], 0.0, atol=1e-9)
    figures = coupling_figures(model)
    np.testing.assert_allclose(np.sort(figures.relative_inertia_corrected),
                               expected / i_d_prime, rtol=1e-9)
    np.testing.assert_allclose(np.sort(figures.relative_inertia_motor_only), expected / j_eq,
                               rtol=1e-9)


def test_mode_inertias_report_closed_form():
    """Report layout: modes m r²/2 + J (twice), I_cm r²/(4 l²) + J, and J (null space)."""
    model = make_model()
    m, moment, r, dist = 2.5, 0.008, 0.028, 0.080
    j_eq = 1.688375e-4
    i_d_prime = 7.200875e-4
    expected = np.sort([m * r**2 / 2 + j_eq, m * r**2 / 2 + j_eq,
                        moment * r**2 / (4 * dist**2) + j_eq, j_eq]) / i_d_prime
    modes = mode_inertias(model, model.I_d_prime)
    order = np.argsort(modes['relative_inertia'])
    np.testing.assert_allclose(modes['relative_inertia'][order], expected, rtol=1e-9)
    # The softest mode (inertia J_eq alone) is the null-space mode of P2.
    assert modes['null_share'][order[0]] == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(modes['null_share'][order[1:]], 0.0, atol=1e-9)


@pytest.mark.parametrize('layout', ['asymmetric', 'skewed'])
def test_mode_inertias_non_uniform_design(layout):
    """With unequal I'_d per wheel, lambda are the eigenvalues of S H_j S, S = diag(I'_d)^-½."""
    flat = layout_flat(layout, **{'robot.com_offset': [0.01, -0.005]})
    model = model_of(flat)
    design = np.diag(hand_h_r(flat)) + hand_motor(flat)['J_eq']
    assert np.ptp(design) > 0.05 * np.max(design)
    scale = np.diag(1.0 / np.sqrt(design))
    expected = np.linalg.eigvalsh(scale @ model.H_j @ scale)
    modes = mode_inertias(model, design)
    np.testing.assert_allclose(np.sort(modes['relative_inertia']), expected, rtol=1e-9)
    residual = (model.H_j @ modes['vectors']
                - np.diag(design) @ modes['vectors'] * modes['relative_inertia'])
    np.testing.assert_allclose(residual, 0.0, atol=1e-12)


def test_coupling_verdict_strong_for_defaults():
    """Defaults: mode inertias 1.60, 1.60, 0.32, 0.23 of I'_d, so coupling is 'strong'."""
    figures = coupling_figures(make_model())
    assert figures.verdict == 'strong'
    assert figures.max_inertia_ratio == pytest.approx(4.2875e-4 / 7.200875e-4, rel=1e-9)
    rga_sum = figures.rga_diagonal.sum(axis=1)
    assert np.all(np.isfinite(rga_sum))


def test_coupling_verdict_weak_for_isotropic_three_wheel_robot():
    """
    I_cm = 2 m l² on 3 symmetric wheels makes H_r = (2 m r²/3) I: corrected SISO is exact.

    The verdict judges the inertia-corrected loops of report §6, so it is 'weak' although the
    robot dominates J_eq (motor-only mode inertias are far from 1).
    """
    m, dist, r = 2.5, 0.09, 0.028
    model = model_of(layout_flat('three_wheel', **{'robot.inertia': 2.0 * m * dist**2}))
    figures = coupling_figures(model)
    np.testing.assert_allclose(model.H_r, 2.0 * m * r**2 / 3.0 * np.eye(3), rtol=1e-9,
                               atol=1e-15)
    np.testing.assert_allclose(figures.relative_inertia_corrected, 1.0, rtol=1e-9)
    j_eq = hand_motor(layout_flat('three_wheel'))['J_eq']
    np.testing.assert_allclose(figures.relative_inertia_motor_only,
                               (2.0 * m * r**2 / 3.0 + j_eq) / j_eq, rtol=1e-9)
    assert figures.verdict == 'weak'


def test_coupling_verdict_weak_for_light_robot():
    """A robot of 10 g and 1e-5 kg m² is dominated by J_eq: coupling is 'weak'."""
    figures = coupling_figures(make_model(**{'robot.mass': 0.01, 'robot.inertia': 1e-5}))
    assert figures.verdict == 'weak'
    assert np.max(np.abs(figures.relative_inertia_corrected - 1.0)) < 0.1
