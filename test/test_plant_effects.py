"""
Tests of the plant as a sum of effects (ssl_omni_sim.plant): layout, effects, events.

Each effect against an oracle built here from the raw parameters: the linear parts against the
effects' own torques and powers, the velocity-product torque against MODEL_NOTES E3's c, the
whole right-hand side against eq. (21) with the driver law. Adding an effect is one module:
Coulomb friction (plant/effects/dry_friction.py) against a tight ODE of the same law and the
closed form of a coast-down, and an effect with a state of its own, defined here, against its
ODE. Event location against guards with known crossings.
"""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.integrate import solve_ivp

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.plant.effects import (DriverMode, DryFriction, Effect, LinearPart,
                                        MotorDriver, plant_effects, VelocityProduct,
                                        WheelDynamics)
from ssl_omni_sim.plant.events import first_crossing
from ssl_omni_sim.plant.layout import StateBlock, StateKind, StateLayout
from ssl_omni_sim.plant.omni_plant import OmniPlant
from ssl_omni_sim.plant.system import EffectSum
from test_plant import (driver_currents, FRICTIONLESS, make_params, reference, run,
                        solve_wheel_ode, SWITCHING_SEGMENTS, velocity_product)

#: Dry friction in the range issue 10 expects: T_c ~ N eta 3 mN*m + wheel [N*m], 0.1 rad/s.
COULOMB_TORQUE, COULOMB_SPEED = 0.01, 0.1
#: The null-space pattern of the report's layout: wheels fighting, no body motion (P2).
NULL_PATTERN = np.array([1.0, -1.0, 1.0, -1.0])


def effect_sum(params, *effects) -> EffectSum:
    """Return the EffectSum of ``params``' effects plus ``effects``."""
    base, driver, further = plant_effects(OmniModel(params))
    return EffectSum(base, driver, further + tuple(effects))


def solve_ode(ref, segments, times, *, rigid=False, torque=0.0, speed=1.0, initial=None):
    """Integrate eq. (21) with the driver law and Coulomb friction ``torque``, tightly."""
    return solve_wheel_ode(ref, segments, times, rigid=rigid, initial=initial,
                           coulomb_torque=torque, coulomb_speed=speed)


def books(samples) -> np.ndarray:
    """Return rows of [electrical, copper, friction] energy [J]."""
    return np.array([[s.electrical_energy, s.copper_loss, s.friction_loss] for s in samples])


def balance(plant, sample) -> float:
    """Return electrical - copper - friction - gear - ΔE_kin [J] (zero if the books close)."""
    return (sample.electrical_energy - sample.copper_loss - sample.friction_loss
            - sample.gear_loss - (sample.kinetic_energy - plant.initial_kinetic_energy))


# -- the state layout ------------------------------------------------------------------------

def test_layout_orders_blocks_by_kind_and_shares_names():
    """Velocity, coordinate, integral blocks in that order; a name given twice is one block."""
    layout = StateLayout([StateBlock('energy', 1, StateKind.INTEGRAL, 'J'),
                          StateBlock('angles', 3, StateKind.COORDINATE, 'rad'),
                          StateBlock('speeds', 3, StateKind.VELOCITY, 'rad/s'),
                          StateBlock('lag', 2, StateKind.COORDINATE),
                          StateBlock('speeds', 3, StateKind.VELOCITY, 'rad/s')])
    assert layout.names == ('speeds', 'angles', 'lag', 'energy')
    assert layout['speeds'] == slice(0, 3) and layout['lag'] == slice(6, 8)
    assert (layout.velocity, layout.dynamic, layout.integral) == (slice(0, 3), slice(0, 8),
                                                                  slice(8, 9))
    assert layout.size == 9 and layout.zeros().shape == (9,) and 'lag' in layout
    with pytest.raises(KeyError, match="no state block 'pose'.*speeds, angles, lag, energy"):
        layout['pose']


@pytest.mark.parametrize('blocks, message', [
    ([StateBlock('speeds', 0, StateKind.VELOCITY)], "'speeds' must have a size > 0"),
    ([StateBlock('speeds', 4, StateKind.VELOCITY), StateBlock('speeds', 3, StateKind.VELOCITY)],
     "'speeds' is declared twice, as VELOCITY of size 4 and as VELOCITY of size 3"),
    ([StateBlock('x', 1, StateKind.VELOCITY), StateBlock('x', 1, StateKind.INTEGRAL)],
     'as VELOCITY of size 1 and as INTEGRAL of size 1'),
])
def test_layout_rejects_conflicting_blocks(blocks, message):
    """A block of no states, or one name with two sizes or kinds, is refused by name."""
    with pytest.raises(ValueError, match=message):
        StateLayout(blocks)


def test_plant_layout_holds_the_wheels_and_the_books():
    """The plant's state: omega_w and theta (n each), then the three energy books."""
    plant = OmniPlant(make_params('three_wheel'))
    layout = plant.layout
    assert layout.names == ('wheel_speeds', 'wheel_angles', 'electrical_energy',
                            'copper_loss', 'friction_loss')
    sample = run(plant, [(0.05, [1.0, 2.0, -1.0])])[-1]
    state = plant.state
    assert_allclose(state[layout['wheel_speeds']], sample.wheel_speeds, rtol=0.0, atol=0.0)
    assert_allclose(state[layout['wheel_angles']], sample.wheel_angles, rtol=0.0, atol=0.0)
    assert state[layout['copper_loss']][0] == sample.copper_loss
    assert not state.flags.writeable


# -- the effects against their own law --------------------------------------------------------

@pytest.mark.parametrize('layout', ['report', 'skewed', 'three_wheel'])
def test_each_linear_part_is_the_effects_own_torque_and_power(layout):
    """In every driver mode: tau = -c omega + g (s u + o) and the powers are zᵀ Q z."""
    params = make_params(layout)
    system = effect_sum(params)
    n = system.count
    rng = np.random.default_rng(5)
    names = system.integral_names
    for _ in range(20):
        mode = tuple(rng.choice([-1, 0, 1], size=n).tolist())
        state = system.layout.zeros()
        state[:n] = rng.uniform(-300.0, 300.0, n)
        command = rng.uniform(-5.0, 5.0, n)
        for effect in (system.base, system.driver):
            part = effect.linear_part(mode if effect.modal else None)
            own = system.forces([effect], state, command, (mode,))[:n]
            effective = part.scale * command + part.offset
            assert_allclose(own, -part.damping * state[:n] + part.gain * effective,
                            rtol=1e-13, atol=1e-12)
            out = np.zeros(system.layout.size)
            effect.add_integrands(state, command, mode if effect.modal else None, out)
            z = np.concatenate([state[:n], effective])
            for name, form in part.powers:
                index = system.layout[name].start
                assert out[index] == pytest.approx(z @ form @ z, rel=1e-12, abs=1e-9)
            assert set(name for name, _ in part.powers) <= set(names)


def test_driver_modes_and_guards_are_the_band_law():
    """Classify by |R u + K N omega| <= V_s; guards >= 0 inside; crossing gives the target."""
    params = make_params()
    ref = reference(params)
    system = effect_sum(params)
    driver = system.driver
    assert driver.modal and driver.initial_mode() == (DriverMode.CURRENT,) * 4
    rng = np.random.default_rng(2)
    for _ in range(50):
        speeds = rng.uniform(-400.0, 400.0, 4)
        command = rng.uniform(-5.0, 5.0, 4)
        mode = driver.classify(speeds, command)
        voltage = ref.R * command + ref.emf * speeds
        assert mode == tuple(np.where(voltage > ref.V_s, 1, np.where(voltage < -ref.V_s, -1, 0)))
        assert np.all(driver.guards(speeds, command, mode) >= 0.0)
        # A current-driven wheel pushed just past +V_s crosses guard row 0 to VOLTAGE_HIGH.
        wheel = int(rng.integers(4))
        beyond = speeds.copy()
        beyond[wheel] = (ref.V_s - ref.R * command[wheel]) / ref.emf + 1e-6
        current = list(mode)
        current[wheel] = DriverMode.CURRENT
        current = tuple(current)
        guards = driver.guards(beyond, command, current)
        assert guards[wheel] < 0.0
        assert driver.after_crossing(beyond, command, current, wheel)[wheel] \
            == DriverMode.VOLTAGE_HIGH
        rate = rng.normal(size=4)
        slopes = driver.affine_guards(current).slope
        assert_allclose(driver.guard_rates(rate, command, current), slopes * np.tile(rate, 2))
    ideal = MotorDriver(params.motor, ref.k_j, 4, voltage_limited=False)
    assert not ideal.modal and ideal.initial_mode() is None


def test_velocity_product_torque_is_model_notes_e3():
    """-r (M⁺)ᵀ c(r M⁺ omega_w), with the CM offset, for one state and for a batch."""
    params = make_params('skewed', **{'plant.model': 'rigid_body'})
    ref = reference(params)
    system = effect_sum(params)
    effect = system.effects[2]
    assert isinstance(effect, VelocityProduct) and effect in system.nonlinear_effects
    rng = np.random.default_rng(4)
    columns = rng.uniform(-200.0, 200.0, (system.layout.dynamic.stop, 5))
    forces = system.forces([effect], columns, np.zeros(4), ((0, 0, 0, 0),))
    for k in range(5):
        speeds = columns[:4, k]
        expected = -ref.r * ref.M_pinv.T @ velocity_product(ref, ref.r * ref.M_pinv @ speeds)
        assert_allclose(forces[:4, k], expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
        single = system.forces([effect], columns[:, k], np.zeros(4), ((0, 0, 0, 0),))
        assert_allclose(single[:4], forces[:4, k], rtol=1e-14, atol=1e-14)
    # It does no work: omega_wᵀ tau = v_rᵀ c = 0.
    assert abs(columns[:4, 0] @ forces[:4, 0]) < 1e-9 * np.abs(forces[:4, 0]).max()


@pytest.mark.parametrize('model', ['seed', 'rigid_body'])
def test_the_sum_of_effects_is_eq_21_with_the_driver_and_coulomb_friction(model):
    """EffectSum.rate is the ODE of solve_ode (speeds, angles, the three powers)."""
    params = make_params('skewed', **{'plant.model': model})
    ref = reference(params)
    system = effect_sum(params, DryFriction(COULOMB_TORQUE, COULOMB_SPEED))
    rng = np.random.default_rng(8)
    for _ in range(20):
        state = system.layout.zeros()
        state[:4] = rng.uniform(-300.0, 300.0, 4)
        command = rng.uniform(-5.0, 5.0, 4)
        mode = system.classify(state, command)
        speeds = state[:4]
        current = driver_currents(ref, command, speeds, True)
        dry = COULOMB_TORQUE * np.tanh(speeds / COULOMB_SPEED)
        load = ref.k_j * current - ref.B_eq * speeds - dry
        if model == 'rigid_body':
            load = load - ref.r * ref.M_pinv.T @ velocity_product(ref, ref.r * ref.M_pinv @ speeds)
        voltage = ref.R * current + ref.emf * speeds
        expected = np.concatenate([np.linalg.solve(ref.H, load), speeds,
                                   [voltage @ current, ref.R * current @ current,
                                    ref.B_eq * speeds @ speeds + speeds @ dry]])
        assert_allclose(system.rate(state, command, mode), expected, rtol=1e-11,
                        atol=1e-11 * np.abs(expected).max())


# -- Coulomb friction: one new module -----------------------------------------------------------

@pytest.mark.parametrize('arguments, message', [
    ((-0.01, 0.1), 'torque must be finite numbers >= 0'),
    ((math.nan, 0.1), 'torque must be finite numbers >= 0'),
    (([[0.01]], 0.1), 'torque must be finite numbers >= 0'),
    ((0.01, 0.0), 'coulomb_speed must be a finite number > 0'),
    ((0.01, math.inf), 'coulomb_speed must be a finite number > 0'),
    ((0.01, '0.1'), 'coulomb_speed must be a finite number > 0'),
])
def test_dry_friction_refuses_bad_parameters(arguments, message):
    """T_c >= 0 and finite; the regularisation speed finite and > 0."""
    with pytest.raises(ValueError, match=message):
        DryFriction(*arguments)


def test_dry_friction_per_wheel_torques_must_match_the_wheels():
    """One T_c per wheel is accepted for as many wheels as the plant has."""
    OmniPlant(make_params(), effects=[DryFriction([0.01, 0.02, 0.0, 0.01], 0.1)])
    with pytest.raises(ValueError, match=r'one value per wheel \(4\), got 3'):
        OmniPlant(make_params(), effects=[DryFriction([0.01, 0.02, 0.0], 0.1)])
    with pytest.raises(ValueError, match='effects must be Effect instances'):
        OmniPlant(make_params(), effects=['friction'])


def test_dry_friction_makes_the_plant_general_with_a_stable_substep():
    """Not linear in any mode: 'auto' integrates it generally, 'exact' is refused."""
    params = make_params()
    ref = reference(params)
    plant = OmniPlant(params, effects=[DryFriction(COULOMB_TORQUE, COULOMB_SPEED)])
    assert plant.integrator == 'general'
    assert [type(effect) for effect in plant.effects] == [WheelDynamics, MotorDriver,
                                                          DryFriction]
    # Stiffness T_c / c times the largest eigenvalue of H⁻¹ (1 / J_eq, the null space):
    # 592 /s, so 0.5 ms sub-steps keep it below 0.5.
    rate = COULOMB_TORQUE / COULOMB_SPEED * np.linalg.eigvalsh(np.linalg.inv(ref.H)).max()
    assert rate == pytest.approx(COULOMB_TORQUE / COULOMB_SPEED / ref.J_eq, rel=1e-9)
    assert plant.substep == pytest.approx(0.5e-3, rel=1e-12) and rate * plant.substep <= 0.5
    with pytest.raises(ValueError, match="'exact' does not apply.*dry friction"):
        OmniPlant(params, integrator='exact', effects=[DryFriction(0.01, 0.1)])
    plant.update_params(make_params(**{'motor.max_current': 3.0}))
    assert isinstance(plant.effects[-1], DryFriction) and plant.integrator == 'general'


@pytest.mark.parametrize('driver', ['ideal_current', 'voltage_limited'])
def test_a_coast_down_falls_at_tc_over_j_eq_and_stops(driver):
    """
    No viscous friction, no current, wheels fighting (null space): omega_i = ±(w0 - T_c t / J_eq).

    In null(Mᵀ) the body does not move and H_j acts as J_eq, and so does the dry friction's
    torque pattern: each wheel decelerates alone at T_c / J_eq until it stops at
    t = w0 J_eq / T_c, exactly while |omega| > 20 coulomb_speed (tanh = 1 in floats), then
    stays stopped; the friction book takes the whole kinetic energy.
    """
    params = make_params(**FRICTIONLESS, **{'plant.driver': driver})
    ref = reference(params)
    start = 30.0
    plant = OmniPlant(params, effects=[DryFriction(COULOMB_TORQUE, COULOMB_SPEED)])
    plant.reset(wheel_speeds=start * NULL_PATTERN)
    samples = [plant.step() for _ in range(1000)]
    times = np.array([s.time for s in samples])
    speeds = np.array([s.wheel_speeds for s in samples])
    deceleration = COULOMB_TORQUE / ref.J_eq
    stop = start / deceleration
    sliding = times < stop - 20.0 * COULOMB_SPEED / deceleration
    assert sliding.sum() > 400
    assert_allclose(speeds[sliding], np.outer(start - deceleration * times[sliding],
                                              NULL_PATTERN), rtol=0.0, atol=1e-12)
    angles = np.array([s.wheel_angles for s in samples])[sliding]
    travelled = start * times[sliding] - 0.5 * deceleration * times[sliding] ** 2
    assert_allclose(angles, np.outer(travelled, NULL_PATTERN), rtol=0.0, atol=1e-12)
    # It stops within one step of the closed form, and stays stopped.
    assert abs(times[np.argmax(np.abs(speeds[:, 0]) < COULOMB_SPEED)] - stop) < plant.period
    assert np.abs(speeds[-1]).max() < 1e-12
    assert all(np.abs(s.body_twist).max() < 1e-12 for s in samples)
    assert samples[-1].friction_loss == pytest.approx(plant.initial_kinetic_energy, rel=1e-9)
    assert max(abs(balance(plant, s)) for s in samples) < 1e-9 * plant.initial_kinetic_energy


@pytest.mark.parametrize('model, coulomb_speed, max_substep, speed_tolerance', [
    # A regularisation resolved by the sub-step: fourth order (0.25 ms: 3.7e-7 measured).
    ('seed', 1.0, 2.5e-4, 2e-6),
    ('rigid_body', 1.0, 2.5e-4, 1e-4),
    # The default-like 0.1 rad/s: a wheel reversing at ~800 rad/s² crosses the tanh in
    # ~0.25 ms, within one sub-step: ~2e-3 rad/s (1e-5 of the peak speed) per run.
    ('seed', 0.1, 1e-3, 5e-3),
    ('rigid_body', 0.1, 1e-3, 1.5e-2),
])
def test_dry_friction_follows_a_tight_ode(model, coulomb_speed, max_substep, speed_tolerance):
    """Into and out of the supply limit, wheels reversing through zero: as solve_ivp."""
    params = make_params(**{'plant.model': model})
    ref = reference(params)
    plant = OmniPlant(params, effects=[DryFriction(COULOMB_TORQUE, coulomb_speed)],
                      max_substep=max_substep)
    samples = run(plant, SWITCHING_SEGMENTS)
    expected = solve_ode(ref, SWITCHING_SEGMENTS, [s.time for s in samples],
                         rigid=model == 'rigid_body', torque=COULOMB_TORQUE,
                         speed=coulomb_speed)
    speeds = np.array([s.wheel_speeds for s in samples])
    assert_allclose(speeds, expected[:, :4], rtol=0.0, atol=speed_tolerance)
    assert_allclose(np.array([s.wheel_angles for s in samples]), expected[:, 4:8], rtol=0.0,
                    atol=speed_tolerance * 0.2)
    energy = books(samples)
    assert_allclose(energy, expected[:, 8:], rtol=0.0,
                    atol=speed_tolerance * 1e-3 * energy[:, 0].max())
    assert max(abs(balance(plant, s)) for s in samples) < 1e-8 * energy[:, 0].max()
    assert sum(s.mode_switches for s in samples) >= 5


def test_dry_friction_converges_at_fourth_order_once_resolved():
    """With a 1 rad/s regularisation the error falls >100 times from 1 ms to 0.25 ms."""
    params = make_params()
    ref = reference(params)
    errors = []
    for max_substep in (1e-3, 2.5e-4):
        plant = OmniPlant(params, effects=[DryFriction(COULOMB_TORQUE, 1.0)],
                          max_substep=max_substep)
        samples = run(plant, SWITCHING_SEGMENTS[:2])
        expected = solve_ode(ref, SWITCHING_SEGMENTS[:2], [s.time for s in samples],
                             torque=COULOMB_TORQUE, speed=1.0)
        errors.append(np.abs(np.array([s.wheel_speeds for s in samples])
                             - expected[:, :4]).max())
    assert errors[0] / errors[1] > 100.0 and errors[1] < 1e-6


# -- an effect that is linear per mode -----------------------------------------------------------

class ExtraDamping(Effect):
    """A toy linear effect: viscous friction d [N*m*s/rad] on every wheel, booked as friction."""

    name = 'extra damping'

    def __init__(self, damping: float):
        """Keep d."""
        super().__init__()
        self.damping = damping

    def bind(self, layout):
        """Keep the wheel speeds' and the friction book's rows; build the linear part."""
        super().bind(layout)
        self._speeds = layout['wheel_speeds']
        self._friction = layout['friction_loss'].start
        n = self._speeds.stop - self._speeds.start
        power = np.zeros((2 * n, 2 * n))
        power[:n, :n] = self.damping * np.eye(n)
        self._linear = LinearPart(np.full(n, self.damping), 0.0, np.zeros(n), np.zeros(n),
                                  (('friction_loss', power),))

    def add_force(self, state, command, mode, out):
        """Add -d omega_w [N*m]."""
        out[self._speeds] -= self.damping * state[self._speeds]

    def add_integrands(self, state, command, mode, out):
        """Add d |omega_w|² [W] to the friction book."""
        speeds = state[self._speeds]
        out[self._friction] += self.damping * (speeds * speeds).sum(axis=0)

    def linear_part(self, mode):
        """Return damping d, no input, its power."""
        return self._linear


@pytest.mark.parametrize('integrator', ['auto', 'general'])
def test_a_linear_effect_keeps_the_exact_integrator_and_is_the_configured_friction(integrator):
    """ExtraDamping(d) is the plant with wheel.viscous_friction + d, into the supply limit."""
    extra = 3e-4
    base = make_params()
    plant = OmniPlant(base, integrator=integrator, effects=[ExtraDamping(extra)])
    assert plant.integrator == ('exact' if integrator == 'auto' else 'general')
    twin = OmniPlant(make_params(**{'wheel.viscous_friction':
                                    base.wheel.viscous_friction + extra}))
    mine, theirs = run(plant, SWITCHING_SEGMENTS), run(twin, SWITCHING_SEGMENTS)
    assert any(s.voltage_limited.any() for s in mine)
    for name in ('wheel_speeds', 'wheel_angles', 'applied_currents', 'electrical_energy',
                 'copper_loss', 'friction_loss', 'kinetic_energy'):
        actual = np.array([getattr(s, name) for s in mine])
        expected = np.array([getattr(s, name) for s in theirs])
        assert_allclose(actual, expected, rtol=0.0, atol=1e-10 * max(1.0, np.abs(expected).max()),
                        err_msg=name)


# -- an effect with a state of its own -----------------------------------------------------------

class LaggedCoupling(Effect):
    """
    A toy effect with its own state: wheel 1 dragged towards a lagging copy of its speed.

    ``x' = (omega_1 - x) / lag``, torque ``-k (omega_1 - x)`` on wheel 1; its power
    ``k (omega_1 - x) omega_1`` goes to the friction book so that the books still close.
    """

    name = 'lagged coupling'

    def __init__(self, gain: float, lag: float):
        """Keep the coupling's gain [N*m*s/rad] and lag [s]."""
        super().__init__()
        self.gain, self.lag = gain, lag

    def state_blocks(self):
        """Return the lagging speed x [rad/s]."""
        return (StateBlock('lagged_speed', 1, StateKind.COORDINATE, 'rad/s'),)

    def bind(self, layout):
        """Keep the rows of wheel 1, x and the friction book."""
        super().bind(layout)
        self._wheel = layout['wheel_speeds'].start
        self._lagged = layout['lagged_speed'].start
        self._friction = layout['friction_loss'].start

    def add_force(self, state, command, mode, out):
        """Add the coupling torque to wheel 1 and x' to the lagging speed."""
        slip = state[self._wheel] - state[self._lagged]
        out[self._wheel] -= self.gain * slip
        out[self._lagged] += slip / self.lag

    def add_integrands(self, state, command, mode, out):
        """Add the coupling's power [W] to the friction book."""
        out[self._friction] += self.gain * (state[self._wheel] - state[self._lagged]) \
            * state[self._wheel]


def test_an_effect_with_its_own_state_is_integrated_with_the_rest():
    """The lagging state is laid out, integrated and reported; the wheels follow its ODE."""
    params = make_params(**{'plant.driver': 'ideal_current'})
    ref = reference(params)
    gain, lag = 2e-3, 0.05
    plant = OmniPlant(params, effects=[LaggedCoupling(gain, lag)])
    assert plant.integrator == 'general'
    layout = plant.layout
    assert layout.names[:3] == ('wheel_speeds', 'wheel_angles', 'lagged_speed')
    command = np.array([2.0, -1.0, 0.5, 1.0])
    samples = run(plant, [(0.3, command)])

    def rhs(_, state):
        speeds, lagged = state[:4], state[4]
        load = ref.k_j * command - ref.B_eq * speeds
        load[0] -= gain * (speeds[0] - lagged)
        return np.concatenate([np.linalg.solve(ref.H, load), [(speeds[0] - lagged) / lag]])

    expected = solve_ivp(rhs, (0.0, 0.3), np.zeros(5), method='DOP853', rtol=1e-13,
                         atol=1e-13).y[:, -1]
    # RK4 on the coupling (rates 12 /s and 20 /s) at 1 ms: ~1e-12 relative.
    assert_allclose(samples[-1].wheel_speeds, expected[:4], rtol=1e-10, atol=0.0)
    assert plant.state[layout['lagged_speed']][0] == pytest.approx(expected[4], rel=1e-10)
    assert abs(balance(plant, samples[-1])) < 1e-10 * samples[-1].electrical_energy
    plant.reset()
    assert plant.state[layout['lagged_speed']][0] == 0.0


def test_a_velocity_state_needs_a_base_dynamics_with_its_inertia():
    """An effect cannot add a VELOCITY block that the base dynamics has no inertia for."""

    class Flywheel(Effect):
        def state_blocks(self):
            return (StateBlock('flywheel_speed', 1, StateKind.VELOCITY, 'rad/s'),)

        def add_force(self, state, command, mode, out):
            pass

    with pytest.raises(ValueError, match='VELOCITY blocks .5 states. must be those the base'):
        OmniPlant(make_params(), effects=[Flywheel()])


# -- event location -------------------------------------------------------------------------------

def _cosine_guards(frequency: float, level: float):
    """Return guard_at and its samples for g(t) = cos(2 pi f t) - level (one guard)."""
    def guard(time: float) -> float:
        return math.cos(2.0 * math.pi * frequency * time) - level

    def rate(time: float) -> float:
        return -2.0 * math.pi * frequency * math.sin(2.0 * math.pi * frequency * time)
    return guard, rate


@pytest.mark.parametrize('frequency, level, expected', [
    (100.0, 0.5, math.acos(0.5) / (2.0 * math.pi * 100.0)),     # crosses at 1.67 ms
    (100.0, -0.5, None),                                         # stays above: no crossing
    (400.0, 0.99, math.acos(0.99) / (2.0 * math.pi * 400.0)),   # crosses early, returns by 2.5 ms
])
def test_first_crossing_is_located_on_the_solution(frequency, level, expected):
    """Located by brentq on guard_at to 4 ulp of the span, after cubic Hermite screens of 1 ms."""
    guard, rate = _cosine_guards(frequency, level)
    times = np.linspace(0.0, 3e-3, 4)
    values = np.array([[guard(t)] for t in times])
    rates = np.array([[rate(t)] for t in times])
    found = first_crossing(times, values, rates, np.zeros(1), lambda t, i: guard(t))
    if expected is None:
        assert found is None
    else:
        assert found[1] == 0 and found[0] == pytest.approx(expected, abs=1e-15)


def test_first_crossing_takes_the_earliest_guard_and_a_start_outside():
    """Of two guards the first to cross; a guard already beyond at the start crosses at 0."""
    first, first_rate = _cosine_guards(100.0, 0.9)
    second, second_rate = _cosine_guards(100.0, 0.5)
    times = np.array([0.0, 1e-3, 2e-3])
    values = np.array([[second(t), first(t)] for t in times])
    rates = np.array([[second_rate(t), first_rate(t)] for t in times])
    found = first_crossing(times, values, rates, np.zeros(2),
                           lambda t, i: (second, first)[i](t))
    assert found[1] == 1 and found[0] == pytest.approx(math.acos(0.9) / (2 * math.pi * 100.0),
                                                       abs=1e-15)
    outside = first_crossing(times, values - 2.0, rates, np.zeros(2),
                             lambda t, i: (second, first)[i](t) - 2.0)
    assert outside == (0.0, 0)
