"""Every validation branch of the parameter loader, with its message."""

import math

from conftest import REPORT_CONFIG
import pytest
from ssl_omni_control.model.schema import ConfigError, read_params_file
from ssl_omni_sim.studies.config import load_params, params_from_flat, STUDY_SCHEMA


@pytest.fixture
def flat():
    """Return the report's configuration as a flat mapping of dotted names."""
    return read_params_file(REPORT_CONFIG)


def _error(flat, **changes):
    for name, value in changes.items():
        name = name.replace('__', '.')
        if value is None:
            flat.pop(name, None)
        else:
            flat[name] = value
    with pytest.raises(ConfigError) as caught:
        params_from_flat(flat)
    return caught.value


def test_report_config_loads_with_its_values():
    """The shipped report configuration gives the values of MODEL_NOTES."""
    params = load_params(REPORT_CONFIG)
    assert params.robot.mass == 2.5
    assert params.robot.wheel_distances == (0.08,) * 4
    assert params.robot.wheel_angles == pytest.approx(
        tuple(math.radians(a) for a in (45, 135, 225, 315)), abs=1e-15)
    assert params.motor.gear_ratio == 3.5
    assert params.plant.rate_hz == 1000.0
    assert params.controller.mode == 'lqr'


def test_integer_accepted_where_double_meant(flat):
    """A value written as 2 where 2.0 is meant is accepted, as a float."""
    flat['motor.gear_ratio'] = 4
    flat['robot.wheel_angles_deg'] = [45, 135, 225, 315]
    params = params_from_flat(flat)
    assert params.motor.gear_ratio == 4.0 and isinstance(params.motor.gear_ratio, float)


def test_per_wheel_distances_and_betas(flat):
    """robot.wheel_distances gives one l_i per wheel; betas are converted to radians."""
    del flat['robot.wheel_distance']
    flat['robot.wheel_distances'] = [0.08, 0.085, 0.08, 0.085]
    flat['robot.wheel_betas_deg'] = [0.0, 5.0, 0.0, -5.0]
    params = params_from_flat(flat)
    assert params.robot.wheel_distances == (0.08, 0.085, 0.08, 0.085)
    assert params.robot.wheel_betas[1] == pytest.approx(math.radians(5.0))


def test_betas_default_to_zero(flat):
    """Without robot.wheel_betas_deg every beta is zero."""
    del flat['robot.wheel_betas_deg']
    assert params_from_flat(flat).robot.wheel_betas == (0.0,) * 4


@pytest.mark.parametrize('name', [spec.name for spec in STUDY_SCHEMA.specs if spec.required])
def test_missing_required(flat, name):
    """Each required parameter, when missing, is named."""
    error = _error(flat, **{name.replace('.', '__'): None})
    assert error.parameter == name
    assert 'is required' in str(error)


@pytest.mark.parametrize('name', ['robot.mass', 'robot.inertia', 'robot.wheel_radius',
                                  'motor.resistance',
                                  'motor.torque_constant', 'motor.gear_ratio',
                                  'motor.max_current', 'motor.supply_voltage'])
@pytest.mark.parametrize('value', [0.0, -1.0])
def test_non_positive(flat, name, value):
    """Mass, inertia, radius, distance, resistance, K and N must be > 0."""
    error = _error(flat, **{name.replace('.', '__'): value})
    assert str(error) == f"parameter '{name}' must be > 0 (got {value!r})"


def test_wheel_distance_zero_means_not_given(flat):
    """Distance 0 (its default) asks for per-wheel distances; a negative one breaks the rule."""
    error = _error(flat, robot__wheel_distance=0.0)
    assert str(error) == ("parameter 'robot.wheel_distance' is required "
                          '(or robot.wheel_distances, one per wheel), > 0')
    error = _error(flat, robot__wheel_distance=-1.0)
    assert str(error) == ("parameter 'robot.wheel_distance' must be > 0, or 0 (the default) "
                          'when robot.wheel_distances is given (got -1.0)')


@pytest.mark.parametrize('value', [0.0, -0.5, 1.01])
def test_efficiency_range(flat, value):
    """The gear efficiency must be in (0, 1]."""
    error = _error(flat, motor__gear_efficiency=value)
    assert error.parameter == 'motor.gear_efficiency'
    assert 'must be in (0, 1]' in str(error)


def test_efficiency_one_accepted(flat):
    """Accept eta = 1, the upper end of (0, 1]."""
    flat['motor.gear_efficiency'] = 1
    assert params_from_flat(flat).motor.gear_efficiency == 1.0


@pytest.mark.parametrize('name, hint', [('robot.mas', 'robot.mass'),
                                        ('motor.gear_ration', 'motor.gear_ratio'),
                                        ('wheel.inertial', 'wheel.inertia'),
                                        ('controller.lqr.q_speeed', 'controller.lqr.q_speed')])
def test_unknown_parameter_is_a_typo(flat, name, hint):
    """An unknown name in an owned section is an error with the likely intended name."""
    error = _error(flat, **{name.replace('.', '__'): 1.0})
    assert error.parameter == name
    assert f"did you mean '{hint}'" in str(error)


def test_foreign_parameters_ignored(flat):
    """Names outside the owned sections (use_sim_time, qos overrides) are left alone."""
    flat['use_sim_time'] = True
    flat['qos_overrides./odom.publisher.depth'] = 5
    params_from_flat(flat)


@pytest.mark.parametrize('name, value, rule', [
    ('robot.mass', 'heavy', 'must be a number'),
    ('robot.mass', True, 'must be a number'),
    ('robot.mass', float('nan'), 'must be finite'),
    ('robot.wheel_angles_deg', 45.0, 'must be a list of numbers'),
    ('robot.wheel_angles_deg', [45.0, 'x', 225.0, 315.0], 'must be a number'),
    ('robot.com_offset', [0.0], 'must have 2 elements'),
    ('plant.model', 'rigid', 'must be one of seed, rigid_body'),
    ('plant.noise_seed', 1.5, 'must be an integer'),
    ('controller.feedforward', 'yes', 'must be true or false'),
])
def test_type_errors(flat, name, value, rule):
    """A value of the wrong type names the parameter and the expected type."""
    error = _error(flat, **{name.replace('.', '__'): value})
    assert error.parameter == name
    assert rule in str(error)


def test_fewer_than_three_wheels(flat):
    """At least three wheels."""
    flat['robot.wheel_angles_deg'] = [0.0, 180.0]
    flat['robot.wheel_betas_deg'] = [0.0, 0.0]
    error = _error(flat)
    assert str(error).startswith("parameter 'robot.wheel_angles_deg' must list at least 3")


def test_lengths_disagree(flat):
    """Betas and distances must have one value per wheel."""
    error = _error(flat, robot__wheel_betas_deg=[0.0, 0.0, 0.0])
    assert error.parameter == 'robot.wheel_betas_deg'
    assert 'one value per wheel (4' in str(error)
    flat['robot.wheel_betas_deg'] = [0.0] * 4
    del flat['robot.wheel_distance']
    error = _error(flat, robot__wheel_distances=[0.08, 0.08])
    assert error.parameter == 'robot.wheel_distances'


def test_distance_given_twice_or_not_at_all(flat):
    """Exactly one of robot.wheel_distance and robot.wheel_distances."""
    error = _error(flat, robot__wheel_distances=[0.08] * 4)
    assert 'must not both be given' in str(error)
    del flat['robot.wheel_distances']
    error = _error(flat, robot__wheel_distance=None)
    assert error.parameter == 'robot.wheel_distance'


def test_non_positive_per_wheel_distance(flat):
    """Every l_i must be > 0."""
    del flat['robot.wheel_distance']
    error = _error(flat, robot__wheel_distances=[0.08, 0.0, 0.08, 0.08])
    assert str(error).startswith("parameter 'robot.wheel_distances' must be > 0")


@pytest.mark.parametrize('angles', [[0.0, 0.0, 180.0, 180.0], [90.0, 90.0, 270.0, 270.0]])
def test_rank_deficient_layout(flat, angles):
    """Wheels whose rolling directions are all parallel cannot move sideways: rank(M) < 3."""
    error = _error(flat, robot__wheel_angles_deg=angles)
    assert error.parameter == 'robot.wheel_angles_deg'
    assert 'rank(M) = 3' in str(error)


def test_zero_equivalent_inertia(flat):
    """J_eq = 0 makes H_j singular for four wheels (MODEL_NOTES P1)."""
    error = _error(flat, motor__rotor_inertia=0.0, wheel__inertia=0.0)
    assert 'J_eq' in str(error) and 'singular' in str(error)


def test_siso_gain_lists(flat):
    """Hand-set gains: one value for all wheels, or one per wheel, kp and ki together."""
    flat['controller.siso.kp'] = [0.5]
    flat['controller.siso.ki'] = [1, 2, 3, 4]
    params = params_from_flat(flat)
    assert params.controller.siso.kp == (0.5,) * 4
    assert params.controller.siso.ki == (1.0, 2.0, 3.0, 4.0)
    error = _error(flat, controller__siso__ki=[1.0, 2.0])
    assert error.parameter == 'controller.siso.ki'
    error = _error(flat, controller__siso__ki=[])
    assert 'together' in str(error)


def test_odom_rate_above_plant_rate(flat):
    """The odometry cannot be published faster than the plant steps."""
    error = _error(flat, plant__odom_rate_hz=2000.0)
    assert error.parameter == 'plant.odom_rate_hz'


def test_three_wheel_layout_loads(flat):
    """Any number of wheels >= 3 works."""
    flat['robot.wheel_angles_deg'] = [60.0, 180.0, 300.0]
    flat['robot.wheel_betas_deg'] = []
    assert params_from_flat(flat).robot.wheel_count == 3


def test_file_errors(tmp_path):
    """Missing file, invalid YAML and a file without a ros__parameters block."""
    with pytest.raises(ConfigError, match='must name an existing file'):
        load_params(str(tmp_path / 'missing.yaml'))
    broken = tmp_path / 'broken.yaml'
    broken.write_text('/**:\n  ros__parameters:\n    robot: [1, 2\n')
    with pytest.raises(ConfigError, match=r'must be valid YAML \(.* at line \d+\)'):
        load_params(str(broken))
    plain = tmp_path / 'plain.yaml'
    plain.write_text('robot:\n  mass: 2.5\n')
    with pytest.raises(ConfigError, match='ros__parameters'):
        load_params(str(plain))


def test_file_error_names_the_file(tmp_path):
    """A bad value in a file is reported with the file name."""
    text = open(REPORT_CONFIG, encoding='utf-8').read().replace('mass: 2.5', 'mass: -2.5')
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        load_params(str(path))
    assert str(caught.value) == f"{path}: parameter 'robot.mass' must be > 0 (got -2.5)"


def test_node_block_overrides_common_block(tmp_path):
    """A block named after a node is merged over /** for that node, as ROS 2 does."""
    text = open(REPORT_CONFIG, encoding='utf-8').read()
    text += 'omni_plant:\n  ros__parameters:\n    robot:\n      mass: 3.0\n'
    path = tmp_path / 'two_robots.yaml'
    path.write_text(text)
    assert load_params(str(path)).robot.mass == 2.5
    assert load_params(str(path), 'omni_plant').robot.mass == 3.0
