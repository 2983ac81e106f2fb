"""
``ssl_omni run``: the controller and plant nodes in closed loop over DDS, with a report.

One process, one executor, three nodes: ``omni_plant``, ``omni_controller`` and a scenario
driver that publishes the scenario's cmd_vel and listens to every topic. By default the two
step in lockstep in simulated time (the plant advances only once the controller has answered
its last state, and the controller answers with the cmd_vel stamped at that state's time), so
a run is as fast as the round trip allows and the same configuration gives the same report to
the last digit. ``--realtime`` runs the nodes on their timers, paced to the wall clock.

The report is :func:`ssl_omni_sim.studies.report.analyse` of the topics, the same as for a headless
run of :func:`ssl_omni_sim.studies.lockstep.run_lockstep`.
"""

import argparse
import json
import os
import sys
import time
from typing import Dict, List, Optional

from geometry_msgs.msg import TwistStamped
from msg_adapters import (array_to_twist_stamped, float64_multi_array_to_array,
                          joint_state_to_arrays, MessageError, odometry_to_arrays, seconds_to_time,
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
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.schema import ConfigError, OmniParams
from ssl_omni_control.ros.controller_node import OmniControllerNode
from ssl_omni_control.ros.parameters import choose_dds_profile
from ssl_omni_sim.cli.args import check_output
from ssl_omni_sim.ros.plant_node import OmniPlantNode
from ssl_omni_sim.ros.recording import McapRecorder
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.lockstep import RunRecord
from ssl_omni_sim.studies.report import analyse, format_report
from ssl_omni_sim.studies.scenarios import (get_scenario, require_control_steps, Scenario,
                                            ScenarioError)
from std_msgs.msg import Float64MultiArray

#: Every topic of a run, with its type: what ``--record`` writes.
TOPICS = {
    '/clock': Clock,
    '/cmd_vel': TwistStamped,
    '/wheel_states': JointState,
    '/wheel_current_commands': Float64MultiArray,
    '/reference_twist': TwistStamped,
    '/odom': Odometry,
}
#: Reliable and deep enough for every message of a lockstep round trip.
RECORD_QOS = QoSProfile(depth=100)
#: A run that makes no progress for this long (wall clock) has stalled [s].
STALL_TIMEOUT = 20.0
#: In --realtime the driver re-sends cmd_vel at this simulated rate [Hz].
REALTIME_COMMAND_RATE_HZ = 100.0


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
        self.references: Dict[int, np.ndarray] = {}
        self.commands: Dict[int, tuple] = {}
        self.currents: List[tuple] = []
        self._publisher = self.create_publisher(TwistStamped, 'cmd_vel', RECORD_QOS)
        self._record_publisher = None
        handlers = {'/clock': self._on_clock, '/wheel_states': self._on_states,
                    '/wheel_current_commands': self._on_currents,
                    '/reference_twist': self._on_reference, '/odom': self._on_odometry}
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
                handler(message)
            except MessageError as error:   # the run's own nodes never send one
                self.get_logger().warning(f'{topic} dropped: {error}', throttle_duration_sec=1.0)
                return
            if self._recorder is not None:
                self._recorder.write(topic, data, int(round(self.sim_time * 1e9)))
        return callback

    def _on_clock(self, msg: Clock) -> None:
        stamp_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        if stamp_ns <= self._last_clock_ns:
            return  # the plant sent its state again while it waited for an answer
        self._last_clock_ns = stamp_ns
        self.sim_time = stamp_ns * 1e-9
        if self.sim_time >= self._scenario.duration - 1e-12:
            self._final_ns = stamp_ns
            return
        if self._lockstep or self.sim_time >= self._next_command_time - 1e-12:
            self._next_command_time = self.sim_time + 1.0 / REALTIME_COMMAND_RATE_HZ
            self._send_command(stamp_ns)

    @property
    def finished(self) -> bool:
        """Return whether the state at the end of the scenario has come in whole."""
        final = self._final_ns
        if final is None:
            return False
        # In real time a sample may be lost; in lockstep none is, and the last must be in.
        return not self._lockstep or (final in self.states and final in self.odometry)

    def _send_command(self, stamp_ns: int) -> None:
        twist = self._scenario.command_at(stamp_ns * 1e-9)
        self.commands[stamp_ns] = twist
        msg = array_to_twist_stamped(twist, stamp_ns * 1e-9)
        self._publisher.publish(msg)
        if self._recorder is not None:
            self._recorder.write('/cmd_vel', serialize_message(msg), stamp_ns)

    def _on_states(self, msg: JointState) -> None:
        stamp = _stamp_ns(msg.header.stamp)
        if stamp not in self.states:
            self.states[stamp] = joint_state_to_arrays(msg, self._names)

    def _on_currents(self, msg: Float64MultiArray) -> None:
        # No stamp: the command answers the state of the last /clock seen.
        self.currents.append((self._last_clock_ns,
                              float64_multi_array_to_array(msg, len(self._names))))

    def _on_reference(self, msg: TwistStamped) -> None:
        self.references[_stamp_ns(msg.header.stamp)] = twist_stamped_to_array(msg)

    def _on_odometry(self, msg: Odometry) -> None:
        stamp = _stamp_ns(msg.header.stamp)
        if stamp not in self.odometry:
            self.odometry[stamp] = odometry_to_arrays(msg)


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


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
              record: Optional[str] = None, domain_id: Optional[int] = None) -> RunRecord:
    """
    Run ``scenario`` with the two nodes over DDS; return the record built from the topics.

    ``flat`` is the validated configuration as dotted names (the nodes get it as parameter
    overrides); ``plant_flat`` gives the plant other robot values. The nodes meet in ROS
    domain :func:`run_domain` (``domain_id``).
    """
    plant_flat = dict(plant_flat or flat)
    plant_flat['plant.odom_rate_hz'] = plant_flat.get('plant.rate_hz', params.plant.rate_hz)
    if realtime:
        plant_flat['plant.real_time_factor'] = 1.0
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
        executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        last_progress, last_time = time.monotonic(), -1.0
        while not driver.finished:
            executor.spin_once(timeout_sec=0.05)
            if driver.sim_time != last_time:
                last_progress, last_time = time.monotonic(), driver.sim_time
            elif time.monotonic() - last_progress > STALL_TIMEOUT:
                raise RuntimeError(f'the run stalled at t = {driver.sim_time:.3f} s')
        result = _assemble(driver, params, scenario, plant.last_sample, exact=lockstep)
        executor.shutdown()
        return result
    finally:
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        if recorder is not None:
            recorder.close()


def _latest(stamped: Dict[int, object], stamps: List[int], default):
    """Return, for each stamp, the value of the latest key at or before it."""
    keys = sorted(stamped)
    values, index, current = [], 0, default
    for stamp in stamps:
        while index < len(keys) and keys[index] <= stamp:
            current = stamped[keys[index]]
            index += 1
        values.append(current)
    return values


def _assemble(driver: ScenarioDriver, params: OmniParams, scenario: Scenario, last_sample, *,
              exact: bool) -> RunRecord:
    """
    Build the record a headless run gives, from the topics: row k is control step k.

    In lockstep every step has its state, command, reference and answer; with ``exact`` a
    missing one is an error. In real time the nodes run on their own clocks, so each row
    takes the latest message at or before its time.
    """
    period = 1.0 / params.controller.rate_hz
    steps = int(round(scenario.duration * params.controller.rate_hz))
    # The plant stamps step k with seconds_to_time(k T): the same conversion, or the keys of a
    # rate whose period is no whole number of nanoseconds drift apart.
    stamps = [_stamp_ns(seconds_to_time(k * period)) for k in range(steps + 1)]
    if exact:
        missing = [s for s in stamps[1:] if s not in driver.odometry or s not in driver.states]
        if missing or len(driver.currents) < steps:
            raise RuntimeError(f'the run lost messages: {len(missing)} states, '
                               f'{steps - len(driver.currents)} current commands')
    count = params.robot.wheel_count
    zero_state = (np.zeros(count), np.zeros(count), np.zeros(count))
    states = _latest(driver.states, stamps[1:], zero_state)
    odometry = _latest(driver.odometry, stamps[1:], (np.zeros(3), np.zeros(3)))
    answers: Dict[int, np.ndarray] = {}
    for stamp, value in driver.currents:
        answers.setdefault(stamp, value)
    currents = np.array(_latest(answers, stamps[:-1], np.zeros(count)))
    limit = params.motor.max_current
    applied = np.array([state[2] for state in states])
    speeds = np.array([state[1] for state in states])
    # Saturated: scaled to the current limit by the controller, or voltage-limited (the driver
    # applied less than the command it answered; only in lockstep is that pairing known).
    saturated = np.max(np.abs(currents), axis=1) >= limit * (1 - 1e-12)
    if exact:
        saturated |= np.max(np.abs(applied - np.clip(currents, -limit, limit)), axis=1) > 1e-9
    model = OmniModel(params)
    return RunRecord(
        scenario=scenario.name, mode=params.controller.mode, period=period,
        time=np.array(stamps[:-1]) * 1e-9,
        command=np.array(_latest(driver.commands, stamps[:-1], (0.0, 0.0, 0.0)), dtype=float),
        reference=np.array(_latest(driver.references, stamps[:-1], np.zeros(3))),
        twist=np.array([value[1] for value in odometry]),
        pose=np.array([value[0] for value in odometry]),
        currents=currents, applied_currents=applied, wheel_speeds=speeds,
        saturated=saturated,
        null_space_speed=np.linalg.norm(speeds @ model.null_projector.T, axis=1),
        copper_loss=float(last_sample.copper_loss),
        electrical_energy=float(last_sample.electrical_energy), max_current=limit)


def _command_run(arguments: argparse.Namespace) -> int:
    check_output('--plot', arguments.plot, '.png')
    check_output('--record', arguments.record, '.mcap')
    try:
        scenario = get_scenario(arguments.scenario, seed=arguments.seed)
    except ScenarioError as error:
        raise ConfigError('--scenario', str(error)) from None
    # Each node reads /** and its own block, as with --params-file.
    flat, params = load_config(arguments.config,
                               {'controller.mode': arguments.mode} if arguments.mode else None,
                               node_name='omni_controller')
    plant_flat, plant_params = load_config(arguments.plant_config or arguments.config,
                                           node_name='omni_plant')
    try:
        require_control_steps(scenario, params.controller.rate_hz)
    except ScenarioError as error:
        raise ConfigError('--scenario', str(error)) from None
    if not arguments.realtime and plant_params.plant.rate_hz != params.controller.rate_hz:
        # In lockstep the plant takes one step per command.
        raise ConfigError('plant.rate_hz', 'must equal controller.rate_hz '
                          f'({params.controller.rate_hz:g} Hz) in a lockstep run; --realtime '
                          'runs them at different rates', plant_params.plant.rate_hz)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    domain = run_domain(arguments.domain_id)
    started = time.monotonic()
    try:
        record = run_nodes(params, flat, scenario, realtime=arguments.realtime,
                           plant_flat=plant_flat, record=arguments.record, domain_id=domain)
    except RuntimeError as error:   # the run stalled or lost messages
        print(f'ssl_omni run: error: {error}', file=sys.stderr)
        return 1
    elapsed = time.monotonic() - started
    report = analyse(record, scenario)
    if arguments.json:
        json.dump(report.as_dict(), sys.stdout)
        sys.stdout.write('\n')
    else:
        print(format_report(report))
        print(f'  ({"real time" if arguments.realtime else "lockstep over DDS"} in ROS '
              f'domain {domain}: {elapsed:.1f} s wall for '
              f'{scenario.duration:g} s simulated)')
    if arguments.plot:
        from ssl_omni_sim.studies.plots import plot_run
        plot_run(record, scenario, arguments.plot, title=f'{arguments.config}: {scenario.name}, '
                 f'{record.mode}')
        print(f'  plot: {arguments.plot}', file=sys.stderr)
    if arguments.record:
        print(f'  recording: {arguments.record}', file=sys.stderr)
    return 0


def add_parser(commands) -> None:
    """Register ``ssl_omni run``."""
    parser = commands.add_parser(
        'run', help='run the controller and plant nodes in closed loop over DDS')
    parser.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    parser.add_argument('--scenario', default='step', metavar='NAME',
                        help='step, square, circle, spin_drive, random, or a .yaml file')
    parser.add_argument('--seed', type=int, default=0, help='seed of the random scenario')
    parser.add_argument('--mode', choices=('lqr', 'siso'), help='override controller.mode')
    parser.add_argument('--plant-config', metavar='FILE',
                        help='other robot values for the plant (robustness to model error)')
    parser.add_argument('--plot', metavar='PNG', help='write a plot of the run')
    parser.add_argument('--record', metavar='MCAP', help='record every topic to an MCAP file')
    parser.add_argument('--realtime', action='store_true',
                        help='pace to the wall clock instead of lockstep')
    parser.add_argument('--json', action='store_true', help='print the report as JSON')
    parser.add_argument('--domain-id', type=_domain_id, metavar='N',
                        help='ROS domain of the run (default: one of its own, so that no '
                        'other node hears it)')
    parser.set_defaults(handler=_command_run)


def _domain_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 232:
        raise argparse.ArgumentTypeError(f'must be a ROS domain id in [0, 232] (got {text!r})')
    return value
