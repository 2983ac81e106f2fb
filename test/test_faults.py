"""
Faults of the closed loop over real DDS: a node killed with SIGKILL, then started again.

The plant and the controller run as separate processes, as a user runs them; this test's own
node publishes cmd_vel (0.5 m/s forward, 20 Hz) and records what the nodes publish with the
DDS source timestamp of every sample (the publisher's wall clock at ``write``), so the times
measured here are the nodes' own; the test node's reception lag is printed beside them.

- Plant killed: the controller's wheel_current_commands are all zero within
  ``controller.feedback_timeout`` plus two control periods of the kill, stay zero, and its
  diagnostics report ERROR; a plant started again is tracked again.
- Controller killed: the plant's applied currents (``effort`` of wheel_states) are zero within
  ``plant.command_timeout`` plus two plant periods of the kill, in the plant's simulated time
  (header stamps), and stay zero; a controller started again drives it back to the command.

The allowances are for this 2-core VM, which other test runs share: DDS delivery, and the
time the node in question was not seen running (its host stalls a vCPU for up to 135 ms),
measured from the gaps in the node's own stream, printed with the figures (``pytest -s``) and
bounded by MAX_STALL: with Fast DDS's shared-memory transport a survivor stopped for 1-3 s
after its peer's SIGKILL in about 1 run in 4, which the nodes' loopback UDP profile ended.
Restart figures: process start, node constructed, loop closed (current flows again),
tracking; on this machine mostly Python start-up and DDS discovery.
"""

import re
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from process_helpers import config_path, NodeProcess, PACED_PLANT, take_all
import pytest
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_helpers import executor_with, ros_context, spin_until
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

pytestmark = pytest.mark.ros

CONFIG = config_path('itandroids_ss.yaml')
#: The defaults of the schema (ssl_omni_control/params.py), which the config keeps.
FEEDBACK_TIMEOUT = 0.05
CONTROL_PERIOD = 1e-3
COMMAND_TIMEOUT = 0.1
PLANT_PERIOD = 1e-3
#: The commanded twist [v, v_n, omega] and the tolerance of "tracking" per axis.
COMMAND = (0.5, 0.0, 0.0)
TOLERANCE = (0.03, 0.03, 0.1)
#: Tracking means every odom sample within the tolerance for this long [s].
HOLD = 0.3
#: DDS delivery of the last sample sent before the kill and the receiver's latency in taking
#: it (wall time, or plant time for the plant's watchdog) [s].
DELIVERY_ALLOWANCE = 0.02
#: A gap longer than this between two samples of a 1 kHz stream the test node received is
#: time the publisher did not run, or samples lost on the way: an allowance either way [s].
STALL_GAP = 0.003
#: The output is watched for OBSERVE s after the kill: it must be zero from some sample on
#: (see :func:`settled_zero`), and seen zero for at least STAYS s of that [s].
OBSERVE = 3.0
#: The longest a survivor may go without publishing after its peer's kill [s]: a vCPU stall
#: of this machine (up to 135 ms) passes, the 1-3 s that Fast DDS's shared-memory transport
#: cost when the peer died holding its port's mutex (README "Reliability") does not. The nodes
#: no longer use that transport (``choose_dds_profile``); this bound is what shows it.
MAX_STALL = 0.5
STAYS = 0.5
#: Generous bounds for what takes seconds: start-up, discovery, the 1 Hz diagnostics [s].
START_TIMEOUT = 30.0
DIAGNOSTICS_TIMEOUT = 5.0
#: The test node's readers of the 1 kHz streams keep this many samples (10 s); the figures
#: are taken once it has read the samples of the time they cover (catch_up).
DEPTH = 10000
#: How long the test node may take to catch up [s].
CATCH_UP_TIMEOUT = 30.0


class Observer(Node):
    """
    Publishes cmd_vel at 20 Hz and records what the nodes publish, with DDS times.

    The 1 kHz streams (wheel_current_commands, wheel_states) are read by :meth:`drain`
    (:func:`~process_helpers.take_all`) from a second node that no executor spins.
    """

    def __init__(self, *, commands: bool = False, states: bool = False, **kwargs):
        super().__init__('fault_test_observer', **kwargs)
        #: (source time [s], DDS reception time [s], value) per sample, as received.
        self.odom = []
        self.commands = []
        self.states = []
        self.diagnostics = []
        self.create_subscription(Odometry, 'odom', self._recorder(self.odom, _odom_twist),
                                 QoSProfile(depth=100))
        self.create_subscription(DiagnosticArray, 'diagnostics',
                                 self._recorder(self.diagnostics, _diagnostic), 10)
        self._streams = Node('fault_test_streams', **kwargs)
        self._taken = []
        if commands:
            self._taken.append((self._streams.create_subscription(
                Float64MultiArray, 'wheel_current_commands', _unused, QoSProfile(depth=DEPTH)),
                self._recorder(self.commands, _largest_current)))
        if states:
            self._taken.append((self._streams.create_subscription(
                JointState, 'wheel_states', _unused,
                QoSProfile(depth=DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT)),
                self._recorder(self.states, _stamp_and_effort)))
        self.publisher = self.create_publisher(Twist, 'cmd_vel', 1)
        self.twist = Twist()
        self.twist.linear.x, self.twist.linear.y, self.twist.angular.z = COMMAND
        self.create_timer(0.05, lambda: self.publisher.publish(self.twist))

    def drain(self) -> None:
        """Record every sample of the 1 kHz streams that has come in."""
        for subscription, record in self._taken:
            take_all(subscription, record)

    def destroy_node(self) -> None:
        """Destroy the stream node too."""
        self._streams.destroy_node()
        super().destroy_node()

    @staticmethod
    def _recorder(records, value):
        def record(msg, info):
            records.append((info['source_timestamp'] * 1e-9, info['received_timestamp'] * 1e-9,
                            value(msg)))
        return record


def _unused(msg) -> None:
    raise AssertionError('taken by Observer.drain, never by an executor')


def spin(executor, observer: Observer, condition, timeout: float) -> bool:
    """Spin until ``condition()`` holds, draining the observer's streams; return if it did."""
    return spin_until(executor, lambda: observer.drain() or condition(), timeout=timeout)


def _odom_twist(msg: Odometry):
    twist = msg.twist.twist
    return twist.linear.x, twist.linear.y, twist.angular.z


def _largest_current(msg: Float64MultiArray) -> float:
    return max(abs(value) for value in msg.data)


def _stamp_and_effort(msg: JointState):
    stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    return stamp, max(abs(value) for value in msg.effort)


def _diagnostic(msg: DiagnosticArray):
    status = msg.status[0]
    return status.level, status.message, status.name


def _within(twist) -> bool:
    return all(abs(value - target) <= tolerance
               for value, target, tolerance in zip(twist, COMMAND, TOLERANCE))


def tracking_since(odom, start: float):
    """Return the source time of the first odom after ``start`` that starts a HOLD in tolerance."""
    samples = [(source, twist) for source, _, twist in odom if source >= start]
    for index, (source, twist) in enumerate(samples):
        if not _within(twist):
            continue
        if samples[-1][0] - source < HOLD:
            return None     # not yet long enough
        if all(_within(value) for time_, value in samples[index:] if time_ - source <= HOLD):
            return source
    return None


def first_after(records, start: float, condition=lambda value: True):
    """Return the first record with a source time after ``start`` whose value passes."""
    return next((record for record in records
                 if record[0] > start and condition(record[2])), None)


def _gaps(records, start: float, end: float) -> list:
    """Return the times between successive samples from the last one at ``start`` to ``end``."""
    times = sorted(source for source, _, _ in records if source <= end)
    times = [time_ for time_ in times if time_ <= start][-1:] + [
        time_ for time_ in times if time_ > start]
    return [later - earlier for earlier, later in zip(times, times[1:])]


def stalled(records, start: float, end: float) -> float:
    """Return how long the publisher of ``records`` did not run between ``start`` and ``end``."""
    return sum(gap - CONTROL_PERIOD for gap in _gaps(records, start, end) if gap > STALL_GAP)


def longest_gap(records, start: float, end: float) -> float:
    """Return the longest time between two samples of ``records`` published in [start, end]."""
    return max(_gaps(records, start, end), default=0.0)


def catch_up(executor, observer: Observer, records, until: float) -> None:
    """Spin until ``records`` hold a sample published after ``until`` (wall time)."""
    assert spin(executor, observer, lambda: bool(records) and records[-1][0] > until,
                CATCH_UP_TIMEOUT), 'the test node fell behind or nothing came'


def log_time(process: NodeProcess, text: str):
    """Return the wall time of the first ROS log line of ``process`` that contains ``text``."""
    for line in process.stderr().splitlines():
        match = re.match(r'\[\w+\] \[(\d+\.\d+)\]', line)
        if match and text in line:
            return float(match.group(1))
    return None


def wait_for_tracking(executor, observer: Observer, start: float) -> float:
    """Spin until the odom tracks the command from ``start`` on; return when it began."""
    assert spin(executor, observer, lambda: tracking_since(observer.odom, start) is not None,
                START_TIMEOUT), (
        f'no tracking: last odom {observer.odom[-1][2] if observer.odom else None}; '
        f'{graph(observer)}')
    return tracking_since(observer.odom, start)


def wait_for_recovery(executor, observer: Observer, process: NodeProcess, records,
                      driving) -> tuple:
    """
    Wait until the loop is closed again and tracks; return (closed, tracking) source times.

    Closed: the first sample of ``records`` after ``process`` started for which ``driving``
    holds (current flows again); tracking is counted from then on, since a robot that
    coasts at the commanded speed (no current: little friction) is "within tolerance" too.
    """
    def closed():
        return first_after(records, process.started_wall, driving)

    assert spin(executor, observer, lambda: closed() is not None, START_TIMEOUT), (
        f'the loop did not close again: {graph(observer)}\n{process.output()[-2000:]}')
    tracked = wait_for_tracking(executor, observer, closed()[0])
    return closed()[0], tracked


def graph(observer: Observer) -> str:
    """Return what the test node sees of the graph and the last diagnostics (for failures)."""
    topics = ('cmd_vel', 'wheel_states', 'wheel_current_commands', 'odom')
    ends = ', '.join(f'{topic} {observer.count_publishers(topic)} pub / '
                     f'{observer.count_subscribers(topic)} sub' for topic in topics)
    return f'graph: {ends}; last diagnostics {observer.diagnostics[-4:]}'


def restart_figures(process: NodeProcess, observer: Observer, ready_text: str,
                    closed: float, tracked: float) -> dict:
    """Return the parts of a restart: process up, first own output, loop closed, tracking."""
    spawned = process.started_wall
    ready = log_time(process, ready_text)
    first_odom = first_after(observer.odom, spawned)
    figures = {
        'node constructed (its log line)': ready - spawned if ready else None,
        'first odom the test node receives': first_odom[1] - spawned if first_odom else None,
        'loop closed (first non-zero current)': closed - spawned,
        'tracking within tolerance (RECOVERY TIME)': tracked - spawned,
    }
    if tracked - closed > 1.0:      # what the loop did meanwhile, to tell why
        samples = [first_after(observer.odom, closed + second)
                   for second in range(int(tracked - closed) + 1)]
        figures['odom each second from the closure (v, v_n, omega)'] = [
            tuple(round(value, 3) for value in sample[2]) for sample in samples if sample]
        figures['diagnostics meanwhile'] = sorted({
            value[1][:80] for source, _, value in observer.diagnostics
            if closed <= source <= tracked})
    return figures


def _report(title: str, figures: dict) -> None:
    print(f'\n{title}')
    for name, value in figures.items():
        if isinstance(value, float):
            value = f'{value:8.4f} s'
        print(f'  {name:52s} {value}')


def _check_survivor(process: NodeProcess) -> None:
    assert process.alive(), f'{process.name} died: {process.output()[-2000:]}'
    assert 'Traceback' not in process.output(), process.output()[-4000:]


def settled_zero(records, killed: float, value=lambda value: value):
    """
    Return the sample from which the output stays zero, and for how long it was seen zero.

    That is the first zero sample after the last non-zero one published within OBSERVE s
    of the kill (on a loaded machine a lone zero comes earlier at times, when the node
    stalled past its timeout while the loop still ran).
    """
    window = [(source, value(sample)) for source, _, sample in records
              if killed < source <= killed + OBSERVE]
    nonzero = [source for source, sample in window if sample != 0.0]
    start = nonzero[-1] if nonzero else killed
    zero = next((record for record in records
                 if record[0] > start and value(record[2]) == 0.0), None)
    return zero, (window[-1][0] - zero[0] if zero is not None else 0.0)


def _first_zero(records, killed: float, zero, value=lambda value: value) -> str:
    first = first_after(records, killed, lambda sample: value(sample) == 0.0)
    return f'{first[0] - killed:.4f} s (then {zero[0] - first[0]:.4f} s until it stays zero)'


def _stop_all(*processes) -> dict:
    return {f'{process.name}#{index}': process.stop()
            for index, process in enumerate(processes) if process is not None}


def test_plant_killed_then_restarted():
    """SIGKILL of the plant: zero current within the feedback timeout, ERROR, recovery."""
    plant = NodeProcess('omni_plant', CONFIG, PACED_PLANT)
    controller = NodeProcess('omni_controller', CONFIG)
    restarted = None
    try:
        with ros_context() as context:
            observer = Observer(commands=True, context=context)
            with executor_with(context, observer) as executor:
                wait_for_tracking(executor, observer, 0.0)
                spin(executor, observer, lambda: False, 1.5)  # one diagnostics window
                # Not asserted on the last one: on a loaded machine a stall of the controller
                # longer than its feedback timeout is an ERROR too, while it lasts.
                assert any(value[0] != DiagnosticStatus.ERROR
                           for _, _, value in observer.diagnostics), observer.diagnostics
                assert any(value > 0.0 for _, _, value in observer.commands[-100:]), (
                    'the loop is not driving the wheels')
                lags = sorted(received - source for source, received, _ in observer.commands)

                killed = plant.kill()

                def error():
                    return first_after(observer.diagnostics, killed,
                                       lambda value: value[0] == DiagnosticStatus.ERROR)

                assert spin(executor, observer, lambda: error() is not None
                            and time.time() > killed + OBSERVE, DIAGNOSTICS_TIMEOUT + OBSERVE), (
                    f'no ERROR diagnostics: {observer.diagnostics[-3:]}')
                catch_up(executor, observer, observer.commands, killed + OBSERVE)
                zero, seen_zero = settled_zero(observer.commands, killed)
                assert zero is not None, 'no zero current command after the kill'
                stall = stalled(observer.commands, killed, zero[0])
                gap = longest_gap(observer.commands, killed, killed + OBSERVE)
                first_zero = _first_zero(observer.commands, killed, zero)
                _check_survivor(controller)

                restarted = NodeProcess('omni_plant', CONFIG, PACED_PLANT)
                closed, tracked = wait_for_recovery(executor, observer, restarted,
                                                    observer.commands, lambda value: value > 0.0)
                figures = restart_figures(restarted, observer, 'plant (', closed, tracked)
                _check_survivor(controller)
        assert gap <= MAX_STALL, f'the controller stalled {gap:.3f} s after the kill'
        bound = FEEDBACK_TIMEOUT + 2 * CONTROL_PERIOD + DELIVERY_ALLOWANCE + stall
        _report('plant killed (SIGKILL) while tracking 0.5 m/s', {
            'kill -> commands all zero from then on (source stamp)': zero[0] - killed,
            'kill -> the same, received by the test node': zero[1] - killed,
            'test node reception lag, median / max before the kill':
                f'{lags[len(lags) // 2]:.4f} / {lags[-1]:.4f} s',
            'gaps in its commands between (stalls, losses)': stall,
            f'longest gap in its commands, {OBSERVE:g} s after the kill': gap,
            'bound: timeout + 2 periods + 0.02 s + that': bound,
            'kill -> first all-zero command': first_zero,
            'zero from then on, seen for': seen_zero,
            'kill -> diagnostics ERROR (its source stamp)': error()[0] - killed,
        })
        _report('plant started again', figures)
        assert zero[0] - killed <= bound
        assert seen_zero >= STAYS, f'zero current seen for {seen_zero:.3f} s only'
        assert 'no wheel_states feedback' in error()[2][1]
    finally:
        outputs = _stop_all(controller, plant, restarted)
    for name, output in outputs.items():
        assert 'Traceback' not in output, f'{name}:\n{output[-4000:]}'


def test_controller_killed_then_restarted():
    """SIGKILL of the controller: the plant's watchdog zeroes the current; recovery."""
    plant = NodeProcess('omni_plant', CONFIG, PACED_PLANT)
    controller = NodeProcess('omni_controller', CONFIG)
    restarted = None
    try:
        with ros_context() as context:
            observer = Observer(states=True, context=context)
            with executor_with(context, observer) as executor:
                wait_for_tracking(executor, observer, 0.0)
                spin(executor, observer, lambda: False, 0.3)
                assert any(value[1] > 0.0 for _, _, value in observer.states[-100:]), (
                    'no current applied before the kill')

                killed = controller.kill()
                catch_up(executor, observer, observer.states, killed + OBSERVE)
                zero, seen_zero = settled_zero(observer.states, killed, lambda value: value[1])
                assert zero is not None, 'the applied current never went to zero'
                last_before = max((record for record in observer.states if record[0] < killed),
                                  key=lambda record: record[0])
                stall = stalled(observer.states, killed, zero[0])
                gap = longest_gap(observer.states, killed, killed + OBSERVE)
                first_zero = _first_zero(observer.states, killed, zero, lambda value: value[1])
                _check_survivor(plant)

                restarted = NodeProcess('omni_controller', CONFIG)
                closed, tracked = wait_for_recovery(executor, observer, restarted,
                                                    observer.states, lambda value: value[1] > 0.0)
                figures = restart_figures(restarted, observer, 'control of', closed, tracked)
                _check_survivor(plant)
        simulated = zero[2][0] - last_before[2][0]
        # The plant's wait for a command (plant.max_wait_for_command, 0.1 s) is a gap too.
        assert gap <= MAX_STALL, f'the plant stalled {gap:.3f} s after the kill'
        bound = COMMAND_TIMEOUT + 2 * PLANT_PERIOD + DELIVERY_ALLOWANCE + stall
        _report('controller killed (SIGKILL) while tracking 0.5 m/s', {
            'kill -> effort zero from then on, plant time (stamps)': simulated,
            'gaps in its wheel_states between (stalls, losses)': stall,
            f'longest gap in its wheel_states, {OBSERVE:g} s after the kill': gap,
            'bound: timeout + 2 periods + 0.02 s + that': bound,
            'kill -> the same in wall time (source stamp)': zero[0] - killed,
            'kill -> the same, received by the test node': zero[1] - killed,
            'kill -> first zero effort (wall)': first_zero,
            'zero from then on, seen for': seen_zero,
        })
        _report('controller started again', figures)
        assert simulated <= bound
        assert zero[0] - killed <= bound + DELIVERY_ALLOWANCE
        assert seen_zero >= STAYS, f'zero current seen for {seen_zero:.3f} s only'
    finally:
        outputs = _stop_all(plant, controller, restarted)
    for name, output in outputs.items():
        assert 'Traceback' not in output, f'{name}:\n{output[-4000:]}'
