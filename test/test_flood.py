"""
A cmd_vel flood over real DDS: the controller keeps its rate and answers the newest command.

``omni_plant`` and ``omni_controller`` run as processes in closed loop (the report's robot, a
1 kHz control timer), as a user runs them. A publisher process (this file run as a script,
``--flood``) sends cmd_vel in alternating phases of :data:`PHASE_SECONDS`: a baseline at
20 Hz, then a flood as fast as one rclpy publisher can (bursts of :data:`BURST`), three times
over, so a change of the machine's load (other runs beside this one) falls on both. In every
phase the forward speed toggles between +0.5 and -0.5 m/s every :data:`TOGGLE_PERIOD`; the
publisher notes the wall time of each toggle's first message. This process only listens:

- the controller's achieved rate, from its 1 Hz diagnostics (``achieved_rate_hz``; only the
  reports whose whole second lies inside one phase);
- the command-to-current latency: from a toggle to the DDS reception (``received_timestamp``)
  of the first ``wheel_current_commands`` whose forward component (along the forward sign
  pattern ``[-, -, +, +]``) has the new sign and at least :data:`ANSWER_CURRENT`: the
  acceleration feedforward (eq. 21) gives it on the first control step that sees the new
  command.

The flood runs in a process of its own: in this one it starved the subscriptions that
measure (current commands taken up to 2.3 s after their reception).

Asserted: both nodes stay alive; the flood is one (more than :data:`MIN_FLOOD_RATE`
messages/s); the controller's median rate during the flood is at least :data:`RATE_FRACTION`
of its median baseline rate; the lower quartile of the latencies over the toggles of the
flood (an unanswered one counted as infinite) is below :data:`LATENCY_P25_BOUND`.
"""

import bisect
import contextlib
import json
import os
import sys
import time
from typing import Dict, List, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from process_helpers import ProcessGroup
import psutil
import pytest
from rclpy.node import Node
from rclpy.qos import QoSProfile
from ros_helpers import executor_with, ros_context
from std_msgs.msg import Float64MultiArray

pytestmark = pytest.mark.ros

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
BIN = os.path.dirname(sys.executable)
CONFIG = os.path.join(ROOT, 'config', 'itandroids_ss.yaml')
STATUS = 'omni_controller: wheel speed control'
#: The forward sign pattern of the report's layout (wheels at 45, 135, 225, 315 degrees).
FORWARD = (-1.0, -1.0, 1.0, 1.0)
SPEED = 0.5
TOGGLE_PERIOD = 0.5
#: cmd_vel period of the baseline phases [s] (20 Hz, a joystick's rate).
BASELINE_PERIOD = 0.05
#: Length of one phase, baseline or flood [s]: two or three whole diagnostics windows.
PHASE_SECONDS = 3.5
#: Baseline and flood phases alternate this many times.
PHASE_PAIRS = 3
#: Toggles per phase: every TOGGLE_PERIOD, the last one a period before the phase ends.
TOGGLES_PER_PHASE = int(round(PHASE_SECONDS / TOGGLE_PERIOD)) - 1
#: The flood must be one: at least this many messages per second (measured: 19-31 k/s).
MIN_FLOOD_RATE = 2000.0
#: Messages per burst of the flood.
BURST = 100
#: A toggle is answered by the first command whose forward component [A] has the new sign and
#: at least this size: reversing 0.5 m/s at the 4 m/s^2 limit takes about 1 A per wheel of
#: feedforward (eq. 21), some 4-5 A along the pattern (an estimate); at a steady speed it is
#: a few hundredths of an ampere, of either sign.
ANSWER_CURRENT = 1.0
#: Measured on this 2-core VM with other runs beside it (load average 5-20): the flood kept
#: 0.50-1.6 of the baseline rate (median over the phases); a correct node passes this.
RATE_FRACTION = 0.3
#: Lower quartile of the toggle-to-current latencies accepted during the flood [s], an
#: unanswered toggle counted as infinite. Measured p50 2.4-14 ms; with the machine loaded
#: (load average 15-20 from other runs), up to 6 of 18 toggles unanswered within a toggle
#: period and the median above 0.1 s once. A queue of stale commands (a deep FIFO taken one
#: per control step) would be late on every toggle.
LATENCY_P25_BOUND = 0.05
START_TIMEOUT = 30.0
#: A report covers the second before it arrives, and a few ms of DDS delay [s].
DIAGNOSTICS_WINDOW = 1.05


def _node_command(executable: str) -> List[str]:
    return [os.path.join(BIN, executable), '--ros-args', '--params-file', CONFIG]


class _Listener(Node):
    """Records the controller's reports and current commands, with their reception times."""

    def __init__(self, **kwargs):
        super().__init__('flood_listener', **kwargs)
        #: (reception [ns], achieved rate [Hz]) of each report.
        self.reports: List[Tuple[int, float]] = []
        #: Reception times [ns] and forward components [A] of the current commands.
        self.received: List[int] = []
        self.forward: List[float] = []
        self.missed = 0
        self._sequence = None
        self.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, 10)
        # Deep: the commands wait here when this process is slow; none is lost.
        self.create_subscription(Float64MultiArray, 'wheel_current_commands',
                                 self._on_currents, QoSProfile(depth=5000))

    def _on_diagnostics(self, msg: DiagnosticArray, info: dict) -> None:
        for status in msg.status:
            if status.name == STATUS:
                values = {item.key: item.value for item in status.values}
                self.reports.append((info['received_timestamp'],
                                     float(values['achieved_rate_hz'])))

    def _on_currents(self, msg: Float64MultiArray, info: dict) -> None:
        sequence = info['publication_sequence_number']
        if self._sequence is not None and sequence > self._sequence + 1:
            self.missed += sequence - self._sequence - 1
        self._sequence = sequence
        self.received.append(info['received_timestamp'])
        self.forward.append(sum(value * sign for value, sign in zip(msg.data, FORWARD)))

    def rates(self, begin: int, end: int) -> List[float]:
        """Return the rates of the reports whose whole second lies in [begin, end] [ns]."""
        return [rate for stamp, rate in self.reports
                if begin + DIAGNOSTICS_WINDOW * 1e9 < stamp <= end]

    def latency(self, toggle: int, sign: int, before: int) -> float:
        """Return the time [s] from ``toggle`` [ns] to its answer (inf if none by ``before``)."""
        index = bisect.bisect_right(self.received, toggle)
        for stamp, forward in zip(self.received[index:], self.forward[index:]):
            if stamp >= before:
                break
            if forward * sign > ANSWER_CURRENT:
                return (stamp - toggle) * 1e-9
        return float('inf')


def _percentile(values: List[float], share: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(share * len(ordered)))]


def _median(values: List[float]) -> float:
    return _percentile(values, 0.5)


def _cpu_share(samples, begin: int, end: int) -> Dict[str, int]:
    """Return the CPU each process used between the samples inside [begin, end] [% core]."""
    inside = [sample for sample in samples if begin <= sample[0] <= end]
    if len(inside) < 2:
        return {}
    (first, start), (last, stop) = inside[0], inside[-1]
    return {name: round((stop[name] - start[name]) / ((last - first) * 1e-9) * 100.0)
            for name in start}


def _rss_mib(pid: int) -> float:
    return psutil.Process(pid).memory_info().rss / 2**20


def test_cmd_vel_flood_keeps_the_control_rate(tmp_path):
    """During a cmd_vel flood the controller keeps its rate and tracks the newest command."""
    started = time.monotonic()
    nodes = ProcessGroup(str(tmp_path))
    try:
        nodes.start('omni_plant', _node_command('omni_plant'))
        controller = nodes.start('omni_controller', _node_command('omni_controller'))
        with ros_context() as context:
            listener = _Listener(context=context)
            with executor_with(context, listener) as executor:
                # The nodes are up and in closed loop: a report with a rate arrives, and
                # current commands (the plant's states reach the controller).
                deadline = time.monotonic() + START_TIMEOUT
                while not (listener.received and any(rate > 0 for _, rate in listener.reports)):
                    assert time.monotonic() < deadline, 'the nodes did not come up'
                    executor.spin_once(timeout_sec=0.05)
                    nodes.check()
                rss_before = _rss_mib(controller.pid)
                publisher = nodes.start('flood', [sys.executable, os.path.abspath(__file__),
                                                  '--flood'])
                deadline = time.monotonic() + START_TIMEOUT + 4 * PHASE_SECONDS * PHASE_PAIRS
                measured = {'omni_controller': psutil.Process(controller.pid),
                            'omni_plant': psutil.Process(nodes.processes['omni_plant'].pid),
                            'publisher': psutil.Process(publisher.pid)}
                cpu = []
                while publisher.poll() is None:
                    assert time.monotonic() < deadline, 'the publisher did not finish'
                    executor.spin_once(timeout_sec=0.05)
                    nodes.check(finite=('flood',))
                    with contextlib.suppress(psutil.Error):
                        cpu.append((time.time_ns(), {name: sum(process.cpu_times()[:2])
                                                     for name, process in measured.items()}))
                nodes.check(finite=('flood',))
                end = time.monotonic() + 0.5
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.05)
                nodes.check(finite=('flood',))
                rss_after = _rss_mib(controller.pid)
    finally:
        outputs = nodes.stop()
    wall = time.monotonic() - started
    assert 'Traceback' not in outputs['omni_controller'] + outputs['omni_plant']
    sent = json.loads(outputs['flood'].strip().splitlines()[-1])
    figures = {kind: {'rates': [], 'latencies': [], 'sent': 0, 'seconds': 0.0}
               for kind in ('baseline', 'flood')}
    for kind, begin, end, count in sent['phases']:
        figures[kind]['rates'] += listener.rates(begin, end)
        figures[kind].setdefault('cpu', []).append(_cpu_share(cpu, begin, end))
        figures[kind]['sent'] += count
        figures[kind]['seconds'] += (end - begin) * 1e-9
    toggles = sent['toggles']
    for (kind, stamp, sign), following in zip(toggles, toggles[1:] + [[None, 2**63, 0]]):
        figures[kind]['latencies'].append(listener.latency(stamp, sign, following[1]))
    print(f'\n{sent["matched_after"]:.2f} s to discovery; current commands received '
          f'{len(listener.received)}, not received {listener.missed}')
    for kind, figure in figures.items():
        latencies = figure['latencies']
        answered = [value for value in latencies if value != float('inf')]
        print(f'{kind}: {figure["sent"]} cmd_vel in {figure["seconds"]:.1f} s '
              f'({figure["sent"] / figure["seconds"]:.0f} msg/s); controller achieved rate '
              f'{figure["rates"]} Hz (median {_median(figure["rates"]):.1f}); toggle -> '
              f'current latency, {len(answered)} of {len(latencies)} answered: p50 '
              f'{_percentile(answered, 0.5) * 1e3:.2f} ms, max {max(answered) * 1e3:.2f} ms')
        print(f'  CPU [% of a core] per phase: {figure["cpu"]}')
    baseline, flood = figures['baseline'], figures['flood']
    print(f'median rate during the flood / baseline: '
          f'{_median(flood["rates"]) / _median(baseline["rates"]):.3f}; controller RSS '
          f'{rss_before:.1f} -> {rss_after:.1f} MiB; test wall time {wall:.1f} s')
    assert flood['sent'] / flood['seconds'] > MIN_FLOOD_RATE
    assert len(baseline['rates']) >= PHASE_PAIRS and len(flood['rates']) >= PHASE_PAIRS
    assert _median(flood['rates']) >= RATE_FRACTION * _median(baseline['rates'])
    # An unanswered toggle counts as an infinite latency. A node answering stale commands
    # is late on every toggle; the machine's stalls make some late: the lower quartile.
    # (A publisher starved of the CPU for longer than a period makes fewer toggles.)
    assert len(flood['latencies']) >= 2 * PHASE_PAIRS * TOGGLES_PER_PHASE // 3
    assert _percentile(flood['latencies'], 0.25) < LATENCY_P25_BOUND, flood['latencies']


def _flood_main() -> int:
    """Publish the phases of cmd_vel; print the phases and toggles as one JSON line."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, args=[])
    node = Node('flood_publisher', context=context)
    publisher = node.create_publisher(Twist, 'cmd_vel', QoSProfile(depth=1))
    twist = Twist()
    twist.linear.x = SPEED
    started = time.monotonic()
    while publisher.get_subscription_count() == 0:
        if time.monotonic() - started > START_TIMEOUT:
            return 1
        time.sleep(0.01)
    matched_after = time.monotonic() - started
    phases, toggles = [], []

    def phase(kind: str) -> None:
        begin = time.time_ns()
        start = time.monotonic()
        due = [start + TOGGLE_PERIOD * (i + 1) for i in range(TOGGLES_PER_PHASE)]
        next_publish = start
        sent = 0
        while time.monotonic() - start < PHASE_SECONDS:
            if due and time.monotonic() >= due[0]:
                due.pop(0)
                twist.linear.x = -twist.linear.x
                toggles.append((kind, time.time_ns(), 1 if twist.linear.x > 0.0 else -1))
                next_publish = time.monotonic()
            if kind == 'flood':
                for _ in range(BURST):
                    publisher.publish(twist)
                sent += BURST
                time.sleep(0)
            elif time.monotonic() >= next_publish:
                publisher.publish(twist)
                sent += 1
                next_publish += BASELINE_PERIOD
            else:
                time.sleep(0.002)
        phases.append((kind, begin, time.time_ns(), sent))

    phase('settle')
    for kind in ('baseline', 'flood') * PHASE_PAIRS:
        phase(kind)
    phase('after')
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    keep = ('baseline', 'flood')
    print(json.dumps({'matched_after': matched_after,
                      'phases': [item for item in phases if item[0] in keep],
                      'toggles': [item for item in toggles if item[0] in keep]}))
    return 0


if __name__ == '__main__' and sys.argv[1:] == ['--flood']:
    sys.exit(_flood_main())
