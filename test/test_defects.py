"""
The reliability issue's defects, each with the test that reproduces it on the old code.

1. Per-wheel distances: the nodes and the command line validate with one code path, so every
   configuration ``ssl_omni`` accepts starts both nodes and every one it refuses stops them
   with the same line.
2. A good message lost behind bad ones in a queue of depth 1 (cmd_vel, wheel_states,
   wheel_current_commands).
3. A huge but finite wheel_states message (the law overflowed to NaN and the node died).
4. Parameter values that break the design (an OverflowError escaped the callback) or make the
   loop produce non-finite currents (accepted, then NaN).
5. A huge twist limited to 0 m/s (math.hypot overflowed).
6. A TwistStamped stamped in the future latched in lockstep; a near-degenerate wheel layout
   was accepted; a live retune jumped the current; switching ``siso.feedback`` to
   ``body_consistent`` left a standing wheels-fighting current.
"""

import math
import os
import signal
import subprocess
import sys
import time

from conftest import default_flat, layout_flat, make_params, REPORT_CONFIG as CONFIG
from geometry_msgs.msg import Twist, TwistStamped
import numpy as np
from numpy.testing import assert_allclose
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_helpers import executor_with, ros_context, spin_until
from sensor_msgs.msg import JointState
from ssl_omni_control.control.controller import (ControllerSetup, max_feedback_speed,
                                                 OmniController, prepare_setup)
from ssl_omni_control.control.loop import LoopGains
from ssl_omni_control.control.reference import limit_velocity, ReferenceLimits
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.params import layout_condition, MAX_LAYOUT_CONDITION
from ssl_omni_control.model.schema import ConfigError
from ssl_omni_control.ros.controller_node import OmniControllerNode
from ssl_omni_sim.cli import main as cli
from ssl_omni_sim.plant.omni_plant import OmniPlant
from ssl_omni_sim.ros.plant_node import OmniPlantNode
from ssl_omni_sim.studies.config import params_from_flat
from std_msgs.msg import Float64MultiArray
import yaml

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
BIN = os.path.dirname(sys.executable)
SHIPPED = sorted(os.path.join(ROOT, 'config', name)
                 for name in os.listdir(os.path.join(ROOT, 'config')) if name.endswith('.yaml'))
PERIOD = 1e-3


def _nested(flat):
    tree = {}
    for name, value in flat.items():
        *sections, leaf = name.split('.')
        node = tree
        for section in sections:
            node = node.setdefault(section, {})
        node[leaf] = value
    return {'/**': {'ros__parameters': tree}}


def _write(path, flat):
    path.write_text(yaml.safe_dump(_nested(flat), default_flow_style=None))
    return str(path)


#: Configurations ``ssl_omni`` accepts, beside the shipped files.
ACCEPTED = {
    'per_wheel_distances': layout_flat('skewed'),
    'per_wheel_distances_only': default_flat(**{'robot.wheel_distance': None,
                                                'robot.wheel_distances': [0.08, 0.081,
                                                                          0.079, 0.08]}),
    'betas': default_flat(**{'robot.wheel_betas_deg': [10.0, -10.0, 5.0, -5.0]}),
    'com_offset': default_flat(**{'robot.com_offset': [0.004, -0.003]}),
    'three_wheels': layout_flat('three_wheel'),
    'five_wheels': default_flat(**{'robot.wheel_angles_deg': [0.0, 72.0, 144.0, 216.0, 288.0],
                                   'robot.wheel_betas_deg': [0.0] * 5}),
}

#: Configurations ``ssl_omni`` refuses.
REFUSED = {
    'both_distances': default_flat(**{'robot.wheel_distances': [0.08] * 4}),
    'no_distance': default_flat(**{'robot.wheel_distance': None}),
    'negative_distance': default_flat(**{'robot.wheel_distance': -0.08}),
    'distances_wrong_length': default_flat(**{'robot.wheel_distance': None,
                                              'robot.wheel_distances': [0.08] * 3}),
    'nearly_parallel': default_flat(**{'robot.wheel_angles_deg': [0.0, 1.0, 180.0, 181.0]}),
    'efficiency': default_flat(**{'motor.gear_efficiency': 1.5}),
    'missing_mass': default_flat(**{'robot.mass': None}),
    'betas_wrong_length': default_flat(**{'robot.wheel_betas_deg': [0.0] * 3}),
}


def _cli_model(path, capsys):
    """Return (exit code, stderr) of ``ssl_omni model --config path``."""
    capsys.readouterr()
    code = cli.main(['model', '--config', path])
    return code, capsys.readouterr().err.strip()


def _node_error(node_class, path):
    """Return '' if ``node_class`` starts with ``path``, else its configuration error text."""
    with ros_context() as context:
        try:
            node = node_class(context=context, cli_args=['--ros-args', '--params-file', path])
        except ConfigError as error:
            return str(error)
        node.destroy_node()
    return ''


@pytest.mark.ros
@pytest.mark.parametrize('name', sorted(ACCEPTED) + [os.path.basename(p) for p in SHIPPED])
def test_every_accepted_configuration_starts_both_nodes(name, tmp_path, capsys):
    """Defect 1: what ``ssl_omni model`` accepts, both nodes accept (per-wheel l_i included)."""
    path = (os.path.join(ROOT, 'config', name) if name.endswith('.yaml')
            else _write(tmp_path / f'{name}.yaml', ACCEPTED[name]))
    code, error = _cli_model(path, capsys)
    assert (code, error) == (0, '')
    for node_class in (OmniPlantNode, OmniControllerNode):
        assert _node_error(node_class, path) == ''


@pytest.mark.ros
@pytest.mark.parametrize('name', sorted(REFUSED))
def test_every_refused_configuration_stops_both_nodes_alike(name, tmp_path, capsys):
    """Defect 1: what ``ssl_omni model`` refuses, both nodes refuse with the same line."""
    path = _write(tmp_path / f'{name}.yaml', REFUSED[name])
    code, error = _cli_model(path, capsys)
    assert code == 2
    for node_class in (OmniPlantNode, OmniControllerNode):
        node_error = _node_error(node_class, path)
        assert node_error
        assert error == f'ssl_omni: error: {path}: {node_error}'


@pytest.mark.ros
def test_executables_start_with_per_wheel_distances(tmp_path):
    """Defect 1 as the user met it: the executables start on per-wheel distances alone."""
    path = _write(tmp_path / 'per_wheel.yaml', ACCEPTED['per_wheel_distances_only'])
    bad = _write(tmp_path / 'bad.yaml', REFUSED['nearly_parallel'])
    expected = ("parameter 'robot.wheel_angles_deg' must give a layout with cond(M, rotation "
                f'column / mean l) <= {MAX_LAYOUT_CONDITION:g} (got 114.6')
    for executable, ready in (('omni_plant', 'plant (seed'), ('omni_controller', 'lqr control')):
        log = tmp_path / f'{executable}.log'
        with open(log, 'w') as stream:
            process = subprocess.Popen([os.path.join(BIN, executable), '--ros-args',
                                        '--params-file', path], stdout=stream,
                                       stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 30.0
            while ready not in log.read_text() and process.poll() is None \
                    and time.monotonic() < deadline:
                time.sleep(0.1)
            assert ready in log.read_text(), log.read_text()
            assert process.poll() is None
        finally:
            process.send_signal(signal.SIGINT)
            assert process.wait(timeout=20) == 0
        result = subprocess.run([os.path.join(BIN, executable), '--ros-args', '--params-file',
                                 bad], capture_output=True, text=True, timeout=60)
        assert result.returncode == 2
        assert result.stderr.startswith(f'{executable}: error: {expected}')
        assert len(result.stderr.strip().splitlines()) == 1


def test_layout_condition_figures():
    """The condition rule: 1.41 for symmetric layouts, 115 one degree from parallel."""
    def condition(angles):
        count = len(angles)
        flat = default_flat(**{'robot.wheel_angles_deg': angles,
                               'robot.wheel_betas_deg': [0.0] * count})
        return layout_condition(OmniModel(params_from_flat(flat)).M)

    # Symmetric: singular values sqrt(n/2) (twice) and sqrt(n) once the column is unitless.
    for angles in ([0.0, 120.0, 240.0], [45.0, 135.0, 225.0, 315.0]):
        assert condition(angles) == pytest.approx(math.sqrt(2.0), rel=1e-12)
    assert condition([89.0, 91.0, 269.0, 271.0]) == pytest.approx(1.0 / math.sin(
        math.radians(1.0)), rel=1e-3)
    with pytest.raises(ConfigError, match=r'cond\(M, rotation column / mean l\) <= 100 '
                                          r'\(got 114\.6'):
        make_params(**{'robot.wheel_angles_deg': [0.0, 1.0, 180.0, 181.0]})


def _report():
    params = make_params()
    return params, OmniModel(params)


# Defect 2: a good message behind bad ones in the reader's queue.

class Sender(Node):
    """Publishes on the nodes' inputs, reliable and with a deep queue."""

    def __init__(self, **kwargs):
        super().__init__('defect_sender', **kwargs)
        self.twist = self.create_publisher(Twist, 'cmd_vel', 50)
        self.states = self.create_publisher(JointState, 'wheel_states', QoSProfile(
            depth=50, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.currents = self.create_publisher(Float64MultiArray, 'wheel_current_commands', 50)


def _controller(context, *overrides):
    """Return the report robot's controller node in ``context``, with ``-p`` overrides."""
    arguments = ['--ros-args', '--params-file', CONFIG]
    for override in overrides:
        arguments += ['-p', override]
    return OmniControllerNode(context=context, cli_args=arguments)


def _recorded_currents(node):
    """Return the list into which ``node`` appends every wheel_current_commands it receives."""
    currents = []
    node.create_subscription(Float64MultiArray, 'wheel_current_commands',
                             lambda msg: currents.append(list(msg.data)), 100)
    return currents


def _twist(v):
    msg = Twist()
    msg.linear.x = v
    return msg


def _states(speeds):
    return JointState(name=[f'wheel_{i}' for i in range(1, 5)], position=[0.0] * 4,
                      velocity=[float(s) for s in speeds])


def _burst(publisher, good, bad, count):
    """Publish one good message, then ``count`` bad ones, without spinning in between."""
    publisher.publish(good)
    for _ in range(count):
        publisher.publish(bad)
    time.sleep(0.3)  # all of them in the reader's queue before the node takes any


@pytest.mark.ros
def test_good_cmd_vel_and_wheel_states_stand_behind_bad_ones():
    """Defect 2: a good cmd_vel or wheel_states followed by bad ones is still taken."""
    with ros_context() as context:
        node = _controller(context)
        sender = Sender(context=context)
        with executor_with(context, node, sender) as executor:
            assert spin_until(executor, lambda: sender.twist.get_subscription_count() > 0
                              and sender.states.get_subscription_count() > 0)
            controller = node.controller
            _burst(sender.twist, _twist(0.7), _twist(math.nan), 5)
            assert spin_until(executor, lambda: controller.command[0] == 0.7, timeout=2.0)
            _burst(sender.states, _states([1.0, 2.0, 3.0, 4.0]), _states([math.nan] * 4), 8)
            good = [1.0, 2.0, 3.0, 4.0]
            assert spin_until(executor, lambda: controller.feedback.tolist() == good,
                              timeout=2.0)


@pytest.mark.ros
def test_good_current_command_stands_behind_bad_ones():
    """Defect 2, plant: a good wheel_current_commands followed by bad ones is applied."""
    good = Float64MultiArray(data=[0.5, 0.5, -0.5, -0.5])
    with ros_context() as context:
        node = OmniPlantNode(context=context, cli_args=['--ros-args', '--params-file', CONFIG])
        sender = Sender(context=context)
        with executor_with(context, node, sender) as executor:
            assert spin_until(executor, lambda: sender.currents.get_subscription_count() > 0)
            _burst(sender.currents, good, Float64MultiArray(data=[math.nan] * 4), 5)
            assert spin_until(executor, lambda: 'not finite' in node.last_rejection
                              and node.last_sample.applied_currents.tolist()
                              == good.data.tolist(), timeout=2.0)


# Defect 3: a huge finite measurement.

@pytest.mark.parametrize('speeds', [[1.797e308, 1.797e308, 0.0, 0.0],
                                    [1e308, -1e308, 1e308, -1e308]])
def test_huge_finite_wheel_speeds_are_refused(speeds):
    """Defect 3: speeds past 4x the no-load speed are a bad message; the last good stands."""
    params, model = _report()
    controller = OmniController(params, model=model)
    # The no-load speed of eq. (25) at 24 V: k_v V / (B_eq + N^2 eta K^2 / R).
    motor, wheel = params.motor, params.wheel
    k_v = motor.gear_ratio * motor.gear_efficiency * motor.torque_constant / motor.resistance
    damping = (motor.gear_ratio ** 2 * motor.gear_efficiency
               * (motor.viscous_friction + motor.torque_constant ** 2 / motor.resistance)
               + wheel.viscous_friction)
    assert controller.max_feedback_speed == pytest.approx(4 * k_v * 24.0 / damping, rel=1e-12)
    assert max_feedback_speed(params, model) == controller.max_feedback_speed
    controller.set_feedback([1.0, 1.0, 1.0, 1.0], 0.0)
    with pytest.raises(ValueError, match='must be within'):
        controller.set_feedback(speeds, 0.001)
    assert controller.feedback.tolist() == [1.0, 1.0, 1.0, 1.0]
    controller.set_command([1.0, 0.0, 0.0], 0.0)
    output = controller.step(0.002)
    assert np.all(np.isfinite(output.currents)) and not output.fault


@pytest.mark.filterwarnings('ignore:overflow encountered', 'ignore:invalid value encountered')
def test_non_finite_law_output_is_a_fault_with_zero_current():
    """Defect 3: a law that overflows gives zero current and a fault, never NaN."""
    params, model = _report()
    controller = OmniController(params, model=model)
    setup = controller.setup
    huge = LoopGains(mode='lqr', proportional=np.eye(4) * 1e307, integral=np.eye(4),
                     period=PERIOD, delay=setup.gains.delay)
    controller.apply(ControllerSetup(params=setup.params, limits=setup.limits, gains=huge))
    controller.set_command([0.0, 0.0, 0.0], 0.0)
    controller.set_feedback([100.0, -100.0, 100.0, -100.0], 0.0)
    output = controller.step(0.001)
    assert output.fault and controller.faults == 1
    assert output.currents.tolist() == [0.0] * 4
    assert controller.integral.tolist() == [0.0] * 4


@pytest.mark.ros
def test_node_survives_a_huge_finite_wheel_states():
    """Defect 3 at the node: it drops the message, keeps publishing finite currents."""
    with ros_context() as context:
        node = _controller(context)
        sender = Sender(context=context)
        currents = _recorded_currents(sender)
        with executor_with(context, node, sender) as executor:
            assert spin_until(executor, lambda: sender.states.get_subscription_count() > 0)
            for _ in range(20):
                sender.states.publish(_states([0.0] * 4))
                sender.states.publish(_states([1.797e308, 1.797e308, 0.0, 0.0]))
                sender.twist.publish(_twist(1.0))
                spin_until(executor, lambda: False, timeout=0.01)
            spin_until(executor, lambda: len(currents) > 50, timeout=5.0)
            assert 'must be within' in node._last_rejection
            assert node.controller.faults == 0
            assert np.all(np.isfinite(currents)) and np.max(np.abs(currents)) <= 5.0


# Defect 4: design failures through the parameter callback.

@pytest.mark.ros
@pytest.mark.parametrize('mode', ['siso', 'lqr'])
@pytest.mark.parametrize('name, value, reason', [
    ('controller.siso.damping', 1e308, 'the siso design fails'),
    ('controller.siso.kp', [1e308], 'could command'),
    ('controller.siso.bandwidth_hz', 1e308, 'the siso design fails'),
    ('controller.lqr.q_integral', 1e308, 'the lqr design fails'),
])
def test_design_failures_are_refused_with_the_reason(mode, name, value, reason):
    """Defect 4: refused with the reason, the old value kept, the node alive and finite."""
    with ros_context() as context:
        node = _controller(context, f'controller.mode:={mode}')
        change = [Parameter(name, value=value)]
        if name.endswith('kp'):  # hand-set gains come in pairs
            change.append(Parameter('controller.siso.ki', value=[1.0]))
        before = node.controller.params
        result = node.set_parameters_atomically(change)
        assert not result.successful
        assert reason in result.reason
        assert node.controller.params == before
        if not name.endswith('kp'):  # an empty array parameter has no value to read
            assert node.get_parameter(name).value == getattr(
                before.controller.siso if '.siso.' in name else before.controller.lqr,
                name.rsplit('.', 1)[1])
        controller = node.controller
        controller.set_feedback([0.0] * 4, 0.0)
        controller.set_command([1.0, 0.0, 0.0], 0.0)
        output = controller.step(0.001)
        assert np.all(np.isfinite(output.currents)) and not output.fault
        node.destroy_node()


def test_prepare_setup_validates_the_other_mode():
    """Defect 4: in lqr mode a siso value that breaks the siso design is refused too."""
    params, model = _report()
    broken = make_params(**{'controller.siso.damping': 1e308})
    with pytest.raises(ValueError, match='the siso design fails'):
        prepare_setup(broken, model)


# Defect 5: a huge twist keeps its direction.

@pytest.mark.parametrize('v, v_n', [(1.797e308, 1.797e308), (1.797e308, -1e308),
                                    (-1e308, 5e-324)])
def test_huge_twist_keeps_its_direction(v, v_n):
    """Defect 5: the linear limit scales a huge twist to the limit, not to 0 m/s."""
    params, model = _report()
    limits = ReferenceLimits.from_params(params, model)
    limited = limit_velocity((v, v_n, 0.0), limits, model)
    assert math.atan2(limited[1], limited[0]) == pytest.approx(math.atan2(v_n, v), abs=1e-12)
    # 3 m/s is within the wheel-speed limit in every direction of the report's robot.
    assert math.hypot(limited[0], limited[1]) == pytest.approx(3.0, rel=1e-12)


# Defect 6.

@pytest.mark.ros
def test_future_stamp_does_not_latch_in_lockstep():
    """Defect 6: a cmd_vel stamped in the future is dropped; a state is not answered by it."""
    with ros_context() as context:
        node = _controller(context, 'use_sim_time:=true', 'controller.use_stamped_cmd_vel:=true',
                           'controller.lockstep:=true')
        sender = Node('future_sender', context=context)
        twist = sender.create_publisher(TwistStamped, 'cmd_vel', 10)
        states = sender.create_publisher(JointState, 'wheel_states', 10)
        currents = _recorded_currents(sender)
        with executor_with(context, node, sender) as executor:
            assert spin_until(executor, lambda: twist.get_subscription_count() > 0
                              and states.get_subscription_count() > 0)
            future = TwistStamped()
            future.header.stamp.sec = 1_000_000
            future.twist.linear.x = 1.0
            twist.publish(future)
            assert spin_until(executor, lambda: 'in the future' in node._last_rejection)
            state = _states([0.0] * 4)
            state.header.stamp.nanosec = 1_000_000
            states.publish(state)
            spin_until(executor, lambda: False, timeout=0.3)
            assert currents == []  # no command for t = 1 ms: the state waits
            assert node.controller.command.tolist() == [0.0, 0.0, 0.0]
            now = TwistStamped()
            now.header.stamp.nanosec = 1_000_000
            now.twist.linear.x = 1.0
            twist.publish(now)
            assert spin_until(executor, lambda: len(currents) == 1)


TWIST = (1.0, 0.3, 0.5)


def _next_current(controller, plant, sample):
    """Run one control step on ``sample``, command the plant; return (currents, next sample)."""
    controller.set_feedback(sample.measured_wheel_speeds, sample.time)
    controller.set_command(TWIST, sample.time)
    currents = controller.step(sample.time).currents.copy()
    plant.command(currents)
    return currents, plant.step()


def _steady(mode):
    """Return (params, controller, plant, sample) after 1 s of tracking TWIST, headless."""
    params = make_params(**{'controller.mode': mode})
    # Ten times the friction the controller knows: the integrators hold the difference.
    plant = OmniPlant(make_params(**{'wheel.viscous_friction': 5e-4}))
    controller = OmniController(params)
    sample = plant.reset()
    for _ in range(1000):
        _, sample = _next_current(controller, plant, sample)
    return params, controller, plant, sample


@pytest.mark.parametrize('mode, change', [
    ('siso', {'controller.siso.bandwidth_hz': 30.0}),
    ('siso', {'controller.siso.inertia': 'motor_only'}),
    ('lqr', {'controller.lqr.q_integral': 2000.0}),
    ('lqr', {'controller.mode': 'siso'}),
])
def test_live_retune_is_bumpless(mode, change):
    """Defect 6: the current right after a retune is the one the old law would have given."""
    params, controller, plant, sample = _steady(mode)
    before, sample = _next_current(controller, plant, sample)
    # The integrators hold most of the current in steady state (friction).
    held = controller.setup.gains.integral @ controller.integral
    assert np.max(np.abs(held)) > 0.05
    retuned = make_params(**{'controller.mode': mode, **change})
    setup = prepare_setup(retuned, controller.model)
    jump = np.max(np.abs(setup.gains.integral @ controller.integral - held))
    controller.apply(setup)
    after, _ = _next_current(controller, plant, sample)
    # In steady state the next current is within 1e-3 A of the last; keeping z as it was
    # would jump by (K_i' - K_i) z, which is far more.
    assert jump > 0.02
    assert_allclose(after, before, atol=1e-3)


def test_switch_to_body_consistent_feedback_drops_the_fighting_current():
    """Defect 6: raw feedback integrates a fighting speed; the switch leaves none standing."""
    params = make_params(**{'controller.mode': 'siso',
                            'controller.siso.feedback': 'raw'})
    controller = OmniController(params)
    model = controller.model
    fighting = np.array([1.0, -1.0, 1.0, -1.0])  # null(M^T) of the report's layout
    assert_allclose(model.null_projector @ fighting, fighting, atol=1e-12)
    controller.set_command((0.0, 0.0, 0.0), 0.0)
    for step in range(200):  # measured wheels fight at 2 rad/s: raw loops integrate it
        controller.set_feedback(2.0 * fighting, step * PERIOD)
        controller.step(step * PERIOD)
    integral_current = controller.setup.gains.integral @ controller.integral
    assert np.linalg.norm(model.null_projector @ integral_current) > 0.1
    switched = make_params(**{'controller.mode': 'siso'})
    controller.apply(prepare_setup(switched, model))
    for step in range(200, 400):
        controller.set_feedback(2.0 * fighting, step * PERIOD)
        output = controller.step(step * PERIOD)
        assert np.linalg.norm(model.null_projector @ output.currents) < 1e-9


# Found by the fuzz suites.

@pytest.mark.ros
def test_rejection_text_is_bounded():
    """A JointState with 10^4 names gives a warning of at most 240 characters, not 139 000."""
    with ros_context() as context:
        node = _controller(context)
        sender = Sender(context=context)
        with executor_with(context, node, sender) as executor:
            assert spin_until(executor, lambda: sender.states.get_subscription_count() > 0)
            names = [f'joint_{i}' for i in range(10_000)]
            sender.states.publish(JointState(name=names, velocity=[0.0] * 10_000))
            assert spin_until(executor, lambda: node._last_rejection != '')
            assert len(node._last_rejection) == 240
            assert node._last_rejection.startswith('wheel_states dropped:')
            assert node._last_rejection.endswith('...')


@pytest.mark.ros
def test_feedback_that_waited_in_the_queue_is_not_fresh():
    """Samples queued while the node stalled are as old as their arrival: zero current."""
    with ros_context() as context:
        node = _controller(context)
        sender = Sender(context=context)
        currents = _recorded_currents(sender)
        with executor_with(context, node, sender) as executor:
            assert spin_until(executor, lambda: sender.states.get_subscription_count() > 0
                              and sender.twist.get_subscription_count() > 0)
            for _ in range(50):  # a live loop: feedback and a command
                sender.states.publish(_states([0.0] * 4))
                sender.twist.publish(_twist(0.5))
                spin_until(executor, lambda: False, timeout=0.005)
            assert spin_until(executor, lambda: currents and any(currents[-1]))
            for _ in range(5):  # the node stalls while the last samples arrive
                sender.states.publish(_states([0.0] * 4))
            time.sleep(0.5)  # ten times controller.feedback_timeout
            currents.clear()
            spin_until(executor, lambda: False, timeout=0.3)
            # The first few were on their way before the stall; taken as fresh, the queued
            # samples would give feedback_timeout (50 periods) of current after it.
            after = currents[10:]
            assert len(after) > 50
            assert all(value == 0.0 for command in after for value in command)


def test_dds_profile_is_chosen_only_where_none_is():
    """
    The nodes' Fast DDS profiles: non-blocking UDP sends, set only where none is set.

    LOCALHOST becomes the loopback profile under SYSTEM_DEFAULT (rmw_fastrtps would add
    shared memory to any profile for LOCALHOST); with static peers LOCALHOST is left to rmw.
    """
    import xml.etree.ElementTree as ElementTree

    from ssl_omni_control.ros.parameters import (choose_dds_profile, DDS_LOOPBACK_PROFILE,
                                                 DDS_PROFILE)

    namespace = {'dds': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    for path, transports in ((DDS_PROFILE, ['SHM', 'UDPv4']),
                             (DDS_LOOPBACK_PROFILE, ['UDPv4'])):
        root = ElementTree.parse(path).getroot()
        types = [descriptor.findtext('dds:type', namespaces=namespace)
                 for descriptor in root.iterfind('.//dds:transport_descriptor', namespace)]
        assert types == transports, (path, types)
        assert root.findtext('.//dds:non_blocking_send', namespaces=namespace) == 'true'
        assert root.findtext('.//dds:useBuiltinTransports', namespaces=namespace) == 'false'
    loopback = ElementTree.parse(DDS_LOOPBACK_PROFILE).getroot()
    sharing = [kind.text for kind in loopback.iterfind('.//dds:data_sharing/dds:kind',
                                                       namespace)]
    assert sharing == ['OFF', 'OFF'], sharing
    loopback = ElementTree.parse(DDS_LOOPBACK_PROFILE).getroot()
    assert [address.text for address in loopback.iterfind('.//dds:address', namespace)] == \
        ['127.0.0.1'] * 3     # the interface, the discovery locator, the initial peer
    assert loopback.find('.//dds:metatrafficMulticastLocatorList', namespace) is None
    for given, profile, discovery in (({}, DDS_PROFILE, None),
                                      ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'},
                                       DDS_PROFILE, 'SUBNET'),
                                      ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'},
                                       DDS_LOOPBACK_PROFILE, 'SYSTEM_DEFAULT'),
                                      ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                                        'ROS_STATIC_PEERS': '192.168.1.7'},
                                       DDS_PROFILE, 'LOCALHOST')):
        environ = dict(given)
        assert choose_dds_profile(environ) == profile
        assert environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == profile
        assert environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == discovery
    for chosen in ({'FASTRTPS_DEFAULT_PROFILES_FILE': '/mine.xml'},
                   {'FASTDDS_DEFAULT_PROFILES_FILE': '/mine.xml',
                    'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'},
                   {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp',
                    'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}):
        environ = dict(chosen)
        assert choose_dds_profile(environ) is None
        assert environ == chosen


def test_run_node_spins_without_piling_callbacks_on_its_stop_future(monkeypatch):
    """
    run_node's spin adds nothing per pass: a node spins for hours on its one stop future.

    With ``rclpy.spin_until_future_complete`` Jazzy's executor added a done callback to that
    future at every pass (``spin_once_until_future_complete``): at 1 kHz both nodes' memory
    grew about 30 MiB a minute (``make soak``).
    """
    from rclpy.node import Node
    from rclpy.task import Future
    from ssl_omni_control.ros import parameters

    futures = []

    class CountingFuture(Future):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.callbacks_added = 0
            futures.append(self)

        def add_done_callback(self, callback):
            self.callbacks_added += 1
            super().add_done_callback(callback)

    ticks = []

    def factory():
        node = Node('run_node_spin_test')

        def tick():
            ticks.append(None)
            if len(ticks) == 300:
                os.kill(os.getpid(), signal.SIGINT)    # run_node's own handler: stop
        node.create_timer(0.001, tick)
        return node

    monkeypatch.setattr(parameters, 'Future', CountingFuture)
    handlers = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        assert parameters.run_node(factory, 'run_node_spin_test', args=[]) == 0
    finally:
        for number, handler in handlers.items():
            signal.signal(number, handler)
    assert len(ticks) >= 300
    assert [future.callbacks_added for future in futures] == [0]
