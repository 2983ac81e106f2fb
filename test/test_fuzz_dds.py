"""
Malformed and extreme messages over real DDS: neither node dies, the outputs stay bounded.

``omni_plant`` and ``omni_controller`` run as processes in closed loop, as a user runs them
(the report's robot; one run with ``controller.use_stamped_cmd_vel``). A fuzzer process (this
file run as a script, ``--fuzz``) sends at least :data:`COUNT` messages on each input topic,
drawn by a seeded generator: ``cmd_vel`` (Twist, or TwistStamped in the stamped run) and
``wheel_states`` (sensor_msgs/JointState) to the controller, ``wheel_current_commands``
(std_msgs/Float64MultiArray) to the plant. Values come from NaN, +-Inf, +-1.797e308, +-1e308,
subnormals (+-5e-324), -0.0, 1e154 and ordinary numbers; lengths from 0, n-1, n+1 and 10^4
beside n; joint names missing, extra, duplicated, reordered, misspelt, empty; position,
velocity and effort of different lengths; stamps at 0, at the largest and negative ``sec``,
``nanosec`` beyond a second, far in the future. The plant's own wheel_states arrive beside the
injected ones. This process publishes a good cmd_vel at 20 Hz throughout and listens.

Every injected message carries a marker the nodes do not read (``header.frame_id`` or the
first ``layout.dim`` label :data:`MARK`), so this process tells the nodes' messages from its
own on the same topics. Asserted, for the whole run:

- no node process exits;
- every number of every ``wheel_current_commands`` the controller publishes is finite and
  within +-``motor.max_current`` (+1e-9); every ``wheel_states`` of the plant is finite, its
  efforts (applied currents) within the same bound; every ``odom`` is finite;
- after the flood the good command is tracked again: every odom twist of half a second is
  within :data:`LINEAR_TOLERANCE` / :data:`ANGULAR_TOLERANCE` of it;
- the resident memory (psutil RSS) of each node grows less than :data:`RSS_GROWTH_BOUND`
  from before the flood to after the recovery.
"""

import json
import math
import os
import random
import subprocess
import sys
import time
from typing import Dict, List, Tuple

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from process_helpers import PACED_PLANT, parameter_arguments, ProcessGroup
import psutil
import pytest
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_helpers import executor_with, ros_context
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
BIN = os.path.dirname(sys.executable)
CONFIG = os.path.join(ROOT, 'config', 'itandroids_ss.yaml')
STATUS = 'omni_controller: wheel speed control'
WHEELS = 4
NAMES = [f'wheel_{i}' for i in range(1, WHEELS + 1)]
#: motor.max_current of the configuration [A], and the rounding allowed beyond it.
MAX_CURRENT = 5.0
CURRENT_SLACK = 1e-9
#: Messages per input topic, at least (the flood's budget of time follows from RATE).
COUNT = 10_000
#: Messages per second per topic the fuzzer aims at (bursts of BURST, then a short sleep).
RATE = 350.0
BURST = 10
#: The marker of an injected message (its frame_id, or its first layout.dim label).
MARK = 'fuzz'
#: The good command [v, v_n, omega] (m/s, m/s, rad/s), published at 20 Hz throughout.
GOOD = (0.4, -0.2, 1.0)
GOOD_PERIOD = 0.05
LINEAR_TOLERANCE = 0.02
ANGULAR_TOLERANCE = 0.05
#: The good command must be tracked for this long [s] (every odom sample in it).
TRACKED_SECONDS = 0.5
RECOVERY_TIMEOUT = 30.0
START_TIMEOUT = 30.0
#: Resident memory a node may gain over a run [bytes] (measured: see the printed figures).
#: The controller gained +4.4 to +6.3 MiB in the last session's runs and +15 to +22 MiB in
#: this one's (with and without the packaged Fast DDS profile alike), the plant +6 to +13: the
#: buffers DDS and rclpy keep for the largest messages of the flood (10^4-name JointStates),
#: not a per-message leak (10^4 messages a topic would leak far more). Left open: a raw-size
#: cap before deserialising.
RSS_GROWTH_BOUND = 32 * 2**20
#: A reliable publisher with room for what DDS has not delivered yet.
FUZZ_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
#: This process's subscriptions: deep, so a slow moment loses nothing; best effort where the
#: publisher (the plant's wheel_states) is.
LISTEN_QOS = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
LISTEN_BEST_EFFORT = QoSProfile(depth=5000, reliability=ReliabilityPolicy.BEST_EFFORT)

#: The extreme floats every field draws from, beside ordinary ones.
EXTREMES = (math.nan, -math.nan, math.inf, -math.inf, 1.797e308, -1.797e308, 1e308, -1e308,
            5e-324, -5e-324, 2.2250738585072014e-308, -0.0, 0.0, 1e154, -1e154, 1e16)
#: Lengths of a wrong-length array (the 10^4 one drawn rarely: it is 80 kB).
WRONG_LENGTHS = (0, WHEELS - 1, WHEELS + 1, 2 * WHEELS)
LONG = 10_000
LONG_SHARE = 0.005


# The fuzzer's messages: a seeded generator, one function per topic, each returning the
# message and the class of malformation drawn.

def _number(rng: random.Random) -> float:
    draw = rng.random()
    if draw < 0.45:
        return rng.choice(EXTREMES)
    if draw < 0.9:
        return rng.uniform(-10.0, 10.0)
    return rng.uniform(-1e6, 1e6)


def _numbers(rng: random.Random, length: int) -> List[float]:
    if length > 64:
        # The long arrays: mostly ordinary, with some extremes.
        values = [rng.uniform(-10.0, 10.0)] * length
        for _ in range(8):
            values[rng.randrange(length)] = rng.choice(EXTREMES)
        return values
    return [_number(rng) for _ in range(length)]


def _length(rng: random.Random, right_share: float) -> int:
    if rng.random() < right_share:
        return WHEELS
    if rng.random() < LONG_SHARE:
        return LONG
    return rng.choice(WRONG_LENGTHS)


def _stamp(rng: random.Random, msg: Time) -> str:
    """Fill a stamp: now, at 0, the largest or a negative sec, a bad nanosec, far ahead."""
    now = time.time()
    kind = rng.choice(('now', 'zero', 'max_sec', 'negative_sec', 'bad_nanosec', 'future'))
    sec, nanosec = int(now), int((now % 1.0) * 1e9)
    if kind == 'zero':
        sec, nanosec = 0, 0
    elif kind == 'max_sec':
        sec, nanosec = 2**31 - 1, 999_999_999
    elif kind == 'negative_sec':
        sec = rng.choice((-1, -2**31, -1_000_000))
    elif kind == 'bad_nanosec':
        nanosec = rng.choice((1_000_000_000, 2**32 - 1))
    elif kind == 'future':
        sec = min(2**31 - 1, sec + rng.choice((3600, 10**8, 10**9)))
    msg.sec, msg.nanosec = sec, nanosec
    return kind


def _twist_values(rng: random.Random, msg: Twist) -> str:
    """Fill the six fields of a Twist; return 'finite' or 'non-finite'."""
    values = [_number(rng) for _ in range(6)]
    if rng.random() < 0.3:
        # Only the fields a planar robot ignores are bad.
        values[:2], values[5] = [rng.uniform(-1, 1) for _ in range(2)], rng.uniform(-1, 1)
    (msg.linear.x, msg.linear.y, msg.linear.z,
     msg.angular.x, msg.angular.y, msg.angular.z) = values
    return 'finite' if all(map(math.isfinite, values)) else 'non-finite'


def fuzz_twist(rng: random.Random) -> Tuple[Twist, str]:
    """Return a Twist of extreme values and its class."""
    msg = Twist()
    return msg, _twist_values(rng, msg)


def fuzz_twist_stamped(rng: random.Random) -> Tuple[TwistStamped, str]:
    """Return a TwistStamped of extreme values and stamps, and its class."""
    msg = TwistStamped()
    msg.header.frame_id = MARK
    kind = _twist_values(rng, msg.twist)
    return msg, f'{kind}, stamp {_stamp(rng, msg.header.stamp)}'


def fuzz_joint_state(rng: random.Random) -> Tuple[JointState, str]:
    """Return a JointState with bad names, lengths, values or stamps, and its class."""
    msg = JointState()
    msg.header.frame_id = MARK
    _stamp(rng, msg.header.stamp)
    names = list(NAMES)
    kind = rng.choice(('right names', 'right names', 'right names', 'missing', 'extra',
                       'duplicated', 'reordered', 'misspelt', 'empty names', 'no names'))
    if rng.random() < LONG_SHARE:
        kind = 'long names'
    if kind == 'missing':
        del names[rng.randrange(WHEELS)]
    elif kind == 'extra':
        names.append(f'wheel_{WHEELS + 1}')
    elif kind == 'duplicated':
        names[rng.randrange(1, WHEELS)] = names[0]
    elif kind == 'reordered':
        while names == NAMES:
            rng.shuffle(names)
    elif kind == 'misspelt':
        names[rng.randrange(WHEELS)] = rng.choice(('wheel_0', 'Wheel_1', 'wheel_1 ', 'w'))
    elif kind == 'empty names':
        names[rng.randrange(WHEELS)] = ''
    elif kind == 'no names':
        names = []
    elif kind == 'long names':
        names = [f'wheel_{i}' for i in range(1, LONG + 1)]
    msg.name = names
    lengths = [_length(rng, 0.8) for _ in range(3)]
    if rng.random() < 0.5:
        lengths[2] = rng.choice((0, WHEELS))   # effort may be empty
    msg.position = _numbers(rng, lengths[0])
    msg.velocity = _numbers(rng, lengths[1])
    msg.effort = _numbers(rng, lengths[2])
    if lengths[:2] != [WHEELS, WHEELS] or lengths[2] not in (0, WHEELS):
        kind += ', lengths'
    finite = all(map(math.isfinite, [*msg.position, *msg.velocity, *msg.effort]))
    return msg, f'{kind}, {"finite" if finite else "non-finite"}'


def fuzz_currents(rng: random.Random) -> Tuple[Float64MultiArray, str]:
    """Return a Float64MultiArray with bad lengths, values or layout, and its class."""
    msg = Float64MultiArray()
    length = _length(rng, 0.7)
    msg.data = _numbers(rng, length)
    size = rng.choice((length, 0, 2**32 - 1))
    msg.layout.dim = [MultiArrayDimension(label=MARK, size=size, stride=size)]
    if rng.random() < 0.2:
        msg.layout.dim.append(MultiArrayDimension(label='', size=2**32 - 1, stride=0))
    msg.layout.data_offset = 0 if rng.random() < 0.9 else rng.choice((1, 2**32 - 1))
    finite = all(map(math.isfinite, msg.data))
    kind = 'right length' if length == WHEELS else f'length {length}'
    return msg, (f'{kind}, {"finite" if finite else "non-finite"}'
                 f'{", data_offset" if msg.layout.data_offset else ""}')


def _good_twist(stamped: bool):
    twist = Twist()
    twist.linear.x, twist.linear.y, twist.angular.z = GOOD
    if not stamped:
        return twist
    msg = TwistStamped()
    msg.header.frame_id = 'base_link'
    msg.twist = twist
    return msg


class _Listener(Node):
    """Publishes the good cmd_vel at 20 Hz; checks every output of the nodes."""

    def __init__(self, stamped: bool, **kwargs):
        super().__init__('fuzz_listener', **kwargs)
        self._stamped = stamped
        self._good = _good_twist(stamped)
        self.publisher = self.create_publisher(TwistStamped if stamped else Twist, 'cmd_vel',
                                               QoSProfile(depth=1))
        self.create_timer(GOOD_PERIOD, self._publish_good)
        self.counts = {'wheel_current_commands': 0, 'wheel_states': 0, 'odom': 0,
                       'injected_currents': 0, 'injected_states': 0}
        self.violations: List[str] = []
        self.largest_current = 0.0
        self.largest_effort = 0.0
        self.odometry: List[Tuple[float, Tuple[float, float, float]]] = []
        self.rejections: Dict[str, int] = {}
        self.reports: List[Dict[str, str]] = []
        self.longest_rejection = 0
        self._sequence = None
        self.missed = 0
        self.create_subscription(Float64MultiArray, 'wheel_current_commands',
                                 self._on_currents, LISTEN_QOS)
        self.create_subscription(JointState, 'wheel_states', self._on_states,
                                 LISTEN_BEST_EFFORT)
        self.create_subscription(Odometry, 'odom', self._on_odometry, LISTEN_QOS)
        self.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, 10)

    def _publish_good(self) -> None:
        if self._stamped:
            self._good.header.stamp = self.get_clock().now().to_msg()
        self.publisher.publish(self._good)

    def _violation(self, text: str) -> None:
        if len(self.violations) < 20:
            self.violations.append(text)

    def _on_currents(self, msg: Float64MultiArray, info: dict) -> None:
        if msg.layout.dim and msg.layout.dim[0].label == MARK:
            self.counts['injected_currents'] += 1
            return
        self.counts['wheel_current_commands'] += 1
        sequence = info['publication_sequence_number']
        if self._sequence is not None and sequence > self._sequence + 1:
            self.missed += sequence - self._sequence - 1
        self._sequence = sequence
        data = msg.data
        if len(data) != WHEELS or not all(map(math.isfinite, data)):
            self._violation(f'wheel_current_commands {list(data)}')
            return
        largest = max(max(data), -min(data))
        self.largest_current = max(self.largest_current, largest)
        if largest > MAX_CURRENT + CURRENT_SLACK:
            self._violation(f'wheel_current_commands beyond the limit: {list(data)}')

    def _on_states(self, msg: JointState) -> None:
        if msg.header.frame_id == MARK:
            self.counts['injected_states'] += 1
            return
        self.counts['wheel_states'] += 1
        values = [*msg.position, *msg.velocity, *msg.effort]
        if (list(msg.name) != NAMES or len(msg.effort) != WHEELS
                or not all(map(math.isfinite, values))):
            self._violation(f'wheel_states {msg}')
            return
        largest = max(max(msg.effort), -min(msg.effort))
        self.largest_effort = max(self.largest_effort, largest)
        if largest > MAX_CURRENT + CURRENT_SLACK:
            self._violation(f'wheel_states effort beyond the limit: {list(msg.effort)}')

    def _on_odometry(self, msg: Odometry) -> None:
        self.counts['odom'] += 1
        pose, twist = msg.pose.pose, msg.twist.twist
        values = (pose.position.x, pose.position.y, pose.orientation.z, pose.orientation.w,
                  twist.linear.x, twist.linear.y, twist.angular.z)
        if not all(map(math.isfinite, values)):
            self._violation(f'odom not finite: {values}')
        self.odometry.append((time.monotonic(), (twist.linear.x, twist.linear.y,
                                                 twist.angular.z)))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == STATUS:
                values = {item.key: item.value for item in status.values}
                self.reports.append(values)
                self.longest_rejection = max(self.longest_rejection,
                                             len(values.get('last_rejection', '')))
                reason = values.get('last_rejection', '').split(':')[0]
                if reason:
                    self.rejections[reason] = self.rejections.get(reason, 0) + 1

    def tracked(self) -> bool:
        """Return True if every odom twist of the last TRACKED_SECONDS is the good one."""
        if not self.odometry:
            return False
        now = time.monotonic()
        if now - self.odometry[0][0] < TRACKED_SECONDS:
            return False
        recent = [twist for stamp, twist in self.odometry if now - stamp <= TRACKED_SECONDS]
        return len(recent) >= 10 and all(
            abs(twist[0] - GOOD[0]) < LINEAR_TOLERANCE
            and abs(twist[1] - GOOD[1]) < LINEAR_TOLERANCE
            and abs(twist[2] - GOOD[2]) < ANGULAR_TOLERANCE for twist in recent)


def _spin_until(executor, nodes: ProcessGroup, condition, timeout: float, what: str,
                finite: Tuple[str, ...] = ()) -> float:
    """Spin until ``condition()``, checking the processes; return the time it took [s]."""
    start = time.monotonic()
    while not condition():
        assert time.monotonic() - start < timeout, f'timed out waiting for {what}'
        executor.spin_once(timeout_sec=0.02)
        nodes.check(finite)
    return time.monotonic() - start


def _rss(processes: Dict[str, subprocess.Popen]) -> Dict[str, int]:
    return {name: psutil.Process(processes[name].pid).memory_info().rss
            for name in ('omni_plant', 'omni_controller')}


@pytest.mark.parametrize('stamped', [False, True], ids=['twist', 'twist_stamped'])
def test_malformed_and_extreme_messages(tmp_path, stamped):
    """10^4 bad messages per input topic: no node dies, outputs stay finite and bounded."""
    started = time.monotonic()
    nodes = ProcessGroup(str(tmp_path))
    controller_arguments = ['-p', 'controller.use_stamped_cmd_vel:=true'] if stamped else []
    try:
        nodes.start('omni_plant', [os.path.join(BIN, 'omni_plant'), '--ros-args',
                                   '--params-file', CONFIG, *parameter_arguments(PACED_PLANT)])
        nodes.start('omni_controller', [os.path.join(BIN, 'omni_controller'), '--ros-args',
                                        '--params-file', CONFIG, *controller_arguments])
        with ros_context() as context:
            listener = _Listener(stamped, context=context)
            with executor_with(context, listener) as executor:
                # Discovery and closed loop first: the good command tracked before the flood.
                up = _spin_until(executor, nodes, listener.tracked, START_TIMEOUT + 30.0,
                                 'the good command before the flood')
                before = _rss(nodes.processes)
                fuzzer = nodes.start('fuzzer', [sys.executable, os.path.abspath(__file__),
                                                '--fuzz', 'stamped' if stamped else 'twist',
                                                str(1 + int(stamped))])
                _spin_until(executor, nodes, lambda: fuzzer.poll() is not None,
                            START_TIMEOUT + 3 * COUNT / RATE, 'the fuzzer', ('fuzzer',))
                nodes.check(('fuzzer',))
                listener.odometry.clear()
                recovery = _spin_until(executor, nodes, listener.tracked, RECOVERY_TIMEOUT,
                                       'the good command after the flood', ('fuzzer',))
                after = _rss(nodes.processes)
                nodes.check(('fuzzer',))
    finally:
        outputs = nodes.stop()
    wall = time.monotonic() - started
    sent = json.loads(outputs['fuzzer'].strip().splitlines()[-1])
    print(f'\n{"TwistStamped" if stamped else "Twist"} run, seed {sent["seed"]}: nodes up '
          f'and tracking in {up:.1f} s; flood {sent["seconds"]:.1f} s after '
          f'{sent["matched_after"]:.2f} s of discovery; recovery {recovery:.1f} s; test wall '
          f'time {wall:.1f} s')
    for topic, figure in sent['topics'].items():
        classes = figure['classes']
        finite = sum(count for label, count in classes.items() if 'non-finite' not in label)
        common = ', '.join(f'{label} {count}' for label, count in
                           sorted(classes.items(), key=lambda item: -item[1])[:4])
        print(f'  sent {figure["count"]} on {topic} ({figure["count"] / sent["seconds"]:.0f} '
              f'msg/s): {len(classes)} classes, {finite} all-finite; most: {common}')
    print(f'  total {sent["total"]} messages, {sent["total"] / sent["seconds"]:.0f} msg/s')
    print(f'  received: {listener.counts}; controller commands not received: '
          f'{listener.missed}; largest |current| {listener.largest_current:.6f} A, largest '
          f'|effort| {listener.largest_effort:.6f} A')
    print(f'  controller rejections reported (1 Hz): {listener.rejections}')
    last = listener.reports[-3:]
    print(f'  controller after the recovery: saturated_fraction '
          f'{[values.get("saturated_fraction") for values in last]}, achieved_rate_hz '
          f'{[values.get("achieved_rate_hz") for values in last]}, faults '
          f'{last[-1].get("faults", "n/a") if last else "n/a"}')
    plant_drops = outputs['omni_plant'].count('wheel_current_commands dropped')
    controller_drops = {topic: outputs['omni_controller'].count(f'{topic} dropped')
                        for topic in ('cmd_vel', 'wheel_states')}
    print(f'  throttled drop warnings: plant {plant_drops}, controller {controller_drops}; '
          f'longest output line [chars]: plant '
          f'{max(map(len, outputs["omni_plant"].splitlines()), default=0)}, controller '
          f'{max(map(len, outputs["omni_controller"].splitlines()), default=0)}; longest '
          f'last_rejection in the diagnostics: {listener.longest_rejection}')
    for name in before:
        print(f'  {name} RSS {before[name] / 2**20:.1f} -> {after[name] / 2**20:.1f} MiB '
              f'({(after[name] - before[name]) / 2**20:+.2f})')
    assert listener.violations == []
    assert 'Traceback' not in outputs['omni_controller'] + outputs['omni_plant']
    assert all(figure['count'] >= COUNT for figure in sent['topics'].values())
    # The bad messages reached the nodes (their throttled warnings name them).
    assert plant_drops > 0 and all(controller_drops.values())
    for name in before:
        assert after[name] - before[name] < RSS_GROWTH_BOUND, (name, before, after)


def _fuzz_main(kind: str, seed: int) -> int:
    """Publish COUNT fuzzed messages per topic; print what was sent as one JSON line."""
    import rclpy
    from rclpy.context import Context

    stamped = kind == 'stamped'
    rng = random.Random(seed)
    context = Context()
    rclpy.init(context=context, args=[])
    node = Node('fuzzer', context=context)
    topics = {
        'cmd_vel': (node.create_publisher(TwistStamped if stamped else Twist, 'cmd_vel',
                                          FUZZ_QOS),
                    fuzz_twist_stamped if stamped else fuzz_twist),
        'wheel_states': (node.create_publisher(JointState, 'wheel_states', FUZZ_QOS),
                         fuzz_joint_state),
        'wheel_current_commands': (node.create_publisher(Float64MultiArray,
                                                         'wheel_current_commands', FUZZ_QOS),
                                   fuzz_currents),
    }
    started = time.monotonic()
    # Each topic's node subscribes it, and the test's listener the two outputs of a node.
    readers = {'cmd_vel': 1, 'wheel_states': 2, 'wheel_current_commands': 2}
    while not all(topics[topic][0].get_subscription_count() >= count
                  for topic, count in readers.items()):
        if time.monotonic() - started > START_TIMEOUT:
            print('fuzzer: no subscriber', file=sys.stderr)
            return 1
        time.sleep(0.01)
    matched_after = time.monotonic() - started
    figures = {topic: {'count': 0, 'classes': {}} for topic in topics}
    start = time.monotonic()
    for index in range(0, COUNT, BURST):
        for _ in range(BURST):
            for topic, (publisher, make) in topics.items():
                msg, label = make(rng)
                publisher.publish(msg)
                figure = figures[topic]
                figure['count'] += 1
                figure['classes'][label] = figure['classes'].get(label, 0) + 1
        delay = start + (index + BURST) / RATE - time.monotonic()
        time.sleep(max(delay, 0.0005))
    seconds = time.monotonic() - start
    time.sleep(0.5)   # let the reliable writers deliver the last ones
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    print(json.dumps({'seed': seed, 'matched_after': matched_after, 'seconds': seconds,
                      'total': sum(figure['count'] for figure in figures.values()),
                      'topics': figures}))
    return 0


if __name__ == '__main__' and sys.argv[1:2] == ['--fuzz']:
    sys.exit(_fuzz_main(sys.argv[2], int(sys.argv[3])))
