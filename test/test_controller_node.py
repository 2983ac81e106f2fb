"""The ``omni_controller`` node in-process: topics, safety, bad input and live retuning."""

import contextlib
import os

from conftest import REPORT_CONFIG
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist, TwistStamped
import numpy as np
from numpy.testing import assert_allclose
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from ros_helpers import executor_with, ros_context, spin_until
from sensor_msgs.msg import JointState
from ssl_omni_control.model.schema import ConfigError
from ssl_omni_control.ros.controller_node import OmniControllerNode
from std_msgs.msg import Float64MultiArray

pytestmark = pytest.mark.ros

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')


class Peer(Node):
    """A test node that plays the plant and the operator."""

    def __init__(self, *, stamped=False, **kwargs):
        super().__init__('controller_test_peer', **kwargs)
        self.currents = []
        self.diagnostics = []
        self.create_subscription(Float64MultiArray, 'wheel_current_commands',
                                 lambda msg: self.currents.append(list(msg.data)), 10)
        self.create_subscription(DiagnosticArray, 'diagnostics',
                                 lambda msg: self.diagnostics.append(msg), 10)
        self.twist = self.create_publisher(TwistStamped if stamped else Twist, 'cmd_vel', 10)
        self.states = self.create_publisher(JointState, 'wheel_states', 10)
        self.set_parameters_client = self.create_client(SetParameters,
                                                        'omni_controller/set_parameters')

    def publish_states(self, velocities, names=None):
        """Publish wheel states with ``velocities`` [rad/s]."""
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = names or [f'wheel_{i + 1}' for i in range(len(velocities))]
        msg.position = [0.0] * len(velocities)
        msg.velocity = [float(v) for v in velocities]
        self.states.publish(msg)

    def publish_twist(self, v, v_n, omega):
        """Publish a cmd_vel."""
        msg = Twist()
        msg.linear.x, msg.linear.y, msg.angular.z = float(v), float(v_n), float(omega)
        self.twist.publish(msg)


def _set(executor, peer, name, value):
    """Set one parameter through the SetParameters service; return the result."""
    assert peer.set_parameters_client.wait_for_service(timeout_sec=5.0)
    if isinstance(value, bool):
        parameter_value = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    elif isinstance(value, int):
        parameter_value = ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                         integer_value=value)
    elif isinstance(value, float):
        parameter_value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    else:
        parameter_value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    request = SetParameters.Request(parameters=[ParameterMsg(name=name, value=parameter_value)])
    future = peer.set_parameters_client.call_async(request)
    assert spin_until(executor, future.done)
    return future.result().results[0]


@pytest.fixture
def running():
    """Yield (executor, controller node, peer) in a private context."""
    with ros_context() as context:
        node = OmniControllerNode(context=context,
                                  cli_args=['--ros-args', '--params-file', REPORT_CONFIG])
        peer = Peer(context=context)
        with executor_with(context, node, peer) as executor:
            yield executor, node, peer


def test_currents_follow_a_twist(running):
    """With feedback at rest and cmd_vel forward, the currents drive the forward pattern."""
    executor, node, peer = running
    assert spin_until(executor, lambda: len(peer.currents) > 5)
    assert_allclose(peer.currents[-1], 0.0, atol=0)

    def feed():
        peer.publish_states([0.0] * 4)
        peer.publish_twist(1.0, 0.0, 0.0)
        return len(peer.currents) > 40 and np.any(np.abs(peer.currents[-1]) > 0.1)

    assert spin_until(executor, feed)
    currents = np.array(peer.currents[-1])
    # Forward travel turns wheels 1, 2 one way and 3, 4 the other (eq. 6).
    assert np.sign(currents).tolist() == [-1.0, -1.0, 1.0, 1.0]
    assert np.max(np.abs(currents)) <= 5.0 + 1e-12


def test_feedback_timeout_zero_current_and_error_diagnostic(running):
    """Without wheel_states the controller commands zero current and reports an ERROR."""
    executor, node, peer = running
    peer.publish_twist(1.0, 0.0, 0.0)
    assert spin_until(executor, lambda: len(peer.currents) > 20)
    assert_allclose(peer.currents[-1], 0.0, atol=0)
    status = node.diagnostics(100, 0, 0.1, node.get_clock().now().nanoseconds * 1e-9).status[0]
    assert status.level == DiagnosticStatus.ERROR
    values = {item.key: item.value for item in status.values}
    assert values['mode'] == 'lqr'
    assert values['achieved_rate_hz'] == '1000.0'


def test_bad_messages_dropped_with_reason(running):
    """A non-finite twist and a JointState with wrong names are dropped; the node goes on."""
    executor, node, peer = running
    peer.publish_twist(float('nan'), 0.0, 0.0)
    peer.publish_states([0.0] * 4, names=['a', 'b', 'c', 'd'])
    peer.publish_states([0.0] * 3)
    assert spin_until(executor, lambda: 'wheel_states dropped' in node._last_rejection
                      and node.controller.feedback_age(1e12) == float('inf'))
    peer.publish_twist(float('inf'), 0.0, 0.0)
    assert spin_until(executor, lambda: 'cmd_vel dropped' in node._last_rejection)
    assert 'not finite' in node._last_rejection
    assert_allclose(node.controller.command, 0.0, atol=0)
    count = len(peer.currents)
    assert spin_until(executor, lambda: len(peer.currents) > count + 10)


def test_live_retune_accepts_valid_and_rejects_invalid(running):
    """Retune whole through SetParameters; reject a bad value with its rule; keep structure."""
    executor, node, peer = running
    before = node.controller.setup.gains.proportional.copy()
    result = _set(executor, peer, 'controller.lqr.r_current', 0.5)
    assert result.successful, result.reason
    assert spin_until(executor, lambda: not np.allclose(
        node.controller.setup.gains.proportional, before))
    assert node.get_parameter('controller.lqr.r_current').value == 0.5

    result = _set(executor, peer, 'controller.lqr.q_integral', 0.0)
    assert not result.successful
    assert result.reason == "parameter 'controller.lqr.q_integral' must be > 0 (got 0.0)"
    assert node.get_parameter('controller.lqr.q_integral').value == 500.0
    # Outside the declared range, rclpy itself refuses it, naming the range.
    result = _set(executor, peer, 'controller.lqr.q_integral', -1.0)
    assert not result.successful and 'out of range' in result.reason
    assert node.get_parameter('controller.lqr.q_integral').value == 500.0

    result = _set(executor, peer, 'controller.mode', 'pid')
    assert not result.successful and 'must be one of lqr, siso' in result.reason

    result = _set(executor, peer, 'robot.mass', 3.0)
    assert not result.successful
    assert node.get_parameter('robot.mass').value == 2.5

    result = _set(executor, peer, 'controller.siso.bandwidth_hz', 20)
    assert result.successful, result.reason
    assert node.get_parameter('controller.siso.bandwidth_hz').value == 20.0

    result = _set(executor, peer, 'controller.mode', 'siso')
    assert result.successful, result.reason
    assert spin_until(executor, lambda: node.controller.setup.gains.mode == 'siso')
    assert node.controller.setup.gains.details['bandwidth_hz'] == 20.0


def test_invalid_file_stops_start_up(tmp_path):
    """A bad parameter stops construction with the ConfigError naming it."""
    text = open(REPORT_CONFIG, encoding='utf-8').read().replace('radius: 0.028', 'radius: 0')
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with ros_context() as context:
        with pytest.raises(ConfigError, match="'robot.wheel_radius' must be > 0"):
            OmniControllerNode(context=context, cli_args=['--ros-args', '--params-file',
                                                          str(path)])


def test_integers_in_the_file_are_accepted(tmp_path):
    """``gear_ratio: 4`` and integer angle lists are read as doubles."""
    text = open(REPORT_CONFIG, encoding='utf-8').read()
    text = text.replace('gear_ratio: 3.5', 'gear_ratio: 4').replace(
        '[45.0, 135.0, 225.0, 315.0]', '[45, 135, 225, 315]')
    path = tmp_path / 'integers.yaml'
    path.write_text(text)
    with ros_context() as context:
        node = OmniControllerNode(context=context,
                                  cli_args=['--ros-args', '--params-file', str(path)])
        try:
            assert node.get_parameter('motor.gear_ratio').value == 4.0
            assert node.controller.params.motor.gear_ratio == 4.0
        finally:
            node.destroy_node()


def test_stamped_cmd_vel_and_diagnostics_topic():
    """Take TwistStamped on cmd_vel when configured; publish diagnostics once a second."""
    with ros_context() as context:
        node = OmniControllerNode(context=context, cli_args=[
            '--ros-args', '--params-file', REPORT_CONFIG,
            '-p', 'controller.use_stamped_cmd_vel:=true'])
        peer = Peer(context=context, stamped=True)
        stamped = peer.twist
        with executor_with(context, node, peer) as executor:
            def feed():
                peer.publish_states([0.0] * 4)
                msg = TwistStamped()
                msg.header.stamp = peer.get_clock().now().to_msg()
                msg.twist.linear.y = 0.7
                stamped.publish(msg)
                return (len(peer.diagnostics) >= 1
                        and np.any(np.abs(node.controller.command - [0.0, 0.7, 0.0]) < 1e-12))

            assert spin_until(executor, feed, timeout=10.0)
            status = peer.diagnostics[-1].status[0]
            values = {item.key: item.value for item in status.values}
            assert set(values) >= {'mode', 'achieved_rate_hz', 'saturated_fraction',
                                   'cmd_vel_timeouts', 'feedback_timeouts', 'last_rejection',
                                   'period_jitter_p50_us', 'period_jitter_p99_us'}
            assert float(values['achieved_rate_hz']) > 100.0


def test_lockstep_answers_each_state_once():
    """In lockstep the controller answers a state when the cmd_vel for its time is in."""
    with ros_context() as context:
        node = OmniControllerNode(context=context, cli_args=[
            '--ros-args', '--params-file', REPORT_CONFIG,
            '-p', 'controller.use_stamped_cmd_vel:=true', '-p', 'controller.lockstep:=true'])
        peer = Peer(context=context, stamped=True)
        stamped, state = peer.twist, peer.states
        with executor_with(context, node, peer) as executor:
            def send_state(nanoseconds):
                msg = JointState(name=[f'wheel_{i}' for i in range(1, 5)],
                                 position=[0.0] * 4, velocity=[0.0] * 4)
                msg.header.stamp.nanosec = nanoseconds
                state.publish(msg)

            assert spin_until(executor, lambda: peer.count_subscribers('wheel_states') > 0
                              and peer.count_subscribers('cmd_vel') > 0)
            send_state(1_000_000)
            spin_until(executor, lambda: False, timeout=0.3)
            assert peer.currents == []  # no cmd_vel for t = 1 ms yet: it waits
            msg = TwistStamped()
            msg.header.stamp.nanosec = 1_000_000
            msg.twist.linear.x = 1.0
            stamped.publish(msg)
            assert spin_until(executor, lambda: len(peer.currents) == 1)
            send_state(1_000_000)  # the same state again: answered already
            spin_until(executor, lambda: False, timeout=0.3)
            assert len(peer.currents) == 1
            assert np.sign(peer.currents[0]).tolist() == [-1.0, -1.0, 1.0, 1.0]


@contextlib.contextmanager
def _controller_with(*overrides):
    """Yield (executor, node, peer) for the report's robot with ``-p`` ``overrides``."""
    arguments = ['--ros-args', '--params-file', REPORT_CONFIG]
    for override in overrides:
        arguments += ['-p', override]
    with ros_context() as context:
        node = OmniControllerNode(context=context, cli_args=arguments)
        peer = Peer(context=context)
        with executor_with(context, node, peer) as executor:
            yield executor, node, peer


def test_feedback_trigger_answers_every_state():
    """With controller.trigger feedback, each wheel_states message gives one command."""
    with _controller_with('controller.trigger:=feedback',
                          'controller.feedback_timeout:=10.0') as (executor, _, peer):
        assert spin_until(executor, lambda: peer.count_subscribers('wheel_states') > 0)
        spin_until(executor, lambda: False, timeout=0.2)
        assert peer.currents == []  # no timer, and the watchdog is 10 s away
        for _ in range(5):
            peer.publish_states([0.0] * 4)
            spin_until(executor, lambda: False, timeout=0.05)
        assert spin_until(executor, lambda: len(peer.currents) == 5)
        spin_until(executor, lambda: False, timeout=0.2)
        assert len(peer.currents) == 5


def test_feedback_trigger_zeroes_the_current_when_the_states_stop():
    """
    The feedback trigger's watchdog: states stop, zero current after the timeout, repeated.

    Without it a controller triggered by its feedback went silent when the plant died, its
    last command standing for the robot's own watchdog to catch.
    """
    timeout = 0.2
    with _controller_with('controller.trigger:=feedback',
                          f'controller.feedback_timeout:={timeout}') as (executor, node, peer):
        assert spin_until(executor, lambda: peer.count_subscribers('wheel_states') > 0)
        assert spin_until(executor, lambda: node.count_publishers('wheel_states') > 0)
        peer.publish_twist(1.0, 0.0, 0.0)
        spin_until(executor, lambda: False, timeout=0.1)
        for _ in range(20):
            peer.publish_states([0.0] * 4)
            spin_until(executor, lambda: False, timeout=0.01)
        assert spin_until(executor, lambda: node.control_steps >= 20)
        assert any(value != 0.0 for value in peer.currents[-1]), 'no current while driving'
        steps = node.control_steps
        spin_until(executor, lambda: False, timeout=5.5 * timeout)
        watchdog = node.control_steps - steps
        # One at timeout + a period after the last state, then one each such period.
        assert 3 <= watchdog <= 5, watchdog
        assert spin_until(executor, lambda: len(peer.currents) >= steps + watchdog)
        assert all(value == 0.0 for value in peer.currents[-1])
        assert node.controller.feedback_timeouts == 1
        # A retune of the timeout retimes the watchdog.
        result = _set(executor, peer, 'controller.feedback_timeout', 2.0)
        assert result.successful, result.reason
        spin_until(executor, lambda: False, timeout=2.5 * timeout)
        steps = node.control_steps
        spin_until(executor, lambda: False, timeout=5.0 * timeout)
        assert node.control_steps == steps


def test_sim_time_control_waits_for_clock():
    """With use_sim_time the control timer follows /clock: without it, no command at all."""
    with _controller_with('use_sim_time:=true') as (executor, _, peer):
        spin_until(executor, lambda: False, timeout=0.3)
    assert peer.currents == []


def test_diagnostics_report_a_wheel_spinning_up(running):
    """Wheel 3 jumps 8 rad/s between two wheel_states: WARN, wheel 3 named, slip measured."""
    executor, node, peer = running
    speeds = node.controller.model.wheel_speeds([0.5, 0.0, 0.0])
    now = node.get_clock().now().nanoseconds * 1e-9
    node.controller.set_feedback(speeds, now - 0.002)
    speeds[2] += 8.0
    node.controller.set_feedback(speeds, now - 0.001)
    status = node.diagnostics(100, 0, 0.1, now).status[0]
    values = {item.key: item.value for item in status.values}
    assert status.level == DiagnosticStatus.WARN, status.message
    assert 'wheel 3 spinning up' in status.message and values['spinning_wheels'] == '3'
    assert float(values['slip_indicator_radps']) == pytest.approx(2.0, rel=1e-2)


def test_a_backlog_of_states_is_read_in_one_callback_and_the_newest_stands():
    """
    States that queued while the executor was busy are all read; the control uses the newest.

    Before, the executor handed the node one state a pass: in ``ssl_omni run --realtime`` the
    queue of 10 stayed full and each control step used a state 10-12 periods old.
    """
    with _controller_with('controller.trigger:=feedback',   # the watchdog 10 s away
                          'controller.feedback_timeout:=10.0') as (executor, node, peer):
        assert spin_until(executor, lambda: peer.count_subscribers('wheel_states') > 0)
        assert spin_until(executor, lambda: node.count_publishers('wheel_states') > 0)
        # Ten states (the queue's depth) in the queue before the controller's callback runs.
        for speed in range(1, 11):
            peer.publish_states([float(speed)] * 4)
        assert spin_until(executor, lambda: node.controller.feedback[0] == 10.0)
        spin_until(executor, lambda: False, timeout=0.1)
        # One control step per callback: one a state before, far fewer now (DDS may hand
        # the queue over in a few parts), and the newest state stands.
        assert 1 <= node.control_steps <= 5
        assert node.controller.feedback[0] == 10.0
        assert node.fresh_feedback_steps == node.control_steps


def test_diagnostics_give_the_share_of_steps_with_a_new_state():
    """fresh_feedback_fraction: the share of control steps that had a new wheel state."""
    with _controller_with() as (executor, node, _):
        values = {item.key: item.value
                  for item in node.diagnostics(10, 0, 0.01, fresh=4).status[0].values}
    assert values['fresh_feedback_fraction'] == '0.4000'
