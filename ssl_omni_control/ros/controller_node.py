"""
The ``omni_controller`` node: cmd_vel and wheel_states in, wheel current commands out.

A thin shell over :class:`~ssl_omni_control.control.controller.OmniController`: it converts
messages, keeps the time, publishes and reports. Topics (relative names, so they follow a
namespace):

- subscribes ``cmd_vel`` (geometry_msgs/Twist, or TwistStamped with
  ``controller.use_stamped_cmd_vel``) and ``wheel_states`` (sensor_msgs/JointState, names
  ``wheel_1``..``wheel_n``, velocity in rad/s);
- publishes ``wheel_current_commands`` (std_msgs/Float64MultiArray, amperes, wheel order) at
  ``controller.rate_hz``, ``reference_twist`` (geometry_msgs/TwistStamped, the limited
  reference in ``base_link``) with each command, and ``diagnostics``
  (diagnostic_msgs/DiagnosticArray) at 1 Hz.

Off lockstep each wheel_states callback reads every state queued, and the newest valid one
stands; with ``controller.trigger: feedback`` that callback triggers a control step instead of
a timer, and a watchdog that every state resets runs one (zero current, as the timer would)
when no state came for ``controller.feedback_timeout`` plus a period, then again every as
long while the states stay away. With ``controller.lockstep`` there is no control timer
either: each wheel_states message is answered once, when the cmd_vel stamped at its time has
arrived, and both stamps are the time.
"""

import collections
import math
import threading
import time
from typing import Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist, TwistStamped
from msg_adapters import (array_to_float64_multi_array, array_to_twist_stamped,
                          joint_state_to_arrays, MessageError, time_to_seconds,
                          twist_stamped_to_array, twist_to_array, wheel_joint_names)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from ssl_omni_control.control.controller import OmniController, prepare_setup
from ssl_omni_control.control.schema import CONTROLLER_SCHEMA
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_control.ros.parameters import clipped, NodeParameters, run_node
from std_msgs.msg import Float64MultiArray

#: Every command is read and the newest valid one stands: a queue of one would let a bad or
#: foreign message overtake a good one before the callback runs (ros2_controllers keep 10).
#: Reliable, so that in lockstep every message is answered, with room for the few in flight.
COMMAND_QOS = QoSProfile(depth=10)
#: Wheel states stream at the plant's rate, best effort (a lost sample is replaced by the
#: next), with the same queue: a bad sample must not push out the good one before it. In
#: lockstep none may be lost: COMMAND_QOS.
STATE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
#: In lockstep a cmd_vel may be stamped ahead of the newest time the node knows (the driver
#: answers the plant's clock, which can reach it before the state does) by this much [s];
#: a stamp further ahead is a bad stamp and is dropped.
LOCKSTEP_STAMP_LEAD = 0.1
DIAGNOSTICS_PERIOD = 1.0
WARN_THROTTLE = 1.0
#: Control periods kept for the jitter figures (two seconds at 1 kHz).
JITTER_WINDOW = 2000


class OmniControllerNode(Node):
    """Twist to wheel currents through M, with an LQR or SISO inertia-corrected loop."""

    def __init__(self, **kwargs):
        super().__init__('omni_controller', **kwargs)
        self._config = NodeParameters(self, CONTROLLER_SCHEMA, on_change=self._prepare_retune)
        params = self._config.params
        self._model = OmniModel(params)
        self._controller = OmniController(params, model=self._model)
        self._pending_setup = None
        self._names = wheel_joint_names(self._model.wheel_count)
        self._last_rejection = ''
        self._window_steps = 0
        self._window_saturated = 0
        self._window_faults = 0
        self._window_fresh = 0
        #: Control steps, and those with a wheel state that came in since the step before.
        self.control_steps = 0
        self.fresh_feedback_steps = 0
        self._state_is_new = False
        self._newest_state_time = -math.inf
        self._window_start = self._now()
        self._lock = threading.Lock()
        self._periods = collections.deque(maxlen=JITTER_WINDOW)
        self._last_wall = None
        self._lockstep = params.controller.lockstep
        self._on_feedback = params.controller.trigger == 'feedback' and not self._lockstep
        self._pending_state_time: Optional[float] = None
        self._answered_time = -math.inf
        self._command_stamp = -math.inf
        command_qos = COMMAND_QOS
        state_qos = COMMAND_QOS if self._lockstep else STATE_QOS

        # The control loop and its inputs share one group, so they never run concurrently even
        # under a multi-threaded executor; gains are designed in the parameter callback.
        control = MutuallyExclusiveCallbackGroup()
        if params.controller.use_stamped_cmd_vel:
            self.create_subscription(TwistStamped, 'cmd_vel', self._on_twist_stamped,
                                     command_qos, callback_group=control)
        else:
            self.create_subscription(Twist, 'cmd_vel', self._on_twist, command_qos,
                                     callback_group=control)
        self._states_subscription = self.create_subscription(
            JointState, 'wheel_states', self._on_wheel_states, state_qos, callback_group=control)
        self._currents_publisher = self.create_publisher(Float64MultiArray,
                                                         'wheel_current_commands', command_qos)
        self._reference_publisher = None
        if params.controller.publish_reference:
            self._reference_publisher = self.create_publisher(TwistStamped, 'reference_twist',
                                                              command_qos)
        self._diagnostics_publisher = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        if not (self._lockstep or self._on_feedback):
            self.create_timer(1.0 / params.controller.rate_hz, self._on_control_timer,
                              callback_group=control)
        self._watchdog = None
        if self._on_feedback:
            # No timer steps the loop here, so when the states stop nothing would: a watchdog,
            # reset by every state, runs the step (zero current) once they are overdue.
            self._watchdog = self.create_timer(self._watchdog_period(params.controller),
                                               self._on_control_timer, callback_group=control)
        self.create_timer(DIAGNOSTICS_PERIOD, self._on_diagnostics_timer)
        self.get_logger().info(
            f'{params.controller.mode} control of {self._model.wheel_count} wheels at '
            f'{params.controller.rate_hz:g} Hz')

    @property
    def controller(self) -> OmniController:
        """Return the controller core (for tests and tools in the same process)."""
        return self._controller

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _reject(self, text: str) -> None:
        self._last_rejection = text = clipped(text)
        self.get_logger().warning(text, throttle_duration_sec=WARN_THROTTLE)

    def _prepare_retune(self, params: OmniParams) -> None:
        # Runs in the parameter callback, never in a control step: design first, and hand the
        # finished setup to the next control step whole.
        setup = prepare_setup(params, self._model)
        with self._lock:
            self._pending_setup = setup

    def _arrival(self, info) -> float:
        """
        Return when a message reached this host, on the node's clock [s].

        DDS stamps each sample on reception (``received_timestamp``, this host's system
        clock); a sample that waited in the queue (the node stalled) is as old as it is,
        whatever the clocks of other hosts say.
        """
        waited = max(0.0, (time.time_ns() - info['received_timestamp']) * 1e-9)
        return self._now() - waited

    def _on_twist(self, msg: Twist, info) -> None:
        self._take_twist(msg, twist_to_array, info)

    def _on_twist_stamped(self, msg: TwistStamped, info) -> None:
        if not self._lockstep:
            self._take_twist(msg, twist_stamped_to_array, info)
            return
        try:
            stamp = time_to_seconds(msg.header.stamp)
            known = max(self._now(), self._newest_state_time)
            if stamp > known + LOCKSTEP_STAMP_LEAD:
                raise ValueError(f'stamp {stamp:.9f} s is in the future (newest time known '
                                 f'{known:.9f} s; a negative age is a bad stamp)')
            self._controller.set_command(twist_stamped_to_array(msg), stamp)
        except (MessageError, ValueError) as error:
            self._reject(f'cmd_vel dropped: {error}')
            return
        self._command_stamp = max(self._command_stamp, stamp)
        self._answer_state()

    def _take_twist(self, msg, convert, info) -> None:
        try:
            self._controller.set_command(convert(msg), self._arrival(info))
        except (MessageError, ValueError) as error:
            self._reject(f'cmd_vel dropped: {error}')

    def _on_wheel_states(self, msg: JointState, info) -> None:
        if self._lockstep:
            self._on_lockstep_state(msg)
            return
        self._take_state(msg, info)
        # Every state waiting behind this one is read now, the newest valid one standing. The
        # executor hands a subscription one message a pass: a backlog (a stall, or a plant
        # that streams faster than the passes come) would stay queued, and each control step
        # would use a state up to the queue's depth of periods old.
        for waiting, waiting_info in self._waiting_states():
            self._take_state(waiting, waiting_info)
        if self._on_feedback:
            self._on_control_timer()
            self._watchdog.reset()

    @staticmethod
    def _watchdog_period(controller) -> float:
        """Return the feedback trigger's watchdog period: the feedback timeout and a period."""
        return controller.feedback_timeout + 1.0 / controller.rate_hz

    def _waiting_states(self):
        """Yield the (message, info) pairs queued on wheel_states, oldest first."""
        subscription = self._states_subscription
        while True:
            with subscription.handle:
                taken = subscription.handle.take_message(subscription.msg_type, False)
            if taken is None:
                return
            yield taken

    def _take_state(self, msg: JointState, info) -> None:
        try:
            _, velocities, _ = joint_state_to_arrays(msg, self._names)
            # Off lockstep the feedback is as old as its arrival: a sample that waited in the
            # queue longer than feedback_timeout (a stalled node) is no fresh feedback.
            self._controller.set_feedback(velocities, self._arrival(info))
        except (MessageError, ValueError) as error:
            self._reject(f'wheel_states dropped: {error}')
            return
        self._state_is_new = True

    def _on_lockstep_state(self, msg: JointState) -> None:
        try:
            _, velocities, _ = joint_state_to_arrays(msg, self._names)
            stamp = time_to_seconds(msg.header.stamp)
            if stamp <= self._answered_time:
                return  # a state the plant sent again while it waited: answered already
            self._controller.set_feedback(velocities, stamp)
        except (MessageError, ValueError) as error:
            self._reject(f'wheel_states dropped: {error}')
            return
        self._state_is_new = True
        self._newest_state_time = max(self._newest_state_time, stamp)
        self._pending_state_time = stamp
        self._answer_state()

    def _answer_state(self) -> None:
        # Lockstep: answer the waiting state once the command for its time is in.
        time_now = self._pending_state_time
        if time_now is None or self._command_stamp < time_now:
            return
        self._pending_state_time = None
        self._answered_time = time_now
        self._control_step(time_now)

    def _on_control_timer(self) -> None:
        wall = time.perf_counter()
        if self._last_wall is not None:
            self._periods.append(wall - self._last_wall)
        self._last_wall = wall
        self._control_step(self._now())

    def _control_step(self, time_now: float) -> None:
        with self._lock:
            setup, self._pending_setup = self._pending_setup, None
        if setup is not None:
            self._controller.apply(setup)
            if self._watchdog is not None:     # controller.feedback_timeout may have changed
                period = self._watchdog_period(self._controller.params.controller)
                self._watchdog.timer_period_ns = int(round(period * 1e9))
                self._watchdog.reset()
        output = self._controller.step(time_now)
        try:
            currents = array_to_float64_multi_array(output.currents)
        except MessageError as error:
            # The core returns zero current for a non-finite law output, so this is never
            # reached; should it be, the motors get zero, never an exception.
            self.get_logger().error(f'currents not finite, zero sent: {error}',
                                    throttle_duration_sec=WARN_THROTTLE)
            currents = array_to_float64_multi_array([0.0] * self._model.wheel_count)
            output = output._replace(fault=True)
        self._currents_publisher.publish(currents)
        if output.fault:
            self._window_faults += 1
            self.get_logger().error('control law gave a non-finite current: zero sent, '
                                    'integrators cleared', throttle_duration_sec=WARN_THROTTLE)
        elif self._reference_publisher is not None:
            self._reference_publisher.publish(
                array_to_twist_stamped(output.reference.twist, time_now))
        self._window_steps += 1
        self._window_saturated += int(output.saturated)
        self.control_steps += 1
        self.fresh_feedback_steps += self._state_is_new
        self._window_fresh += self._state_is_new
        self._state_is_new = False

    def _on_diagnostics_timer(self) -> None:
        now = self._now()
        elapsed = now - self._window_start
        with self._lock:
            steps, saturated = self._window_steps, self._window_saturated
            faults, fresh = self._window_faults, self._window_fresh
            self._window_steps = self._window_saturated = self._window_faults = 0
            self._window_fresh = 0
        self._window_start = now
        self._diagnostics_publisher.publish(
            self.diagnostics(steps, saturated, elapsed, now, faults=faults, fresh=fresh))

    def period_jitter(self):
        """Return the median and 99th percentile of |wall-clock period - nominal| [s]."""
        periods = list(self._periods)
        if not periods:
            return 0.0, 0.0
        nominal = 1.0 / self._controller.params.controller.rate_hz
        deviations = sorted(abs(period - nominal) for period in periods)
        return (deviations[len(deviations) // 2],
                deviations[min(len(deviations) - 1, int(0.99 * len(deviations)))])

    def diagnostics(self, steps: int, saturated: int, elapsed: float,
                    now: Optional[float] = None, *, faults: int = 0,
                    fresh: Optional[int] = None) -> DiagnosticArray:
        """
        Return the diagnostics of a window of ``steps`` control steps over ``elapsed`` s.

        ``fresh`` of those steps had a wheel state that came in since the step before.
        """
        controller = self._controller
        params = controller.params.controller
        feedback_ok = now is not None and controller.feedback_age(now) <= params.feedback_timeout
        status = DiagnosticStatus(name='omni_controller: wheel speed control',
                                  hardware_id='ssl_omni_control')
        slip = max(controller.take_slip_peak().tolist())
        spinning = controller.take_spinning_wheels()
        if faults:
            status.level = DiagnosticStatus.ERROR
            status.message = (f'fault: the control law gave a non-finite current in {faults} '
                              'steps (zero current sent)')
        elif not feedback_ok:
            status.level = DiagnosticStatus.ERROR
            status.message = 'no wheel_states feedback: commanding zero current'
        elif spinning or slip > controller.slip_threshold:
            status.level = DiagnosticStatus.WARN
            status.message = (
                f'wheel slip: wheel {", ".join(str(i + 1) for i in spinning)} spinning up faster '
                'than the body allows' if spinning else
                f"wheel slip: the wheel speeds leave the body's motion by {slip:.3g} rad/s")
        elif saturated:
            status.level = DiagnosticStatus.WARN
            status.message = 'current limit reached'
        else:
            status.level = DiagnosticStatus.OK
            status.message = 'tracking'
        rate = steps / elapsed if elapsed > 0.0 else 0.0
        p50, p99 = self.period_jitter()
        values = {
            'mode': controller.setup.gains.mode,
            'requested_rate_hz': f'{params.rate_hz:g}',
            'achieved_rate_hz': f'{rate:.1f}',
            'period_jitter_p50_us': f'{p50 * 1e6:.1f}',
            'period_jitter_p99_us': f'{p99 * 1e6:.1f}',
            'saturated_fraction': f'{saturated / steps:.4f}' if steps else '0',
            # Below 1 the loop's delay is longer than the design's: a busy CPU, a lossy link.
            'fresh_feedback_fraction': (f'{fresh / steps:.4f}' if steps and fresh is not None
                                        else ''),
            'cmd_vel_timeouts': str(controller.command_timeouts),
            'feedback_timeouts': str(controller.feedback_timeouts),
            'faults': str(controller.faults),
            # max_i |(P omega)_i| over the window: wheel speed no rigid motion explains.
            'slip_indicator_radps': f'{slip:.3g}',
            'spinning_wheels': ' '.join(str(index + 1) for index in spinning),
            'last_rejection': self._last_rejection,
        }
        status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        return array


def main(args=None) -> int:
    """Run ``omni_controller``; exit code 2 on an invalid configuration."""
    return run_node(OmniControllerNode, 'omni_controller', args)


if __name__ == '__main__':
    raise SystemExit(main())
