"""
Controller and plant as separate processes over real DDS, launch-free, as a user runs them.

The test process publishes cmd_vel and reads odom: the robot must move as commanded.
"""

import math
import os
import subprocess
import sys
import time

from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from process_helpers import PACED_PLANT, parameter_arguments
import pytest
from rclpy.node import Node
from ros_helpers import executor_with, ros_context, spin_until

pytestmark = pytest.mark.ros

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
BIN = os.path.dirname(sys.executable)


class Operator(Node):
    """Publishes cmd_vel and records odom."""

    def __init__(self, **kwargs):
        super().__init__('system_test_operator', **kwargs)
        self.odometry = []
        self.create_subscription(Odometry, 'odom', self.odometry.append, 10)
        self.publisher = self.create_publisher(Twist, 'cmd_vel', 1)
        self.twist = Twist()
        self.create_timer(0.05, lambda: self.publisher.publish(self.twist))


def _start(executable, *arguments):
    return subprocess.Popen([os.path.join(BIN, executable), '--ros-args', *arguments],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stop(process):
    process.terminate()
    try:
        output, _ = process.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        output, _ = process.communicate()
    return output


@pytest.mark.parametrize('config, sim_time', [('itandroids_ss.yaml', False),
                                              ('ssl_asymmetric.yaml', True)])
def test_twist_moves_the_robot(config, sim_time):
    """A forward-and-turning cmd_vel gives that twist in odom and a pose that follows it."""
    path = os.path.join(ROOT, 'config', config)
    plant = _start('omni_plant', '--params-file', path, *parameter_arguments(PACED_PLANT))
    controller = _start('omni_controller', '--params-file', path,
                        '-p', f'use_sim_time:={"true" if sim_time else "false"}')
    try:
        with ros_context() as context:
            operator = Operator(context=context)
            operator.twist.linear.x = 0.5
            operator.twist.angular.z = 1.0
            with executor_with(context, operator) as executor:
                def settled():
                    if not operator.odometry:
                        return False
                    twist = operator.odometry[-1].twist.twist
                    return abs(twist.linear.x - 0.5) < 0.01 and abs(twist.angular.z - 1.0) < 0.02

                assert spin_until(executor, settled, timeout=30.0), (
                    operator.odometry[-1].twist.twist if operator.odometry else 'no odom')
                start = operator.odometry[-1]

                def simulated(message) -> float:
                    return message.header.stamp.sec + message.header.stamp.nanosec * 1e-9

                # A second of simulated time: more wall time when the plant waits for the
                # controller (PACED_PLANT) on a loaded machine.
                assert spin_until(executor, lambda: simulated(operator.odometry[-1])
                                  - simulated(start) >= 1.0, timeout=30.0)
                end = operator.odometry[-1]
        elapsed = simulated(end) - simulated(start)
        assert elapsed >= 1.0
        moved = ((end.pose.pose.position.x - start.pose.pose.position.x) ** 2
                 + (end.pose.pose.position.y - start.pose.pose.position.y) ** 2) ** 0.5
        # On a circle of radius v / omega = 0.5 m the chord is 2 R sin(omega t / 2).
        assert moved == pytest.approx(2 * 0.5 * abs(math.sin(elapsed / 2)), rel=0.03)
    finally:
        controller_output = _stop(controller)
        plant_output = _stop(plant)
    assert 'Traceback' not in controller_output + plant_output


def test_bad_parameter_file_exit_2(tmp_path):
    """Both executables stop with exit code 2 and one line naming the parameter."""
    text = open(os.path.join(ROOT, 'config', 'itandroids_ss.yaml'), encoding='utf-8').read()
    path = tmp_path / 'bad.yaml'
    path.write_text(text.replace('gear_efficiency: 0.9', 'gear_efficiency: 1.2'))
    for executable in ('omni_plant', 'omni_controller'):
        started = time.monotonic()
        result = subprocess.run([os.path.join(BIN, executable), '--ros-args', '--params-file',
                                 str(path)], capture_output=True, text=True, timeout=60)
        assert result.returncode == 2
        expected = "parameter 'motor.gear_efficiency' must be in (0, 1] (got 1.2)"
        assert result.stderr.strip() == f'{executable}: error: {expected}'
        assert time.monotonic() - started < 30
