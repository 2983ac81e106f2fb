"""
Tests of ``plant.model: traction`` (issue 10): wheels that slip on a floor, against oracles.

The main oracle is a world-frame simulation of the same law written here from the raw
parameters (CM position and velocity in ``odom``, heading and spin, each wheel's speed; the
normal loads from an n x n linear solve), integrated by scipy's stiff solvers at tight
tolerance. The others are closed forms: the static load sharing of the report's square and of
grSim's layout, the load transfer of a constant acceleration, a Coulomb coast-down, the floor
limit of a spin-up on a slippery floor (against FloorModel's traction figures), and the
rigid-body limit (mu -> inf, slip_velocity -> 0, roller_mu = 0 converges to ``rigid_body``).
"""

import dataclasses
import math
import warnings

import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.integrate import solve_ivp

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.envelope import compute_envelope
from ssl_omni_control.model.floor import FloorModel
from ssl_omni_sim.plant.diagnostics import FloorWindow, Level
from ssl_omni_sim.plant.effects import (BodyVelocityProduct, ContactError, coulomb_torque,
                                        DryFriction, Effect, FloorContact, MotorDriver,
                                        plant_effects, TractionDynamics)
from ssl_omni_sim.plant.integrators.rosenbrock import EffectRates, RosenbrockIntegrator
from ssl_omni_sim.plant.integrators.traction_kernel import TractionKernel
from ssl_omni_sim.plant.integrators.traction_rates import fusable, TractionRates
from ssl_omni_sim.plant.omni_plant import OmniPlant
from ssl_omni_sim.plant.system import EffectSum
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.report import analyse, format_report, SLIDING_FACTOR
from ssl_omni_sim.studies.scenarios import get_scenario, Scenario
from test_plant import (driver_currents, FRICTIONLESS, make_params, reference, run,
                        SWITCHING_SEGMENTS, velocity_product)

#: Dry friction at the motor shaft and the axle [N*m]: T_c = 3.5 * 0.9 * 2e-3 + 1e-3.
DRY = {'motor.coulomb_friction': 2e-3, 'wheel.coulomb_friction': 1e-3}
TRACTION = {'plant.model': 'traction', 'plant.command_timeout': 10.0}
#: A few seconds of driving: moderate, hard forward (the front wheels slip), mixed (the null
#: space), then coasting on the rollers and the dry friction.
DRIVING = [(0.5, [-0.8, -0.8, 0.8, 0.8]), (0.4, [0.6, 0.6, 0.6, 0.6]),
           (0.3, [-2.0, -2.0, 2.0, 2.0]), (0.4, [1.0, -1.5, -0.5, 1.2]), (0.4, [0.0] * 4)]


def traction_params(layout='report', **overrides):
    """Return the traction model's parameters of a layout (test_plant's) and overrides."""
    return make_params(layout, **{**TRACTION, **overrides})


# -- the oracle: the same law in the world frame ---------------------------------------------

class WorldOracle:
    """
    The traction law in ``odom``, from the raw parameters (no plant code).

    State ``X = [x_cm, y_cm, psi, Vx_cm, Vy_cm, Omega, omega_1..n]``: Newton's law for the CM
    and Euler's for the spin about it, the contact forces at the wheels' points, each wheel
    ``J_eq omega' = k_j j - B_eq omega - T_c tanh(omega / c) - r F``. Loads: the least-norm
    N of ``Σ N = m g``, ``Σ N (p - p_cm) = -h m a`` (a in base_link axes), a from the forces
    of those same loads: ``(I - T Rᵀ P) N = N_0``, an n x n solve.
    """

    def __init__(self, params):
        robot, motor, wheel, floor = params.robot, params.motor, params.wheel, params.floor
        alpha, beta = np.array(robot.wheel_angles), np.array(robot.wheel_betas)
        distance = np.array(robot.wheel_distances)
        self.n, self.r = len(alpha), robot.wheel_radius
        self.m, self.inertia = robot.mass, robot.inertia
        self.com = np.array(robot.com_offset)
        self.points = np.column_stack((distance * np.cos(alpha), distance * np.sin(alpha)))
        self.rolling = np.column_stack((-np.sin(alpha + beta), np.cos(alpha + beta)))
        self.axle = np.column_stack((np.cos(alpha + beta), np.sin(alpha + beta)))
        self.matrix = np.column_stack((self.rolling, distance * np.cos(beta)))
        gear, eta, torque = motor.gear_ratio, motor.gear_efficiency, motor.torque_constant
        self.j_eq = gear ** 2 * eta * motor.rotor_inertia + wheel.inertia
        self.b_eq = gear ** 2 * eta * motor.viscous_friction + wheel.viscous_friction
        self.k_j, self.emf, self.resistance = gear * eta * torque, torque * gear, motor.resistance
        self.coulomb = gear * eta * motor.coulomb_friction + wheel.coulomb_friction
        self.coulomb_speed = params.plant.coulomb_speed
        self.limit, self.supply = motor.max_current, motor.supply_voltage
        self.limited = params.plant.driver == 'voltage_limited'
        self.mu, self.roller_mu = floor.mu, floor.roller_mu
        self.sigma = floor.slip_velocity
        equations = np.vstack((np.ones(self.n), self.points[:, 0] - self.com[0],
                               self.points[:, 1] - self.com[1]))
        solve = np.linalg.pinv(equations)
        self.static = solve[:, 0] * self.m * floor.gravity
        self.transfer = -floor.cm_height * solve[:, 1:]

    @staticmethod
    def _rotation(psi):
        c, s = math.cos(psi), math.sin(psi)
        return np.array([[c, -s], [s, c]])

    def contact(self, state):
        """Return (slip, loads, forces in odom (n, 2), arms from the CM in odom (n, 2))."""
        rotation = self._rotation(state[2])
        arms = (self.points - self.com) @ rotation.T
        velocity = state[3:5] + state[5] * np.column_stack((-arms[:, 1], arms[:, 0]))
        rolling, axle = self.rolling @ rotation.T, self.axle @ rotation.T
        slip = self.r * state[6:] - np.sum(rolling * velocity, axis=1)
        sliding = np.sum(axle * velocity, axis=1)
        t, roller = np.tanh(slip / self.sigma), np.tanh(sliding / self.sigma)
        per_load = (self.mu * t)[:, None] * rolling - (self.roller_mu * roller)[:, None] * axle
        loads = np.linalg.solve(np.eye(self.n) - self.transfer @ rotation.T @ per_load.T,
                                self.static)
        loads = np.maximum(loads, 0.0)
        forces = loads[:, None] * per_load
        return slip, loads, forces, arms, self.mu * loads * t

    def rhs(self, _, state, command):
        """Return X' under the held current command [A]."""
        speeds = state[6:]
        current = np.clip(command, -self.limit, self.limit)
        if self.limited:
            voltage = np.clip(self.resistance * current + self.emf * speeds, -self.supply,
                              self.supply)
            current = (voltage - self.emf * speeds) / self.resistance
        _, _, forces, arms, rolling_forces = self.contact(state)
        torque = np.sum(arms[:, 0] * forces[:, 1] - arms[:, 1] * forces[:, 0])
        wheel = (self.k_j * current - self.b_eq * speeds
                 - self.coulomb * np.tanh(speeds / self.coulomb_speed) - self.r * rolling_forces)
        return np.concatenate((state[3:6], forces.sum(axis=0) / self.m, [torque / self.inertia],
                               wheel / self.j_eq))

    def start(self, twist=(0.0, 0.0, 0.0)):
        """Return X of base_link at the origin with ``twist`` in base_link, rolling."""
        v = np.array(twist, dtype=float)
        state = np.zeros(6 + self.n)
        state[0:2] = self.com
        state[3:5] = v[:2] + v[2] * np.array([-self.com[1], self.com[0]])
        state[5] = v[2]
        state[6:] = self.matrix @ v / self.r
        return state

    def body(self, state):
        """Return (pose of base_link [x, y, psi], its twist in base_link axes)."""
        rotation = self._rotation(state[2])
        offset = rotation @ self.com
        reference = state[0:2] - offset
        velocity = state[3:5] - state[5] * np.array([-offset[1], offset[0]])
        v = rotation.T @ velocity
        return np.array([*reference, state[2]]), np.array([v[0], v[1], state[5]])

    def simulate(self, segments, twist=(0.0, 0.0, 0.0), method='LSODA', rtol=1e-10):
        """Return X at the end of each segment [(duration s, currents A)]."""
        state, time, ends = self.start(twist), 0.0, []
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', RuntimeWarning)   # LSODA's numerical Jacobian
            for duration, command in segments:
                solution = solve_ivp(self.rhs, (time, time + duration), state, method=method,
                                     rtol=rtol, atol=rtol * 1e-2,
                                     args=(np.array(command, dtype=float),))
                assert solution.success, solution.message
                state, time = solution.y[:, -1], time + duration
                ends.append(state)
        return ends


def heading_error(actual, expected):
    """Return |actual - expected| with the heading difference wrapped."""
    error = np.abs(np.asarray(actual) - expected)
    error[2] = abs(math.remainder(actual[2] - expected[2], 2.0 * math.pi))
    return error


def run_segments(plant, segments):
    """Step ``plant`` through the segments; return the sample at the end of each."""
    ends = []
    for duration, command in segments:
        samples = run(plant, [(duration, command)])
        ends.append(samples[-1])
    return ends


def balance(plant, sample) -> float:
    """Return electrical - copper - friction - gear - ΔE_kin [J] (zero if the books close)."""
    return (sample.electrical_energy - sample.copper_loss - sample.friction_loss
            - sample.gear_loss - (sample.kinetic_energy - plant.initial_kinetic_energy))


@pytest.fixture(scope='module')
def driving():
    """Return (params, the oracle's ends, the oracle) of DRIVING: skewed, CM offset, dry."""
    params = traction_params('skewed', **DRY)
    oracle = WorldOracle(params)
    return params, oracle.simulate(DRIVING), oracle


#: (omega [rad/s], slip [m/s], pose [m, rad], twist, loads [N]) allowed against the oracle.
#: Measured at the default tolerance 0.01: rolling (the first segment) 3.7e-5, 1.4e-7,
#: 2.9e-6, 6.3e-6, 1.6e-5; the whole run, through wheels spun up to 184 rad/s (slip of
#: 6.8 m/s) and back, 5.4e-2, 2.8e-3, 1.1e-3, 6.0e-3, 1.6e-3; at 1e-4 a sixtieth of those.
ROLLING_BOUNDS = (3e-4, 5e-7, 1e-5, 3e-5, 5e-5)
DRIVING_BOUNDS = {0.01: (0.15, 6e-3, 3e-3, 1.5e-2, 5e-3), 1e-4: (3e-3, 1e-4, 5e-5, 3e-4, 8e-5)}


@pytest.mark.parametrize('tolerance', sorted(DRIVING_BOUNDS))
def test_traction_follows_the_world_frame_oracle(driving, tolerance):
    """Wheel speeds, slip, pose, twist and loads after each segment, against LSODA at 1e-10."""
    params, ends, oracle = driving
    plant = OmniPlant(params, tolerance=tolerance)
    assert plant.integrator == 'rosenbrock'
    errors = []
    for sample, state in zip(run_segments(plant, DRIVING), ends):
        slip, loads, _, _, _ = oracle.contact(state)
        pose, twist = oracle.body(state)
        errors.append([np.abs(sample.wheel_speeds - state[6:]).max(),
                       np.abs(sample.slip_speeds - slip).max(),
                       heading_error(sample.true_pose, pose).max(),
                       np.abs(sample.true_twist - twist).max(),
                       np.abs(sample.normal_loads - loads).max()])
    errors = np.array(errors)
    assert np.all(errors.max(axis=0) <= DRIVING_BOUNDS[tolerance]), errors
    if tolerance == 0.01:
        assert np.all(errors[0] <= ROLLING_BOUNDS), errors[0]
    # The run spun the wheels up: far beyond the regularisation, and back.
    assert np.abs(ends[2][6:]).max() > 150.0 and np.abs(oracle.contact(ends[3])[0]).max() > 5.0
    assert np.abs(oracle.contact(ends[4])[0]).max() < 0.01


def test_the_oracle_agrees_with_itself_across_stiff_solvers(driving):
    """Radau at 1e-9 gives LSODA's 1e-10 wheel speeds to 1e-5 rad/s: the oracle is tight."""
    params, ends, oracle = driving
    other = oracle.simulate(DRIVING[:3], method='Radau', rtol=1e-9)
    for mine, theirs in zip(other, ends):
        assert_allclose(mine[6:], theirs[6:], rtol=0.0, atol=1e-5)


@pytest.mark.slow
def test_traction_follows_the_oracle_through_spinning_wheels():
    """Wheels spun to the supply limit (slip of metres per second): Radau, 1e-3 tolerance."""
    params = traction_params('skewed', **DRY)
    segments = [(0.6, [-1.5, -1.5, 1.5, 1.5]), (0.5, [1.0, 1.0, 1.0, 1.0]),
                (0.4, [2.5, -0.5, -2.5, 0.5]), (0.5, [-4.0, 2.0, 3.0, -1.0]),
                (0.5, [0.0] * 4)]
    oracle = WorldOracle(params)
    ends = oracle.simulate(segments, method='Radau', rtol=1e-10)
    plant = OmniPlant(params, tolerance=1e-3)
    for sample, state in zip(run_segments(plant, segments), ends):
        assert np.abs(sample.wheel_speeds - state[6:]).max() < 3e-2
        assert np.abs(sample.slip_speeds - oracle.contact(state)[0]).max() < 1e-2
    assert np.abs(oracle.contact(ends[2])[0]).max() > 5.0


# -- the fused right-hand side is the sum of the effects -------------------------------------

def _random_states(model, rng, count):
    """Yield (z, command): rolling with some slip, up to the supply limit (190 rad/s)."""
    for _ in range(count):
        twist = np.concatenate((rng.uniform(-6.0, 6.0, 2), rng.uniform(-30.0, 30.0, 1)))
        speeds = model.M @ twist / model.wheel_radius + rng.normal(0.0, 2.0, model.wheel_count)
        yield np.concatenate((speeds, twist)), rng.uniform(-6.0, 6.0, model.wheel_count)


@pytest.mark.parametrize('layout, overrides', [
    ('skewed', DRY),
    ('asymmetric', {'plant.driver': 'ideal_current', 'floor.roller_mu': 0.0}),
    ('three_wheel', {'floor.mu': 0.3}),
    # High CM on a sticky floor: wheels lift off (loads clamped at zero).
    ('report', {'floor.mu': 0.9, 'floor.cm_height': 0.1}),
])
def test_the_fused_rates_are_the_effects_sum_and_its_jacobian(layout, overrides):
    """Compiled rates = the effect sum (rate, books, current, mode, J); J = central differences."""
    params = traction_params(layout, **overrides)
    model = OmniModel(params)
    base, driver, further = plant_effects(model)
    system = EffectSum(base, driver, further)
    assert fusable(system)
    fused, generic = OmniPlant(params)._rosenbrock, EffectRates(system)
    assert isinstance(fused, TractionKernel)
    rng = np.random.default_rng(7)
    modes, lifted = set(), 0
    for z, command in _random_states(model, rng, 12):
        generic.set_command(command)
        mine, theirs = fused.evaluate(z.copy(), command), generic.evaluate(z.copy(), True)
        assert mine.mode == theirs.mode
        modes.add(mine.mode)
        assert np.array_equal(mine.saturated, theirs.saturated)
        assert_allclose(mine.rate, theirs.rate, rtol=0.0, atol=1e-12 * np.abs(theirs.rate).max())
        assert_allclose(mine.quadrature, theirs.quadrature, rtol=1e-12, atol=1e-12)
        scale = np.abs(theirs.jacobian).max()
        assert_allclose(mine.jacobian, theirs.jacobian, rtol=0.0, atol=1e-12 * scale)
        lifted += fused.contact(z.copy())[2]
        numeric = np.empty_like(mine.jacobian)
        for column in range(len(z)):
            step = np.zeros(len(z))
            step[column] = 1e-7 * max(1.0, abs(z[column]))
            numeric[:, column] = (fused.evaluate(z + step, command).rate
                                  - fused.evaluate(z - step, command).rate) / (2.0 * step[column])
        assert_allclose(mine.jacobian, numeric, rtol=0.0, atol=1e-6 * scale)
    if params.plant.driver == 'voltage_limited':
        assert len(modes) > 1           # saturated wheels were among the states
    if params.floor.cm_height > 0.05:
        assert lifted > 0


class NoEffect(Effect):
    """An effect that adds nothing: the plant then sums its effects one by one."""

    name = 'nothing'

    def add_force(self, state, command, mode, out):
        """Add nothing."""


@pytest.mark.parametrize('reuse', [False, True])
def test_a_run_on_the_fused_rates_equals_one_on_the_effects_sum(reuse):
    """
    An added effect takes the plant off the fused rates, and the run is the same.

    To 1e-9 of its scale, and within the integration error (measured 1.2e-4 of it) when the
    fused rates reuse their Jacobians (the W-method's other matrix W; the effect sum computes
    them all).
    """
    params = traction_params('skewed', **DRY)
    fused, generic = OmniPlant(params), OmniPlant(params, effects=[NoEffect()])
    assert isinstance(fused._rosenbrock, TractionKernel)
    assert isinstance(generic._rosenbrock.rates, EffectRates)
    if not reuse:
        fused._rosenbrock.jacobian_drift = 0.0
    agree = 1e-9 if not reuse else 3e-4
    for mine, theirs in zip(run_segments(fused, DRIVING[:3]), run_segments(generic, DRIVING[:3])):
        for name in ('wheel_speeds', 'true_twist', 'true_pose', 'slip_speeds', 'normal_loads',
                     'applied_currents', 'electrical_energy', 'friction_loss'):
            expected = np.asarray(getattr(theirs, name))
            assert_allclose(getattr(mine, name), expected, rtol=0.0,
                            atol=agree * max(1.0, np.abs(expected).max()), err_msg=name)
    jacobians = fused._rosenbrock.jacobians
    assert jacobians < 0.2 * fused.substep_counts.accepted if reuse else jacobians > 1000


# -- loads: at rest, and under a constant acceleration ---------------------------------------

def test_static_loads_are_shared_as_computed_by_hand():
    """Square layout, CM 1 cm forward: m g / 4 (1 + x_cm x_i / s²); grSim's: (√2, 1, 1, √2) b."""
    x_cm = 0.01
    params = traction_params(**{'robot.com_offset': [x_cm, 0.0]})
    weight = params.robot.mass * params.floor.gravity
    s = params.robot.wheel_distances[0] / math.sqrt(2.0)
    x = np.array([s, -s, -s, s])
    expected = weight / 4.0 * (1.0 + x_cm * x / s ** 2)
    for model in ('traction', 'seed', 'rigid_body'):
        sample = OmniPlant(make_params(**{**TRACTION, 'plant.model': model,
                                          'robot.com_offset': [x_cm, 0.0]})).reset()
        assert_allclose(sample.normal_loads, expected, rtol=1e-12)
        assert sample.lifted_wheels == 0 and np.all(sample.slip_speeds == 0.0)
    # Front wheels at ±60°, rear at ±135°, CM at the centre: symmetric about x, so
    # N = (√2 b, b, b, √2 b) with 2 (1 + √2) b = m g (the x-moment: √2 b / 2 = b / √2).
    rear = weight / (2.0 * (1.0 + math.sqrt(2.0)))
    sample = OmniPlant(traction_params('asymmetric')).reset()
    assert_allclose(sample.normal_loads, [math.sqrt(2.0) * rear, rear, rear,
                                          math.sqrt(2.0) * rear], rtol=1e-12)


def test_a_constant_acceleration_moves_m_a_h_over_4s_to_the_rear():
    """Square layout: forward acceleration a takes m a h / (4 s) from each front wheel."""
    params = traction_params(**FRICTIONLESS, **{'plant.driver': 'ideal_current',
                                                'floor.roller_mu': 0.0})
    plant = OmniPlant(params)
    # Half an ampere: every wheel's force stays below mu N, the unloaded front ones' too.
    samples = run(plant, [(0.4, [-0.5, -0.5, 0.5, 0.5])])
    twists = np.array([s.true_twist for s in samples])
    acceleration = (twists[2:, 0] - twists[:-2, 0]) / (2.0 * plant.period)
    steady = slice(100, None)            # the contact's transient is over in a few ms
    assert np.ptp(acceleration[steady]) < 1e-6 * acceleration[steady].mean()
    a = acceleration[steady].mean()
    robot, floor = params.robot, params.floor
    # The no-slip acceleration of eq. (21) with the wheels' inertia: the steady slip is
    # constant, so body and wheels accelerate alike.
    model = OmniModel(params)
    inertia = model.D + model.J_eq / model.wheel_radius ** 2 * model.M.T @ model.M
    wrench = model.k_j / model.wheel_radius * model.M.T @ np.array([-0.5, -0.5, 0.5, 0.5])
    assert a == pytest.approx(np.linalg.solve(inertia, wrench)[0], rel=1e-6)
    s = robot.wheel_distances[0] / math.sqrt(2.0)
    shift = robot.mass * a * floor.cm_height / (4.0 * s)
    static = robot.mass * floor.gravity / 4.0
    loads = np.array([sample.normal_loads for sample in samples[1:-1]])[steady]
    assert_allclose(loads, np.tile([static - shift, static + shift, static + shift,
                                    static - shift], (len(loads), 1)), rtol=1e-6)
    assert shift > 1.0                   # 2.5 kg at ~2 m/s², h 0.049 m
    # FloorModel's loads of the same horizontal force m a.
    assert_allclose(loads[-1], FloorModel(model).loads([robot.mass * a, 0.0]), rtol=1e-6)


def test_no_slip_models_report_floor_model_loads_of_their_acceleration():
    """
    seed: N_0 + T (D v_r')_{x,y} with eq. (25)'s own acceleration; rigid_body adds c(v_r).

    omega' from eq. (21) with the driver law, built here from the raw parameters; the loads
    of that horizontal force by FloorModel. 5 A ask 19.5 m/s²: the front wheels would lift,
    so some loads are clamped at zero and counted.
    """
    for model_name in ('seed', 'rigid_body'):
        params = make_params('skewed', **{'plant.model': model_name})
        ref = reference(params)
        floor = FloorModel(OmniModel(params))
        plant = OmniPlant(params)
        plant.reset(twist=[0.5, 0.2, 6.0])
        lifted = 0
        for sample in run(plant, SWITCHING_SEGMENTS[:2])[::97]:
            speeds = sample.wheel_speeds
            twist = ref.r * ref.M_pinv @ speeds
            torque = (ref.k_j * driver_currents(ref, sample.commanded_currents, speeds, True)
                      - ref.B_eq * speeds)
            if model_name == 'rigid_body':
                torque = torque - ref.r * ref.M_pinv.T @ velocity_product(ref, twist)
            force = ref.D @ (ref.r * ref.M_pinv @ np.linalg.solve(ref.H, torque))
            if model_name == 'rigid_body':
                force = force + velocity_product(ref, twist)
            expected = floor.loads(force)
            assert sample.lifted_wheels == np.count_nonzero(expected < 0.0)
            assert_allclose(sample.normal_loads, np.maximum(expected, 0.0), rtol=1e-9,
                            atol=1e-9)
            lifted += sample.lifted_wheels
            assert sample.true_twist is sample.body_twist and sample.true_pose is sample.pose
        assert lifted > 0


def test_a_wheel_lifting_off_is_clamped_and_counted():
    """High CM, sticky floor, full forward: the front wheels lift (clamped at zero), counted."""
    params = traction_params(**{'floor.mu': 0.9, 'floor.cm_height': 0.1})
    plant = OmniPlant(params)
    window = FloorWindow(4, params.floor.slip_velocity)
    samples = run(plant, [(0.3, [-5.0, -5.0, 5.0, 5.0])])
    for sample in samples:
        window.add(sample)
    lifted = [s for s in samples if s.lifted_wheels]
    assert lifted and all(s.lifted_wheels == 2 for s in lifted)
    assert all(np.all(s.normal_loads >= 0.0) for s in samples)
    assert_allclose(lifted[-1].normal_loads[[0, 3]], 0.0, atol=0.0)
    report = window.report()
    assert report.level == Level.WARN and 'lifting off' in report.message
    assert int(report.values['lifted_steps']) == len(lifted)
    assert window.lifted_steps_total == len(lifted)


def test_forces_that_would_tip_the_robot_are_refused_by_name():
    """
    Rear wheels spinning forward on a floor of mu 3, the CM 0.2 m high, tip the robot.

    The force they push with loads them, which lets them push harder:
    det(I - P T) = 1 - mu h / (2 l) < 0.
    """
    params = traction_params(**{'floor.mu': 3.0, 'floor.cm_height': 0.2})
    model = OmniModel(params)
    contact = FloorContact(model)
    base, driver, further = plant_effects(model)
    system = EffectSum(base, driver, further)
    state = system.layout.zeros()
    state[:4] = [0.0, -100.0, 100.0, 0.0]
    with pytest.raises(ContactError, match='would tip the robot over.*floor.mu 3'):
        system.effects[3].contact(state)
    assert contact.transfer_gain > 1.0


# -- Coulomb friction, a slippery floor, the rigid-body limit ---------------------------------

@pytest.mark.parametrize('model_name', ['seed', 'traction'])
def test_a_coulomb_coast_down_stops_when_the_closed_form_says(model_name):
    """
    Spinning on the spot with no current and no viscous friction, the wheels stop on time.

    They decelerate at T_c / (J_eq + r² I_cm / (4 l²)) and stop at
    t = omega_0 (J_eq + ...) / T_c, with T_c = N eta motor.coulomb_friction +
    wheel.coulomb_friction. The body's spin falls at the same rate (traction: the floor's
    force is constant, so is the slip); within a few steps of that time the wheels are below
    coulomb_speed and stay there.
    """
    params = make_params(**FRICTIONLESS, **DRY, **{**TRACTION, 'plant.model': model_name})
    model = OmniModel(params)
    torque = coulomb_torque(model)
    assert torque == pytest.approx(3.5 * 0.9 * 2e-3 + 1e-3, rel=1e-12)
    robot = params.robot
    radius, distance = robot.wheel_radius, robot.wheel_distances[0]
    inertia = model.J_eq + radius ** 2 * robot.inertia / (4.0 * distance ** 2)
    plant = OmniPlant(params)
    assert isinstance(plant.effects[-1], DryFriction)
    spin = 8.0
    plant.reset(twist=[0.0, 0.0, spin])
    start = distance * spin / radius
    stop = start * inertia / torque
    samples = [plant.step() for _ in range(int(stop / plant.period) + 200)]
    times = np.array([s.time for s in samples])
    spins = np.array([s.true_twist[2] for s in samples])
    deceleration = torque / inertia
    # Sliding: from the contact's start-up to where tanh(omega / c) leaves 1 (20 c).
    sliding = (times > 0.02) & (times < stop - 20.0 * params.plant.coulomb_speed / deceleration)
    body_rate = np.gradient(spins[sliding], times[sliding])
    assert_allclose(body_rate, -torque / inertia * radius / distance, rtol=2e-5)
    speeds = np.array([s.wheel_speeds for s in samples])
    expected = start - deceleration * times[sliding]
    sliding_speeds = speeds[sliding]
    assert_allclose(sliding_speeds - sliding_speeds[0], np.tile(expected - expected[0], (4, 1)).T,
                    rtol=0.0, atol=1e-6)
    if model_name == 'seed':
        assert_allclose(sliding_speeds, np.tile(expected, (4, 1)).T, rtol=0.0, atol=1e-9)
    else:
        # The rims lag the body by the floor's slip: the force that decelerates its spin,
        # I_cm omega' / (4 l), needs s = slip_velocity atanh(F / (mu N)); and the body
        # started decelerating once that slip had built up (~0.4 ms).
        force = robot.inertia * deceleration * radius / distance / (4.0 * distance)
        slip = params.floor.slip_velocity * math.atanh(
            force / (params.floor.mu * robot.mass * params.floor.gravity / 4.0))
        offset = np.abs(sliding_speeds - np.tile(expected, (4, 1)).T).max()
        assert 0.2 * slip / radius < offset < 2.0 * slip / radius
    stopped = times[np.argmax(np.abs(speeds).max(axis=1) < params.plant.coulomb_speed)]
    assert abs(stopped - stop) < 5 * plant.period
    assert np.abs(speeds[-50:]).max() < 0.1 * params.plant.coulomb_speed
    assert abs(balance(plant, samples[-1])) < 1e-4 * plant.initial_kinetic_energy


def test_a_spin_up_on_a_slippery_floor_reaches_the_floor_limit():
    """
    Full current forward on mu 0.2: the wheels spin up, the body takes the floor's limit.

    That is ``mu g cos 45°`` with every wheel at mu N_i: FloorModel's best split
    (vectoring), above its plain eq. (21) split (the front wheels, unloaded by the transfer,
    limit that).
    """
    params = traction_params(**{'floor.mu': 0.2, 'floor.roller_mu': 0.0})
    model = OmniModel(params)
    floor = FloorModel(model)
    wanted = model.D @ np.array([10.0, 0.0, 0.0])
    best = 10.0 * floor.traction_scale(wanted, np.zeros(3), vectoring=True)
    plain = 10.0 * floor.traction_scale(wanted, np.zeros(3))
    assert best == pytest.approx(0.2 * params.floor.gravity / math.sqrt(2.0), rel=1e-9)
    assert plain < 0.95 * best
    plant = OmniPlant(params)
    samples = run(plant, [(0.3, [-5.0, -5.0, 5.0, 5.0])])
    twists = np.array([s.true_twist for s in samples])
    acceleration = np.diff(twists[:, 0]) / plant.period
    slips = np.array([s.slip_speeds for s in samples])
    assert np.abs(slips[50:]).min() > 100 * params.floor.slip_velocity    # all wheels spin
    assert_allclose(acceleration[50:], best, rtol=1e-6)
    assert acceleration[5:50].max() <= best * (1.0 + 1e-9)
    assert np.abs(twists[:, 1:]).max() < 1e-9
    # The rollers (roller_mu 0.05) slide at 45° to the motion: they take mu_r g cos 45°.
    plant = OmniPlant(traction_params(**{'floor.mu': 0.2}))
    twists = np.array([s.true_twist for s in run(plant, [(0.2, [-5.0, -5.0, 5.0, 5.0])])])
    # From 0.15 s the rollers slide at u = v cos 45° > 10 slip_velocity: tanh = 1 - 1e-9.
    assert_allclose(np.diff(twists[150:, 0]) / plant.period,
                    (0.2 - 0.05) * params.floor.gravity / math.sqrt(2.0), rtol=1e-6)


def test_the_rigid_body_limit_converges_to_rigid_body():
    """With mu x10 and slip_velocity /10 per level, roller_mu 0, the difference falls."""
    reference = make_params('skewed', **{'plant.model': 'rigid_body',
                                         'plant.command_timeout': 10.0})
    model = OmniModel(reference)
    # Currents in range(M) (the least-norm forces of eq. 21's feedforward, k_j j = r (M⁺)ᵀ W)
    # and within the supply limit, so that rigid_body's null space stays still.
    segments = [(0.4, model.M_pinv.T @ wrench) for wrench in
                (np.array([0.6, 0.2, 0.02]), np.array([-0.4, 0.5, -0.04]),
                 np.array([0.1, -0.2, 0.08]))]
    rigid = run_segments(OmniPlant(reference), segments)
    errors = []
    for mu, slip_velocity in ((0.8, 1e-2), (8.0, 1e-3), (80.0, 1e-4), (800.0, 1e-5)):
        params = make_params('skewed', **{**TRACTION, 'floor.mu': mu, 'floor.roller_mu': 0.0,
                                          'floor.slip_velocity': slip_velocity})
        ends = run_segments(OmniPlant(params), segments)
        errors.append(max(max(np.abs(a.wheel_speeds - b.wheel_speeds).max(),
                              np.abs(a.true_twist - b.body_twist).max(),
                              heading_error(a.true_pose, b.pose).max())
                          for a, b in zip(ends, rigid)))
    # Measured 9.1e-2, 8.6e-4, 1.9e-5, 2.7e-6 (the last limited by the integrator).
    assert all(later < first / 5.0 for first, later in zip(errors, errors[1:])), errors
    assert errors[-1] < 1e-5
    assert rigid[-1].null_space_speed < 1e-9


# -- the plant around the model --------------------------------------------------------------

def test_traction_plant_layout_samples_and_books():
    """The body twist is a state; odom (wheels) and truth differ once slipping; books close."""
    params = traction_params(**DRY)
    plant = OmniPlant(params)
    assert plant.layout.names == ('wheel_speeds', 'body_twist', 'wheel_angles',
                                  'electrical_energy', 'copper_loss', 'friction_loss')
    assert [type(e) for e in plant.effects] == [TractionDynamics, MotorDriver,
                                                BodyVelocityProduct, FloorContact, DryFriction]
    samples = run(plant, DRIVING)
    last = samples[-1]
    state = plant.state
    assert_allclose(state[plant.layout['body_twist']], last.true_twist, rtol=0.0, atol=0.0)
    assert_allclose(state[plant.layout['wheel_speeds']], last.wheel_speeds, rtol=0.0, atol=0.0)
    assert np.abs(last.pose - last.true_pose).max() > 1e-3          # odometry drifted
    assert_allclose(plant.true_pose, last.true_pose, atol=0.0)
    assert_allclose(plant.true_twist, last.true_twist, atol=0.0)
    model = OmniModel(params)
    assert_allclose(last.body_twist, model.body_twist(last.wheel_speeds), rtol=1e-12)
    assert_allclose(last.slip_speeds, model.wheel_radius * last.wheel_speeds
                    - model.M @ last.true_twist, rtol=0.0, atol=1e-12)
    # The books close to the quadrature's accuracy (measured 4.0e-5 of the energy drawn,
    # through wheels spun up to 184 rad/s).
    electrical = max(s.electrical_energy for s in samples)
    assert max(abs(balance(plant, s)) for s in samples) < 1e-4 * electrical
    for sample in samples[::50]:
        for name in ('slip_speeds', 'normal_loads', 'true_twist', 'true_pose'):
            assert not getattr(sample, name).flags.writeable, name
    counts = plant.substep_counts
    assert counts.accepted >= len(samples) and counts.forced == 0


def test_reset_with_a_twist_rolls_without_slip():
    """reset(twist=...) sets the body twist and wheels rolling with it; wheel_speeds: r M⁺ w."""
    params = traction_params()
    plant = OmniPlant(params)
    sample = plant.reset(twist=[1.0, -0.5, 3.0], pose=[0.2, 0.1, 1.0])
    assert_allclose(sample.true_twist, [1.0, -0.5, 3.0], atol=1e-15)
    assert_allclose(sample.slip_speeds, 0.0, atol=1e-15)
    assert_allclose(sample.true_pose, [0.2, 0.1, 1.0]) and sample.pose[2] == 1.0
    sample = plant.reset(wheel_speeds=[10.0, -10.0, 10.0, -10.0])
    assert_allclose(sample.true_twist, 0.0, atol=1e-15)     # the null space: only slip
    assert_allclose(np.abs(sample.slip_speeds), 0.28, rtol=1e-12)


@pytest.mark.parametrize('kwargs, message', [
    ({'integrator': 'general'}, "'general' does not apply to plant.model traction"),
    ({'integrator': 'exact'}, "'exact' does not apply.*not linear"),
    ({'tolerance': 0.0}, 'tolerance must be a finite number > 0'),
    ({'tolerance': math.nan}, 'tolerance must be a finite number > 0'),
])
def test_integrator_choices_that_do_not_apply_are_refused(kwargs, message):
    """Traction needs the Rosenbrock integrator; its tolerance is a number > 0."""
    with pytest.raises(ValueError, match=message):
        OmniPlant(traction_params(), **kwargs)


def test_rosenbrock_refuses_a_bad_tolerance_and_a_foreign_sum():
    """One tolerance > 0 per velocity state; the fused rates only for the traction sum."""
    model = OmniModel(make_params())
    base, driver, further = plant_effects(model)
    system = EffectSum(base, driver, further)
    rates = EffectRates(system)
    with pytest.raises(ValueError, match='tolerance must be 4 numbers > 0'):
        RosenbrockIntegrator(rates, 1e-3, 1e-3, np.ones(3))
    with pytest.raises(ValueError, match='TractionRates needs the traction sum'):
        TractionRates(system)


def test_the_rosenbrock_integrator_on_the_seed_model_follows_the_exact_one():
    """Any sum: on seed (switching through the supply limit) ROS2 stays within its tolerance."""
    params = make_params()
    exact = run(OmniPlant(params), SWITCHING_SEGMENTS)
    plant = OmniPlant(params, integrator='rosenbrock')
    assert plant.integrator == 'rosenbrock'
    mine = run(plant, SWITCHING_SEGMENTS)
    speeds = np.array([s.wheel_speeds for s in mine])
    expected = np.array([s.wheel_speeds for s in exact])
    assert_allclose(speeds, expected, rtol=0.0, atol=1e-2)          # measured 4.3e-3
    assert_allclose([s.electrical_energy for s in mine], [s.electrical_energy for s in exact],
                    rtol=3e-4, atol=1e-6)                            # measured 1.1e-4
    assert_allclose(mine[-1].pose, exact[-1].pose, atol=2e-4)             # measured 6.3e-5
    assert_allclose(mine[-1].normal_loads, exact[-1].normal_loads, rtol=1e-6)


def test_dry_friction_comes_from_the_configuration_for_every_model():
    """T_c = N eta motor + wheel > 0 adds DryFriction; T_c = 0 keeps seed on 'exact'."""
    for model_name in ('seed', 'rigid_body', 'traction'):
        params = make_params(**{**TRACTION, 'plant.model': model_name, **DRY})
        effects = OmniPlant(params).effects
        dry = [effect for effect in effects if isinstance(effect, DryFriction)]
        assert len(dry) == 1
        assert float(dry[0].torque) == pytest.approx(7.3e-3, rel=1e-12)
        assert dry[0].coulomb_speed == params.plant.coulomb_speed
    assert OmniPlant(make_params()).integrator == 'exact'
    assert OmniPlant(make_params(**DRY)).integrator == 'general'


def test_run_time_parameters_keep_the_traction_state():
    """update_params keeps the body twist, both poses and the slip; floor.* is read-only."""
    params = traction_params()
    plant = OmniPlant(params)
    before = run(plant, [(0.2, [-4.0, -4.0, 4.0, 4.0])])[-1]
    plant.update_params(traction_params(**{'motor.max_current': 3.0}))
    assert_allclose(plant.true_twist, before.true_twist, atol=0.0)
    assert_allclose(plant.true_pose, before.true_pose, atol=0.0)
    assert_allclose(plant.pose, before.pose, atol=0.0)
    after = plant.step()
    assert np.abs(after.true_twist - before.true_twist).max() < 0.05
    assert np.abs(after.commanded_currents).max() == 3.0
    with pytest.raises(ValueError, match='floor parameters are read-only'):
        plant.update_params(traction_params(**{'floor.mu': 0.5}))


def _forward_step(allocation: bool, **overrides):
    """Run a 2 m/s forward step of the report robot on the traction plant; return it all."""
    params = traction_params(**{'controller.traction_allocation': allocation,
                                'controller.max_linear_acceleration': 60.0,
                                'floor.cm_height': 0.08, 'floor.roller_mu': 0.0, **overrides})
    scenario = Scenario('forward', (0.0,), ((2.0, 0.0, 0.0),), 0.8)
    record = run_lockstep(params, scenario)
    return params, record, analyse(record, scenario)


def test_torque_vectoring_reaches_the_envelopes_best_split_without_sliding():
    """
    Torque vectoring ramps at the envelope's best split, without sliding, faster than eq. (21).

    With traction_allocation the reference ramps at the envelope's best-split figure, the
    plant follows it with no wheel sliding, and the step rises faster than with the split of
    eq. (21).

    The ramp rates against the envelope's floor column (its own LP over the wheel forces, load
    transfer included), at the controller's margin of mu; the plain split's rate against the
    closed form of the square (test_closed_loop). Ideal rollers: their drag (roller_mu) is
    not in the controller's model, the margin of mu covers it (the second part).
    """
    rates, rises = {}, {}
    for allocation in (False, True):
        params, record, report = _forward_step(allocation)
        ramping = (record.reference[:, 0] > 0.1) & (record.reference[:, 0] < 1.9)
        rate = np.diff(record.reference[:, 0]) / record.period
        rates[allocation] = np.median(rate[ramping[1:]])
        assert_allclose(rate[ramping[1:]], rates[allocation], rtol=1e-6)
        (step,) = report.steps
        rises[allocation] = step.rise_time
        assert max(report.peak_slip) < SLIDING_FACTOR * params.floor.slip_velocity
        assert report.sliding_time == 0.0
        assert abs(record.true_twist[-1, 0] - 2.0) < 0.01
    mu = params.controller.traction_margin * params.floor.mu
    envelope = compute_envelope(params, mu=mu, directions=[0.0], load_share='transfer')
    assert rates[True] == pytest.approx(envelope.floor_limited_acceleration[0], rel=1e-6)
    gravity, height, half_side = params.floor.gravity, 0.08, 0.080 / math.sqrt(2.0)
    plain = (mu * gravity / 4) / (1 / (2 * math.sqrt(2.0)) + mu * height / (4 * half_side))
    assert rates[False] == pytest.approx(plain, rel=1e-6)
    assert rates[True] > 1.5 * rates[False]
    assert rises[True] < 0.7 * rises[False]
    # The shipped floor (rollers at 0.05, the CM 0.049 m up): the margin covers their drag.
    for allocation in (False, True):
        params, _, report = _forward_step(allocation, **{'floor.cm_height': 0.049,
                                                         'floor.roller_mu': 0.05})
        assert report.sliding_time == 0.0
        assert max(report.peak_slip) < SLIDING_FACTOR * params.floor.slip_velocity


def test_the_run_report_counts_slip_and_odom_drift():
    """Slip figures from the record's slip speeds; none on rigid_body; drift from the truth."""
    spin_drive = get_scenario('spin_drive')
    slippery = traction_params(**{'floor.mu': 0.3, 'controller.traction_limit': False})
    record = run_lockstep(slippery, spin_drive)
    report = analyse(record, spin_drive)
    slip = np.abs(record.slip_speeds)
    assert_allclose(report.peak_slip, slip.max(axis=0), rtol=0)
    assert_allclose(report.rms_slip, np.sqrt(np.mean(slip ** 2, axis=0)), rtol=1e-12)
    sliding = np.any(slip > SLIDING_FACTOR * slippery.floor.slip_velocity, axis=1)
    assert report.sliding_time == pytest.approx(sliding.sum() * record.period)
    assert report.sliding_time > 0.05
    assert report.odom_drift == pytest.approx(
        float(np.hypot(*(record.pose[-1, :2] - record.true_pose[-1, :2]))))
    assert report.odom_drift > 1e-3
    # s = r omega - M v_true, the residual of eq. (2), from the record's own columns.
    model = OmniModel(slippery)
    assert_allclose(record.slip_speeds,
                    model.wheel_radius * record.wheel_speeds - record.true_twist @ model.M.T,
                    atol=1e-12)
    rigid = analyse(run_lockstep(make_params(**{'plant.model': 'rigid_body'}), spin_drive),
                    spin_drive)
    assert max(rigid.peak_slip) == 0.0 and rigid.odom_drift == 0.0
    assert 'slip per wheel' in format_report(report)
    assert 'slip per wheel' not in format_report(rigid)
    # Over DDS a no-slip plant's slip is round-off, r (omega - M M+ omega): no floor lines.
    round_off = dataclasses.replace(rigid, peak_slip=(3e-13,) * 4, peak_odom_drift=1e-14)
    assert 'slip per wheel' not in format_report(round_off)


@pytest.mark.parametrize('layout', ['report', 'asymmetric'])
def test_the_envelopes_best_split_is_what_the_plant_carries(layout):
    """
    In 16 directions the envelope's best-split currents reach its figure, 10 % more slides.

    The traction plant (ideal rollers, ideal driver) from rest under the floor currents of
    ``compute_envelope`` (its LP, load transfer included): the acceleration along the
    direction within 2 % of the envelope's (measured over the last 10 ms of 30, once the slip
    has built up), every wheel's contact force at most mu N_i and the binding one within 2 %
    of it, no wheel past 5 slip_velocity; the same currents times 1.1 spin some wheel past it.
    """
    params = traction_params(layout, **{'floor.roller_mu': 0.0,
                                        'plant.driver': 'ideal_current',
                                        'motor.max_current': 30.0})
    floor = params.floor
    envelope = compute_envelope(params, mu=floor.mu, directions=16, load_share='transfer')
    assert set(envelope.acceleration_limited_by) == {'floor'}
    for k, angle in enumerate(envelope.directions_rad):
        along = np.array([math.cos(angle), math.sin(angle)])
        for factor in (1.0, 1.1):
            plant = OmniPlant(params)
            plant.reset()
            plant.command(envelope.floor_currents[k] * factor)
            utilisation = 0.0
            for step in range(30):
                sample = plant.step()
                if step == 19:
                    earlier = sample.true_twist[:2].copy()
                # |F_i| / (mu N_i) of the contact law F_i = mu N_i tanh(s_i / slip_velocity).
                used = np.abs(np.tanh(sample.slip_speeds / floor.slip_velocity))
                utilisation = max(utilisation, float(np.max(used)))
            slip = float(np.max(np.abs(sample.slip_speeds))) / floor.slip_velocity
            if factor == 1.0:
                reached = (sample.true_twist[:2] - earlier) @ along / 0.010
                ratio = reached / envelope.floor_limited_acceleration[k]
                assert 0.98 <= ratio <= 1.0, (layout, np.degrees(angle), ratio)
                assert 0.98 <= utilisation <= 1.0, (layout, np.degrees(angle), utilisation)
                assert slip < 5.0, (layout, np.degrees(angle), slip)
            else:
                assert slip > 5.0, (layout, np.degrees(angle), slip)
