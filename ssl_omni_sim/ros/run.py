"""
The controller and plant nodes in closed loop over DDS, driven by a scenario (``ssl_omni run``).

One process, one executor, three nodes: ``omni_plant``, ``omni_controller`` and a scenario
driver that publishes the scenario's cmd_vel and listens to every topic. By default the two
step in lockstep in simulated time (the plant advances only once the controller has answered
its last state, and the controller answers with the cmd_vel stamped at that state's time), so
a run is as fast as the round trip allows and the same configuration gives the same report to
the last digit. ``realtime=True`` (``--realtime``) runs the nodes on their timers, paced to
the wall clock, except that the plant waits rather than run more than
:data:`REALTIME_STEPS_PER_COMMAND` steps on one command; its :class:`LoopPace` says how far
simulated time fell behind: at 1 kHz the three nodes ask the executor for about eight
callbacks a plant step, more than one Python executor serves on a small machine.

:func:`run_nodes` returns the record of the topics (:mod:`ssl_omni_sim.ros.assembly`), whose
report (:func:`ssl_omni_sim.studies.report.analyse`) is the same as for a headless run of
:func:`ssl_omni_sim.studies.lockstep.run_lockstep`. The command line is
:mod:`ssl_omni_sim.cli.run`.
"""

import os
import time
from typing import Callable, Dict, List, NamedTuple, Optional

from geometry_msgs.msg import TwistStamped
from msg_adapters import (array_to_twist_stamped, float64_multi_array_to_array,
                          joint_state_to_arrays, MessageError, odometry_to_arrays,
                          twist_stamped_to_array, wheel_joint_names)
from nav_msgs.msg import Odometry
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_control.ros.controller_node import OmniControllerNode
from ssl_omni_control.ros.parameters import choose_dds_profile
from ssl_omni_sim.ros.assembly import assemble_record, stamp_ns
from ssl_omni_sim.ros.plant_node import OmniPlantNode
from ssl_omni_sim.ros.recording import McapRecorder
from ssl_omni_sim.studies.lockstep import RunRecord
from ssl_omni_sim.studies.scenarios import Scenario
from std_msgs.msg import Float64MultiArray

#: Every topic of a run, with its type: what ``--record`` writes.
TOPICS = {
    '/clock': Clock,
    '/cmd_vel': TwistStamped,
    '/wheel_states': JointState,
    '/wheel_current_commands': Float64MultiArray,
    '/reference_twist': TwistStamped,
    '/odom': Odometry,
    '/ground_truth': Odometry,
}
#: Reliable and deep enough for every message of a lockstep round trip.
RECORD_QOS = QoSProfile(depth=100)
#: A run that makes no progress for this long (wall clock) has stalled [s].
STALL_TIMEOUT = 20.0
#: In --realtime the driver re-sends cmd_vel at this simulated rate [Hz].
REALTIME_COMMAND_RATE_HZ = 100.0
#: In --realtime a current command drives the plant for at most this many steps; a later one
#: makes it wait (plant.max_steps_per_command). The loop's delay then stays within what the
#: LQR's default design (controller.lqr.delay_steps 2) and the SISO loops (3) are stable for,
#: however busy the one executor that serves the three nodes is.
REALTIME_STEPS_PER_COMMAND = 2
#: A real-time run whose plant made less simulated time than this per wall-clock second, or
#: had a new command for fewer of its steps, did not keep its pace (a bare 1 kHz sleep loop
#: serves 0.87-0.94 of its periods on the 2-core VM of README, "Benchmarks").
MIN_PACE_FRACTION = 0.85


class LoopPace(NamedTuple):
    """How a real-time run kept its pace: the counts of the plant and controller nodes."""

    #: Wall-clock time the nodes ran [s], and the plant's rate [Hz].
    wall_seconds: float
    plant_rate_hz: float
    #: Plant steps, and those a current command came in for since the step before.
    plant_steps: int
    answered_steps: int
    #: Control steps, and those with a wheel state that came in since the step before.
    control_steps: int
    fresh_feedback_steps: int
    #: Steps simulated time fell behind the wall clock, the plant waiting for a command.
    held_steps: int
    #: Callbacks the run's executor served a second of wall time [1/s].
    executor_rate_hz: float

    @property
    def real_time_fraction(self) -> float:
        """Return the simulated time the plant made per second of wall time."""
        return self.plant_steps / (self.plant_rate_hz * self.wall_seconds)

    @property
    def answered_fraction(self) -> float:
        """Return the share of plant steps that a new current command came in for."""
        return self.answered_steps / max(self.plant_steps, 1)

    @property
    def fresh_feedback_fraction(self) -> float:
        """Return the share of control steps that saw a new wheel state."""
        return self.fresh_feedback_steps / max(self.control_steps, 1)

    @property
    def kept_pace(self) -> bool:
        """Return whether the plant kept real time with a command a step (MIN_PACE_FRACTION)."""
        return min(self.real_time_fraction, self.answered_fraction) >= MIN_PACE_FRACTION

    @property
    def callbacks_per_step(self) -> float:
        """Return the callbacks the run's executor served per plant step."""
        return self.executor_rate_hz * self.wall_seconds / max(self.plant_steps, 1)

    def as_dict(self) -> Dict[str, object]:
        """Return the counts and the fractions (JSON-ready)."""
        return {**self._asdict(), 'real_time_fraction': self.real_time_fraction,
                'answered_fraction': self.answered_fraction,
                'fresh_feedback_fraction': self.fresh_feedback_fraction,
                'callbacks_per_step': self.callbacks_per_step, 'kept_pace': self.kept_pace}


class ScenarioDriver(Node):
    """Publishes the scenario's cmd_vel for each plant state and keeps every topic's data."""

    def __init__(self, scenario: Scenario, wheel_count: int, *, lockstep: bool,
                 recorder: Optional[McapRecorder] = None, **kwargs):
        super().__init__('ssl_omni_run_driver', **kwargs)
        self._scenario = scenario
        self._lockstep = lockstep
        self._recorder = recorder
        self._names = wheel_joint_names(wheel_count)
        self._last_clock_ns = -1
        self._next_command_time = 0.0
        self.sim_time = 0.0
        self._final_ns: Optional[int] = None
        self.states: Dict[int, tuple] = {}
        self.odometry: Dict[int, tuple] = {}
        self.ground_truth: Dict[int, tuple] = {}
        self.references: Dict[int, np.ndarray] = {}
        self.commands: Dict[int, tuple] = {}
        self.currents: List[tuple] = []
        self._publisher = self.create_publisher(TwistStamped, 'cmd_vel', RECORD_QOS)
        self._record_publisher = None
        handlers = {'/clock': self._on_clock, '/wheel_states': self._on_states,
                    '/wheel_current_commands': self._on_currents,
                    '/reference_twist': self._on_reference, '/odom': self._on_odometry,
                    '/ground_truth': self._on_ground_truth}
        for topic, handler in handlers.items():
            # Off lockstep the plant streams wheel_states best effort; match it.
            qos = (qos_profile_sensor_data if topic == '/wheel_states' and not lockstep
                   else RECORD_QOS)
            self.create_subscription(TOPICS[topic], topic, self._raw(topic, handler), qos,
                                     raw=True)

    def _raw(self, topic, handler):
        message_class = TOPICS[topic]

        def callback(data: bytes) -> None:
            message = deserialize_message(data, message_class)
            try:
                log_time = handler(message)
            except MessageError as error:   # the run's own nodes never send one
                self.get_logger().warning(f'{topic} dropped: {error}', throttle_duration_sec=1.0)
                return
            # None: a state the plant sent again while it waited for an answer (lockstep),
            # heard already: recorded once, at its own stamp, so two runs record the same.
            if self._recorder is not None and log_time is not None:
                self._recorder.write(topic, data, log_time)
        return callback

    def _on_clock(self, msg: Clock) -> Optional[int]:
        stamp_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        if stamp_ns <= self._last_clock_ns:
            return None  # the plant sent its state again while it waited for an answer
        self._last_clock_ns = stamp_ns
        self.sim_time = stamp_ns * 1e-9
        if self.sim_time >= self._scenario.duration - 1e-12:
            self._final_ns = stamp_ns
            return stamp_ns
        if self._lockstep or self.sim_time >= self._next_command_time - 1e-12:
            self._next_command_time = self.sim_time + 1.0 / REALTIME_COMMAND_RATE_HZ
            self._send_command(stamp_ns)
        return stamp_ns

    @property
    def finished(self) -> bool:
        """Return whether the state at the end of the scenario has come in whole."""
        final = self._final_ns
        if final is None:
            return False
        # In real time a sample may be lost; in lockstep none is, and the last must be in.
        return not self._lockstep or (final in self.states and final in self.odometry
                                      and final in self.ground_truth)

    def _send_command(self, stamp_ns: int) -> None:
        twist = self._scenario.command_at(stamp_ns * 1e-9)
        self.commands[stamp_ns] = twist
        msg = array_to_twist_stamped(twist, stamp_ns * 1e-9)
        self._publisher.publish(msg)
        if self._recorder is not None:
            self._recorder.write('/cmd_vel', serialize_message(msg), stamp_ns)

    # Each handler returns the log time to record the message at [ns], or None for a
    # stamp heard already (not recorded again).

    def _on_states(self, msg: JointState) -> Optional[int]:
        return _first(self.states, stamp_ns(msg.header.stamp),
                      lambda: joint_state_to_arrays(msg, self._names))

    def _on_currents(self, msg: Float64MultiArray) -> int:
        # No stamp: the command answers the state of the last /clock seen.
        self.currents.append((self._last_clock_ns,
                              float64_multi_array_to_array(msg, len(self._names))))
        return max(self._last_clock_ns, 0)

    def _on_reference(self, msg: TwistStamped) -> int:
        stamp = stamp_ns(msg.header.stamp)
        self.references[stamp] = twist_stamped_to_array(msg)
        return stamp

    def _on_odometry(self, msg: Odometry) -> Optional[int]:
        return _first(self.odometry, stamp_ns(msg.header.stamp),
                      lambda: odometry_to_arrays(msg))

    def _on_ground_truth(self, msg: Odometry) -> Optional[int]:
        return _first(self.ground_truth, stamp_ns(msg.header.stamp),
                      lambda: odometry_to_arrays(msg))


def _first(heard: Dict[int, tuple], stamp: int, convert) -> Optional[int]:
    """Keep ``convert()`` under ``stamp`` unless heard already; return the stamp or None."""
    if stamp in heard:
        return None
    heard[stamp] = convert()
    return stamp


def _node_overrides(params_flat: Dict[str, object], lockstep: bool, plant: bool):
    # The nodes' parameter layer turns integers into doubles where the schema says so; an
    # empty list has no element type, and the schema's default is empty anyway.
    overrides = [Parameter(name, value=value) for name, value in params_flat.items()
                 if not (isinstance(value, list) and not value)]
    if plant:
        overrides.append(Parameter('plant.lockstep', value=lockstep))
    else:
        overrides += [Parameter('use_sim_time', value=True),
                      Parameter('controller.lockstep', value=lockstep),
                      Parameter('controller.use_stamped_cmd_vel', value=True),
                      Parameter('controller.publish_reference', value=True)]
    return overrides


def run_domain(requested: Optional[int] = None) -> int:
    """
    Return the ROS domain of a run: ``requested``, or one of the process's own.

    A run's topics (``/clock``, ``cmd_vel``, ``wheel_current_commands``) must not meet those
    of a robot or of another run on the same host, so by default it takes a domain from its
    process id, never the one ``ROS_DOMAIN_ID`` names.
    """
    if requested is not None:
        return requested
    shared = os.environ.get('ROS_DOMAIN_ID', '0')
    domain = 1 + os.getpid() % 100
    return domain + 1 if str(domain) == shared.strip() else domain


def run_nodes(params: OmniParams, flat: Dict[str, object], scenario: Scenario, *,
              realtime: bool = False, plant_flat: Optional[Dict[str, object]] = None,
              record: Optional[str] = None, domain_id: Optional[int] = None,
              extra_nodes: Optional[Callable[[Context], List[Node]]] = None,
              on_pace: Optional[Callable[[LoopPace], None]] = None,
              steps_per_command: int = REALTIME_STEPS_PER_COMMAND) -> RunRecord:
    """
    Run ``scenario`` with the two nodes over DDS; return the record built from the topics.

    ``flat`` is the validated configuration as dotted names (the nodes get it as parameter
    overrides); ``plant_flat`` gives the plant other robot values. The nodes meet in ROS
    domain :func:`run_domain` (``domain_id``). ``extra_nodes(context)`` builds more nodes
    for the same executor (``--grsim``: the bridge), destroyed after the run like the others.
    With ``realtime``, a command drives the plant for at most ``steps_per_command`` steps (0:
    the plant keeps the wall clock whatever the controller does, as grSim needs), and
    ``on_pace`` is given the run's :class:`LoopPace`.
    """
    plant_flat = dict(plant_flat or flat)
    plant_rate = float(plant_flat.get('plant.rate_hz', params.plant.rate_hz))
    plant_flat['plant.odom_rate_hz'] = plant_rate
    if realtime:
        plant_flat['plant.real_time_factor'] = 1.0
        plant_flat['plant.max_steps_per_command'] = steps_per_command
        # The controller shares the plant's executor: it is late when the executor is, never
        # gone, so the plant waits for it however long a stall of the process lasts.
        plant_flat['plant.max_wait_for_command'] = 0.0
    lockstep = not realtime
    recorder = McapRecorder(record, TOPICS) if record else None
    context = Context()
    choose_dds_profile()
    rclpy.init(context=context, args=['--ros-args', '--disable-external-lib-logs'],
               domain_id=run_domain(domain_id))
    nodes = []
    try:
        plant = OmniPlantNode(context=context, parameter_overrides=_node_overrides(
            plant_flat, lockstep, True))
        controller = OmniControllerNode(context=context, parameter_overrides=_node_overrides(
            flat, lockstep, False))
        driver = ScenarioDriver(scenario, params.robot.wheel_count, lockstep=lockstep,
                                recorder=recorder, context=context)
        nodes = [plant, controller, driver]
        nodes += extra_nodes(context) if extra_nodes is not None else []
        executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        started = time.monotonic()
        spins = _spin_until_finished(executor, driver)
        wall = time.monotonic() - started
        if realtime and on_pace is not None:
            on_pace(LoopPace(wall, plant_rate, plant.step_count, plant.answered_steps,
                             controller.control_steps, controller.fresh_feedback_steps,
                             plant.held_steps, spins / wall))
        result = assemble_record(driver, params, scenario, plant.last_sample, exact=lockstep)
        executor.shutdown()
        return result
    finally:
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        if recorder is not None:
            recorder.close()


def _spin_until_finished(executor: SingleThreadedExecutor, driver: ScenarioDriver) -> int:
    """Spin until the scenario's end has come in; return the spins (a callback each)."""
    last_progress, last_time, spins = time.monotonic(), -1.0, 0
    while not driver.finished:
        executor.spin_once(timeout_sec=0.05)
        spins += 1
        if driver.sim_time != last_time:
            last_progress, last_time = time.monotonic(), driver.sim_time
        elif time.monotonic() - last_progress > STALL_TIMEOUT:
            raise RuntimeError(f'the run stalled at t = {driver.sim_time:.3f} s')
    return spins
