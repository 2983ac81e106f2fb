"""
The firmware export (``ssl_omni firmware``), proven against the Python controller.

Oracle: :class:`~ssl_omni_control.control.controller.OmniController` in closed loop with the
plant (the lockstep runner), recorded step by step: the reference and its rate, the measured
wheel speeds, the state before and after, the currents and whether the limit acted. The
generated C, compiled with ``cc -std=c99 -Wall -Wextra -Werror -pedantic``, runs on the same
inputs:

- from the same state, step for step: float32 within 1e-4 of the run's peak current, q31
  and q15 within the bound :func:`quantisation_bound` derives from the scaling (for the
  run's signal peaks), limit flags equal, integrators and delay states within their bounds;
- free running (its own state throughout): float32 and q31 within 1e-4 of the run's peak;
- in the loop, in place of the Python law: the RMS tracking error within 1 % of Python's
  for float32 and q31 (q15's figure is printed, and must stay within 25 %: it still tracks).

Designs: the two shipped configs, 3 and 5 wheels, both modes; the scenarios ``step``,
``spin_drive``, ``random`` and ``saturation`` (the step scenario at 0.8 A: the limit acts in
a quarter of the steps, the anti-windup with it). The full matrix is ``slow``.
"""

import argparse
import ctypes
import functools
import math
import os
import subprocess

from firmware_harness import (compile_library, CompiledFirmware, compiler, FirmwareController,
                              record_run)
import numpy as np
import pytest
from ssl_omni_control.control.controller import prepare_setup
from ssl_omni_control.control.firmware import (cost_columns, FixedPointError,
                                               format_cost_table, generate_firmware,
                                               quantisation_bound, scale_law, struct_bytes)
from ssl_omni_control.control.firmware.cost import TARGET_TYPES
from ssl_omni_control.control.firmware.fixed_point import full_scale_peaks, INTEGRATOR_BITS
from ssl_omni_control.control.reference import ReferenceShaper
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.cli import firmware as firmware_cli
from ssl_omni_sim.plant.schema import PLANT_SPECS
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.report import analyse
from ssl_omni_sim.studies.scenarios import get_scenario
import yaml

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
REPORT_CONFIG = os.path.join(ROOT, 'config', 'itandroids_ss.yaml')
ASYMMETRIC_CONFIG = os.path.join(ROOT, 'config', 'ssl_asymmetric.yaml')
#: (config file, overrides) of each robot.
LAYOUTS = {
    'report': (REPORT_CONFIG, {}),
    'asymmetric': (ASYMMETRIC_CONFIG, {}),
    'three_wheel': (REPORT_CONFIG, {'robot.wheel_angles_deg': [0.0, 120.0, 240.0],
                                    'robot.wheel_betas_deg': [0.0, 0.0, 0.0],
                                    'robot.wheel_distance': 0.09}),
    'five_wheel': (REPORT_CONFIG, {'robot.wheel_angles_deg': [0.0, 72.0, 144.0, 216.0, 288.0],
                                   'robot.wheel_betas_deg': [0.0] * 5}),
}
#: Design options beyond the file's defaults (LQR: body_consistent, 2 delay steps; SISO:
#: body_consistent; feedforward on).
VARIANTS = {
    'default': {},
    'lqr_no_delay': {'controller.lqr.delay_steps': 0},
    'lqr_full': {'controller.lqr.feedback': 'full'},
    'siso_raw': {'controller.siso.feedback': 'raw'},
    'no_feedforward': {'controller.feedforward': False},
}
#: The (mode, variant) pairs that differ: an option of one mode changes nothing in the other.
DESIGNS = [(mode, variant) for mode in ('lqr', 'siso') for variant in VARIANTS
           if not variant.startswith(('lqr_', 'siso_')) or variant.startswith(mode)]
#: The scenarios, by name: (built-in scenario, overrides that go with it).
SCENARIOS = {
    'step': ('step', {}),
    'spin_drive': ('spin_drive', {}),
    'random': ('random', {}),
    # The limit acts through every reference ramp: saturation and anti-windup.
    'saturation': ('step', {'motor.max_current': 0.8}),
}
NUMERICS = ('float32', 'q31', 'q15')
MODES = ('lqr', 'siso')
#: The float32 and free-running tolerance: of the run's peak current.
RELATIVE_TOLERANCE = 1e-4
#: Closed loop: RMS tracking error ratio to Python's, float32 and q31 (the issue's 1 %) ...
RMS_TOLERANCE = 0.01
#: ... and q15, which the issue only asks to measure (0.998 to 1.055 over every layout, mode,
#: scenario and plant; README "On the robot"): a sanity limit that it still tracks.
RMS_TOLERANCE_Q15 = 0.25
#: Single precision, and how many of its roundings a float32 state may carry.
EPS32 = float(np.finfo(np.float32).eps)
FLOAT32_EPS_MARGIN = 10.0
PLANT_MODELS = next(spec.choices for spec in PLANT_SPECS if spec.name == 'plant.model')

needs_compiler = pytest.mark.skipif(compiler() is None,
                                    reason='no C compiler (cc) on this machine: the generated '
                                           'code cannot be compiled and run')


@functools.lru_cache(maxsize=None)
def _params(layout, mode, variant='default', scenario_overrides=()):
    path, overrides = LAYOUTS[layout]
    overrides = dict(overrides, **{'controller.mode': mode}, **VARIANTS[variant],
                     **dict(scenario_overrides))
    return load_config(path, overrides)[1]


def _design(layout, mode, variant='default', scenario='random'):
    params = _params(layout, mode, variant, tuple(SCENARIOS[scenario][1].items()))
    model = OmniModel(params)
    return params, model, prepare_setup(params, model)


@functools.lru_cache(maxsize=None)
def _recording(layout, mode, variant, scenario):
    params = _params(layout, mode, variant, tuple(SCENARIOS[scenario][1].items()))
    return record_run(params, get_scenario(SCENARIOS[scenario][0]))


@pytest.fixture(scope='module')
def build(tmp_path_factory):
    """Return a function that compiles (once) the code of a design in a numeric format."""
    cache = {}

    def compiled(layout, mode, variant='default', scenario='random', numeric='float32',
                 prefix='omni_'):
        key = (layout, mode, variant, tuple(SCENARIOS[scenario][1].items()), numeric, prefix)
        if key not in cache:
            _, model, setup = _design(layout, mode, variant, scenario)
            code = generate_firmware(setup, model, numeric=numeric, prefix=prefix)
            folder = tmp_path_factory.mktemp('firmware')
            cache[key] = CompiledFirmware(code, str(folder))
        return cache[key]
    return compiled


def ctypes_pointer_size():
    """Return the size of a pointer on this machine."""
    return ctypes.sizeof(ctypes.c_void_p)


def _peaks(recording, law):
    """Return the largest magnitude of every signal of a run (for the bound)."""
    difference = recording.references - recording.speeds
    history = recording.history_before
    return {'speed': float(max(np.max(np.abs(recording.references)),
                               np.max(np.abs(recording.speeds)))),
            'acceleration': float(np.max(np.abs(recording.rates))),
            'difference': float(np.max(np.abs(difference))),
            'error': float(np.max(np.abs(law.coordinates(difference)))),
            'integrator': float(np.max(np.abs(law.coordinates(recording.integral_before)))),
            'deviation': float(np.max(np.abs(history))) if history.size else 0.0}


def _check_within_scales(recording, firmware):
    """Check the bound's premise: every input within its full scale (none saturated)."""
    scaling = firmware.code.scaling
    if scaling is None:
        return
    assert np.max(np.abs(recording.speeds)) < firmware.code.law.top_speed
    assert np.max(np.abs(recording.rates)) <= scaling.signals['acceleration'].full_scale[0]


def _check_step_for_step(firmware, recording):
    """Each C step from the Python state: currents, limit flag and next state within bounds."""
    law = firmware.code.law
    _check_within_scales(recording, firmware)
    currents, saturated, integral, history = firmware.run_from(
        recording.references, recording.rates, recording.speeds,
        law.coordinates(recording.integral_before), recording.history_before)
    error = np.max(np.abs(currents - recording.currents), axis=1)
    peak = float(np.max(np.abs(recording.currents)))
    integral_error = np.max(np.abs(integral - law.coordinates(recording.integral_after)),
                            axis=1)
    if firmware.code.scaling is None:
        assert np.max(error) <= RELATIVE_TOLERANCE * peak
        assert np.array_equal(saturated, recording.saturated)
        # Single precision: the inputs' rounding (a few eps of the speeds) through T U^T.
        speed = float(np.max(np.abs(recording.speeds)))
        spread = law.period * 2.0 * speed * (np.max(np.abs(law.error_basis).sum(axis=1))
                                             if law.reduced else 1.0)
        np.testing.assert_allclose(integral, law.coordinates(recording.integral_after),
                                   rtol=FLOAT32_EPS_MARGIN * EPS32,
                                   atol=FLOAT32_EPS_MARGIN * EPS32 * spread)
        return error
    bound = quantisation_bound(law, firmware.code.scaling, _peaks(recording, law))
    acting = saturated | recording.saturated
    assert np.all(error[~acting] <= bound.unsaturated), np.max(error[~acting])
    if np.any(acting):
        assert np.all(error[acting] <= bound.saturated), np.max(error[acting])
    # A flag may differ only where the Python currents are within the bound of the limit.
    differ = saturated != recording.saturated
    limit = recording.record.max_current
    near = np.max(np.abs(recording.currents), axis=1) >= limit - 2.0 * bound.unsaturated
    assert np.all(near[differ])
    assert np.all(integral_error[~differ] <= bound.integrator), np.max(integral_error)
    if law.delay_steps:
        history_error = np.max(np.abs(history - recording.history_after), axis=1)
        assert np.all(history_error <= bound.deviation), np.max(history_error)
    return error


@needs_compiler
@pytest.mark.parametrize('numeric', NUMERICS)
@pytest.mark.parametrize('mode', MODES)
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_layouts_compile_with_the_struct_sizes_the_cost_states(build, layout, mode, numeric):
    """Every layout and mode compiles; sizeof of both structs is what the cost reports."""
    firmware = build(layout, mode, numeric=numeric)
    code = firmware.code
    assert firmware.gains_size() == code.cost.table_bytes
    # The host's pointers may be 8 bytes: the same layout rule, with its pointer size.
    sizes = dict(TARGET_TYPES, pointer=ctypes_pointer_size())
    members = [('pointer' if c_type == 'const_gains_pointer' else c_type, count)
               for _, c_type, count in code.state_layout]
    assert firmware.state_size() == struct_bytes(members, sizes)
    assert f'#define OMNI_WHEELS {code.law.wheel_count}' in code.header


@needs_compiler
@pytest.mark.parametrize('numeric', NUMERICS)
@pytest.mark.parametrize('scenario', sorted(SCENARIOS))
@pytest.mark.parametrize('mode', MODES)
def test_report_robot_step_for_step(build, mode, scenario, numeric):
    """The report's robot, every scenario: each C step from the Python state, within bounds."""
    recording = _recording('report', mode, 'default', scenario)
    _check_step_for_step(build('report', mode, scenario=scenario, numeric=numeric), recording)
    if scenario == 'saturation':
        assert 0.1 < np.mean(recording.saturated) < 0.9


@needs_compiler
@pytest.mark.parametrize('numeric', NUMERICS)
@pytest.mark.parametrize('mode', MODES)
@pytest.mark.parametrize('layout', ['asymmetric', 'three_wheel', 'five_wheel'])
def test_other_layouts_step_for_step(build, layout, mode, numeric):
    """The asymmetric, 3- and 5-wheel robots on the saturating scenario, within bounds."""
    recording = _recording(layout, mode, 'default', 'saturation')
    _check_step_for_step(build(layout, mode, scenario='saturation', numeric=numeric),
                         recording)


@needs_compiler
@pytest.mark.slow
@pytest.mark.parametrize('numeric', NUMERICS)
@pytest.mark.parametrize('scenario', sorted(SCENARIOS))
@pytest.mark.parametrize('mode, variant', DESIGNS)
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_every_design_step_for_step(build, layout, mode, variant, scenario, numeric):
    """
    Every layout, mode, design option and scenario, step for step within bounds.

    Free running (its own state on the recorded inputs, open loop) only for float32 here: open
    loop, q31's integrators integrate the word quantisation with nothing to pull them back, up
    to 2.8e-4 A (2.6e-4 of the peak) after 4.5 s on the asymmetric layout's SISO without
    feedforward; the report robot's q31 free-running runs keep 1e-4 of the peak
    (:func:`test_free_running_within_the_relative_tolerance`), and in the loop q31 tracks as
    Python does (:func:`test_closed_loop_every_layout_and_plant`).
    """
    recording = _recording(layout, mode, variant, scenario)
    firmware = build(layout, mode, variant, scenario, numeric)
    _check_step_for_step(firmware, recording)
    if numeric == 'float32':
        _check_free_running(firmware, recording)


@needs_compiler
@pytest.mark.parametrize('numeric', ['float32', 'q31'])
@pytest.mark.parametrize('scenario', ['random', 'saturation'])
@pytest.mark.parametrize('mode', MODES)
def test_free_running_within_the_relative_tolerance(build, mode, scenario, numeric):
    """With its own state throughout, float32 and q31 stay within 1e-4 of the run's peak."""
    recording = _recording('report', mode, 'default', scenario)
    _check_free_running(build('report', mode, scenario=scenario, numeric=numeric), recording)


def _check_free_running(firmware, recording):
    """Check the C code with its own state on the recorded inputs: within 1e-4 of the peak."""
    firmware.init()
    currents, saturated = firmware.run(recording.references, recording.rates,
                                       recording.speeds)
    peak = float(np.max(np.abs(recording.currents)))
    assert np.max(np.abs(currents - recording.currents)) <= RELATIVE_TOLERANCE * peak
    assert np.array_equal(saturated, recording.saturated)


def _combined_rms(record, scenario, params):
    """Return the RMS of |[e_v, e_vn, l e_omega]| (l: the mean wheel distance) of a run."""
    rms_v, rms_vn, rms_omega = analyse(record, scenario).rms_error
    distance = float(np.mean(params.robot.wheel_distances))
    return math.sqrt(rms_v ** 2 + rms_vn ** 2 + (distance * rms_omega) ** 2)


def _closed_loop_ratios(build, layout, mode, scenario_name, plant_model):
    params = _params(layout, mode, 'default', tuple(dict(
        SCENARIOS[scenario_name][1], **{'plant.model': plant_model}).items()))
    scenario = get_scenario(SCENARIOS[scenario_name][0])
    python = _combined_rms(run_lockstep(params, scenario), scenario, params)
    ratios = {}
    for numeric in NUMERICS:
        firmware = build(layout, mode, scenario=scenario_name, numeric=numeric)
        record = run_lockstep(params, scenario,
                              controller=FirmwareController(params, firmware))
        ratios[numeric] = _combined_rms(record, scenario, params) / python
    print(f"{layout} {mode} {scenario_name} {plant_model}: RMS error / Python's: "
          + ', '.join(f'{name} {ratio:.6f}' for name, ratio in ratios.items()))
    assert abs(ratios['float32'] - 1.0) <= RMS_TOLERANCE
    assert abs(ratios['q31'] - 1.0) <= RMS_TOLERANCE
    assert abs(ratios['q15'] - 1.0) <= RMS_TOLERANCE_Q15
    return ratios


@needs_compiler
@pytest.mark.parametrize('plant_model', ['seed', 'rigid_body'])
@pytest.mark.parametrize('mode', MODES)
def test_closed_loop_tracking_as_python(build, mode, plant_model):
    """The C step in the loop: RMS tracking error within 1 % of Python's (float32, q31)."""
    _closed_loop_ratios(build, 'report', mode, 'random', plant_model)


@needs_compiler
@pytest.mark.slow
@pytest.mark.parametrize('plant_model', PLANT_MODELS)
@pytest.mark.parametrize('scenario', sorted(SCENARIOS))
@pytest.mark.parametrize('mode', MODES)
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_closed_loop_every_layout_and_plant(build, layout, mode, scenario, plant_model):
    """Every layout, mode, scenario and plant model (``traction`` too, once it exists)."""
    _closed_loop_ratios(build, layout, mode, scenario, plant_model)


@needs_compiler
@pytest.mark.parametrize('numeric', NUMERICS)
@pytest.mark.parametrize('layout', ['report', 'three_wheel', 'five_wheel'])
def test_wheel_reference_is_eq_6(build, layout, numeric):
    """The twist-to-wheels function gives (1/r) M [twist; rate] within its rounding."""
    firmware = build(layout, 'lqr', numeric=numeric)
    law = firmware.code.law
    generator = np.random.default_rng(7)
    half_limits = np.array([law.max_linear_velocity, law.max_linear_velocity,
                            law.max_angular_velocity]) / 2.0
    rate_limits = np.array([law.max_linear_acceleration, law.max_linear_acceleration,
                            law.max_angular_acceleration])
    twists = generator.uniform(-1.0, 1.0, (50, 3)) * half_limits
    rates = generator.uniform(-1.0, 1.0, (50, 3)) * rate_limits
    for twist, rate in zip(twists, rates):
        speeds, accelerations = firmware.wheel_reference(twist, rate)
        if firmware.code.scaling is None:
            np.testing.assert_allclose(speeds, law.wheel_map @ twist, rtol=1e-6, atol=1e-5)
            np.testing.assert_allclose(accelerations, law.wheel_map @ rate, rtol=1e-6,
                                       atol=1e-5)
            continue
        signals, tables = firmware.code.scaling.signals, firmware.code.scaling.tables
        for values, exact, signal, table, inputs in (
                (speeds, law.wheel_map @ twist, 'speed', 'M/r', 'twist'),
                (accelerations, law.wheel_map @ rate, 'acceleration', 'M/r rate',
                 'twist_rate')):
            # Half a step of each input through M/r, the stored gains' rounding, the shift.
            stored = tables[table]
            bound = (np.abs(law.wheel_map) @ (0.5 * signals[inputs].lsb)
                     + stored.step * 3 * np.max(signals[inputs].full_scale)
                     + 0.5 * signals[signal].lsb[0])
            assert np.all(np.abs(values - exact) <= bound)


@needs_compiler
@pytest.mark.parametrize('numeric', NUMERICS)
def test_reset_clears_the_state_and_init_the_counters(build, numeric):
    """The reset zeroes integrators, delay states and the flag; init also the counters."""
    firmware = build('report', 'lqr', scenario='saturation', numeric=numeric)
    recording = _recording('report', 'lqr', 'default', 'saturation')
    firmware.init()
    _, saturated = firmware.run(recording.references, recording.rates, recording.speeds)
    steps = int(firmware.state.saturated_steps)
    assert steps == int(np.sum(saturated)) > 0
    integral, history = firmware.get_state()
    assert np.any(integral != 0.0) and np.any(history != 0.0)
    firmware.reset()
    integral, history = firmware.get_state()
    assert not np.any(integral) and not np.any(history) and not firmware.state.saturated
    assert firmware.state.saturated_steps == steps
    firmware.init()
    assert firmware.state.saturated_steps == 0 and firmware.state.faults == 0


@needs_compiler
def test_float32_non_finite_current_is_a_fault(build):
    """float32: a step whose law overflows gives zero current and clears the memory."""
    firmware = build('report', 'lqr')
    count = firmware.code.law.wheel_count
    firmware.init()
    firmware.step(np.full(count, 0.5), np.zeros(count), np.zeros(count))
    assert np.any(firmware.get_state()[0] != 0.0)
    result = firmware.step(np.zeros(count), np.zeros(count), np.full(count, 3e38))
    assert not np.any(result.currents) and not result.saturated
    assert firmware.state.faults == 1
    assert not np.any(firmware.get_state()[0]) and not np.any(firmware.get_state()[1])
    result = firmware.step(np.zeros(count), np.zeros(count), np.full(count, np.nan))
    assert not np.any(result.currents) and firmware.state.faults == 2


@needs_compiler
@pytest.mark.parametrize('numeric', ['q31', 'q15'])
@pytest.mark.parametrize('layout', ['report', 'three_wheel'])
def test_no_internal_saturation_for_any_input(build, layout, numeric):
    """The derivation holds: for inputs anywhere in their scales no state saturates."""
    firmware = build(layout, 'lqr', numeric=numeric)
    scaling, law = firmware.code.scaling, firmware.code.law
    generator = np.random.default_rng(3)
    steps, count = 20000, law.wheel_count
    # Full-scale noise, and runs of constant inputs that wind the integrators up.
    speeds = np.repeat(generator.uniform(-1.0, 1.0, (steps // 100, count)), 100, axis=0)
    references = np.repeat(generator.uniform(-1.0, 1.0, (steps // 100, count)), 100, axis=0)
    rates = generator.uniform(-1.0, 1.0, (steps, count))
    firmware.init()
    limit_integrator = 2 ** INTEGRATOR_BITS - 1
    integral_bound = scaling.integrator_bound
    currents, _ = firmware.run(references * law.top_speed * 0.999, rates
                               * scaling.signals['acceleration'].full_scale[0] * 0.999,
                               speeds * law.top_speed * 0.999)
    assert np.max(np.abs(currents)) <= law.max_current
    integral, history = firmware.get_state()
    assert np.max(np.abs(firmware.integral_to_raw(integral))) < limit_integrator
    assert np.max(np.abs(integral)) <= integral_bound
    # Step by step for a while, to see the state at every step.
    firmware.init()
    for k in range(0, 3000):
        firmware.step(references[k] * law.top_speed * 0.999,
                      rates[k] * scaling.signals['acceleration'].full_scale[0] * 0.999,
                      speeds[k] * law.top_speed * 0.999)
        integral, history = firmware.get_state()
        assert np.max(np.abs(integral)) <= integral_bound
        if history.size:
            assert np.max(np.abs(history)) < scaling.signals['deviation'].full_scale[0]


def test_scales_are_those_of_the_design():
    """X_w is the supply's top speed, the limit the largest word, X_a the shaper's bound."""
    params, model, setup = _design('report', 'lqr')
    for numeric, bits in (('q31', 31), ('q15', 15)):
        scaling = scale_law(generate_firmware(setup, model, numeric='float32').law, numeric)
        signals = scaling.signals
        assert signals['speed'].full_scale[0] == model.free_speed_limit()
        assert signals['current'].full_scale[0] * (2 ** bits - 1) / 2 ** bits == \
            pytest.approx(params.motor.max_current, rel=1e-15)
        assert signals['error'].full_scale[0] >= 2.0 * 2.0 * model.free_speed_limit()
        assert scaling.integrator_bound <= signals['integrator'].full_scale[0]


@pytest.mark.parametrize('layout', ['report', 'asymmetric', 'three_wheel'])
def test_reference_rate_bounds_hold_for_the_shaper(layout):
    """The shaper's wheel and twist rates never exceed the derived bounds (scale X_a)."""
    params, model, setup = _design(layout, 'lqr')
    law = generate_firmware(setup, model).law
    shaper = ReferenceShaper(model, setup.limits)
    generator = np.random.default_rng(11)
    wheel_map = model.M / model.wheel_radius
    linear, angular = law.twist_rate_bounds()
    largest_wheel, largest_linear, largest_angular = 0.0, 0.0, 0.0
    for _ in range(400):
        # Commands far beyond the limits, so that the wheel-speed limit scales the twist.
        command = tuple(generator.uniform(-1.0, 1.0, 3) * [6.0, 6.0, 30.0])
        for _ in range(int(generator.integers(1, 60))):
            _, rate = shaper.step_twist(command, law.period)
            largest_wheel = max(largest_wheel, float(np.max(np.abs(wheel_map @ rate))))
            largest_linear = max(largest_linear, math.hypot(rate[0], rate[1]))
            largest_angular = max(largest_angular, abs(rate[2]))
    assert largest_wheel <= law.wheel_rate_bound()
    assert largest_linear <= linear and largest_angular <= angular
    assert largest_wheel > 0.5 * law.wheel_rate_bound() / 2.0


def _hand_set(tmp_path, kp, ki):
    with open(REPORT_CONFIG, encoding='utf-8') as stream:
        document = yaml.safe_load(stream)
    parameters = document['/**']['ros__parameters']
    parameters['controller'] = {'mode': 'siso', 'siso': {'kp': kp, 'ki': ki}}
    path = tmp_path / 'hand_set.yaml'
    path.write_text(yaml.safe_dump(document), encoding='utf-8')
    return str(path)


def test_a_gain_that_overflows_q15_is_refused(tmp_path):
    """K_p of 1000 A*s/rad fits q31 but not q15: refused, naming the table and the range."""
    config = _hand_set(tmp_path, [1000.0], [50.0])
    params = load_config(config)[1]
    model = OmniModel(params)
    setup = prepare_setup(params, model)
    generate_firmware(setup, model, numeric='q31')
    # Stored as K_p U (body_consistent feedback): U's entries are +-1/2 for this layout.
    with pytest.raises(FixedPointError, match=r'^q15: table K_p U does not fit: its largest '
                                              r'gain 500 A\*s/rad exceeds .* up to [0-9.]+ '
                                              r'A\*s/rad .*speed error to .* rad/s'):
        generate_firmware(setup, model, numeric='q15')


def test_integrators_without_a_bound_are_refused(tmp_path):
    """K_i = 0 leaves the integrators unbounded: float32 is fine, fixed point refuses."""
    config = _hand_set(tmp_path, [0.5], [0.0])
    params = load_config(config)[1]
    model = OmniModel(params)
    setup = prepare_setup(params, model)
    generate_firmware(setup, model, numeric='float32')
    with pytest.raises(FixedPointError, match=r'^q31: table K_i U does not fit: it is singular'):
        generate_firmware(setup, model, numeric='q31')


def _lqr_macs(count, integrators, delay_steps, reduced):
    """Return the multiply-accumulates of the LQR step, from the law (limit acting)."""
    error = integrators * count if reduced else 0
    feedforward = count + count * count
    gains = 2 * count * integrators + count * delay_steps * count
    return error + feedforward + gains + count


def test_cost_table_counts_the_law():
    """The cost table's MACs follow from the law's matrix sizes; SISO raw is the cheapest."""
    params, model, _ = _design('report', 'lqr')
    columns = cost_columns(params, model, 'float32')
    labels = [column.label for column in columns]
    assert labels == ['SISO body', 'SISO raw'] + [f'LQR d={d}' for d in range(5)]
    by_label = {column.label: column for column in columns}
    for steps in range(5):
        cost = by_label[f'LQR d={steps}'].cost
        assert cost.path_total('limit acting')['multiply-accumulates'] == \
            _lqr_macs(4, 3, steps, True)
        assert cost.worst()['divisions or square roots'] == 1
        assert cost.state_bytes == 4 + 4 + 4 + 4 * 3 + 4 * 4 * steps + 4
    raw = by_label['SISO raw'].cost.path_total('limit acting')['multiply-accumulates']
    assert raw == 4 + 4 * 4 + 4 + 4 + 4      # ff, diagonal K_p and K_i, the limit
    assert all(raw < column.cost.worst()['multiply-accumulates'] for column in columns
               if column.label != 'SISO raw')
    text = format_cost_table(columns, title='t')
    assert 'LQR d=4' in text and 'bytes of constant tables' in text


def _firmware_parser():
    class Parser(argparse.ArgumentParser):
        def error(self, message):
            raise ValueError(message)
    parser = Parser(prog='ssl_omni')
    commands = parser.add_subparsers(dest='command', parser_class=Parser)
    firmware_cli.add_parser(commands)
    return parser


def _run_cli(argv):
    arguments = _firmware_parser().parse_args(['firmware', *argv])
    return arguments.handler(arguments)


@needs_compiler
@pytest.mark.parametrize('numeric', NUMERICS)
def test_command_writes_files_that_compile(tmp_path, capsys, numeric):
    """``ssl_omni firmware`` writes the header and source; they compile with the flags."""
    assert _run_cli(['--config', REPORT_CONFIG, '--numeric', numeric, '--out', str(tmp_path),
                     '--prefix', 'robot_', '--mode', 'siso']) == 0
    output = capsys.readouterr().out
    assert 'siso, 4 wheels' in output and 'multiply-accumulates' in output
    header = (tmp_path / 'robot_controller.h').read_text(encoding='utf-8')
    assert 'void robot_step(robot_state_t *s' in header and '#define ROBOT_WHEELS 4' in header
    assert REPORT_CONFIG in header and 'siso: designed, 15 Hz' in header
    if numeric != 'float32':
        assert '#define ROBOT_SPEED_SCALE' in header and 'quantisation: within' in output
    _, model, setup = _design('report', 'siso')
    code = generate_firmware(setup, model, numeric=numeric, prefix='robot_')
    compile_library(code, str(tmp_path))


def test_command_prints_the_cost_table(capsys):
    """``--cost`` prints SISO and LQR d=0..4 side by side and writes nothing."""
    assert _run_cli(['--config', REPORT_CONFIG, '--cost', '--numeric', 'q15',
                     '--out', '/nonexistent']) == 0
    output = capsys.readouterr().out
    assert 'SISO raw' in output and 'LQR d=4' in output and 'q15' in output


@pytest.mark.parametrize('argv, message', [
    (['--prefix', '9omni'], 'prefix must be a letter'),
    (['--out', '/nonexistent/folder'], 'argument --out: must be an existing directory'),
    (['--numeric', 'q7'], 'invalid choice'),
])
def test_command_refuses_bad_arguments(argv, message):
    """Bad arguments end in one ValueError line (main prints it, exit code 2)."""
    with pytest.raises(ValueError, match=message):
        _run_cli(['--config', REPORT_CONFIG, *argv])


def test_command_refuses_a_design_that_does_not_fit(tmp_path):
    """A q15 overflow is one line naming the table and its range."""
    config = _hand_set(tmp_path, [1000.0], [50.0])
    with pytest.raises(ValueError) as caught:
        _run_cli(['--config', config, '--numeric', 'q15', '--out', str(tmp_path)])
    assert '\n' not in str(caught.value) and 'table K_p U' in str(caught.value)
    assert not (tmp_path / 'omni_controller.h').exists()


@needs_compiler
def test_two_prefixes_link_together(tmp_path):
    """Two generated designs with different prefixes live in one program (no clash)."""
    _, model, setup = _design('report', 'lqr')
    first = generate_firmware(setup, model, numeric='float32', prefix='fast_')
    second = generate_firmware(setup, model, numeric='q15', prefix='safe_')
    first.write(str(tmp_path))
    second.write(str(tmp_path))
    result = subprocess.run([compiler(), '-std=c99', '-Wall', '-Wextra', '-Werror',
                             '-pedantic', '-c', str(tmp_path / 'fast_controller.c'),
                             str(tmp_path / 'safe_controller.c')], cwd=tmp_path,
                            capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stderr


def test_full_scale_bound_is_finite_and_documented():
    """The any-input bound of the report's robot: q31 micro-amperes, q15 a fraction of I_max."""
    _, model, setup = _design('report', 'lqr')
    law = generate_firmware(setup, model).law
    q31 = quantisation_bound(law, scale_law(law, 'q31'))
    q15 = quantisation_bound(law, scale_law(law, 'q15'))
    assert q31.unsaturated < 1e-4 and q15.unsaturated < 0.1 * law.max_current
    assert q31.saturated > q31.unsaturated
    assert set(full_scale_peaks(law, scale_law(law, 'q15'))) >= {'speed', 'integrator'}


@pytest.mark.parametrize('section, name, value, message', [
    ('motor', 'coulomb_friction', 0.002, 'dry-friction feedforward'),
    ('controller', 'traction_allocation', True, 'no torque vectoring'),
    ('controller', 'feedforward_velocity_product', True, 'velocity-product feedforward'),
])
def test_a_feedforward_the_export_lacks_is_refused(tmp_path, capsys, section, name, value,
                                                   message):
    """Dry friction, vectoring, velocity product: not exported; one line, exit 2."""
    import yaml

    from conftest import REPORT_CONFIG
    from ssl_omni_sim.cli.main import main

    document = yaml.safe_load(open(REPORT_CONFIG, encoding='utf-8'))
    document['/**']['ros__parameters'].setdefault(section, {})[name] = value
    config = tmp_path / 'unexported.yaml'
    config.write_text(yaml.safe_dump(document), encoding='utf-8')
    assert main(['firmware', '--config', str(config), '--out', str(tmp_path)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and message in error[0] and name in error[0], error
    assert not list(tmp_path.glob('*.c'))
