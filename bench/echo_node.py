"""
The floor of the node benchmarks: a bare rclpy node with the I/O of ``omni_controller``.

It does no computation, so what it achieves is what rclpy and DDS allow on this machine.

- subscribes ``cmd_vel`` (geometry_msgs/Twist) with the nodes' command QoS (reliable, depth
  1) and answers each message at once on ``wheel_current_commands``
  (std_msgs/Float64MultiArray) with ``[-v, -v, v, v]``, ``v = linear.x`` (the sign pattern of
  a forward command in the report's layout);
- with ``--rate HZ``: answers on a timer of ``1 / HZ`` instead, like the controller, also
  subscribes ``wheel_states`` (sensor_msgs/JointState, sensor QoS) and publishes
  ``diagnostics`` once per second with the controller's keys ``achieved_rate_hz``,
  ``period_jitter_p50_us`` and ``period_jitter_p99_us``, computed the same way.

It spins exactly like the project's nodes (:func:`ssl_omni_control.ros.parameters.run_node`).
Run: ``python -m bench.echo_node [--rate HZ] --ros-args [-r __ns:=/echo]``.
"""

import argparse
import collections
import functools
import sys
import time
from typing import List, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile
from sensor_msgs.msg import JointState
from ssl_omni_control.ros.parameters import run_node
from std_msgs.msg import Float64MultiArray

#: The command QoS of the nodes: reliable, keep the last one.
COMMAND_QOS = QoSProfile(depth=1)
#: Status name of the diagnostics, to tell them from the controller's.
STATUS_NAME = 'bench_echo: timer'
DIAGNOSTICS_PERIOD = 1.0
#: Timer periods kept for the jitter figures (as the controller: two seconds at 1 kHz).
JITTER_WINDOW = 2000


class EchoNode(Node):
    """Twist in, the forward sign pattern of its ``linear.x`` out; on a timer if asked."""

    def __init__(self, rate_hz: Optional[float] = None, **kwargs):
        super().__init__('bench_echo', **kwargs)
        self._rate_hz = rate_hz
        self._currents = Float64MultiArray(data=[0.0] * 4)
        self._publisher = self.create_publisher(Float64MultiArray, 'wheel_current_commands',
                                                COMMAND_QOS)
        self.create_subscription(Twist, 'cmd_vel', self._on_twist, COMMAND_QOS)
        if rate_hz is None:
            return
        self._wheel_states = None
        self._periods = collections.deque(maxlen=JITTER_WINDOW)
        self._last_wall = None
        self._window_steps = 0
        self._window_start = time.monotonic()
        self.create_subscription(JointState, 'wheel_states', self._on_wheel_states,
                                 qos_profile_sensor_data)
        self._diagnostics = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        self.create_timer(1.0 / rate_hz, self._on_timer)
        self.create_timer(DIAGNOSTICS_PERIOD, self._on_diagnostics_timer)

    def _on_twist(self, msg: Twist) -> None:
        speed = msg.linear.x
        self._currents = Float64MultiArray(data=[-speed, -speed, speed, speed])
        if self._rate_hz is None:
            self._publisher.publish(self._currents)

    def _on_wheel_states(self, msg: JointState) -> None:
        self._wheel_states = msg

    def _on_timer(self) -> None:
        wall = time.perf_counter()
        if self._last_wall is not None:
            self._periods.append(wall - self._last_wall)
        self._last_wall = wall
        self._publisher.publish(self._currents)
        self._window_steps += 1

    def _on_diagnostics_timer(self) -> None:
        now = time.monotonic()
        rate = self._window_steps / (now - self._window_start)
        self._window_steps, self._window_start = 0, now
        nominal = 1.0 / self._rate_hz
        deviations = sorted(abs(period - nominal) for period in self._periods) or [0.0]
        p50 = deviations[len(deviations) // 2]
        p99 = deviations[min(len(deviations) - 1, int(0.99 * len(deviations)))]
        values = {'requested_rate_hz': f'{self._rate_hz:g}', 'achieved_rate_hz': f'{rate:.1f}',
                  'period_jitter_p50_us': f'{p50 * 1e6:.1f}',
                  'period_jitter_p99_us': f'{p99 * 1e6:.1f}'}
        status = DiagnosticStatus(name=STATUS_NAME, hardware_id='bench',
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        self._diagnostics.publish(DiagnosticArray(status=[status]))


def main(argv: Optional[List[str]] = None) -> int:
    """Run the echo node; ``--rate HZ`` answers on a timer (arguments before ``--ros-args``)."""
    argv = sys.argv if argv is None else argv
    split = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--rate', type=float, default=None, help='answer on a timer [Hz]')
    arguments = parser.parse_args(argv[1:split])
    return run_node(functools.partial(EchoNode, arguments.rate), 'bench_echo',
                    [argv[0], *argv[split:]])


if __name__ == '__main__':
    raise SystemExit(main())
