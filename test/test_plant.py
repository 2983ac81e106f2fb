"""
Tests of the simulated plant (ssl_omni_sim.plant.omni_plant) against independent oracles.

Every oracle is built here from the raw parameters, not from ssl_omni_control.model.dynamics: the
closed form of eq. (26) with scipy.linalg.expm, the supply-limited steady state of eq. (25), a
tightly solved ODE of the driver law (with the energy integrals), the body-space Newton-Euler
equations of MODEL_NOTES E3, and the circle of a constant twist.
"""

import math
import os
from types import SimpleNamespace

import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.schema import read_params_file
from ssl_omni_sim.plant.omni_plant import OmniPlant, PlantInputError
from ssl_omni_sim.studies.config import params_from_flat

CONFIG = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'config',
                      'itandroids_ss.yaml')

LAYOUTS = {
    'report': {},
    'asymmetric': {'robot.wheel_angles_deg': [60.0, 135.0, 225.0, 300.0]},
    'three_wheel': {'robot.wheel_angles_deg': [0.0, 120.0, 240.0],
                    'robot.wheel_betas_deg': [0.0, 0.0, 0.0], 'robot.wheel_distance': 0.09,
                    'robot.mass': 3.1},
    'skewed': {'robot.wheel_angles_deg': [50.0, 130.0, 230.0, 310.0],
               'robot.wheel_betas_deg': [5.0, -5.0, 10.0, -10.0],
               'robot.wheel_distance': None,
               'robot.wheel_distances': [0.080, 0.085, 0.078, 0.082],
               'robot.com_offset': [0.01, -0.006]},
}

#: No viscous friction anywhere: B_eq = 0.
FRICTIONLESS = {'motor.viscous_friction': 0.0, 'wheel.viscous_friction': 0.0}

#: A command sequence [(duration s, currents A)] that drives wheels into the supply limit
#: (full speed forward) and, by the coupling, out of it again while their command is held.
SWITCHING_SEGMENTS = [(0.5, [-5.0, -5.0, 5.0, 5.0]), (0.3, [5.0, 5.0, 5.0, 5.0]),
                      (0.2, [-5.0, 5.0, -5.0, 5.0]), (0.2, [0.0, 0.0, 0.0, 0.0])]


def make_params(layout: str = 'report', **overrides):
    """
    Return validated parameters of the default file, a layout and dotted ``overrides``.

    Pass dotted names as ``**{'plant.model': 'rigid_body'}``; None removes a key.
    """
    flat = read_params_file(CONFIG)
    flat.update(LAYOUTS[layout])
    flat.update(overrides)
    rate = flat.get('plant.rate_hz', 1000.0)
    flat.setdefault('plant.odom_rate_hz', min(rate, 100.0))
    return params_from_flat({name: value for name, value in flat.items() if value is not None})


def reference(params) -> SimpleNamespace:
    """Return the model's matrices computed from the raw parameters (eqs. 2, 10-21, 25)."""
    robot, motor, wheel = params.robot, params.motor, params.wheel
    alpha, beta = np.array(robot.wheel_angles), np.array(robot.wheel_betas)
    distance = np.array(robot.wheel_distances)
    matrix = np.column_stack([-np.sin(alpha + beta), np.cos(alpha + beta),
                              distance * np.cos(beta)])
    pinv = np.linalg.pinv(matrix)
    mass, (x_cm, y_cm) = robot.mass, robot.com_offset
    body = np.array([[mass, 0.0, -mass * y_cm], [0.0, mass, mass * x_cm],
                     [-mass * y_cm, mass * x_cm, robot.inertia + mass * (x_cm ** 2 + y_cm ** 2)]])
    gear, eta, torque = motor.gear_ratio, motor.gear_efficiency, motor.torque_constant
    radius = robot.wheel_radius
    j_eq = gear ** 2 * eta * motor.rotor_inertia + wheel.inertia
    b_eq = gear ** 2 * eta * motor.viscous_friction + wheel.viscous_friction
    count = len(alpha)
    inertia = radius ** 2 * pinv.T @ body @ pinv + j_eq * np.eye(count)
    return SimpleNamespace(
        n=count, M=matrix, M_pinv=pinv, D=body, H=inertia, r=radius, J_eq=j_eq, B_eq=b_eq,
        k_j=gear * eta * torque, emf=torque * gear, R=motor.resistance,
        V_s=motor.supply_voltage, I_max=motor.max_current, eta=eta, mass=mass, x_cm=x_cm,
        y_cm=y_cm, C_v=b_eq + gear ** 2 * eta * torque ** 2 / motor.resistance,
        k_v=gear * eta * torque / motor.resistance,
        P=np.eye(count) - matrix @ pinv)


def velocity_product(ref: SimpleNamespace, twist: np.ndarray) -> np.ndarray:
    """Return c(v_r) of MODEL_NOTES E3 [N, N, N*m]."""
    v, v_n, omega = twist
    m, x_cm, y_cm = ref.mass, ref.x_cm, ref.y_cm
    return np.array([-m * omega * (v_n + omega * x_cm), m * omega * (v - omega * y_cm),
                     m * omega * (x_cm * v + y_cm * v_n)])


def driver_currents(ref: SimpleNamespace, command, speeds, limited: bool) -> np.ndarray:
    """Return the current a real driver applies: clamped, then supply-limited (E2)."""
    current = np.clip(command, -ref.I_max, ref.I_max)
    if not limited:
        return current
    voltage = np.clip(ref.R * current + ref.emf * speeds, -ref.V_s, ref.V_s)
    return (voltage - ref.emf * speeds) / ref.R


def solve_wheel_ode(ref: SimpleNamespace, segments, times, *, rigid: bool = False,
                    limited: bool = True, initial=None, coulomb_torque: float = 0.0,
                    coulomb_speed: float = 1.0) -> np.ndarray:
    """
    Integrate eq. (21) with the driver law, tightly; rows of [omega, theta, energies].

    The energies are electrical ``∫ V j``, copper ``∫ R j²`` and friction ``∫ B_eq omega²``
    (plus the dry friction's ``∫ T_c omega tanh(omega / coulomb_speed)``, when
    ``coulomb_torque`` is given). ``times`` are the sample times [s]; the command changes at
    the segment boundaries. ``initial``: omega_w at t = 0 (default rest).
    """
    n = ref.n

    def rhs(_, state, command):
        speeds = state[:n]
        current = driver_currents(ref, command, speeds, limited)
        dry = coulomb_torque * np.tanh(speeds / coulomb_speed)
        torque = ref.k_j * current - ref.B_eq * speeds - dry
        if rigid:
            twist = ref.r * ref.M_pinv @ speeds
            torque = torque - ref.r * ref.M_pinv.T @ velocity_product(ref, twist)
        voltage = ref.R * current + ref.emf * speeds
        powers = [voltage @ current, ref.R * current @ current,
                  ref.B_eq * speeds @ speeds + speeds @ dry]
        return np.concatenate([np.linalg.solve(ref.H, torque), speeds, powers])

    rows, state, start = [], np.zeros(2 * n + 3), 0.0
    if initial is not None:
        state[:n] = initial
    times = np.asarray(times)
    for duration, command in segments:
        end = start + duration
        inside = times[(times > start + 1e-12) & (times <= end + 1e-12)]
        solution = solve_ivp(rhs, (start, end), state, method='DOP853', rtol=1e-13,
                             atol=1e-12, dense_output=True, args=(np.array(command),))
        rows.extend(solution.sol(t) for t in inside)
        state, start = solution.y[:, -1], end
    return np.array(rows)


def angle_series(state: np.ndarray, forcing: np.ndarray, time: float) -> np.ndarray:
    """Return ∫₀ᵗ omega = Σ A^k t^(k+2) / (k+2)! B j: A⁻¹(omega - t B j) would cancel."""
    term = forcing * time ** 2 / 2.0
    total = term.copy()
    for k in range(1, 40):
        term = state @ term * time / (k + 2)
        total += term
    return total


def run(plant: OmniPlant, segments) -> list:
    """Command and step the plant through ``segments``; return every sample."""
    samples = []
    for duration, command in segments:
        for _ in range(round(duration / plant.period)):
            plant.command(command)
            samples.append(plant.step())
    return samples


def circle(twist, time: np.ndarray) -> np.ndarray:
    """Return the poses [x, y, psi] of a constant body twist from the origin (rows)."""
    v, v_n, omega = twist
    turn = omega * time
    x = (v * np.sin(turn) - v_n * (1.0 - np.cos(turn))) / omega
    y = (v * (1.0 - np.cos(turn)) + v_n * np.sin(turn)) / omega
    return np.column_stack([x, y, np.remainder(turn + np.pi, 2.0 * np.pi) - np.pi])


def assert_poses_close(actual, expected, atol: float):
    """Compare poses with the heading difference wrapped to [-pi, pi]."""
    actual, expected = np.atleast_2d(actual), np.atleast_2d(expected)
    assert_allclose(actual[:, :2], expected[:, :2], rtol=0.0, atol=atol)
    heading = np.remainder(actual[:, 2] - expected[:, 2] + np.pi, 2.0 * np.pi) - np.pi
    assert_allclose(heading, 0.0, rtol=0.0, atol=atol)


# -- eq. (21)/(26): the current-driven response at any step size ---------------------------

@pytest.mark.parametrize('driver', ['ideal_current', 'voltage_limited'])
@pytest.mark.parametrize('rate', [1000.0, 100.0, 37.0])
@pytest.mark.parametrize('layout', ['report', 'asymmetric', 'three_wheel'])
def test_current_step_response_is_the_closed_form_of_eq_26(layout, rate, driver):
    """omega(t) = A⁻¹(e^{At} - I) B j and theta(t) = ∫omega, exactly, at any step size."""
    params = make_params(layout, **{'plant.rate_hz': rate, 'plant.driver': driver})
    ref = reference(params)
    command = np.array([1.0, -0.5, 0.3, 2.0])[:ref.n]
    state = -np.linalg.solve(ref.H, ref.B_eq * np.eye(ref.n))      # A of eq. (26)
    forcing = ref.k_j * np.linalg.solve(ref.H, command)             # B j
    plant = OmniPlant(params)
    samples = run(plant, [(0.3, command)])
    previous_angles = np.zeros(ref.n)
    for sample in samples:
        t = sample.time
        speeds = np.linalg.solve(state, (expm(state * t) - np.eye(ref.n)) @ forcing)
        angles = angle_series(state, forcing, t)
        assert_allclose(sample.wheel_speeds, speeds, rtol=1e-10, atol=1e-12)
        assert_allclose(sample.wheel_angles, angles, rtol=1e-10, atol=1e-13)
        assert_allclose(sample.applied_currents, command, rtol=1e-12, atol=1e-12)
        mean_voltage = ref.R * command + ref.emf * (angles - previous_angles) * rate
        assert_allclose(sample.terminal_voltages, mean_voltage, rtol=1e-9, atol=1e-9)
        assert not sample.voltage_limited.any()
        previous_angles = angles
    assert samples[-1].time == pytest.approx(round(0.3 * rate) / rate, abs=1e-15)
    assert_allclose(samples[-1].body_twist, ref.r * ref.M_pinv @ samples[-1].wheel_speeds,
                    rtol=1e-12, atol=1e-14)


def test_command_is_clamped_to_the_current_limit():
    """The driver clamps each command to ±max_current, then follows eq. (21)."""
    params = make_params(**{'plant.driver': 'ideal_current'})
    ref = reference(params)
    plant = OmniPlant(params)
    command = np.array([7.0, -9.0, 0.5, 5.5])
    clamped = np.array([5.0, -5.0, 0.5, 5.0])
    sample = run(plant, [(0.05, command)])[-1]
    state = -ref.B_eq * np.linalg.inv(ref.H)
    expected = np.linalg.solve(state, (expm(state * sample.time) - np.eye(4))
                               @ (ref.k_j * np.linalg.solve(ref.H, clamped)))
    assert_allclose(sample.commanded_currents, clamped, rtol=0.0, atol=0.0)
    assert_allclose(sample.wheel_speeds, expected, rtol=1e-10)


# -- eq. (25): the supply limit --------------------------------------------------------------

@pytest.mark.parametrize('direction', [0, 1, 2], ids=['forward', 'left', 'rotation'])
@pytest.mark.parametrize('layout', ['report', 'asymmetric'])
def test_top_speed_is_the_supply_limited_steady_state_of_eq_25(layout, direction):
    """At full current every wheel ends voltage-limited: C_v omega = k_v V_s sign (eq. 25)."""
    params = make_params(layout)
    ref = reference(params)
    signs = np.sign(ref.M[:, direction])
    plant = OmniPlant(params)
    sample = run(plant, [(2.5, ref.I_max * signs)])[-1]
    # Steady state of eq. (25) with V = ±V_s: C_v is diagonal, so each wheel alone.
    top_speed = ref.k_v * ref.V_s / ref.C_v
    assert_allclose(sample.wheel_speeds, top_speed * signs, rtol=1e-9)
    assert sample.voltage_limited.all()
    assert_allclose(sample.terminal_voltages, ref.V_s * signs, rtol=1e-12)
    assert_allclose(sample.applied_currents,
                    (ref.V_s * signs - ref.emf * sample.wheel_speeds) / ref.R, rtol=0.0,
                    atol=1e-9)
    assert_allclose(sample.body_twist, ref.r * ref.M_pinv @ (top_speed * signs), rtol=1e-9,
                    atol=1e-9)
    assert sample.null_space_speed == pytest.approx(
        np.linalg.norm(ref.P @ (top_speed * signs)), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize('rate', [1000.0, 100.0, 10.0])
@pytest.mark.parametrize('model', ['seed', 'rigid_body'])
def test_mode_switches_inside_steps_follow_the_driver_law(model, rate):
    """Into and out of the supply limit, at any step size, as a tight ODE solution."""
    params = make_params(**{'plant.rate_hz': rate, 'plant.model': model})
    ref = reference(params)
    samples = run(OmniPlant(params), SWITCHING_SEGMENTS)
    times = [sample.time for sample in samples]
    expected = solve_wheel_ode(ref, SWITCHING_SEGMENTS, times, rigid=model == 'rigid_body')
    speeds = np.array([sample.wheel_speeds for sample in samples])
    angles = np.array([sample.wheel_angles for sample in samples])
    # seed: exact but for the oracle's own error (~1e-10); rigid_body: Lawson-RK4 at 1 ms
    # sub-steps, 2.5e-8 relative here at up to 48 rad/s of spin (fourth order: the error
    # falls 16 times per halving of the sub-step).
    speed_tolerance, angle_tolerance = (2e-9, 1e-10) if model == 'seed' else (1e-5, 2e-6)
    assert_allclose(speeds, expected[:, :4], rtol=0.0, atol=speed_tolerance)
    assert_allclose(angles, expected[:, 4:8], rtol=0.0, atol=angle_tolerance)
    # The same switches at every step size (the rigid body's spin changes its pattern).
    assert sum(sample.mode_switches for sample in samples) == {'seed': 5, 'rigid_body': 18}[model]
    # Each wheel's mode by the driver law at the start and the end of each step, with the
    # step's command: the driver switched inside steps, into the limit and out of it.
    commands = np.array([sample.commanded_currents for sample in samples])[1:]
    limited = np.array([sample.voltage_limited for sample in samples])[1:]
    at_start = np.abs(ref.R * commands + ref.emf * speeds[:-1]) > ref.V_s
    at_end = np.abs(ref.R * commands + ref.emf * speeds[1:]) > ref.V_s
    assert (~at_start & at_end).any()
    assert (at_start & ~at_end & limited).any()


@pytest.mark.parametrize('rate', [2.0, 1000.0])
def test_a_wheel_that_switches_three_times_in_one_long_step(rate):
    """Wheel 1 enters, leaves and re-enters the limit within one 0.5 s step; four wheels."""
    params = make_params(**{'plant.rate_hz': rate, 'plant.odom_rate_hz': rate})
    ref = reference(params)
    start = np.array([172.3, 8.4, -62.2, 244.3])       # wheel 4 starts above the supply
    command = [2.36, 1.29, -4.89, -3.05]
    plant = OmniPlant(params)
    plant.reset(wheel_speeds=start)
    samples = run(plant, [(0.5, command)])
    expected = solve_wheel_ode(ref, [(0.5, command)], [0.5], initial=start)[-1]
    assert_allclose(samples[-1].wheel_speeds, expected[:4], rtol=0.0, atol=2e-9)
    assert_allclose(samples[-1].wheel_angles, expected[4:8], rtol=0.0, atol=1e-10)
    assert sum(sample.mode_switches for sample in samples) == 5


def test_a_long_rigid_body_step_equals_its_one_millisecond_sub_steps():
    """One 1 s step with thirty driver switches is the same integration as 1000 steps."""
    start = np.array([170.7, -204.1, -112.9, -24.1])
    command = [-0.98, 0.51, 4.42, 1.58]
    final = {}
    for rate in (1.0, 1000.0):
        params = make_params(**{'plant.rate_hz': rate, 'plant.odom_rate_hz': rate / 10.0,
                                'plant.model': 'rigid_body'})
        plant = OmniPlant(params)
        plant.reset(wheel_speeds=start)
        samples = run(plant, [(1.0, command)])
        final[rate] = samples[-1].wheel_speeds
        assert sum(sample.mode_switches for sample in samples) == 30
    assert_allclose(final[1.0], final[1000.0], rtol=0.0, atol=1e-9)
    expected = solve_wheel_ode(reference(params), [(1.0, command)], [1.0], rigid=True,
                               initial=start)[-1]
    assert_allclose(final[1.0], expected[:4], rtol=0.0, atol=5e-5)   # spinning at 61 rad/s


# -- energy ------------------------------------------------------------------------------

@pytest.mark.parametrize('efficiency', [1.0, 0.9])
@pytest.mark.parametrize('model', ['seed', 'rigid_body'])
def test_energy_books_close_with_the_voltage_limit_active(model, efficiency):
    """Electrical = copper + friction + gear + ΔE_kin; each term as the tight ODE's."""
    params = make_params(**{'plant.model': model, 'motor.gear_efficiency': efficiency})
    ref = reference(params)
    plant = OmniPlant(params)
    samples = run(plant, SWITCHING_SEGMENTS)
    assert any(sample.voltage_limited.any() for sample in samples)
    expected = solve_wheel_ode(ref, SWITCHING_SEGMENTS, [s.time for s in samples],
                               rigid=model == 'rigid_body')
    books = np.array([[s.electrical_energy, s.copper_loss, s.friction_loss]
                      for s in samples])
    scale = books[:, 0].max()
    # seed: exact quadratic forms; rigid_body: RK4 weights on the stages (and its speeds).
    tolerance = 1e-10 if model == 'seed' else 1e-8
    assert_allclose(books, expected[:, 8:], rtol=0.0, atol=10.0 * tolerance * scale)
    for sample in samples:
        speeds = sample.wheel_speeds
        twist = ref.r * ref.M_pinv @ speeds
        kinetic = 0.5 * twist @ ref.D @ twist + 0.5 * ref.J_eq * speeds @ speeds
        assert sample.kinetic_energy == pytest.approx(kinetic, rel=1e-12, abs=1e-15)
        assert sample.gear_loss == pytest.approx(
            (1.0 - efficiency) * (sample.electrical_energy - sample.copper_loss), abs=1e-12)
        balance = (sample.electrical_energy - sample.copper_loss - sample.friction_loss
                   - sample.gear_loss - (kinetic - plant.initial_kinetic_energy))
        assert abs(balance) <= tolerance * scale
    if efficiency == 1.0:
        assert samples[-1].gear_loss == 0.0


# -- the pose ------------------------------------------------------------------------------

@pytest.mark.parametrize('rate', [1000.0, 100.0])
@pytest.mark.parametrize('driver', ['ideal_current', 'voltage_limited'])
@pytest.mark.parametrize('model', ['seed', 'rigid_body'])
def test_constant_twist_drives_the_exact_circle(model, driver, rate):
    """Steady feedforward currents hold a twist; the pose is the analytic circle."""
    params = make_params('skewed', **{'plant.model': model, 'plant.driver': driver,
                                      'plant.rate_hz': rate})
    ref = reference(params)
    twist = np.array([1.0, 0.5, 2.0])
    speeds = ref.M @ twist / ref.r
    torque = ref.B_eq * speeds
    if model == 'rigid_body':
        torque = torque + ref.r * ref.M_pinv.T @ velocity_product(ref, twist)
    plant = OmniPlant(params)
    plant.reset(twist=twist)
    samples = run(plant, [(2.0, torque / ref.k_j)])
    poses = np.array([sample.pose for sample in samples])
    assert_poses_close(poses, circle(twist, np.array([s.time for s in samples])), atol=1e-9)
    assert_allclose(samples[-1].body_twist, twist, rtol=1e-10)
    assert not any(sample.voltage_limited.any() for sample in samples)


@pytest.mark.parametrize('integrator, rate, tolerance', [
    ('exact', 1000.0, 1e-10), ('exact', 100.0, 1e-7),
    ('general', 1000.0, 1e-10), ('general', 100.0, 1e-10),
])
def test_pose_of_a_varying_twist_is_fourth_order(integrator, rate, tolerance):
    """
    Accelerating while turning: the SE(2) update against a tight kinematic ODE.

    The exact integrator moves the pose on one arc per step (fourth order in the step); the
    general one on one arc per 1 ms sub-step, so at 100 Hz it keeps the 1 kHz accuracy.
    """
    params = make_params('asymmetric', **{'plant.driver': 'ideal_current',
                                          'plant.rate_hz': rate})
    ref = reference(params)
    command = np.array([2.0, -1.0, 3.0, 0.5])
    state = -ref.B_eq * np.linalg.inv(ref.H)
    forcing = ref.k_j * np.linalg.solve(ref.H, command)

    def kinematics(t, pose):
        speeds = np.linalg.solve(state, (expm(state * t) - np.eye(4)) @ forcing)
        v, v_n, omega = ref.r * ref.M_pinv @ speeds
        cos, sin = math.cos(pose[2]), math.sin(pose[2])
        return [cos * v - sin * v_n, sin * v + cos * v_n, omega]

    samples = run(OmniPlant(params, integrator=integrator), [(0.5, command)])
    expected = solve_ivp(kinematics, (0.0, 0.5), [0.0, 0.0, 0.0], method='DOP853',
                         rtol=1e-12, atol=1e-13).y[:, -1]
    assert_poses_close(samples[-1].pose, expected, atol=tolerance)


# -- MODEL_NOTES E3: seed versus rigid_body ----------------------------------------------------

def test_seed_model_coasting_keeps_its_body_twist():
    """Seed model, no friction, no current: the body-frame twist stays, the path is a circle."""
    params = make_params(**FRICTIONLESS)
    plant = OmniPlant(params)
    twist = np.array([1.0, 0.0, 10.0])
    plant.reset(twist=twist)
    samples = [plant.step() for _ in range(1000)]
    assert all(sample.watchdog_tripped for sample in samples)
    assert_allclose(samples[-1].body_twist, twist, rtol=1e-12, atol=1e-12)
    assert_poses_close(np.array([s.pose for s in samples]),
                       circle(twist, np.array([s.time for s in samples])), atol=1e-9)


def test_rigid_body_coasting_keeps_world_frame_momentum():
    """
    rigid_body, no friction, spin inertia of the wheels ~0: v_cm in odom stays (E3).

    With J_eq → 0 the body is a free rigid body: the centre of mass moves on a straight line
    at constant velocity while the robot spins about it. (J_eq = 1e-11 turns the velocity by
    about ω J' / m · t ~ 1e-7 rad in the second; see the next test.)
    """
    params = make_params(**FRICTIONLESS, **{'plant.model': 'rigid_body',
                                            'motor.rotor_inertia': 0.0, 'wheel.inertia': 1e-11,
                                            'robot.com_offset': [0.02, -0.01]})
    ref = reference(params)
    plant = OmniPlant(params)
    twist = np.array([1.0, 0.3, 10.0])
    plant.reset(twist=twist)

    def centre_of_mass(pose, body_twist):
        v, v_n, omega = body_twist
        cos, sin = math.cos(pose[2]), math.sin(pose[2])
        rotate = np.array([[cos, -sin], [sin, cos]])
        position = pose[:2] + rotate @ [ref.x_cm, ref.y_cm]
        velocity = rotate @ [v - omega * ref.y_cm, v_n + omega * ref.x_cm]
        return position, velocity

    start_position, start_velocity = centre_of_mass(np.zeros(3), twist)
    for _ in range(1000):
        sample = plant.step()
    position, velocity = centre_of_mass(sample.pose, sample.body_twist)
    assert_allclose(velocity, start_velocity, rtol=0.0, atol=1e-6)
    assert_allclose(position, start_position + sample.time * start_velocity, rtol=0.0,
                    atol=1e-6)
    assert sample.body_twist[2] == pytest.approx(twist[2], rel=1e-6)
    # The seed model would have turned the velocity with the body by 10 rad.
    assert abs(sample.body_twist[0] - twist[0]) > 0.1


def test_rigid_body_coasting_with_wheel_inertia_turns_the_velocity_slowly():
    """
    rigid_body, no friction: the wheels' J_eq turns the odom velocity at ω J'/(m + J').

    For the symmetric layout MᵀM = diag(2, 2, 4 l²), so with the CM at the reference point the
    body-space model of E3 is (m + J') v̇ = -m ω J v, J' = 2 J_eq / r², ω constant: the speed
    stays and the velocity in odom turns at ω J' / (m + J') instead of ω (seed model).
    """
    params = make_params(**FRICTIONLESS, **{'plant.model': 'rigid_body'})
    ref = reference(params)
    plant = OmniPlant(params)
    twist = np.array([1.0, 0.0, 10.0])
    plant.reset(twist=twist)
    samples = [plant.step() for _ in range(1000)]
    sample = samples[-1]
    added_mass = 2.0 * ref.J_eq / ref.r ** 2
    heading_rate = twist[2] * added_mass / (ref.mass + added_mass)
    v, v_n, omega = sample.body_twist
    course = sample.pose[2] + math.atan2(v_n, v)
    assert math.remainder(course - heading_rate * sample.time, 2 * math.pi) == pytest.approx(
        0.0, abs=1e-9)
    assert math.hypot(v, v_n) == pytest.approx(1.0, rel=1e-10)
    assert omega == pytest.approx(twist[2], rel=1e-10)
    kinetic = [s.kinetic_energy for s in samples]
    assert_allclose(kinetic, plant.initial_kinetic_energy, rtol=1e-10)


def test_seed_and_rigid_body_differ_by_tens_of_centimetres_at_20_rad_s():
    """MODEL_NOTES E3: coasting at 1 m/s while spinning at 20 rad/s, after one second."""
    final = {}
    for model in ('seed', 'rigid_body'):
        plant = OmniPlant(make_params(**{'plant.model': model}))
        plant.reset(twist=[1.0, 0.0, 20.0])
        for _ in range(1000):
            sample = plant.step()
        final[model] = sample.pose
    assert 0.1 < np.hypot(*(final['seed'][:2] - final['rigid_body'][:2])) < 1.0


def test_rigid_body_matches_newton_euler_and_converges_at_fourth_order():
    """
    Skewed layout, CM offset: body twist and pose as the body-space model of E3.

    ``(D + J_eq/r² MᵀM) v̇ + c(v) + B_eq/r² MᵀM v = (k_j/r) Mᵀ j``, solved tightly; the plant's
    error falls ~16 times per halving of the sub-step. The null-space wheel speed follows
    ``J_eq ω̇ + B_eq ω = k_j P j`` on its own (P2).
    """
    ref = reference(make_params('skewed'))
    command = np.array([1.0, -0.8, -0.9, 0.6])     # ends near [-1.3, -0.9, -6.7]
    gram = ref.M.T @ ref.M
    mass_matrix = ref.D + ref.J_eq / ref.r ** 2 * gram

    def body_space(_, state):
        twist, heading = state[:3], state[5]
        acceleration = np.linalg.solve(mass_matrix, ref.k_j / ref.r * ref.M.T @ command
                                       - velocity_product(ref, twist)
                                       - ref.B_eq / ref.r ** 2 * gram @ twist)
        cos, sin = math.cos(heading), math.sin(heading)
        return np.concatenate([acceleration, [cos * twist[0] - sin * twist[1],
                                              sin * twist[0] + cos * twist[1], twist[2]]])

    duration = 1.0
    expected = solve_ivp(body_space, (0.0, duration), np.zeros(6), method='DOP853',
                         rtol=1e-13, atol=1e-13).y[:, -1]
    errors = []
    for rate, substep in ((1000.0, 1e-3), (50.0, 0.02), (50.0, 0.01), (50.0, 0.005)):
        params = make_params('skewed', **{'plant.model': 'rigid_body', 'plant.rate_hz': rate,
                                          'plant.driver': 'ideal_current'})
        sample = run(OmniPlant(params, max_substep=substep), [(duration, command)])[-1]
        errors.append(np.abs(sample.body_twist - expected[:3]).max())
        if rate == 1000.0:
            assert_allclose(sample.body_twist, expected[:3], rtol=0.0, atol=1e-10)
            assert_poses_close(sample.pose, expected[3:], atol=1e-10)
            null_speed = np.linalg.norm(ref.P @ command) * ref.k_j / ref.B_eq * (
                1.0 - math.exp(-ref.B_eq * duration / ref.J_eq))
            assert sample.null_space_speed == pytest.approx(null_speed, rel=1e-9)
    assert errors[1] / errors[2] > 12.0 and errors[2] / errors[3] > 12.0
    assert errors[3] < 1e-7


# -- P2: the null space ------------------------------------------------------------------------

def test_null_space_speed_is_reported_and_moves_no_body():
    """Wheels fighting each other, [1, -1, 1, -1]: no twist, |P ω| decays with J_eq, B_eq."""
    params = make_params()
    ref = reference(params)
    speeds = 20.0 * np.array([1.0, -1.0, 1.0, -1.0])
    assert_allclose(ref.P @ speeds, speeds, atol=1e-12)
    plant = OmniPlant(params)
    plant.reset(wheel_speeds=speeds)
    samples = [plant.step() for _ in range(200)]
    for sample in samples:
        decay = math.exp(-ref.B_eq * sample.time / ref.J_eq)
        assert sample.null_space_speed == pytest.approx(40.0 * decay, rel=1e-10)
        assert_allclose(sample.body_twist, 0.0, atol=1e-12)
    assert_allclose(samples[-1].pose, 0.0, atol=1e-12)


# -- watchdog, noise, inputs, reset ----------------------------------------------------------

@pytest.mark.parametrize('rate', [1000.0, 100.0])
def test_watchdog_zeroes_the_current_after_the_timeout_in_simulated_time(rate):
    """A command drives the steps that start within plant.command_timeout of it."""
    params = make_params(**{'plant.rate_hz': rate, 'plant.command_timeout': 0.1})
    plant = OmniPlant(params)
    first = plant.step()
    assert first.watchdog_tripped and not first.commanded_currents.any()
    command = [1.0, -1.0, 0.5, 2.0]
    plant.command(command)
    start = plant.time
    samples = [plant.step() for _ in range(round(0.2 * rate))]
    for sample in samples:
        started = sample.time - plant.period - start
        fresh = started < 0.1 - 1e-9
        assert sample.watchdog_tripped is not fresh
        assert_allclose(sample.commanded_currents, command if fresh else 0.0, atol=0.0)
        assert_allclose(sample.applied_currents, command if fresh else 0.0, atol=1e-12)
    assert sum(not sample.watchdog_tripped for sample in samples) == round(0.1 * rate)
    plant.command(command)
    assert not plant.step().watchdog_tripped


def test_a_refused_command_does_not_refresh_the_watchdog():
    """The last valid command stays in force until its own timeout."""
    plant = OmniPlant(make_params())
    plant.command([1.0, 1.0, 1.0, 1.0])
    for _ in range(50):
        plant.step()
    with pytest.raises(PlantInputError):
        plant.command([1.0, 1.0, math.nan, 1.0])
    samples = [plant.step() for _ in range(60)]
    assert [s.watchdog_tripped for s in samples] == [False] * 50 + [True] * 10
    assert_allclose(samples[0].commanded_currents, 1.0)


def test_encoder_noise_is_deterministic_and_only_on_the_measurement():
    """Same seed, same noise; the true state is that of the noise-free plant."""
    def measure(**overrides):
        plant = OmniPlant(make_params(**overrides))
        return run(plant, [(2.0, [1.0, -0.5, 0.3, 2.0])])

    clean = measure()
    noisy = measure(**{'plant.encoder_noise_std': 0.5, 'plant.noise_seed': 7})
    again = measure(**{'plant.encoder_noise_std': 0.5, 'plant.noise_seed': 7})
    other = measure(**{'plant.encoder_noise_std': 0.5, 'plant.noise_seed': 8})
    true = np.array([s.wheel_speeds for s in clean])
    measured = np.array([s.measured_wheel_speeds for s in noisy])
    assert_allclose(np.array([s.measured_wheel_speeds for s in clean]), true, atol=0.0)
    assert_allclose(np.array([s.wheel_speeds for s in noisy]), true, atol=0.0)
    assert_allclose(np.array([s.measured_wheel_speeds for s in again]), measured, atol=0.0)
    assert not np.allclose(np.array([s.measured_wheel_speeds for s in other]), measured)
    noise = measured - true
    assert abs(noise.mean()) < 0.05 and noise.std() == pytest.approx(0.5, rel=0.05)
    assert_allclose(np.array([s.pose for s in noisy]), np.array([s.pose for s in clean]),
                    atol=0.0)


BAD_COMMANDS = [
    ([1.0, 2.0, 3.0], 'shape'),
    ([1.0, 2.0, 3.0, 4.0, 5.0], 'shape'),
    ([[1.0, 2.0, 3.0, 4.0]], 'shape'),
    ([], 'shape'),
    (1.0, 'shape'),
    ([1.0, math.nan, 0.0, 0.0], 'finite'),
    ([1.0, 0.0, math.inf, 0.0], 'finite'),
    (np.array([0.0, 0.0, 0.0, -np.inf]), 'finite'),
    (['1', '2', '3', '4'], 'real numbers'),
    (None, 'real numbers'),
    ([1.0, None, 0.0, 0.0], 'real numbers'),
    ([1j, 0.0, 0.0, 0.0], 'real numbers'),
    (np.array([True, False, True, False]), 'real numbers'),
    ([[1.0, 2.0], [3.0]], 'sequence of 4 numbers|real numbers'),
]


@pytest.mark.parametrize('command, message', BAD_COMMANDS)
def test_a_bad_command_raises_and_changes_nothing(command, message):
    """Wrong length, non-finite or non-numeric: PlantInputError (a ValueError), no effect."""
    plant, twin = OmniPlant(make_params()), OmniPlant(make_params())
    for target in (plant, twin):
        target.command([0.5, -0.5, 1.0, 0.0])
        target.step()
    with pytest.raises(PlantInputError, match=message) as raised:
        plant.command(command)
    assert isinstance(raised.value, ValueError)
    for _ in range(3):
        assert_allclose(plant.step().wheel_speeds, twin.step().wheel_speeds, atol=0.0)
    assert plant.time == twin.time


@pytest.mark.parametrize('arguments, message', [
    ({'wheel_speeds': [1.0, 2.0]}, 'wheel_speeds must have shape'),
    ({'wheel_speeds': [1.0, 2.0, math.nan, 0.0]}, 'wheel_speeds must be finite'),
    ({'twist': [1.0, 2.0, 3.0, 4.0]}, 'twist must have shape'),
    ({'twist': [1.0, 0.0, 0.0], 'wheel_speeds': [0.0] * 4}, 'not both'),
    ({'wheel_angles': [0.0, 0.0, math.inf, 0.0]}, 'wheel_angles must be finite'),
    ({'pose': [0.0, 0.0]}, 'pose must have shape'),
])
def test_a_bad_reset_raises_and_changes_nothing(arguments, message):
    """reset() validates everything before it touches the state."""
    plant = OmniPlant(make_params())
    plant.reset(wheel_speeds=[1.0, 2.0, 3.0, 4.0], pose=[0.5, 0.2, 0.1])
    with pytest.raises(PlantInputError, match=message):
        plant.reset(**arguments)
    assert_allclose(plant.wheel_speeds, [1.0, 2.0, 3.0, 4.0])
    assert_allclose(plant.pose, [0.5, 0.2, 0.1])


def test_reset_restores_rest_at_the_origin_and_keeps_time_monotonic():
    """The physical state and the books restart; the time and the noise sequence do not."""
    plant = OmniPlant(make_params())
    run(plant, [(0.2, [1.0, 2.0, -1.0, 0.5])])
    time = plant.time
    plant.reset()
    assert plant.time == time
    assert_allclose(plant.wheel_speeds, 0.0, atol=0.0)
    assert_allclose(plant.wheel_angles, 0.0, atol=0.0)
    assert_allclose(plant.pose, 0.0, atol=0.0)
    sample = plant.step()
    assert sample.watchdog_tripped and sample.time > time
    assert sample.electrical_energy == 0.0 and sample.kinetic_energy == 0.0
    plant.reset(wheel_speeds=[1.0, 2.0, 3.0, 4.0], wheel_angles=[0.1, 0.2, 0.3, 0.4],
                pose=[1.0, -2.0, 7.0])
    assert_allclose(plant.wheel_speeds, [1.0, 2.0, 3.0, 4.0])
    assert_allclose(plant.wheel_angles, [0.1, 0.2, 0.3, 0.4])
    assert_allclose(plant.pose, [1.0, -2.0, 7.0 - 2.0 * math.pi])
    assert plant.initial_kinetic_energy > 0.0


def test_reset_returns_the_state_sample_with_zero_current():
    """reset() reports the new state: no step, zero command, the driver's output for it."""
    params = make_params()
    ref = reference(params)
    plant = OmniPlant(params)
    run(plant, [(0.05, [1.0, 1.0, 1.0, 1.0])])
    speeds = np.array([100.0, -200.0, 50.0, 0.0])
    sample = plant.reset(wheel_speeds=speeds, pose=[1.0, 2.0, 0.5])
    assert sample.time == plant.time and sample.watchdog_tripped
    assert_allclose(sample.wheel_speeds, speeds, atol=0.0)
    assert_allclose(sample.pose, [1.0, 2.0, 0.5], atol=0.0)
    assert_allclose(sample.body_twist, ref.r * ref.M_pinv @ speeds, rtol=1e-12)
    assert_allclose(sample.commanded_currents, 0.0, atol=0.0)
    voltages = np.clip(ref.emf * speeds, -ref.V_s, ref.V_s)     # wheel 2 above the supply
    assert_allclose(sample.terminal_voltages, voltages, rtol=1e-12)
    assert_allclose(sample.applied_currents, (voltages - ref.emf * speeds) / ref.R,
                    rtol=1e-12, atol=1e-12)
    assert sample.voltage_limited.tolist() == [False, True, False, False]
    assert sample.electrical_energy == 0.0
    assert sample.kinetic_energy == pytest.approx(0.5 * speeds @ ref.H @ speeds, rel=1e-12)


def test_update_params_changes_run_time_values_and_keeps_the_state():
    """Supply, current limit, noise and watchdog may change at run time; nothing else."""
    params = make_params()
    plant = OmniPlant(params)
    run(plant, [(0.1, [6.0, 6.0, 6.0, 6.0])])
    before = plant.step()
    assert_allclose(before.commanded_currents, 5.0)
    speeds, time = plant.wheel_speeds, plant.time
    changed = make_params(**{'motor.max_current': 3.0, 'motor.supply_voltage': 12.0,
                             'plant.command_timeout': 0.5, 'plant.encoder_noise_std': 0.1})
    plant.update_params(changed)
    assert plant.params == changed and plant.time == time
    assert_allclose(plant.wheel_speeds, speeds, atol=0.0)
    after = plant.step()
    assert_allclose(after.commanded_currents, 3.0)            # the command, clamped again
    assert not after.watchdog_tripped
    assert np.any(after.measured_wheel_speeds != after.wheel_speeds)
    sample = run(plant, [(2.0, [6.0, 6.0, 6.0, 6.0])])[-1]
    ref = reference(changed)
    assert_allclose(sample.wheel_speeds, ref.k_v * 12.0 / ref.C_v, rtol=1e-6)
    plant.update_params(params)                                # back: the request was 6 A
    assert_allclose(plant.step().commanded_currents, 5.0)
    for name, value in (('robot.mass', 3.0), ('motor.resistance', 1.0),
                        ('plant.model', 'rigid_body'), ('plant.noise_seed', 3)):
        with pytest.raises(PlantInputError, match='read-only at run time'):
            plant.update_params(make_params(**{name: value}))
        assert plant.params == params


def test_state_arrays_are_read_only():
    """Samples and properties cannot be used to change the plant's state."""
    plant = OmniPlant(make_params())
    plant.command([1.0, 1.0, 1.0, 1.0])
    sample = plant.step()
    for array in (sample.wheel_speeds, sample.wheel_angles, sample.applied_currents,
                  sample.body_twist, plant.wheel_speeds, plant.wheel_angles):
        with pytest.raises(ValueError):
            array[0] = 99.0


def test_model_must_belong_to_the_params():
    """A prebuilt OmniModel is accepted only for the same parameters."""
    params = make_params()
    OmniPlant(params, model=OmniModel(params))
    with pytest.raises(ValueError, match='same params'):
        OmniPlant(params, model=OmniModel(make_params(**{'robot.mass': 3.0})))
    with pytest.raises(ValueError, match='max_substep'):
        OmniPlant(params, max_substep=0.0)


@pytest.mark.parametrize('model, driver, integrator, expected', [
    ('seed', 'voltage_limited', 'auto', 'exact'),
    ('seed', 'ideal_current', 'auto', 'exact'),
    ('seed', 'voltage_limited', 'general', 'general'),
    ('rigid_body', 'voltage_limited', 'auto', 'general'),
    ('rigid_body', 'ideal_current', 'general', 'general'),
])
def test_auto_takes_the_exact_integrator_when_every_effect_is_linear(
        model, driver, integrator, expected):
    """'auto' is 'exact' for the seed model (linear per driver mode), 'general' otherwise."""
    plant = OmniPlant(make_params(**{'plant.model': model, 'plant.driver': driver}),
                      integrator=integrator)
    assert plant.integrator == expected
    assert plant.substep == pytest.approx(1e-3, rel=1e-12)


def test_an_integrator_that_does_not_apply_is_refused():
    """'exact' with the velocity-product term, or an unknown name: ValueError that says why."""
    with pytest.raises(ValueError, match="'exact' does not apply.*velocity product"):
        OmniPlant(make_params(**{'plant.model': 'rigid_body'}), integrator='exact')
    with pytest.raises(ValueError, match='integrator must be one of auto, general, exact'):
        OmniPlant(make_params(), integrator='rk4')


# -- the exact integrator: the general one's result, sooner ------------------------------------

SAMPLE_ARRAYS = ('wheel_speeds', 'measured_wheel_speeds', 'wheel_angles', 'commanded_currents',
                 'applied_currents', 'terminal_voltages', 'voltage_limited', 'body_twist',
                 'pose', 'slip_speeds', 'normal_loads', 'true_twist', 'true_pose')
#: Sample fields that are computed (the rest is exact: time, command, flags, counts).
COMPUTED_FIELDS = ('wheel_speeds', 'measured_wheel_speeds', 'wheel_angles', 'applied_currents',
                   'terminal_voltages', 'body_twist', 'pose', 'null_space_speed',
                   'electrical_energy', 'copper_loss', 'friction_loss', 'gear_loss',
                   'kinetic_energy', 'normal_loads')
ENERGY_FIELDS = ('electrical_energy', 'copper_loss', 'friction_loss')
#: The two integrators agree to this fraction of each field's scale over a whole run.
INTEGRATORS_AGREE = 1e-9


def _oracle_runs():
    """Yield (id, params, segments, reset) of the runs of this file's oracle tests (seed)."""
    command = [1.0, -0.5, 0.3, 2.0]
    for driver in ('ideal_current', 'voltage_limited'):
        for rate in (1000.0, 100.0, 37.0):
            for layout in ('report', 'asymmetric', 'three_wheel'):
                params = make_params(layout, **{'plant.rate_hz': rate, 'plant.driver': driver})
                yield (f'step-{layout}-{rate:g}-{driver}', params,
                       [(0.3, command[:params.robot.wheel_count])], {})
    for layout in ('report', 'asymmetric'):
        params = make_params(layout)
        signs = np.sign(reference(params).M)
        for direction in range(3):
            yield (f'top-speed-{layout}-{direction}', params, [(2.5, 5.0 * signs[:, direction])],
                   {})
    for rate in (1000.0, 100.0, 10.0):
        yield f'switching-{rate:g}', make_params(**{'plant.rate_hz': rate}), SWITCHING_SEGMENTS, {}
    for rate in (2.0, 1000.0):
        yield (f'three-switches-{rate:g}',
               make_params(**{'plant.rate_hz': rate, 'plant.odom_rate_hz': rate}),
               [(0.5, [2.36, 1.29, -4.89, -3.05])], {'wheel_speeds': [172.3, 8.4, -62.2, 244.3]})
    yield ('energy-efficiency-1', make_params(**{'motor.gear_efficiency': 1.0}),
           SWITCHING_SEGMENTS, {})
    for driver in ('ideal_current', 'voltage_limited'):
        for rate in (1000.0, 100.0):
            params = make_params('skewed', **{'plant.driver': driver, 'plant.rate_hz': rate})
            ref = reference(params)
            twist = np.array([1.0, 0.5, 2.0])
            yield (f'circle-{driver}-{rate:g}', params,
                   [(2.0, ref.B_eq * (ref.M @ twist / ref.r) / ref.k_j)], {'twist': twist})
    for rate in (1000.0, 100.0):
        yield (f'varying-twist-{rate:g}',
               make_params('asymmetric', **{'plant.driver': 'ideal_current',
                                            'plant.rate_hz': rate}),
               [(0.5, [2.0, -1.0, 3.0, 0.5])], {})
    yield ('coasting', make_params(**FRICTIONLESS), [(1.0, [0.0] * 4)],
           {'twist': [1.0, 0.0, 10.0]})
    yield ('null-space', make_params(), [(0.2, [0.0] * 4)],
           {'wheel_speeds': 20.0 * np.array([1.0, -1.0, 1.0, -1.0])})
    for layout in ('report', 'three_wheel', 'skewed'):
        for driver in ('voltage_limited', 'ideal_current'):
            params = make_params(layout, **{'plant.driver': driver,
                                            'plant.encoder_noise_std': 0.2, 'plant.noise_seed': 3})
            n = params.robot.wheel_count
            yield (f'noisy-switching-{layout}-{driver}', params,
                   [(duration, command[:n]) for duration, command in SWITCHING_SEGMENTS],
                   {'wheel_speeds': np.linspace(-30.0, 40.0, n), 'pose': [0.3, -0.2, 3.0]})


ORACLE_RUNS = [pytest.param(*run_[1:], id=run_[0]) for run_ in _oracle_runs()]


@pytest.mark.parametrize('params, segments, reset', ORACLE_RUNS)
def test_the_general_integrator_equals_the_exact_one_on_the_oracle_runs(
        params, segments, reset):
    """
    Seed model, both drivers, in and out of the supply limit: every field, to 1e-9 of its scale.

    Two fields are compared otherwise where the plant step is longer than the general
    integrator's 1 ms sub-step: the pose (the exact integrator moves it on one SE(2) arc per
    step, fourth order; the general one per sub-step: see the varying-twist test) and, for
    the 0.5 s steps of 2 Hz, the energy books (the exact integrator's Van Loan Gramian of a
    0.5 s stiff piece keeps ~1e-7 of them): the general integrator's against the tight ODE.
    """
    runs = {}
    for integrator in ('exact', 'general'):
        plant = OmniPlant(params, integrator=integrator)
        assert plant.integrator == integrator
        plant.reset(**reset)
        runs[integrator] = run(plant, segments)
    exact, general = runs['exact'], runs['general']
    long_steps = params.plant.rate_hz < 1000.0
    for mine, theirs in zip(general, exact):
        for name in ('time', 'commanded_currents', 'watchdog_tripped', 'voltage_limited',
                     'mode_switches'):
            assert np.array_equal(getattr(mine, name), getattr(theirs, name)), name
    for name in COMPUTED_FIELDS:
        if (name == 'pose' and long_steps) or (name in ENERGY_FIELDS + ('gear_loss',)
                                               and params.plant.rate_hz < 10.0):
            continue
        actual = np.array([getattr(sample, name) for sample in general])
        expected = np.array([getattr(sample, name) for sample in exact])
        if name == 'pose':
            actual[:, 2] = expected[:, 2] + np.remainder(actual[:, 2] - expected[:, 2] + np.pi,
                                                         2.0 * np.pi) - np.pi
        scale = max(1.0, np.abs(expected).max())
        assert_allclose(actual, expected, rtol=0.0, atol=INTEGRATORS_AGREE * scale,
                        err_msg=name)
    if params.plant.rate_hz < 10.0:
        oracle = solve_wheel_ode(reference(params), segments, [s.time for s in general],
                                 initial=reset.get('wheel_speeds'))
        books = np.array([[getattr(s, name) for name in ENERGY_FIELDS] for s in general])
        assert_allclose(books, oracle[:, -3:], rtol=0.0, atol=1e-10 * books.max())


@pytest.mark.parametrize('command, located_steps', [
    ('oscillating', 0),          # 1.5 A at 1 Hz: current-driven throughout, below 110 rad/s
    ('full_forward', 3),         # the steps around the one in which the wheels reach the limit
])
def test_a_steady_run_takes_the_fast_path(command, located_steps):
    """Only a step in which a wheel may change its driver mode is split at switches."""
    plant = OmniPlant(make_params())
    samples = []
    for k in range(3000):
        if command == 'oscillating':
            currents = 1.5 * np.sin(2.0 * np.pi * k / 1000.0 + np.arange(4.0))
        else:
            currents = np.array([-5.0, -5.0, 5.0, 5.0]) + 0.01 * math.sin(0.37 * k)
        plant.command(currents)
        samples.append(plant.step())
    counts = plant.step_counts
    assert counts.located <= located_steps and counts.fast + counts.located == 3000
    limited = [bool(s.voltage_limited.any()) for s in samples]
    assert any(limited) is (command == 'full_forward')
    if command == 'full_forward':
        assert all(s.voltage_limited.all() for s in samples[400:])


def test_the_fast_path_leaves_few_steps_to_the_switch_locator():
    """Into and out of the supply limit, 1200 steps: only those near a switch are located."""
    plant = OmniPlant(make_params(**{'plant.encoder_noise_std': 0.2}))
    plant.reset(wheel_speeds=np.linspace(-30.0, 40.0, 4))
    samples = run(plant, SWITCHING_SEGMENTS)
    assert sum(bool(s.voltage_limited.any()) for s in samples) > 200
    assert plant.step_counts.located <= 0.025 * len(samples)
    general = OmniPlant(make_params(), integrator='general')
    run(general, [(0.01, [1.0] * 4)])
    assert general.step_counts == (0, 10)


def test_samples_are_read_only_and_unchanged_by_later_steps():
    """The plant reuses its buffers; a sample it returned never changes."""
    plant = OmniPlant(make_params(**{'plant.encoder_noise_std': 0.1}))
    kept = [plant.reset()]
    for duration, command in SWITCHING_SEGMENTS:
        for _ in range(round(duration / plant.period)):
            plant.command(np.array(command) + 1e-3 * len(kept))
            kept.append(plant.step())
    copies = [{name: np.array(getattr(sample, name)) for name in SAMPLE_ARRAYS}
              for sample in kept]
    plant.update_params(make_params(**{'plant.encoder_noise_std': 0.1,
                                       'motor.supply_voltage': 12.0}))
    plant.reset(wheel_speeds=[1.0, 2.0, 3.0, 4.0])
    run(plant, [(0.05, [5.0, -5.0, 5.0, -5.0])])
    for sample, copy in zip(kept, copies):
        for name, value in copy.items():
            array = getattr(sample, name)
            assert not array.flags.writeable, name
            assert_allclose(array, value, rtol=0.0, atol=0.0, err_msg=name)


def read_only(array: np.ndarray) -> np.ndarray:
    """Return ``array`` made read-only."""
    array.setflags(write=False)
    return array


#: A command [A] (beyond the current limit on two wheels) in each accepted form.
COMMAND_FORMS = {
    'list': [3.0, -0.5, 7.0, -6.0],
    'tuple': (3.0, -0.5, 7.0, -6.0),
    'mixed': [3, -0.5, 7, -6],
    'float64': np.array([3.0, -0.5, 7.0, -6.0]),
    'float32': np.array([3.0, -0.5, 7.0, -6.0], dtype=np.float32),
    'int64': np.array([3, 0, 7, -6]),
    'big_endian': np.array([3.0, -0.5, 7.0, -6.0], dtype='>f8'),
    'strided': np.repeat([3.0, -0.5, 7.0, -6.0], 2)[::2],
    'read_only': read_only(np.array([3.0, -0.5, 7.0, -6.0])),
}


@pytest.mark.parametrize('form', sorted(COMMAND_FORMS))
def test_command_accepts_any_vector_of_real_numbers_alike(form):
    """The float64 shortcut of command() and the general check give the same command."""
    given = COMMAND_FORMS[form]
    values = [float(value) for value in given]
    plant, twin = OmniPlant(make_params()), OmniPlant(make_params())
    plant.command(given)
    twin.command(values)
    for _ in range(3):
        mine, theirs = plant.step(), twin.step()
        assert_allclose(mine.commanded_currents, np.clip(values, -5.0, 5.0), rtol=0.0,
                        atol=0.0)
        for name in SAMPLE_ARRAYS:
            assert_allclose(getattr(mine, name), getattr(theirs, name), rtol=0.0, atol=0.0,
                            err_msg=name)


@pytest.mark.parametrize('bad, index', [(math.nan, 1), (math.inf, 0), (-math.inf, 3)])
def test_a_non_finite_float64_command_is_refused_as_any_other(bad, index):
    """A float64 ndarray (the fast check) with NaN or ±inf: the same error, nothing changes."""
    values = [1.0, 2.0, 3.0, 4.0]
    values[index] = bad
    messages = []
    for form in (np.array(values), values):
        plant = OmniPlant(make_params())
        plant.command([0.5, 0.5, 0.5, 0.5])
        with pytest.raises(PlantInputError) as raised:
            plant.command(form)
        messages.append(str(raised.value))
        assert_allclose(plant.step().commanded_currents, 0.5, atol=0.0)
    assert messages[0] == messages[1]
    assert messages[0] == f'currents must be finite, got [{bad}] at index [{index}]'


def test_the_command_is_copied_not_referenced():
    """Changing the caller's array after command() changes neither the step nor the request."""
    plant, twin = OmniPlant(make_params()), OmniPlant(make_params())
    given = np.array([6.0, -1.0, 2.0, 0.5])
    plant.command(given)
    twin.command([6.0, -1.0, 2.0, 0.5])
    given[:] = [0.0, 0.0, 0.0, -9.0]
    first = plant.step()
    assert_allclose(first.commanded_currents, [5.0, -1.0, 2.0, 0.5], atol=0.0)
    assert_allclose(first.wheel_speeds, twin.step().wheel_speeds, rtol=0.0, atol=0.0)
    plant.update_params(make_params(**{'motor.max_current': 5.5}))
    assert_allclose(plant.step().commanded_currents, [5.5, -1.0, 2.0, 0.5], atol=0.0)


def test_commanded_currents_are_the_clamped_command_in_every_driver_mode():
    """At top speed the driver applies ±V_s / R - K N omega / R, but reports the command."""
    params = make_params()
    ref = reference(params)
    plant = OmniPlant(params)
    command = [-7.0, -5.0, 4.0, 5.0]
    samples = run(plant, [(2.0, command)])
    final = samples[-1]
    assert final.voltage_limited.all()
    assert_allclose(final.commanded_currents, [-5.0, -5.0, 4.0, 5.0], rtol=0.0, atol=0.0)
    assert_allclose(final.terminal_voltages, ref.V_s * np.sign(command), rtol=1e-12)
    assert_allclose(final.applied_currents,
                    (ref.V_s * np.sign(command) - ref.emf * final.wheel_speeds) / ref.R,
                    rtol=0.0, atol=1e-9)
    assert all(s.commanded_currents.tolist() == [-5.0, -5.0, 4.0, 5.0] for s in samples)
