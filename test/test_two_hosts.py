"""
The closed loop across two hosts: the plant and the controller in two network namespaces.

The test makes two network namespaces joined by a veth pair, with addresses only inside them
(``10.231.K.1/24`` and ``10.231.K.2/24``, K from the test's process id, as are the names, so
that parallel runs never meet), and runs the plant in one ("robot") and the controller in
the other ("base station"), discovering each other over the link with
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (SPDP multicast). Fast DDS takes the two namespaces
for two hosts (its host id hashes the interfaces' addresses), so no shared memory carries
data past the link. An rclpy node in the test process cannot join a namespace, so an observer
runs in each (this file, run as a script, prints what it receives as JSON lines): the robot's
reads odom, wheel_states and (across the link) wheel_current_commands, the base station's
publishes cmd_vel and reads wheel_current_commands, diagnostics and (across the link)
wheel_states. The last sample of a stream that crossed the link times the cut; the ``ip``
command itself takes 0.03-0.35 s to act on this loaded machine.

It shows: the loop tracks a cmd_vel; with the link down the controller's output goes to zero
(feedback timeout) and the plant's watchdog stops the wheels (applied current zero), both
within their timeouts plus two periods of the cut (allowances as in test_faults.py, the gaps
in the node's own stream measured and printed); with the link up again current flows and the
loop tracks again, and how long that takes (``pytest -s`` prints the figures). After the link
comes back the kernel re-resolves the neighbour's address (ARP, retried after 1 s), so the
loop closes 1-2 s later; the DDS participants stay matched (3 s is far below their 20 s
lease). Needs root and ``ip netns``; skipped otherwise.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from process_helpers import (config_path, discovery_environment, NodeProcess, PACED_PLANT,
                             take_all)
import pytest
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from ssl_omni_control.ros.parameters import choose_dds_profile
from std_msgs.msg import Float64MultiArray

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CONFIG = config_path('itandroids_ss.yaml')
#: The defaults of the schema (ssl_omni_control/params.py), which the config keeps.
FEEDBACK_TIMEOUT = 0.05
CONTROL_PERIOD = PLANT_PERIOD = PERIOD = 1e-3
COMMAND_TIMEOUT = 0.1
COMMAND = (0.5, 0.0, 0.0)
TOLERANCE = (0.03, 0.03, 0.1)
#: Tracking means every odom sample within the tolerance for this long [s].
HOLD = 0.3
#: DDS delivery of the last sample sent before the cut and the receiver's latency in taking
#: it (wall time, or plant time for the plant's watchdog) [s].
DELIVERY_ALLOWANCE = 0.02
#: A gap between two samples of a 1 kHz stream longer than this is time the publisher did
#: not run (the observers add these gaps up into each printed sample's ``stall``) [s].
STALL_GAP = 0.003
#: With the link down the output must be zero from some sample on (see _settled_zero), and
#: seen zero for at least STAYS s [s].
STAYS = 0.5
#: Discovery over the link, start-up of four Python processes on two cores [s].
START_TIMEOUT = 60.0
#: How long the link stays down: far below the DDS lease (20 s), so no rediscovery [s].
OUTAGE = 3.0
#: The observers print every wheel_states / current command whose zero-ness changes, the two
#: around a gap longer than GAP [s], and every DECIMATE-th one otherwise (1 kHz of JSON
#: would load the machine for nothing).
DECIMATE = 10
GAP = 0.02


# --- the observer, run as a script inside a namespace ------------------------------------

def observe(argv) -> int:
    """Subscribe the topics asked for and print each sample as a JSON line; maybe drive."""
    parser = argparse.ArgumentParser(prog='test_two_hosts.py observe')
    parser.add_argument('--topics', default='odom,wheel_states')
    parser.add_argument('--cmd-vel', type=float, nargs=3, metavar=('V', 'VN', 'OMEGA'))
    options, ros_arguments = parser.parse_known_args(argv)
    # As the nodes: UDP only, non-blocking sends (a blocking send across the cut link stalls
    # this observer as it stalled a node, README "Reliability").
    choose_dds_profile()
    rclpy.init(args=['observer', *ros_arguments])
    node = rclpy.create_node('two_hosts_observer')
    # The 1 kHz streams on a node no executor spins: taken in bulk (process_helpers.take_all).
    streams = rclpy.create_node('two_hosts_streams')
    taken = []
    topics = options.topics.split(',')

    def emit(topic, info, **fields):
        fields.update(topic=topic, src=info['source_timestamp'] * 1e-9, recv=time.time())
        print(json.dumps(fields), flush=True)

    def streamed(topic, largest, **fields):
        # Every change of zero-ness, every DECIMATE-th sample, and both samples around a gap
        # longer than GAP (the last one before a cut is exact), each with the time the
        # publisher did not run since the last printed one (gaps longer than STALL_GAP).
        state = {'count': 0, 'zero': None, 'previous': None, 'printed': True, 'stall': 0.0}

        def show(record):
            record.update(topic=topic, recv=time.time(), stall=state['stall'])
            print(json.dumps(record), flush=True)
            state['stall'] = 0.0

        def callback(msg, info):
            record = {'src': info['source_timestamp'] * 1e-9, 'largest': largest(msg)}
            record.update((name, get(msg)) for name, get in fields.items())
            previous = state['previous']
            gap = record['src'] - previous['src'] if previous else 0.0
            if gap > GAP and not state['printed']:
                show(previous)
            if gap > STALL_GAP:
                state['stall'] += gap - PERIOD
            state['count'] += 1
            zero = record['largest'] == 0.0
            state['printed'] = (zero != state['zero'] or gap > GAP
                                or state['count'] % DECIMATE == 0)
            if state['printed']:
                state['zero'] = zero
                show(dict(record))
            state['previous'] = record
        return callback

    if 'odom' in topics:
        node.create_subscription(Odometry, 'odom', lambda msg, info: emit(
            'odom', info, twist=[msg.twist.twist.linear.x, msg.twist.twist.linear.y,
                                 msg.twist.twist.angular.z], stamp=_stamp(msg)), 100)
    if 'wheel_states' in topics:
        taken.append((streams.create_subscription(
            JointState, 'wheel_states', _never,
            QoSProfile(depth=10000, reliability=ReliabilityPolicy.BEST_EFFORT)),
            streamed('wheel_states', lambda msg: max(abs(value) for value in msg.effort),
                     stamp=_stamp)))
    if 'wheel_current_commands' in topics:
        taken.append((streams.create_subscription(
            Float64MultiArray, 'wheel_current_commands', _never, QoSProfile(depth=10000)),
            streamed('wheel_current_commands',
                     lambda msg: max(abs(value) for value in msg.data))))
    if 'diagnostics' in topics:
        node.create_subscription(DiagnosticArray, 'diagnostics', lambda msg, info: emit(
            'diagnostics', info, level=ord(msg.status[0].level),
            message=msg.status[0].message), 10)
    if options.cmd_vel:
        publisher = node.create_publisher(Twist, 'cmd_vel', 1)
        twist = Twist()
        twist.linear.x, twist.linear.y, twist.angular.z = options.cmd_vel
        node.create_timer(0.05, lambda: publisher.publish(twist))
    print(json.dumps({'topic': 'ready', 'recv': time.time()}), flush=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok():
            for subscription, callback in taken:
                take_all(subscription, callback)
            executor.spin_once(timeout_sec=0.005)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        streams.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _never(msg) -> None:
    raise AssertionError('taken by take_all, never by an executor')


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


# --- the network ---------------------------------------------------------------------------

def _ip(*arguments, namespace=None):
    command = ['ip', *(['netns', 'exec', namespace, 'ip'] if namespace else []), *arguments]
    result = subprocess.run(command, capture_output=True, text=True, timeout=30)
    if result.returncode != 0:
        raise RuntimeError(f'{" ".join(command)}: {result.stderr.strip()}')
    return result.stdout


def _sysctl(namespace: str, name: str, value) -> None:
    command = ['ip', 'netns', 'exec', namespace, 'sysctl', '-q', '-w', f'{name}={value}']
    result = subprocess.run(command, capture_output=True, text=True, timeout=30)
    if result.returncode != 0:
        raise RuntimeError(f'{" ".join(command)}: {result.stderr.strip()}')


class TwoHosts:
    """Two network namespaces joined by a veth pair; :meth:`remove` undoes everything."""

    def __init__(self):
        pid = os.getpid()
        self.robot, self.base = f'sslrobot{pid}', f'sslbase{pid}'
        self.robot_link, self.base_link = f'vr{pid}', f'vb{pid}'
        subnet = f'10.231.{pid % 250}'
        self.robot_address, self.base_address = f'{subnet}.1', f'{subnet}.2'

    def create(self) -> None:
        """Make the namespaces, the link and the addresses; bring everything up."""
        self.remove()       # left over by a killed run of a process with this id
        _ip('netns', 'add', self.robot)
        _ip('netns', 'add', self.base)
        _ip('link', 'add', self.robot_link, 'netns', self.robot, 'type', 'veth',
            'peer', 'name', self.base_link, 'netns', self.base)
        for namespace, link, address in ((self.robot, self.robot_link, self.robot_address),
                                         (self.base, self.base_link, self.base_address)):
            _ip('link', 'set', 'lo', 'up', namespace=namespace)
            _ip('addr', 'add', f'{address}/24', 'dev', link, namespace=namespace)
            _ip('link', 'set', link, 'up', namespace=namespace)
            # The worst case of a link that loses carrier, made certain: Linux queues the
            # datagrams to a peer it resolves again (unres_qlen_bytes, by default as large
            # as a socket's send buffer, so a blocking send stalls only sometimes); a queue
            # four times larger fills the buffer every time. The nodes' Fast DDS profile
            # (non-blocking sends) must keep them running through it.
            _sysctl(namespace, f'net.ipv4.neigh.{link}.unres_qlen_bytes', 4 * 212992)
        # A DDS participant takes the interfaces as they are when it starts: wait until both
        # ends have carrier, so none starts on a link that is not yet up.
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not all(
                'LOWER_UP' in _ip('link', 'show', link, namespace=namespace)
                for namespace, link in ((self.robot, self.robot_link),
                                        (self.base, self.base_link))):
            time.sleep(0.05)

    def set_link(self, up: bool) -> float:
        """Bring the robot's end of the link up or down; return ``time.time()`` before it."""
        now = time.time()
        _ip('link', 'set', self.robot_link, 'up' if up else 'down', namespace=self.robot)
        return now

    def prefix(self, namespace: str):
        """Return the command prefix that runs a program in ``namespace``."""
        return ('ip', 'netns', 'exec', namespace)

    def remove(self) -> None:
        """Delete both namespaces (the veth pair goes with them); ignore what is gone."""
        for namespace in (self.robot, self.base):
            subprocess.run(['ip', 'netns', 'del', namespace], capture_output=True, timeout=30)


@pytest.fixture
def two_hosts():
    """Yield a :class:`TwoHosts`, removed afterwards whatever happens; skip without netns."""
    if os.geteuid() != 0:
        pytest.skip('needs root: the test makes network namespaces (ip netns add)')
    if shutil.which('ip') is None:
        pytest.skip('needs the ip command (iproute2) for network namespaces')
    hosts = TwoHosts()
    try:
        try:
            hosts.create()
        except (RuntimeError, OSError, subprocess.SubprocessError) as error:
            pytest.skip(f'ip netns is unavailable here: {error}')
        yield hosts
    finally:
        hosts.remove()


# --- the test ------------------------------------------------------------------------------

class Eye:
    """An observer process in a namespace and what it printed so far, parsed once per line."""

    def __init__(self, namespace_prefix, env, *arguments: str):
        self.process = NodeProcess(sys.executable, arguments=(os.path.abspath(__file__),
                                                              'observe', *arguments),
                                   prefix=namespace_prefix, env=env)
        self._offset = 0
        self._records = {}

    def records(self, topic: str) -> list:
        """Return the samples of ``topic`` printed so far, in order of reception."""
        text = self.process.stdout()
        end = text.rfind('\n') + 1
        for line in text[self._offset:end].splitlines():
            try:
                record = json.loads(line)
            except ValueError:
                continue
            self._records.setdefault(record.get('topic'), []).append(record)
        self._offset = max(self._offset, end)
        return self._records.get(topic, [])


def _within(twist) -> bool:
    return all(abs(value - target) <= tolerance
               for value, target, tolerance in zip(twist, COMMAND, TOLERANCE))


def _tracking_since(odom, start: float):
    samples = [record for record in odom if record['src'] >= start]
    for index, record in enumerate(samples):
        if not _within(record['twist']):
            continue
        if samples[-1]['src'] - record['src'] < HOLD:
            return None
        if all(_within(later['twist']) for later in samples[index:]
               if later['src'] - record['src'] <= HOLD):
            return record['src']
    return None


def _wait(condition, timeout: float, *processes: NodeProcess):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value is not None:
            return value
        for process in processes:
            assert process.alive(), f'{process.name} ended:\n{process.output()[-3000:]}'
        time.sleep(0.1)
    return condition()


def _first(records, start: float, condition):
    return next((record for record in records if record['src'] > start and condition(record)),
                None)


def _stalled(records, start: float, end: float) -> float:
    """Return how long the publisher did not run between ``start`` and ``end`` [s]."""
    before = [record for record in records if record['src'] <= start]
    window = before[-1:] + [record for record in records if start < record['src'] <= end]
    return sum(record['stall'] for record in window[1:])


def _last_across(records, down: float):
    """Return the last sample that crossed the link before the cut (before the long gap)."""
    times = sorted(record['src'] for record in records if record['src'] >= down - 1.0)
    return next((earlier for earlier, later in zip(times, times[1:])
                 if later - earlier > OUTAGE / 4), None)


def _settled_zero(records, cut: float, end: float):
    """Return the sample from which the value stays zero until ``end``, and how long it was."""
    window = [record for record in records if cut < record['src'] <= end]
    nonzero = [record['src'] for record in window if record['largest'] != 0.0]
    start = nonzero[-1] if nonzero else cut
    zero = next((record for record in window
                 if record['src'] > start and record['largest'] == 0.0), None)
    return zero, (window[-1]['src'] - zero['src'] if zero is not None else 0.0)


def _nonzero_after(records, cut: float, end: float) -> list:
    """Return (time after the cut, value) of the non-zero samples between ``cut`` and ``end``."""
    first = next((record['src'] for record in records
                  if cut < record['src'] <= end and record['largest'] == 0.0), end)
    return [(round(record['src'] - cut, 4), round(record['largest'], 3)) for record in records
            if first < record['src'] <= end and record['largest'] != 0.0]


def test_link_down_and_up(two_hosts):
    """Tracking over the link; link down: zero current at both ends; link up: tracking."""
    # The test's own loopback profile (conftest) would keep the nodes off the link: they
    # choose theirs (every interface) as on two robots' computers.
    env = discovery_environment('SUBNET')
    robot, base = two_hosts.prefix(two_hosts.robot), two_hosts.prefix(two_hosts.base)
    processes = []
    try:
        plant = NodeProcess('omni_plant', CONFIG, PACED_PLANT, prefix=robot, env=env)
        controller = NodeProcess('omni_controller', CONFIG, prefix=base, env=env)
        # Each observer also reads the other end's stream across the link: its last sample
        # before the cut times the cut better than the ``ip`` command does.
        robot_eye = Eye(robot, env, '--topics', 'odom,wheel_states,wheel_current_commands')
        base_eye = Eye(base, env, '--topics', 'wheel_current_commands,diagnostics,wheel_states',
                       '--cmd-vel', *map(str, COMMAND))
        processes = [plant, controller, robot_eye.process, base_eye.process]

        started = time.time()
        tracking = _wait(lambda: _tracking_since(robot_eye.records('odom'), started),
                         START_TIMEOUT, *processes)
        assert tracking is not None, (
            f'no tracking over the link: {robot_eye.records("odom")[-1:]}; '
            f'base saw {base_eye.records("wheel_states")[-1:]} '
            f'{base_eye.records("diagnostics")[-1:]}; plant: {plant.output()[-2000:]}; '
            f'controller: {controller.output()[-2000:]}')
        time.sleep(0.5)
        states = robot_eye.records('wheel_states')
        assert any(record['largest'] > 0.0 for record in states[-20:]), (
            'no current applied before the cut')

        down = two_hosts.set_link(False)
        time.sleep(OUTAGE)
        up = two_hosts.set_link(True)
        # Tracking counts from the first current the plant applies again: a robot coasting
        # at the commanded speed (no current, little friction) is "within tolerance" too.
        current = _wait(lambda: _first(robot_eye.records('wheel_states'), up,
                                       lambda record: record['largest'] > 0.0),
                        START_TIMEOUT, *processes)
        assert current is not None, 'no current applied after the link came back'
        resumed = _wait(lambda: _tracking_since(robot_eye.records('odom'), current['src']),
                        START_TIMEOUT, *processes)
        for process in processes:
            assert process.alive(), f'{process.name} ended:\n{process.output()[-3000:]}'
    finally:
        outputs = {f'{process.name}#{index}': process.stop()
                   for index, process in enumerate(processes)}

    commands = base_eye.records('wheel_current_commands')       # the controller's, local
    states = robot_eye.records('wheel_states')                  # the plant's, local
    base_cut = _last_across(base_eye.records('wheel_states'), down)
    robot_cut = _last_across(robot_eye.records('wheel_current_commands'), down)
    assert base_cut is not None and robot_cut is not None, 'no gap in the data across the link'
    command_zero, commands_seen = _settled_zero(commands, base_cut, up)
    effort_zero, effort_seen = _settled_zero(states, robot_cut, up)
    error = _first(base_eye.records('diagnostics'), base_cut,
                   lambda record: record['level'] == ord(DiagnosticStatus.ERROR))
    assert command_zero is not None, 'the controller never commanded zero with the link down'
    assert effort_zero is not None, 'the plant never stopped the wheels with the link down'
    assert error is not None, (
        f'no ERROR diagnostics with the link down (cut {base_cut:.3f}, up {up:.3f}): '
        f'{[(round(r["src"], 3), r["level"]) for r in base_eye.records("diagnostics")][-12:]}')
    last_state = max((record for record in states if record['src'] <= robot_cut),
                     key=lambda record: record['src'])
    simulated = effort_zero['stamp'] - last_state['stamp']
    command_stall = _stalled(commands, base_cut, command_zero['src'])
    effort_stall = _stalled(states, robot_cut, effort_zero['src'])
    command_bound = (FEEDBACK_TIMEOUT + 2 * CONTROL_PERIOD + DELIVERY_ALLOWANCE
                     + command_stall)
    effort_bound = (COMMAND_TIMEOUT + 2 * PLANT_PERIOD + DELIVERY_ALLOWANCE + DECIMATE * PERIOD
                    + effort_stall)
    first_current = _first(states, up, lambda record: record['largest'] > 0.0)
    recovering = [record['twist'] for record in robot_eye.records('odom')
                  if current['src'] <= record['src'] <= (resumed or up + START_TIMEOUT)]
    first_command = _first(commands, up, lambda record: record['largest'] > 0.0)
    figures = {
        'start -> discovery and tracking over the link': tracking - started,
        'ip link set down issued -> last state across': base_cut - down,
        'ip link set down issued -> last command across': robot_cut - down,
        'last state across -> commands all zero from then on': command_zero['src'] - base_cut,
        '  gaps in its commands between (stalls, losses)': command_stall,
        '  bound: timeout + 2 periods + 0.02 s + that': command_bound,
        'last command across -> effort zero from then on, plant time': simulated,
        '  gaps in its wheel_states between (stalls, losses)': effort_stall,
        '  bound: timeout + 2 periods + 0.02 s + 0.01 s (prints) + that': effort_bound,
        '  the same in wall time': effort_zero['src'] - robot_cut,
        'zero until the link came back, seen for (commands / effort)':
            f'{commands_seen:.3f} / {effort_seen:.3f} s',
        'last state across -> diagnostics ERROR': error['src'] - base_cut,
        'ip link set up issued -> first non-zero command':
            first_command['src'] - up if first_command else None,
        'ip link set up issued -> first applied current':
            first_current['src'] - up if first_current else None,
        'ip link set up issued -> tracking within tolerance (RECOVERY)':
            resumed - up if resumed else None,
        '  odom meanwhile: v, omega ranges': (
            f'{min(twist[0] for twist in recovering):.3f}..'
            f'{max(twist[0] for twist in recovering):.3f} m/s, '
            f'{min(twist[2] for twist in recovering):.2f}..'
            f'{max(twist[2] for twist in recovering):.2f} rad/s') if recovering else None,
    }
    print(f'\ntwo hosts (network namespaces), cmd_vel 0.5 m/s, link down for {OUTAGE:g} s')
    for name, value in figures.items():
        if isinstance(value, float):
            value = f'{value:8.4f} s'
        print(f'  {name:64s} {"-" if value is None else value}')
    assert command_zero['src'] - base_cut <= command_bound
    assert simulated <= effort_bound
    assert 'no wheel_states feedback' in error['message']
    assert commands_seen >= STAYS, (
        f'zero current commanded for {commands_seen:.3f} s only (a controller that stops '
        f'publishing with the link down is blocked in a send); non-zero after the first zero: '
        f'{_nonzero_after(commands, base_cut, up)[:20]}')
    assert effort_seen >= STAYS, (
        f'zero current applied for {effort_seen:.3f} s only; non-zero after the first zero: '
        f'{_nonzero_after(states, robot_cut, up)[:20]}')
    assert resumed is not None, 'no tracking after the link came back'
    for name, output in outputs.items():
        assert 'Traceback' not in output, f'{name}:\n{output[-4000:]}'


if __name__ == '__main__':
    if sys.argv[1:2] == ['observe']:
        sys.exit(observe(sys.argv[2:]))
    sys.exit(f'usage: {sys.argv[0]} observe [--topics T1,T2] [--cmd-vel V VN OMEGA]')
