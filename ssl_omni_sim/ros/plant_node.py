"""
The ``omni_plant`` node: the simulated robot (``plant.model``) behind a motor driver.

A thin shell over :class:`~ssl_omni_sim.plant.omni_plant.OmniPlant`. It steps the plant at a fixed
``1 / plant.rate_hz`` of simulated time, paced to ``plant.real_time_factor`` times the wall
clock (0: as fast as it can), and publishes that time on ``/clock``; every message carries it.

- subscribes ``wheel_current_commands`` (std_msgs/Float64MultiArray, amperes, wheel order);
- publishes ``wheel_states`` (sensor_msgs/JointState ``wheel_1``..``wheel_n``: angle [rad],
  measured speed [rad/s], applied current [A]) every step; at ``plant.odom_rate_hz``, with
  the same stamps, ``odom`` (nav_msgs/Odometry, ``odom`` → ``base_link``): what the robot's
  own wheels say, the wheel odometry ``r M⁺ Δθ`` with the twist ``r M⁺ ω_w`` in
  ``base_link``, which drifts as the wheels slip; and ``ground_truth`` (the same type and
  frames): the true pose of ``base_link`` and its true twist in ``base_link`` axes (equal to
  ``odom`` for the no-slip models ``seed`` and ``rigid_body``); ``/clock``
  (rosgraph_msgs/Clock) every step; and ``diagnostics`` (diagnostic_msgs/DiagnosticArray,
  once a second of wall time): each wheel's slip speed and normal load, their extremes over
  the window, and the wheels lifting off, counted (:mod:`ssl_omni_sim.plant.diagnostics`);
- serves ``~/reset`` (std_srvs/Trigger): back to rest at the origin.

With ``plant.lockstep`` the plant steps once for each current command, the answer to the state
it published last, so a controller in lockstep drives simulated time as fast as the round trip
allows; until the first answer comes (the peers may still be discovering each other) it
publishes its state again every :data:`LOCKSTEP_REPEAT` seconds.
"""

import sys
import time
from typing import Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from msg_adapters import (arrays_to_joint_state, float64_multi_array_to_array, MessageError,
                          pose_twist_to_odometry, seconds_to_time, update_joint_state,
                          wheel_joint_names)
from nav_msgs.msg import Odometry
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_control.ros.parameters import clipped, NodeParameters, run_node
from ssl_omni_sim.plant.diagnostics import FloorWindow
from ssl_omni_sim.plant.omni_plant import OmniPlant, PlantInputError
from ssl_omni_sim.plant.schema import PLANT_SCHEMA
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

#: Every command is read and the newest valid one stands: a queue of one would let a bad or
#: foreign message overtake a good one before the callback runs (ros2_controllers keep 10).
#: Reliable, so that in lockstep every message is answered (the wheel states too), with room
#: for the few in flight.
COMMAND_QOS = QoSProfile(depth=10)
#: /clock as the ROS 2 time source expects it: reliable, keep the last.
CLOCK_QOS = QoSProfile(depth=1)
#: odom and ground_truth keep 100 samples for a reader that lags (reliable, keep-last: at a
#: depth of 10 a loaded lockstep run of 20 s once lost 5 of its 20 000 ground_truth samples).
ODOM_QOS = QoSProfile(depth=100)
WARN_THROTTLE = 1.0
#: At most this many steps per wall-clock tick when catching up after a stall.
MAX_CATCH_UP_STEPS = 20
#: Wall-clock tick of the 'as fast as it can' mode (real_time_factor 0) [s].
FREE_RUN_TICK = 1e-4
#: In lockstep, the last state is sent again after this long without an answer [s].
LOCKSTEP_REPEAT = 0.1
#: Wall-clock period of the diagnostics [s].
DIAGNOSTICS_PERIOD = 1.0
#: The compiled traction step's module: its first import on a machine compiles it.
KERNEL_MODULE = 'ssl_omni_sim.plant.integrators.traction_kernel'


class OmniPlantNode(Node):
    """The simulated plant as a ROS node: currents in; states, odometry, truth, clock out."""

    def __init__(self, **kwargs):
        super().__init__('omni_plant', **kwargs)
        self._config = NodeParameters(self, PLANT_SCHEMA, on_change=self._check_change)
        params = self._config.params
        if params.plant.model == 'traction' and KERNEL_MODULE not in sys.modules:
            # Said before the wait: numba compiles the step on a machine's first start.
            self.get_logger().info('traction: loading its compiled step (numba; the first '
                                   'start on a machine compiles it, 15-40 s)')
        self._plant = OmniPlant(params)
        self._names = wheel_joint_names(params.robot.wheel_count)
        # Published every step: one message of each, refilled (building one costs more).
        zeros = [0.0] * len(self._names)
        self._states_msg = arrays_to_joint_state(self._names, zeros, zeros, zeros, 0.0)
        self._clock_msg = ClockMsg()
        self._odom_every = max(1, round(params.plant.rate_hz / params.plant.odom_rate_hz))
        self._step_count = 0
        #: Steps a current command came in for since the step before (off lockstep).
        self._answered_steps = 0
        self._answered = False
        self._steps_on_command = 0
        self._max_steps_per_command = params.plant.max_steps_per_command
        #: Wall-clock time of the last valid command (see _must_wait_for_command).
        self._command_wall = time.monotonic()
        self._max_wait = params.plant.max_wait_for_command
        self._held_steps = 0
        self._last_rejection = ''
        self._pending_params: Optional[OmniParams] = None

        self._lockstep = params.plant.lockstep
        self._last_sample = None
        self._waiting_since = time.monotonic()
        group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(Float64MultiArray, 'wheel_current_commands',
                                 self._on_currents,
                                 COMMAND_QOS,
                                 callback_group=group)
        # Wheel states stream every step; the newest replaces a lost one (in lockstep none
        # may be lost).
        self._states_publisher = self.create_publisher(
            JointState, 'wheel_states',
            COMMAND_QOS if self._lockstep else qos_profile_sensor_data)
        self._odom_publisher = self.create_publisher(Odometry, 'odom', ODOM_QOS)
        # The same QoS as odom: a recorder or an evaluation tool pairs them by stamp.
        self._truth_publisher = self.create_publisher(Odometry, 'ground_truth', ODOM_QOS)
        self._diagnostics_publisher = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        self._floor = FloorWindow(params.robot.wheel_count, params.floor.slip_velocity)
        self._clock_publisher = self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
        self.create_service(Trigger, '~/reset', self._on_reset, callback_group=group)

        # The plant is the time source: it is paced by the wall clock, never by /clock.
        factor = params.plant.real_time_factor
        self._wall_period = self._plant.period / factor if factor > 0.0 else None
        tick = self._wall_period if self._wall_period is not None else FREE_RUN_TICK
        if self._lockstep:
            tick = LOCKSTEP_REPEAT
        # Paced from the first tick, so that an executor that starts spinning late does not
        # make the plant burst MAX_CATCH_UP_STEPS steps with no controller in the loop.
        self._wall_start: Optional[float] = None
        self._timer = self.create_timer(tick, self._on_tick, callback_group=group,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(DIAGNOSTICS_PERIOD, self._on_diagnostics, callback_group=group,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._publish(self._plant.reset())
        self.get_logger().info(
            f'plant ({params.plant.model}, {params.plant.driver}) of '
            f'{params.robot.wheel_count} wheels at {params.plant.rate_hz:g} Hz, real-time '
            f'factor {factor:g}')

    @property
    def plant(self) -> OmniPlant:
        """Return the plant core (for tests and tools in the same process)."""
        return self._plant

    @property
    def last_sample(self):
        """Return the last published :class:`~ssl_omni_sim.plant.omni_plant.PlantSample`."""
        return self._last_sample

    @property
    def step_count(self) -> int:
        """Return the steps taken since the start."""
        return self._step_count

    @property
    def answered_steps(self) -> int:
        """Return the steps a current command came in for since the step before them."""
        return self._answered_steps

    @property
    def held_steps(self) -> int:
        """Return the steps time slipped waiting for commands (plant.max_steps_per_command)."""
        return self._held_steps

    @property
    def last_rejection(self) -> str:
        """Return the text of the last dropped message ('' if none)."""
        return self._last_rejection

    def _check_change(self, params: OmniParams) -> None:
        # Runs in the parameter service's thread; the stepping thread applies it whole.
        self._pending_params = params

    def _on_currents(self, msg: Float64MultiArray) -> None:
        try:
            self._plant.command(float64_multi_array_to_array(msg, len(self._names)))
        except (MessageError, PlantInputError) as error:
            self._last_rejection = clipped(f'wheel_current_commands dropped: {error}')
            self.get_logger().warning(self._last_rejection, throttle_duration_sec=WARN_THROTTLE)
            return
        self._answered = True
        self._command_wall = time.monotonic()
        if self._lockstep:
            self._apply_pending_params()
            self._step_and_publish()
            self._waiting_since = time.monotonic()

    def _apply_pending_params(self) -> None:
        if self._pending_params is not None:
            self._plant.update_params(self._pending_params)
            self._pending_params = None

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        sample = self._plant.reset()
        self._publish(sample)
        response.success = True
        response.message = f'plant at rest at the origin, t = {sample.time:.6f} s'
        return response

    def _on_tick(self) -> None:
        if self._lockstep:
            if time.monotonic() - self._waiting_since >= LOCKSTEP_REPEAT:
                self._publish(self._last_sample)
            return
        self._apply_pending_params()
        if self._wall_period is None:
            self._step_and_publish()
            return
        now = time.monotonic()
        if self._wall_start is None:
            self._wall_start = now - self._step_count * self._wall_period
        due = int((now - self._wall_start) / self._wall_period)
        behind = due - self._step_count
        if behind > MAX_CATCH_UP_STEPS:
            # Stalled for long (a debugger, a suspended process): let time slip, not burst.
            self._wall_start += (behind - MAX_CATCH_UP_STEPS) * self._wall_period
            behind = MAX_CATCH_UP_STEPS
        for step in range(behind):
            if self._must_wait_for_command():
                # Time slips by the steps not taken, so that they do not burst later.
                self._wall_start += (behind - step) * self._wall_period
                self._held_steps += behind - step
                return
            self._step_and_publish()

    def _must_wait_for_command(self) -> bool:
        """
        Return whether the next step waits for a command (``plant.max_steps_per_command``).

        A wait ends after ``plant.max_wait_for_command`` of wall-clock time since the last
        command (unless that is 0): then the controller is gone, not late. The watchdog zeroes
        the current at once and the plant runs on the wall clock again, as it does without
        the limit, until a command comes in.
        """
        limit = self._max_steps_per_command
        if not limit or self._answered or self._steps_on_command < limit:
            return False
        if not self._max_wait or time.monotonic() - self._command_wall < self._max_wait:
            return True
        self._plant.expire_command()
        return False

    def _step_and_publish(self) -> None:
        sample = self._plant.step()
        self._step_count += 1
        self._answered_steps += self._answered
        self._steps_on_command = 1 if self._answered else self._steps_on_command + 1
        self._answered = False
        self._floor.add(sample)
        self._publish(sample)

    def _publish(self, sample) -> None:
        self._last_sample = sample
        stamp = seconds_to_time(sample.time)
        try:
            states = update_joint_state(self._states_msg, sample.wheel_angles,
                                        sample.measured_wheel_speeds, sample.applied_currents,
                                        stamp)
            odometry = truth = None
            if self._step_count % self._odom_every == 0:
                odometry = pose_twist_to_odometry(sample.pose, sample.body_twist, stamp)
                truth = pose_twist_to_odometry(sample.true_pose, sample.true_twist, stamp)
        except MessageError as error:
            # The plant never produces a non-finite number; should it, publish nothing.
            self.get_logger().error(f'plant state not published: {error}',
                                    throttle_duration_sec=WARN_THROTTLE)
            return
        self._clock_msg.clock = stamp
        self._clock_publisher.publish(self._clock_msg)
        self._states_publisher.publish(states)
        if odometry is not None:
            self._odom_publisher.publish(odometry)
            self._truth_publisher.publish(truth)

    def _on_diagnostics(self) -> None:
        self._diagnostics_publisher.publish(self.diagnostics())

    def diagnostics(self) -> DiagnosticArray:
        """Return the diagnostics of the floor since the last call (and start a new window)."""
        report = self._floor.report()
        params = self._plant.params.plant
        status = DiagnosticStatus(name='omni_plant: floor contact', hardware_id='ssl_omni_sim',
                                  level=bytes([int(report.level)]), message=report.message)
        values = {'model': params.model, 'simulated_time_s': f'{self._plant.time:.6f}',
                  **report.values, 'last_rejection': self._last_rejection}
        status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = seconds_to_time(self._plant.time)
        return array


def main(args=None) -> int:
    """Run ``omni_plant``; exit code 2 on an invalid configuration."""
    return run_node(OmniPlantNode, 'omni_plant', args)


if __name__ == '__main__':
    raise SystemExit(main())
