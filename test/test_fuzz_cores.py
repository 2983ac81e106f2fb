"""
Fuzzing of the controller core and the plant core with hypothesis.

:class:`~ssl_omni_control.control.controller.OmniController` (``set_command``, ``set_feedback``,
``step``, ``apply(prepare_setup(...))``) and :class:`~ssl_omni_sim.plant.omni_plant.OmniPlant`
(``command``, ``step``, ``reset``, ``update_params``) are driven with sequences of good and
extreme inputs: NaN, +-Inf, +-1.797e308, subnormals, -0.0, wrong lengths and types, stale
inputs, finite huge vectors such as [1.797e308, 1.797e308, 0, 0] and
[1e308, -1e308, 1e308, -1e308], twists such as (1.797e308, 1.797e308, 0), and retunes to
extreme values of every writable parameter. The properties:

- no exception but ValueError (the plant's PlantInputError is one) escapes; an input that is
  not n finite real numbers is refused, and n plausible finite ones are accepted (wheel
  speeds beyond 150 rad/s, bools and numeric strings may go either way);
- a refused input changes nothing: a twin core that never saw it gives the same outputs, bit
  for bit;
- every output current is finite and within +-motor.max_current (+1e-9), every reference and
  every plant sample finite;
- after the bad inputs, good commands and feedback make the controller track again, in closed
  loop with an OmniPlant for 1 s (the loop of :mod:`ssl_omni_sim.studies.lockstep`);
- a command (a, b, 0) with huge finite a, b gives a reference in the direction atan2(b, a) at
  the velocity limit.
"""

import math
import warnings

from conftest import default_flat, make_params
from hypothesis import example, given, HealthCheck, settings, strategies as st
import numpy as np
import pytest
from ssl_omni_control.control.controller import OmniController, prepare_setup
from ssl_omni_control.control.reference import limit_velocity
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.plant.omni_plant import OmniPlant, PlantInputError
from ssl_omni_sim.plant.schema import PLANT_SCHEMA
from ssl_omni_sim.studies.config import params_from_flat, STUDY_SCHEMA

#: Reproducible and database-free; ``max_examples`` is set per test.
BASE = settings(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

NAN = float('nan')
INF = float('inf')
HUGE = 1.797e308
N = 4
PERIOD = 1e-3
SLACK = 1e-9

SPECIAL_FLOATS = (NAN, INF, -INF, HUGE, -HUGE, 1e308, -1e308, 5e-324, -5e-324, 1e-310,
                  2.2250738585072014e-308, -0.0, 0.0)
#: The finite huge wheel vectors and twists of the brief.
HUGE_WHEELS = ([HUGE, HUGE, 0.0, 0.0], [1e308, -1e308, 1e308, -1e308], [HUGE] * 4,
               [-HUGE, HUGE, HUGE, -HUGE], [1e300, 0.0, 0.0, 0.0])
HUGE_TWISTS = ((HUGE, HUGE, 0.0), (1e308, -1e308, 0.0), (HUGE, 0.0, HUGE), (-HUGE, 1e-300, 0.0))

any_floats = st.one_of(st.sampled_from(SPECIAL_FLOATS), st.floats(), st.floats(-20.0, 20.0))

PARAMS = {mode: make_params(**{'controller.mode': mode}) for mode in ('lqr', 'siso')}
MODEL = OmniModel(PARAMS['lqr'])
LINEAR_LIMIT = PARAMS['lqr'].controller.max_linear_velocity
WRITABLE = {name: STUDY_SCHEMA.by_name[name] for name in STUDY_SCHEMA.runtime}
#: Two controllers per mode, built once (a design costs milliseconds): see :func:`controller`.
_CONTROLLERS = {mode: [OmniController(params, model=MODEL) for _ in range(2)]
                for mode, params in PARAMS.items()}
_SETUPS = {mode: cores[0].setup for mode, cores in _CONTROLLERS.items()}


def controller(mode, index=0):
    """Return controller ``index`` of ``mode`` as new: the mode's setup, then reset()."""
    core = _CONTROLLERS[mode][index]
    core.apply(_SETUPS[mode])
    core.reset()
    return core


@st.composite
def inputs(draw, n, good=st.floats(-20.0, 20.0), plausible=math.inf):
    """
    Draw ``(value, valid)``: an input meant as a vector of ``n`` numbers, and its validity.

    Valid means what the cores document: n real numbers, all finite. ``valid`` is None where
    refusing and accepting are both correct: bools and numeric strings (the controller
    converts them as numpy does, the plant refuses them), and finite values beyond
    ``plausible`` (the controller refuses wheel speeds no motor reaches).
    """
    kind = draw(st.sampled_from(['good'] * 3 + ['floats'] * 3 + ['huge', 'wrong_length',
                                                                 'ints', 'bool', 'strings',
                                                                 'nested', 'none', 'scalar',
                                                                 'complex', 'complex_array',
                                                                 'object', 'mapping']))
    if kind == 'good':
        values = draw(st.lists(good, min_size=n, max_size=n))
        return np.array(values), True
    if kind == 'floats':
        values = draw(st.lists(any_floats, min_size=n, max_size=n))
        container = draw(st.sampled_from([list, tuple, np.array]))
        valid = all(math.isfinite(v) for v in values)
        if valid and max(map(abs, values)) > plausible:
            valid = None
        return container(values), valid
    if kind == 'huge':
        values = list(draw(st.sampled_from(HUGE_WHEELS if n == N else HUGE_TWISTS)))
        return values, True if plausible == math.inf else None
    if kind == 'wrong_length':
        size = draw(st.sampled_from([0, n - 1, n + 1, 10_000]))
        return np.full(size, draw(st.floats(-1.0, 1.0))), False
    if kind == 'ints':
        values = draw(st.lists(st.integers(-10**6, 10**6), min_size=n, max_size=n))
        return values, True if max(map(abs, values)) <= plausible else None
    if kind in ('bool', 'strings'):
        return ([True] * n if kind == 'bool' else ['1.0'] * n), None
    return {'nested': [[0.0] * n], 'none': None, 'scalar': 1.0, 'complex': [1j] * n,
            'complex_array': np.full(n, 1.0 + 1j), 'object': [object()] * n,
            'mapping': {'x': 1.0}}[kind], False


def angle_gap(a, b):
    """Return the distance between two angles on the circle [rad]."""
    return abs(math.remainder(a - b, 2.0 * math.pi))


def check_output(output, controller):
    """Assert a control step's output is finite and within the current limit in force."""
    currents = output.currents
    assert isinstance(currents, np.ndarray) and currents.shape == (N,)
    assert np.isfinite(currents).all(), f'non-finite currents {currents.tolist()}'
    limit = controller.params.motor.max_current
    assert np.abs(currents).max() <= limit + SLACK, (currents.tolist(), limit)
    for name in ('twist', 'twist_rate', 'wheel_speeds', 'wheel_accelerations'):
        value = getattr(output.reference, name)
        assert np.isfinite(value).all(), f'non-finite reference {name} {value.tolist()}'
    if not output.feedback_ok:
        assert not currents.any(), 'current without feedback'
    assert not getattr(output, 'fault', False), 'the law gave a non-finite current (fault)'


def guarded(call, *args):
    """Return ``(True, result)``, or ``(False, None)`` if ``call`` raised a ValueError."""
    try:
        return True, call(*args)
    except ValueError:
        return False, None


class Driver:
    """Runs controller operations on a fuzzed core and a twin that only sees valid inputs."""

    def __init__(self, mode):
        self.core = controller(mode, 0)
        self.twin = controller(mode, 1)
        self.time = 0.0

    def run(self, operation):
        """Apply one operation; assert refusal iff invalid, and equal outputs of the twins."""
        kind, value = operation
        if kind in ('command', 'feedback'):
            value, valid = value
            core, twin = ((self.core.set_command, self.twin.set_command) if kind == 'command'
                          else (self.core.set_feedback, self.twin.set_feedback))
            accepted, _ = guarded(core, value, self.time)
            assert valid is None or accepted == valid, (kind, value, accepted)
            if accepted:
                twin(value, self.time)
        elif kind == 'wait':
            self.time += value
        else:
            for _ in range(value):
                self.time += PERIOD
                output = self.core.step(self.time)
                twin = self.twin.step(self.time)
                check_output(output, self.core)
                assert np.array_equal(output.currents, twin.currents), 'a refused input mattered'


def operations(n_max=30):
    """Return the strategy of controller operation sequences."""
    return st.lists(st.one_of(
        st.tuples(st.just('command'), inputs(3, st.floats(-5.0, 5.0))),
        st.tuples(st.just('feedback'), inputs(N, st.floats(-150.0, 150.0), plausible=150.0)),
        st.tuples(st.just('step'), st.integers(1, 5)),
        st.tuples(st.just('wait'), st.sampled_from([0.01, 0.06, 0.6, 5.0])),
    ), min_size=1, max_size=n_max)


@settings(BASE, max_examples=150)
@given(mode=st.sampled_from(['lqr', 'siso']), ops=operations())
def test_controller_survives_any_inputs(mode, ops):
    """
    Any sequence of commands, feedback, waits and steps: refusals only for invalid inputs.

    Every output is finite and within the current limit, and equals the output of a twin that
    never saw the refused inputs.
    """
    driver = Driver(mode)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        for operation in ops:
            driver.run(operation)


def loop_step(core, plant, sample, command, time):
    """Close the loop for one period at ``time`` [s]: check the output; return the next sample."""
    core.set_command(command, time)
    core.set_feedback(sample.measured_wheel_speeds, time)
    output = core.step(time)
    check_output(output, core)
    plant.command(output.currents)
    return plant.step()


def closed_loop(core, plant, command, start, duration=1.0):
    """Run ``core`` against ``plant`` from ``start`` [s]; return the body twists."""
    sample = plant.reset()
    twists = []
    for k in range(int(round(duration / PERIOD))):
        sample = loop_step(core, plant, sample, command, start + k * PERIOD)
        twists.append(sample.body_twist)
    return np.array(twists)


def assert_tracks(twists, command):
    """Assert the last 0.1 s of ``twists`` hold ``command`` to 1 % (+ 5 mm/s, 0.02 rad/s)."""
    tolerance = 0.01 * np.abs(command) + np.array([0.005, 0.005, 0.02])
    error = np.abs(twists[-100:] - np.asarray(command)).max(axis=0)
    assert (error <= tolerance).all(), (error.tolist(), list(command))


good_twists = st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-4.0, 4.0))


@settings(BASE, max_examples=20)
@given(mode=st.sampled_from(['lqr', 'siso']), ops=operations(15), command=good_twists)
def test_controller_tracks_after_bad_inputs(mode, ops, command):
    """After any inputs, 2 s of good commands and feedback track the command again."""
    driver = Driver(mode)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        for operation in ops:
            kind, value = operation
            if kind in ('command', 'feedback'):
                # Only recovery is asserted here (the exception types are another test's).
                call = driver.core.set_command if kind == 'command' else driver.core.set_feedback
                try:
                    call(value[0], driver.time)
                except Exception:  # noqa: B902
                    pass
            elif kind == 'wait':
                driver.time += value
            else:
                for _ in range(value):
                    driver.time += PERIOD
                    driver.core.step(driver.time)
    # 2 s: a fast arc takes up to 1.1 s to reach, its ground acceleration within the limit.
    twists = closed_loop(driver.core, OmniPlant(PARAMS[mode]), command, driver.time + PERIOD,
                         duration=2.0)
    # What the limits let through (a fast arc is scaled to the centripetal limit).
    assert_tracks(twists, limit_velocity(command, driver.core.setup.limits, MODEL))


#: Extreme and ordinary values for every writable parameter, by kind.
DOUBLE_VALUES = (NAN, INF, -INF, -1.0, 0.0, -0.0, 5e-324, 1e-300, 1e-6, 0.5, 1.0, 2.0, 50.0,
                 1e6, 1e300, 1e308, HUGE)
ARRAY_VALUES = ([], [NAN], [INF], [-1.0], [0.0], [1e-300], [1.0], [1e3], [1e300], [1e308],
                [HUGE], [1.0, 2.0], [1.0] * N, [1.0] * (N + 1))


def retune_values(name):
    """Return the strategy of values for the writable parameter ``name``."""
    spec = WRITABLE[name]
    if spec.kind == 'double':
        return st.one_of(st.sampled_from(DOUBLE_VALUES), st.floats(0.0, 1e3))
    if spec.kind == 'double_array':
        return st.sampled_from(ARRAY_VALUES)
    if spec.kind == 'integer':
        return st.sampled_from([-1, 0, 1, 2, 3, 4, 20, 21])
    if spec.kind == 'bool':
        return st.booleans()
    return st.sampled_from(list(spec.choices) + ['', 'pid'])


@st.composite
def retunes(draw):
    """Draw a dict of 1-3 writable parameters with extreme or ordinary values."""
    names = draw(st.lists(st.sampled_from(sorted(WRITABLE)), min_size=1, max_size=3,
                          unique=True))
    overrides = {name: draw(retune_values(name)) for name in names}
    if 'controller.siso.kp' in overrides or 'controller.siso.ki' in overrides:
        # Hand-set gains come in pairs: give the other one a plain value most of the time.
        kp = overrides.setdefault('controller.siso.kp', [1.2])
        overrides.setdefault('controller.siso.ki', [56.0] if kp else [])
    return overrides


def retuned_setup(core, mode, overrides):
    """Return the setup of ``overrides`` over ``mode``'s defaults, or None if refused."""
    flat = default_flat(**{'controller.mode': mode})
    flat.update(overrides)
    try:
        return prepare_setup(params_from_flat(flat), core.model)
    except ValueError:
        return None


@settings(BASE, max_examples=60)
@given(mode=st.sampled_from(['lqr', 'siso']),
       ops=st.lists(st.one_of(st.tuples(st.just('retune'), retunes()),
                              st.tuples(st.just('drive'), st.integers(1, 30))),
                    min_size=1, max_size=6),
       command=st.sampled_from([(1.0, 0.5, 2.0), (3.0, 0.0, 10.0), HUGE_TWISTS[0]]))
@example(mode='siso', ops=[('retune', {'controller.siso.damping': 1e308}), ('drive', 5)],
         command=(1.0, 0.5, 2.0))
@example(mode='lqr', ops=[('retune', {'controller.siso.damping': 1e308}),
                          ('retune', {'controller.siso.damping': 1e308,
                                      'controller.mode': 'siso'}), ('drive', 5)],
         command=(1.0, 0.5, 2.0))
@example(mode='siso', ops=[('retune', {'controller.siso.kp': [1e308],
                                       'controller.siso.ki': [56.0]}), ('drive', 5)],
         command=(1.0, 0.5, 2.0))
def test_controller_retunes_to_any_values(mode, ops, command):
    """
    Retunes of writable parameters to any value: refused with ValueError, or working.

    After an accepted retune the controller, fed at rest and then with the wheel speeds of a
    plant, gives finite currents within the (new) limit.
    """
    core = controller(mode)
    plant = OmniPlant(PARAMS[mode])
    sample = plant.reset()
    time = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        for kind, value in ops:
            if kind == 'retune':
                setup = retuned_setup(core, mode, value)
                if setup is not None:
                    core.apply(setup)
                continue
            for _ in range(value):
                time += PERIOD
                sample = loop_step(core, plant, sample, command, time)


@settings(BASE, max_examples=60)
@given(a=st.one_of(st.sampled_from([HUGE, -HUGE, 1e308, -1e308, 1e300]),
                   st.floats(1e300, HUGE), st.floats(-HUGE, -1e300)),
       b=st.one_of(st.sampled_from([HUGE, -HUGE, 1e308, -1e308, 0.0, -0.0, 1e-300, 5e-324]),
                   st.floats(-HUGE, HUGE)),
       mode=st.sampled_from(['lqr', 'siso']))
def test_huge_command_keeps_its_direction(a, b, mode):
    """
    (a, b, 0) with |a| huge: the limited target and the reference point along atan2(b, a).

    The target after the velocity limit (``reference.limit_velocity``) has the speed limit's
    magnitude; the controller's reference moves that way from the first step.
    """
    core = controller(mode)
    direction = math.atan2(b, a)
    target = limit_velocity((a, b, 0.0), core.setup.limits, MODEL)
    assert np.isfinite(target).all() and target[2] == 0.0, target.tolist()
    assert angle_gap(math.atan2(target[1], target[0]), direction) <= 1e-12, target.tolist()
    assert abs(math.hypot(target[0], target[1]) - LINEAR_LIMIT) <= 1e-12, target.tolist()
    core.set_command((a, b, 0.0), 0.0)
    for k in range(3):
        core.set_feedback(np.zeros(N), k * PERIOD)
        twist = core.step(k * PERIOD).reference.twist
        assert twist[0] or twist[1], 'the reference does not move'
        assert angle_gap(math.atan2(twist[1], twist[0]), direction) <= 1e-9, twist.tolist()


@pytest.mark.parametrize('command', HUGE_TWISTS[:2] + ((-HUGE, -HUGE, 0.0),))
def test_huge_command_reaches_the_velocity_limit(command):
    """After 1 s of (a, b, 0) with huge a, b the reference runs at 3 m/s along atan2(b, a)."""
    core = controller('lqr')
    for k in range(1000):
        core.set_command(command, k * PERIOD)  # re-sent, as a teleop does
        core.set_feedback(np.zeros(N), k * PERIOD)
        twist = core.step(k * PERIOD).reference.twist
    assert abs(math.hypot(twist[0], twist[1]) - LINEAR_LIMIT) <= 1e-9, twist.tolist()
    assert angle_gap(math.atan2(twist[1], twist[0]),
                     math.atan2(command[1], command[0])) <= 1e-9, twist.tolist()


# --- the defects found, as plain reproductions --------------------------------------------

@pytest.mark.parametrize('mode', ['lqr', 'siso'])
@pytest.mark.parametrize('speeds', HUGE_WHEELS[:4],
                         ids=['huge_pair', 'alternating', 'all_huge', 'fighting'])
def test_huge_finite_feedback_gives_finite_currents(mode, speeds):
    """Wheel speeds such as [1.797e308, 1.797e308, 0, 0]: refused, or finite currents."""
    core = controller(mode)
    core.set_command((1.0, 0.0, 0.0), 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        guarded(core.set_feedback, np.array(speeds), 0.0)
        check_output(core.step(0.0), core)
        core.set_feedback(np.zeros(N), PERIOD)
        check_output(core.step(PERIOD), core)


def test_hand_set_huge_gain_is_refused_or_finite():
    """controller.siso.kp = [1e308] is refused by the design, or its currents are finite."""
    core = controller('siso')
    setup = retuned_setup(core, 'siso', {'controller.siso.kp': [1e308],
                                         'controller.siso.ki': [56.0]})
    if setup is None:
        return
    core.apply(setup)
    core.set_command((1.0, 0.0, 0.0), 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        core.set_feedback(np.array([10.0, 0.0, 0.0, 0.0]), 0.0)
        check_output(core.step(0.0), core)


def test_huge_damping_is_a_value_error():
    """controller.siso.damping = 1e308 in siso mode: the design raises ValueError, or works."""
    core = controller('siso')
    setup = retuned_setup(core, 'siso', {'controller.siso.damping': 1e308})
    if setup is not None:
        core.apply(setup)
        core.set_feedback(np.zeros(N), 0.0)
        check_output(core.step(0.0), core)


#: Inputs that are not real numbers: each must be refused with ValueError, not TypeError, and
#: never read as something else (a complex array would lose its imaginary part).
NOT_REAL = {'complex_list': [1j] * 3, 'complex_array': np.full(3, 1.0 + 1.0j),
            'objects': [object()] * 3, 'mapping': {'x': 1.0}}


@pytest.mark.parametrize('kind', sorted(NOT_REAL))
@pytest.mark.parametrize('method', ['set_command', 'set_feedback'])
def test_inputs_that_are_not_real_numbers_are_value_errors(method, kind):
    """set_command and set_feedback refuse complex numbers and objects with ValueError."""
    core = controller('lqr')
    value = NOT_REAL[kind]
    if method == 'set_feedback' and kind != 'mapping':
        value = list(value) + [value[0]] if kind != 'complex_array' else np.full(N, 1.0 + 1.0j)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        with pytest.raises(ValueError):
            getattr(core, method)(value, 0.0)


# --- the plant ------------------------------------------------------------------------------

def sample_fields(sample):
    """Return every numeric field of a PlantSample as one float64 array."""
    return np.concatenate([np.atleast_1d(np.asarray(value, dtype=float)).ravel()
                           for value in sample])


def check_sample(sample, plant, books=True):
    """
    Assert a plant sample is finite and its command within the limit in force.

    With ``books``, also that the energy books close to 1e-6 (relative): electrical = copper
    + friction + gear + the change of kinetic energy.
    """
    values = sample_fields(sample)
    bad = [name for name, value in zip(sample._fields, sample)
           if not np.isfinite(np.asarray(value, dtype=float)).all()]
    assert np.isfinite(values).all(), f'non-finite sample fields {bad}'
    limit = plant.params.motor.max_current
    assert np.abs(sample.commanded_currents).max() <= limit + SLACK
    if not books:
        return
    books = (sample.copper_loss + sample.friction_loss + sample.gear_loss
             + sample.kinetic_energy - plant.initial_kinetic_energy)
    scale = 1.0 + abs(sample.electrical_energy) + abs(books)
    assert abs(sample.electrical_energy - books) <= 1e-6 * scale, 'the energy books'


plant_operations = st.lists(st.one_of(
    st.tuples(st.just('command'), inputs(N, st.floats(-10.0, 10.0))),
    st.tuples(st.just('step'), st.integers(1, 30)),
    st.tuples(st.just('reset'), st.none()),
), min_size=1, max_size=25)


@settings(BASE, max_examples=100)
@given(model=st.sampled_from(['seed', 'rigid_body']),
       driver=st.sampled_from(['voltage_limited', 'ideal_current']), ops=plant_operations)
def test_plant_survives_any_commands(model, driver, ops):
    """
    Any sequence of commands, steps and resets: PlantInputError iff the command is invalid.

    Every sample is finite with its command within the limit and the energy books closed, and
    equals the sample of a twin plant that never saw the refused commands.
    """
    params = make_params(**{'plant.model': model, 'plant.driver': driver})
    plant, twin = OmniPlant(params), OmniPlant(params)
    for kind, value in ops:
        if kind == 'command':
            value, valid = value
            try:
                plant.command(value)
                accepted = True
            except PlantInputError:
                accepted = False
            assert accepted == bool(valid), value
            if valid:
                twin.command(value)
        elif kind == 'reset':
            assert np.array_equal(sample_fields(plant.reset()), sample_fields(twin.reset()))
        else:
            for _ in range(value if model == 'seed' else min(value, 5)):
                sample, twin_sample = plant.step(), twin.step()
                check_sample(sample, plant)
                assert np.array_equal(sample_fields(sample), sample_fields(twin_sample))


@settings(BASE, max_examples=40)
@given(field=st.sampled_from(['wheel_speeds', 'twist', 'wheel_angles', 'pose']),
       data=st.data())
def test_plant_reset_to_any_state(field, data):
    """reset() refuses (PlantInputError) what it cannot represent, or gives finite samples."""
    length = 3 if field in ('twist', 'pose') else N
    value, valid = data.draw(inputs(length, st.floats(-100.0, 100.0)))
    if value is None:
        valid = True  # the default state
    plant = OmniPlant(PARAMS['lqr'])
    try:
        sample = plant.reset(**{field: value})
    except PlantInputError:
        # Refusing a state no robot reaches is fine; refusing a plausible one is not.
        assert not valid or max(abs(v) for v in np.ravel(value)) > 1e6, value
        return
    assert valid, value
    # Far beyond any real speed the books lose digits (float sums of huge energies).
    plausible = value is None or max(abs(v) for v in np.ravel(value)) <= 1e6
    check_sample(sample, plant, books=plausible)
    plant.command([1.0, -1.0, 1.0, -1.0])
    check_sample(plant.step(), plant, books=plausible)


PLANT_WRITABLE = PLANT_SCHEMA.runtime


@settings(BASE, max_examples=40)
@given(overrides=st.dictionaries(st.sampled_from(PLANT_WRITABLE), st.sampled_from(DOUBLE_VALUES),
                                 min_size=1, max_size=2),
       command=inputs(N, st.floats(-10.0, 10.0)).filter(lambda c: c[1]))
def test_plant_update_params_to_any_values(overrides, command):
    """update_params with writable values: refused (ValueError), or finite samples after."""
    plant = OmniPlant(PARAMS['lqr'])
    plant.command([2.0, 2.0, -2.0, -2.0])
    for _ in range(10):
        plant.step()
    flat = default_flat(**overrides)
    try:
        plant.update_params(params_from_flat(flat))
    except ValueError:
        return
    plant.command(command[0])
    for _ in range(20):
        check_sample(plant.step(), plant)
