"""
Tests of the performance envelope (ssl_omni_control.model.envelope) and of ``ssl_omni envelope``.

Every expected value is an independent oracle: closed forms written out here from the raw
numbers of MODEL_NOTES, a brute-force enumeration of the linear program's vertices (no
scipy.optimize), the wheel-space model of eq. (21) and the simulated plant. The function under
test is never its own reference.
"""

import itertools
import json
import math
import os
import subprocess
import sys
import time

from conftest import ASYMMETRIC_CONFIG, layout_flat, make_params, REPORT_CONFIG
import matplotlib.image
import numpy as np
from numpy.testing import assert_allclose
import pytest

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.envelope import (compute_envelope, direction_angles, FLOOR,
                                             max_accelerations, ROTATION, travel_directions,
                                             wheel_loads)
from ssl_omni_sim.plant.omni_plant import OmniPlant
from ssl_omni_sim.studies.config import load_params, params_from_flat

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')

# The defaults of MODEL_NOTES, written out (SI units).
MASS, INERTIA, RADIUS, DISTANCE = 2.5, 0.008, 0.028, 0.080
#: floor.gravity, its default [m/s²].
STANDARD_GRAVITY = 9.81
K, R, J_M, B_M, N, ETA = 0.0360, 0.942, 1.35e-5, 7e-6, 3.5, 0.9
J_W, B_W = 2e-5, 5e-5
I_MAX, V_S = 5.0, 24.0
J_EQ = N ** 2 * ETA * J_M + J_W
B_EQ = N ** 2 * ETA * B_M + B_W
K_J = N * ETA * K
K_V = N * ETA * K / R
C_V = B_EQ + N ** 2 * ETA * K ** 2 / R
WHEEL_TOP = K_V * V_S / C_V
HALF = math.sqrt(2.0) / 2.0

#: The LP solves to HiGHS's tolerances; vertices come out exact to rounding.
LP_RTOL = 1e-8
#: Bound violations the LP may leave [A or N*m].
LP_ATOL = 1e-7


def hand_wheel_matrix(angles_deg, betas_deg=None, distances=None):
    """Return M of eq. (2), row i ``[-sin(a+b), cos(a+b), l cos b]``, written out."""
    count = len(angles_deg)
    betas_deg = betas_deg or [0.0] * count
    distances = distances or [DISTANCE] * count
    return np.array([[-math.sin(math.radians(a + b)), math.cos(math.radians(a + b)),
                      d * math.cos(math.radians(b))]
                     for a, b, d in zip(angles_deg, betas_deg, distances)])


def hand_body_matrix(matrix, mass=MASS, inertia=INERTIA, com=(0.0, 0.0)):
    """Return D + J_eq/r² MᵀM of MODEL_NOTES E3, written out."""
    x, y = com
    body = np.array([[mass, 0.0, -mass * y], [0.0, mass, mass * x],
                     [-mass * y, mass * x, inertia + mass * (x * x + y * y)]])
    return body + J_EQ / RADIUS ** 2 * matrix.T @ matrix


def vertex_optimum(matrix, direction, *, body=None, current=I_MAX, torque_limits=None):
    """
    Return the LP optimum ``max s`` by enumerating its vertices (no scipy.optimize).

    Variables ``x = [s, j_1..j_n]``; equalities ``(D + ...) s u = (k_j/r) Mᵀ j``; the
    inequalities |j_i| <= current and, with torque_limits, |k_j j_i - J_eq (M_i u) s/r| <=
    torque_limits[i]. A vertex has n+1 active constraints: the 3 equalities and n-2 others.
    """
    count = matrix.shape[0]
    body = hand_body_matrix(matrix) if body is None else body
    equality = np.hstack((-(body @ direction)[:, None], K_J / RADIUS * matrix.T))
    rows, bounds = [], []
    for wheel in range(count):
        for sign in (1.0, -1.0):
            row = np.zeros(count + 1)
            row[1 + wheel] = sign
            rows.append(row)
            bounds.append(current)
            if torque_limits is not None:
                row = np.zeros(count + 1)
                row[0] = -sign * J_EQ * (matrix[wheel] @ direction) / RADIUS
                row[1 + wheel] = sign * K_J
                rows.append(row)
                bounds.append(torque_limits[wheel])
    rows, bounds = np.array(rows), np.array(bounds)
    best, best_x = -np.inf, None
    for active in itertools.combinations(range(len(rows)), count - 2):
        system = np.vstack((equality, rows[list(active)]))
        if abs(np.linalg.det(system)) < 1e-12:
            continue
        x = np.linalg.solve(system, np.concatenate((np.zeros(3), bounds[list(active)])))
        if x[0] > best and np.all(rows @ x <= bounds * (1.0 + 1e-12) + 1e-12):
            best, best_x = x[0], x
    return best, best_x


def angle_params(angles_deg, **overrides):
    """Return validated parameters of the defaults with another wheel layout."""
    count = len(angles_deg)
    return make_params(**{'robot.wheel_angles_deg': list(angles_deg),
                          'robot.wheel_betas_deg': [0.0] * count, **overrides})


def run_cli(*arguments):
    """Run ``ssl_omni`` as a user does; return the completed process."""
    return subprocess.run([sys.executable, '-m', 'ssl_omni_sim.cli.main', *arguments],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)


# -- motors: acceleration from rest ----------------------------------------------------------

def test_forward_acceleration_is_the_closed_form_with_j_eq():
    """Report layout, forward at 5 A: (4 (√2/2) k_j I / r) / (m + 2 J_eq / r²) = 19.54."""
    envelope = compute_envelope(make_params(), directions=8)
    expected = 4.0 * HALF * K_J * I_MAX / RADIUS / (MASS + 2.0 * J_EQ / RADIUS ** 2)
    assert expected == pytest.approx(19.54, abs=5e-3)
    for index in (0, 2, 4, 6):                      # forward, left, back, right
        assert_allclose(envelope.max_acceleration[index], expected, rtol=LP_RTOL)
    # Diagonal: two wheels roll along the motion, the other two are across it.
    diagonal = 2.0 * K_J * I_MAX / RADIUS / (MASS + 2.0 * J_EQ / RADIUS ** 2)
    assert_allclose(envelope.max_acceleration[1::2], diagonal, rtol=LP_RTOL)
    # The symmetric layout gains nothing over eq. (21)'s allocation.
    assert_allclose(envelope.pattern_acceleration, envelope.max_acceleration, rtol=LP_RTOL)
    assert envelope.acceleration_limited_by == ('current',) * 8


@pytest.mark.parametrize('layout', ['report', 'asymmetric', 'skewed'])
def test_lp_optimum_is_the_best_vertex(layout):
    """The LP's maximum equals the best vertex, enumerated by brute force, in 24 directions."""
    flat = layout_flat(layout)
    matrix = hand_wheel_matrix(flat['robot.wheel_angles_deg'], flat['robot.wheel_betas_deg'],
                               flat.get('robot.wheel_distances'))
    envelope = compute_envelope(params_from_flat(flat), directions=24)
    for angle, found in zip(envelope.directions_rad, envelope.max_acceleration):
        expected, _ = vertex_optimum(matrix, np.array([math.cos(angle), math.sin(angle), 0.0]))
        assert_allclose(found, expected, rtol=LP_RTOL)
    expected, _ = vertex_optimum(matrix, ROTATION)
    assert_allclose(envelope.max_angular_acceleration, expected, rtol=LP_RTOL)


def test_asymmetric_layout_gains_over_the_eq_21_allocation():
    """Front wheels at ±60°: the best currents give more forward than eq. (21)'s pattern."""
    envelope = compute_envelope(params_from_flat(layout_flat('asymmetric')), directions=4)
    assert envelope.max_acceleration[0] > envelope.pattern_acceleration[0] * 1.05
    # Along the left axis the layout is symmetric front to back: no gain.
    assert_allclose(envelope.max_acceleration[1], envelope.pattern_acceleration[1],
                    rtol=LP_RTOL)


@pytest.mark.parametrize('layout', ['report', 'asymmetric', 'skewed', 'three_wheel'])
def test_lp_currents_respect_the_limit_and_give_the_acceleration_through_eq_21(layout):
    """Fed to the wheel-space model (eq. 21 at rest), the optimum's currents give s u."""
    params = params_from_flat(layout_flat(layout, **{'robot.com_offset': [0.01, -0.006]}))
    model = OmniModel(params)
    envelope = compute_envelope(params, directions=36)
    twists = np.vstack((travel_directions(envelope.directions_rad), ROTATION))
    accelerations = np.append(envelope.max_acceleration, envelope.max_angular_acceleration)
    currents = np.vstack((envelope.currents, envelope.rotation_currents))
    assert np.all(np.abs(currents) <= I_MAX + LP_ATOL)
    for twist, acceleration, current in zip(twists, accelerations, currents):
        # At rest omega_w' = B_current j (eq. 26); its body part is r M⁺ omega_w'.
        body = RADIUS * model.M_pinv @ (model.B_current @ current)
        assert_allclose(body, acceleration * twist, rtol=1e-9, atol=1e-9 * acceleration)
        # An optimum saturates at least one wheel.
        assert np.max(np.abs(current)) == pytest.approx(I_MAX, rel=1e-9)


@pytest.mark.parametrize('layout', ['report', 'asymmetric'])
def test_simulated_plant_fed_the_lp_currents_accelerates_at_the_envelope(layout):
    """One 1 ms step of the plant from rest with the optimum's currents: v = s u T."""
    params = params_from_flat(layout_flat(layout))
    envelope = compute_envelope(params, directions=[0.0, 0.7])
    for angle, acceleration, current in zip(envelope.directions_rad,
                                            envelope.max_acceleration, envelope.currents):
        plant = OmniPlant(params)
        plant.command(current)
        sample = plant.step()
        expected = acceleration * plant.period * np.array([math.cos(angle), math.sin(angle),
                                                           0.0])
        # Viscous friction and back-EMF act from the first instant: a 1e-4 relative effect.
        assert_allclose(sample.body_twist, expected, rtol=0.0, atol=1e-3 * np.abs(expected).max())


def test_three_wheel_layout_is_the_closed_form_solve():
    """For n = 3, Mᵀ is square: j = s (r/k_j) M⁻ᵀ (D + J_eq/r² MᵀM) u, s = I / max |j/s|."""
    angles_deg = [0.0, 120.0, 240.0]
    matrix = hand_wheel_matrix(angles_deg, distances=[0.09] * 3)
    body = hand_body_matrix(matrix)
    params = angle_params(angles_deg, **{'robot.wheel_distance': 0.09})
    envelope = compute_envelope(params, directions=36)
    twists = np.vstack((travel_directions(envelope.directions_rad), ROTATION))
    found = np.append(envelope.max_acceleration, envelope.max_angular_acceleration)
    for twist, value in zip(twists, found):
        per_unit = np.linalg.solve(K_J / RADIUS * matrix.T, body @ twist)
        assert_allclose(value, I_MAX / np.abs(per_unit).max(), rtol=LP_RTOL)
    assert_allclose(envelope.pattern_acceleration, envelope.max_acceleration, rtol=LP_RTOL)


def test_eq_21_allocation_is_the_feedforward_of_h_j():
    """pattern_acceleration scales j = H_j (M u / r) / k_j until a wheel reaches I_max."""
    params = params_from_flat(layout_flat('skewed', **{'robot.com_offset': [0.02, 0.01]}))
    model = OmniModel(params)
    envelope = compute_envelope(params, directions=12)
    for angle, value in zip(envelope.directions_rad, envelope.pattern_acceleration):
        twist = np.array([math.cos(angle), math.sin(angle), 0.0])
        feedforward = model.H_j @ (model.M @ twist / RADIUS) / model.k_j
        assert_allclose(value, I_MAX / np.abs(feedforward).max(), rtol=1e-10)
    assert np.all(envelope.pattern_acceleration <= envelope.max_acceleration * (1 + LP_RTOL))


def test_rotation_figures_are_the_closed_forms():
    """Report layout: I_cm + 4 l² J_eq/r² takes 4 l k_j I / r; top spin omega_max r / l."""
    envelope = compute_envelope(make_params(), mu=0.8, directions=4)
    spin = 4.0 * DISTANCE * K_J * I_MAX / RADIUS / (INERTIA + 4.0 * DISTANCE ** 2 * J_EQ
                                                    / RADIUS ** 2)
    assert_allclose(envelope.max_angular_acceleration, spin, rtol=LP_RTOL)
    assert_allclose(envelope.top_angular_speed, WHEEL_TOP * RADIUS / DISTANCE, rtol=1e-12)
    # Floor: I_cm omega' = Σ l F_i with every |F_i| = mu m g / 4.
    floor = DISTANCE * 0.8 * MASS * STANDARD_GRAVITY / INERTIA
    assert_allclose(envelope.floor_limited_angular_acceleration, floor, rtol=LP_RTOL)
    assert envelope.angular_acceleration_limited_by == FLOOR
    assert_allclose(np.abs(envelope.rotation_currents), I_MAX, rtol=1e-9)


def test_supply_limits_the_stall_current():
    """With V_s / R below motor.max_current the supply sets the current at rest."""
    supply = 2.0
    low = compute_envelope(make_params(**{'motor.supply_voltage': supply}), directions=4)
    full = compute_envelope(make_params(), directions=4)
    assert low.current_limited_by == 'supply'
    assert_allclose(low.current_limit, supply / R, rtol=1e-12)
    assert_allclose(low.max_acceleration, full.max_acceleration * supply / R / I_MAX,
                    rtol=LP_RTOL)
    assert set(low.acceleration_limited_by) == {'supply'}


# -- supply: top speed -----------------------------------------------------------------------

@pytest.mark.parametrize('angles_deg, forward_rim, left_rim', [
    ([45.0, 135.0, 225.0, 315.0], HALF, HALF),
    ([60.0, 135.0, 225.0, 300.0], math.sin(math.radians(60.0)), HALF),
    ([0.0, 120.0, 240.0], math.sin(math.radians(120.0)), 1.0),
])
def test_top_speed_is_the_closed_form(angles_deg, forward_rim, left_rim):
    """omega_max = k_v V_s / C_v (E2), and v_max = omega_max r / max_i |M_i u|."""
    envelope = compute_envelope(angle_params(angles_deg), directions=4)
    assert envelope.speed_limited_by == 'supply'
    assert_allclose(envelope.wheel_speed_limit, WHEEL_TOP, rtol=1e-12)
    assert WHEEL_TOP == pytest.approx(188.9, abs=0.05)
    assert_allclose(envelope.top_speed[[0, 2]], WHEEL_TOP * RADIUS / forward_rim, rtol=1e-12)
    assert_allclose(envelope.top_speed[[1, 3]], WHEEL_TOP * RADIUS / left_rim, rtol=1e-12)
    assert_allclose(envelope.top_angular_speed, WHEEL_TOP * RADIUS / DISTANCE, rtol=1e-12)


def test_top_speed_by_current_when_friction_is_large():
    """With large B_eq the steady current B_eq omega / k_j reaches I_max first."""
    friction = 0.01
    envelope = compute_envelope(make_params(**{'wheel.viscous_friction': friction}),
                                directions=2)
    b_eq = N ** 2 * ETA * B_M + friction
    assert envelope.speed_limited_by == 'current'
    assert_allclose(envelope.wheel_speed_limit, K_J * I_MAX / b_eq, rtol=1e-12)
    assert K_J * I_MAX / b_eq < K_V * V_S / (b_eq + N ** 2 * ETA * K ** 2 / R)


# -- floor friction --------------------------------------------------------------------------

def test_floor_limit_of_the_symmetric_layout_is_the_closed_form():
    """Equal shares m g / 4: forward mu g √2/2 (four wheels at 45°), diagonal mu g / 2."""
    mu = 0.8
    envelope = compute_envelope(make_params(), mu=mu, directions=8)
    assert mu * STANDARD_GRAVITY == pytest.approx(7.85, abs=5e-3)
    assert_allclose(envelope.floor_limited_acceleration[0::2], mu * STANDARD_GRAVITY * HALF,
                    rtol=LP_RTOL)
    assert_allclose(envelope.floor_limited_acceleration[1::2], mu * STANDARD_GRAVITY / 2.0,
                    rtol=LP_RTOL)
    assert envelope.acceleration_limited_by == (FLOOR,) * 8
    assert_allclose(envelope.wheel_loads, MASS * STANDARD_GRAVITY / 4.0, rtol=1e-12)
    assert_allclose(envelope.floor_force_limits, mu * MASS * STANDARD_GRAVITY / 4.0,
                    rtol=1e-12)


@pytest.mark.parametrize('mu', [0.3, 0.8, 3.0])
@pytest.mark.parametrize('layout', ['report', 'asymmetric'])
def test_floor_and_current_lp_is_the_best_vertex(layout, mu):
    """With both limits, the LP equals the brute-force best vertex; its forces obey mu N_i."""
    flat = layout_flat(layout)
    matrix = hand_wheel_matrix(flat['robot.wheel_angles_deg'])
    torque_limits = [mu * MASS * STANDARD_GRAVITY / 4.0 * RADIUS] * 4
    envelope = compute_envelope(params_from_flat(flat), mu=mu, directions=12)
    for index, angle in enumerate(envelope.directions_rad):
        twist = np.array([math.cos(angle), math.sin(angle), 0.0])
        expected, _ = vertex_optimum(matrix, twist, torque_limits=torque_limits)
        found = envelope.floor_limited_acceleration[index]
        assert_allclose(found, expected, rtol=LP_RTOL)
        currents = envelope.floor_currents[index]
        assert np.all(np.abs(currents) <= I_MAX + LP_ATOL)
        # tau_i = k_j j_i - J_eq omega_i' (eq. 20), F_i = tau_i / r.
        forces = (K_J * currents - J_EQ * matrix @ twist * found / RADIUS) / RADIUS
        assert np.all(np.abs(forces) <= mu * MASS * STANDARD_GRAVITY / 4.0 * (1 + 1e-9))
    assert np.all(envelope.floor_limited_acceleration
                  <= envelope.max_acceleration * (1.0 + LP_RTOL))


def test_a_slippery_floor_does_not_limit_when_mu_is_large():
    """With mu = 100 the floor carries everything: the motors' limit is back."""
    envelope = compute_envelope(make_params(), mu=100.0, directions=8)
    assert_allclose(envelope.floor_limited_acceleration, envelope.max_acceleration,
                    rtol=LP_RTOL)
    assert envelope.acceleration_limited_by == ('current',) * 8


def test_static_load_shares_of_the_asymmetric_layout():
    """Front ±60°, rear ±135°, CM at the centre: N_f / N_r = -x_r / x_f by moments."""
    loads = wheel_loads(params_from_flat(layout_flat('asymmetric')), 'static')
    weight = MASS * STANDARD_GRAVITY
    front, rear = DISTANCE * math.cos(math.radians(60.0)), DISTANCE * math.cos(
        math.radians(135.0))
    front_load = weight / 2.0 * -rear / (front - rear)
    assert_allclose(loads, [front_load, weight / 2 - front_load, weight / 2 - front_load,
                            front_load], rtol=1e-12)
    assert front_load / (weight / 4.0) == pytest.approx(1.17, abs=5e-3)


def test_static_load_shares_of_three_wheels_with_a_cm_offset():
    """Three wheels are statically determinate: the 3x3 equilibrium solved directly."""
    offset = (0.015, -0.01)
    params = angle_params([0.0, 120.0, 240.0], **{'robot.com_offset': list(offset)})
    angles = np.radians([0.0, 120.0, 240.0])
    equilibrium = np.vstack((np.ones(3), DISTANCE * np.cos(angles), DISTANCE * np.sin(angles)))
    weight = MASS * STANDARD_GRAVITY
    expected = np.linalg.solve(equilibrium, weight * np.array([1.0, *offset]))
    assert_allclose(wheel_loads(params, 'static'), expected, rtol=1e-12)
    assert_allclose(wheel_loads(params, 'equal'), weight / 3.0, rtol=1e-12)


def test_static_load_shares_reject_a_cm_outside_the_wheels():
    """A centre of mass beyond the wheels would tip the robot over: one clear error."""
    params = make_params(**{'robot.com_offset': [0.2, 0.0]})
    with pytest.raises(ValueError, match='tips over'):
        wheel_loads(params, 'static')
    with pytest.raises(ValueError, match='load_share must be one of'):
        wheel_loads(params, 'uneven')


# -- API -------------------------------------------------------------------------------------

def test_envelope_is_frozen_and_json_ready():
    """The result is immutable, and as_dict() holds plain values only."""
    envelope = compute_envelope(make_params(), mu=0.8, directions=6)
    with pytest.raises(Exception):
        envelope.mu = 1.0
    with pytest.raises(ValueError):
        envelope.max_acceleration[0] = 0.0
    figures = json.loads(json.dumps(envelope.as_dict()))
    assert_allclose(figures['directions_deg'], [0, 60, 120, 180, 240, 300], atol=1e-12)
    assert len(figures['currents']) == 6 and len(figures['currents'][0]) == 4
    without = compute_envelope(make_params(), directions=6).as_dict()
    assert without['mu'] is None and without['floor_limited_acceleration'] is None


def test_many_directions_are_fast_enough_for_a_sweep():
    """72 directions with the floor limit: well under the 0.2 s a sweep can afford."""
    params = params_from_flat(layout_flat('asymmetric'))
    compute_envelope(params, mu=0.8)
    start = time.perf_counter()
    for _ in range(5):
        compute_envelope(params, mu=0.8, directions=72)
    assert (time.perf_counter() - start) / 5 < 0.2


@pytest.mark.parametrize('mu', [0.0, -0.5, math.nan, math.inf, '0.8', True])
def test_compute_envelope_rejects_a_bad_mu(mu):
    """A mu that is not a finite number > 0 is refused."""
    with pytest.raises(ValueError, match='mu must be a finite number > 0'):
        compute_envelope(make_params(), mu=mu)


@pytest.mark.parametrize('directions', [0, -3, [], [0.0, math.nan]])
def test_compute_envelope_rejects_bad_directions(directions):
    """Directions are a count >= 1 or finite angles."""
    with pytest.raises(ValueError, match='directions'):
        compute_envelope(make_params(), directions=directions)


def test_direction_angles_and_the_lp_accept_one_direction():
    """direction_angles(4) is every 90°; max_accelerations takes a single twist row."""
    assert_allclose(np.degrees(direction_angles(4)), [0.0, 90.0, 180.0, 270.0], atol=1e-12)
    model = OmniModel(make_params())
    value, currents = max_accelerations(model, np.array([1.0, 0.0, 0.0]), current_bound=I_MAX)
    assert value.shape == (1,) and currents.shape == (1, 4)


# -- the command line ------------------------------------------------------------------------

def test_cli_table_of_the_report_config():
    """The table lists every 15°, the forward figures, the floor column and rotation."""
    result = run_cli('envelope', '--config', REPORT_CONFIG, '--mu', '0.8')
    assert result.returncode == 0, result.stderr
    assert result.stderr == ''
    lines = result.stdout.splitlines()
    rows = [line for line in lines if line[:9].strip().replace('.', '').isdigit()]
    assert len(rows) == 24
    forward = rows[0].split()
    assert forward[:2] == ['0.0', 'forward']
    assert float(forward[2]) == pytest.approx(19.54, abs=0.005)
    assert float(forward[4]) == pytest.approx(0.8 * STANDARD_GRAVITY * HALF, abs=0.005)
    assert float(forward[5]) == pytest.approx(WHEEL_TOP * RADIUS / HALF, abs=0.005)
    assert forward[-1] == 'floor'
    assert any(line.startswith('rotation:') for line in lines)
    assert 'mu = 0.8' in result.stdout


def test_cli_json_and_plot_of_the_asymmetric_config(tmp_path):
    """--json is one object with the figures; --plot writes a readable PNG."""
    plot = tmp_path / 'envelope.png'
    result = run_cli('envelope', '--config', ASYMMETRIC_CONFIG, '--mu', '0.8', '--json',
                     '--step', '30', '--plot', str(plot))
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    for key in ('directions_deg', 'max_acceleration', 'pattern_acceleration',
                'floor_limited_acceleration', 'top_speed', 'acceleration_limited_by',
                'max_angular_acceleration', 'floor_limited_angular_acceleration',
                'top_angular_speed', 'currents', 'wheel_loads', 'mu', 'load_share',
                'current_limit', 'wheel_speed_limit', 'controller_limits', 'units', 'config',
                'plot'):
        assert key in figures, key
    assert_allclose(figures['directions_deg'], np.arange(0.0, 360.0, 30.0), atol=1e-9)
    envelope = compute_envelope(load_params(ASYMMETRIC_CONFIG), mu=0.8,
                                directions=np.radians(np.arange(0.0, 360.0, 30.0)))
    assert_allclose(figures['max_acceleration'], envelope.max_acceleration, rtol=1e-12)
    assert_allclose(figures['top_speed'][0], WHEEL_TOP * RADIUS / math.sin(math.radians(60)),
                    rtol=1e-12)
    assert figures['mu'] == 0.8 and figures['plot'] == str(plot)
    with open(plot, 'rb') as stream:
        assert stream.read(8) == b'\x89PNG\r\n\x1a\n'
    image = matplotlib.image.imread(str(plot))
    assert image.shape[0] >= 600 and image.shape[1] >= 1000
    assert image[..., :3].std() > 0.05                      # not a blank canvas


def test_cli_plot_without_mu(tmp_path):
    """Without --mu the plot and the table have no floor figures."""
    plot = tmp_path / 'report.png'
    result = run_cli('envelope', '--config', REPORT_CONFIG, '--plot', str(plot))
    assert result.returncode == 0, result.stderr
    assert 'floor' not in result.stdout.split('accel limited by')[1]
    assert matplotlib.image.imread(str(plot)).shape[2] in (3, 4)


@pytest.mark.parametrize('arguments, message', [
    (['--mu', '0'], 'argument --mu: must be a finite number > 0'),
    (['--mu', '-0.8'], 'argument --mu: must be a finite number > 0'),
    (['--mu', 'nan'], 'argument --mu: must be a finite number > 0'),
    (['--mu', 'inf'], 'argument --mu: must be a finite number > 0'),
    (['--mu', 'slippery'], 'argument --mu: must be a number'),
    (['--plot', '/nonexistent-folder/out.png'], 'argument --plot: must be in an existing'),
    (['--plot', os.path.join(ROOT, 'setup.py', 'out.png')],
     'argument --plot: must be in an existing'),
    (['--plot', os.path.join(ROOT, 'config')], 'argument --plot: must be a file name ending'),
    (['--plot', 'out.pdf'], 'argument --plot: must be a file name ending in .png'),
    (['--step', '0'], 'argument --step: must be a finite number > 0'),
    (['--step', '120'], 'argument --step: must be at most 90 deg'),
    (['--load-share', 'uneven'], 'argument --load-share: invalid choice'),
])
def test_cli_bad_input_is_one_line_and_exit_2(arguments, message):
    """Each invalid argument stops before any work: exit 2, one line on stderr, no output."""
    result = run_cli('envelope', '--config', REPORT_CONFIG, *arguments)
    assert result.returncode == 2
    assert result.stdout == ''
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith('ssl_omni: error: ')
    assert message in lines[0]


def test_cli_plot_to_a_directory_named_png(tmp_path):
    """A directory whose name ends in .png is not a file."""
    folder = tmp_path / 'figure.png'
    folder.mkdir()
    result = run_cli('envelope', '--config', REPORT_CONFIG, '--plot', str(folder))
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        f"ssl_omni: error: argument --plot: must be a file, not a directory: '{folder}'"]


@pytest.mark.skipif(os.geteuid() == 0, reason='root may write into a read-only directory')
def test_cli_plot_into_a_read_only_directory(tmp_path):
    """A directory without write permission is refused up front."""
    folder = tmp_path / 'locked'
    folder.mkdir()
    folder.chmod(0o500)
    try:
        result = run_cli('envelope', '--config', REPORT_CONFIG, '--plot',
                         str(folder / 'out.png'))
    finally:
        folder.chmod(0o700)
    assert result.returncode == 2
    assert 'argument --plot: must be writable' in result.stderr
    assert len(result.stderr.splitlines()) == 1


def test_cli_missing_config_and_missing_mu_value(tmp_path):
    """A missing --config file and a --mu without value are one-line exit-2 errors too."""
    missing = run_cli('envelope', '--config', str(tmp_path / 'none.yaml'))
    assert missing.returncode == 2
    lines = missing.stderr.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("ssl_omni: error: parameter '--config' must name an existing")
    no_value = run_cli('envelope', '--config', REPORT_CONFIG, '--mu')
    assert no_value.returncode == 2
    assert len(no_value.stderr.splitlines()) == 1
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize('layout', ['report', 'asymmetric'])
def test_floor_limit_with_load_transfer_is_the_floor_models(layout):
    """
    In 16 directions the envelope's floor limit is the FloorModel's best split.

    One is an LP over currents with the wheels' inertia in, the other an LP over forces (what
    the controller uses).
    """
    from ssl_omni_control.model.floor import FloorModel

    params = params_from_flat(layout_flat(layout, **{'robot.com_offset': [0.006, -0.004]}))
    angles = direction_angles(16)
    envelope = compute_envelope(params, mu=0.8, directions=angles, load_share='transfer')
    model = OmniModel(params)
    floor = FloorModel(model)
    big = 50.0          # asked far beyond the floor: the scale gives the limit
    for angle, limit in zip(angles, envelope.floor_limited_acceleration):
        wanted = model.D @ (big * np.array([math.cos(angle), math.sin(angle), 0.0]))
        best = big * floor.traction_scale(wanted, np.zeros(3), vectoring=True)
        assert limit == pytest.approx(best, rel=1e-6), math.degrees(angle)
    static = compute_envelope(params, mu=0.8, directions=angles, load_share='static')
    change = envelope.floor_limited_acceleration / static.floor_limited_acceleration - 1.0
    if layout == 'asymmetric':
        # Load transfer moves the limit by up to a fifth: front wheels unloaded forward.
        assert np.max(np.abs(change)) > 0.05
    else:
        # The square layout's best split moves force with the load: the limit stays.
        assert np.max(np.abs(change)) < 1e-6
