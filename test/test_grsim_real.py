"""
Against a real grSim, where one is on the PATH (``grsim`` or ``grSim``); skipped otherwise.

grSim runs headless (``-H``, Qt offscreen) with a temporary HOME whose ``.grsim.xml`` sends
vision to 127.0.0.1 and moves every port to a free one (so that it meets no other grSim on the
machine). Our plant (``omni_plant``, in real time) is driven 1 m forward by a speed loop in the
test on its ground_truth; the bridge sends the plant's twist to grSim's blue robot 0 (at
(-1.5, 1.12) facing +x, with a clear path); grSim's vision must see the robot move by that
distance within 10 %. ``../shared/tools/grsim/build.sh`` builds a grSim here.
"""

import math
import os
import shutil
import socket
import subprocess

from conftest import REPORT_CONFIG
from geometry_msgs.msg import PoseStamped
from msg_adapters import odometry_to_arrays, quaternion_to_yaw
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from ros_helpers import executor_with, ros_context, spin_until
from ssl_omni_sim.grsim.paths import relative_pose
from ssl_omni_sim.ros.grsim_bridge import GrsimBridgeNode
from ssl_omni_sim.ros.plant_node import OmniPlantNode
from std_msgs.msg import Float64MultiArray

GRSIM = shutil.which('grsim') or shutil.which('grSim')
pytestmark = [pytest.mark.ros,
              pytest.mark.skipif(GRSIM is None, reason='no grsim (or grSim) on the PATH; '
                                 '../shared/tools/grsim/build.sh builds one')]

#: The report's robot: forward currents turn wheels at 45..315 deg this way.
FORWARD_PATTERN = np.array([-1.0, -1.0, 1.0, 1.0])
DISTANCE = 1.0
SPEED = 0.5


def free_ports(count):
    """Return ``count`` UDP ports free on loopback now."""
    sockets = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(count)]
    for sock in sockets:
        sock.bind(('127.0.0.1', 0))
    ports = [sock.getsockname()[1] for sock in sockets]
    for sock in sockets:
        sock.close()
    return ports


GRSIM_XML = """<?xml version="1.0"?>
<VarXML>
  <Var name="Communication" type="list">
    <Var name="Vision multicast address" type="string">127.0.0.1</Var>
    <Var name="Vision multicast port" type="int">{vision}</Var>
    <Var name="Command listen port" type="int">{command}</Var>
    <Var name="Simulation control port" type="int">{control}</Var>
    <Var name="Blue team control port" type="int">{blue}</Var>
    <Var name="Yellow team control port" type="int">{yellow}</Var>
  </Var>
</VarXML>
"""


@pytest.fixture
def grsim(tmp_path):
    """Start grSim headless on free loopback ports; yield the ports by name."""
    names = ('vision', 'command', 'control', 'blue', 'yellow')
    ports = dict(zip(names, free_ports(len(names))))
    (tmp_path / '.grsim.xml').write_text(GRSIM_XML.format(**ports), encoding='utf-8')
    environment = dict(os.environ, HOME=str(tmp_path), QT_QPA_PLATFORM='offscreen')
    with open(tmp_path / 'grsim.log', 'wb') as log:
        process = subprocess.Popen([GRSIM, '-H'], env=environment, stdout=log,
                                   stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        yield ports
    finally:
        process.terminate()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


class Driver(Node):
    """A speed loop on the plant's ground_truth: 0.5 m/s forward until 1 m, then stop."""

    def __init__(self, **kwargs):
        super().__init__('grsim_real_driver', **kwargs)
        self.currents = self.create_publisher(Float64MultiArray, 'wheel_current_commands', 10)
        self.plant, self.vision = [], []
        # The newest state only: a speed loop on old samples overshoots.
        self.create_subscription(Odometry, 'ground_truth', self._on_truth, 1)
        self.create_subscription(PoseStamped, 'vision_pose', self.vision.append,
                                 qos_profile_sensor_data)
        self.driving = False
        self.origin = 0.0

    def _on_truth(self, msg):
        pose, twist = odometry_to_arrays(msg)
        self.plant.append(pose)
        # 0.5 m/s until the braking distance (at ~4 m/s^2) is left, then 0.
        travelled = pose[0] - self.origin
        target = SPEED if self.driving and travelled < DISTANCE - SPEED ** 2 / 8.0 else 0.0
        current = float(np.clip(10.0 * (target - twist[0]), -3.0, 3.0))
        self.currents.publish(Float64MultiArray(data=(current * FORWARD_PATTERN).tolist()))


def vision_pose(msg):
    """Return [x, y, psi] of a PoseStamped."""
    return (msg.pose.position.x, msg.pose.position.y, quaternion_to_yaw(msg.pose.orientation))


def test_grsim_sees_the_robot_drive_the_plants_metre(grsim):
    """Our plant drives 1 m; grSim's vision sees its robot move that far within 10 %."""
    with ros_context() as context:
        plant = OmniPlantNode(context=context, cli_args=[
            '--ros-args', '--params-file', REPORT_CONFIG, '-p', 'plant.real_time_factor:=1.0',
            '-p', 'plant.command_timeout:=0.5'])
        bridge = GrsimBridgeNode(context=context, cli_args=[
            '--ros-args', '-p', 'grsim.vision_address:=127.0.0.1',
            '-p', f'grsim.vision_port:={grsim["vision"]}',
            '-p', f'grsim.command_port:={grsim["command"]}',
            '-p', f'grsim.blue_control_port:={grsim["blue"]}',
            '-p', f'grsim.yellow_control_port:={grsim["yellow"]}'])
        driver = Driver(context=context)
        with executor_with(context, plant, bridge, driver) as executor:
            assert spin_until(executor, lambda: len(driver.vision) > 10, timeout=20.0), \
                'no vision from grSim'
            start = vision_pose(driver.vision[-1])
            assert math.hypot(start[0] + 1.5, start[1] - 1.12) < 0.05, start
            plant_start = driver.plant[-1]
            driver.origin, driver.driving = plant_start[0], True
            assert spin_until(executor, lambda: driver.plant[-1][0] - plant_start[0] >=
                              DISTANCE - 0.05, timeout=15.0), (driver.plant[-1], plant_start,
                                                               len(driver.plant))
            driver.driving = False
            spin_until(executor, lambda: False, timeout=1.5)    # both come to rest
            plant_moved = relative_pose(plant_start, driver.plant[-1])
            seen = relative_pose(start, vision_pose(driver.vision[-1]))
    print(f'plant moved {plant_moved}; grSim saw {seen}; paths {bridge.paths.distance:.4f} m')
    assert plant_moved[0] == pytest.approx(DISTANCE, rel=0.1)
    assert seen[0] == pytest.approx(DISTANCE, rel=0.1), (seen, plant_moved)
    assert abs(seen[1]) < 0.1 and abs(seen[2]) < 0.1
    assert bridge.paths.distance < 0.1
