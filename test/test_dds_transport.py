"""
The nodes' DDS transport on one machine: UDP on loopback, no shared memory, still heard.

Under ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` rmw_fastrtps of Jazzy gives every
participant Fast DDS's shared-memory transport, and a peer SIGKILLed while it held its port's
mutex stalled a survivor's publishing 1-3 s (README "Reliability"). The nodes serve LOCALHOST
with their loopback profile instead (``choose_dds_profile``). Shown here, on a plant started
as a user starts it (LOCALHOST, no profile file):

- it maps no Fast DDS shared-memory segment (``/dev/shm/fastrtps_*``), runs no
  shared-memory thread, and each of its UDP sockets is bound to 127.0.0.1 (nothing reaches or
  listens on another interface);
- a plain rclpy process on LOCALHOST, as ``ros2 topic echo`` would be (rmw's own transports,
  shared memory included), hears its ``wheel_states`` and is heard by it: the currents it
  publishes on ``wheel_current_commands`` come back as the plant's applied ``effort``.

The plain process maps Fast DDS's shared memory itself, which shows that the check of the
plant would see a mapping if there were one.
"""

import json
import os
import subprocess
import sys

from process_helpers import config_path, discovery_environment, NodeProcess
import pytest

pytestmark = pytest.mark.ros

CONFIG = config_path('itandroids_ss.yaml')
#: The current the plain process commands on every wheel [A] (below motor.max_current).
CURRENT = 0.5
#: Start-up and discovery on a loaded 2-core machine [s].
TIMEOUT = 40.0

#: A plain LOCALHOST participant: publishes currents, reads wheel_states, prints a summary.
LISTENER = """
import json, os, sys, time
import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

rclpy.init()
node = rclpy.create_node('plain_localhost_listener')
seen = {'states': 0, 'largest_effort': 0.0}

def on_state(msg):
    seen['states'] += 1
    seen['largest_effort'] = max([seen['largest_effort']] + [abs(e) for e in msg.effort])

node.create_subscription(JointState, 'wheel_states', on_state, qos_profile_sensor_data)
publisher = node.create_publisher(Float64MultiArray, 'wheel_current_commands', 10)
node.create_timer(0.01, lambda: publisher.publish(Float64MultiArray(data=[%(current)r] * 4)))
deadline = time.monotonic() + %(timeout)r
while time.monotonic() < deadline and not (
        seen['states'] > 100 and seen['largest_effort'] >= %(current)r * 0.99):
    rclpy.spin_once(node, timeout_sec=0.05)
with open('/proc/self/maps') as maps:
    seen['own_shared_memory'] = any('/dev/shm/fastrtps_' in line for line in maps)
print(json.dumps(seen))
node.destroy_node()
rclpy.try_shutdown()
"""


def _udp_addresses(pid: int) -> list:
    """Return the local addresses (hex, as /proc/net/udp gives them) of a process's UDP sockets."""
    inodes = set()
    for fd in os.listdir(f'/proc/{pid}/fd'):
        try:
            target = os.readlink(f'/proc/{pid}/fd/{fd}')
        except OSError:
            continue
        if target.startswith('socket:['):
            inodes.add(target[len('socket:['):-1])
    addresses = []
    with open(f'/proc/{pid}/net/udp') as table:
        for line in list(table)[1:]:
            fields = line.split()
            if fields[9] in inodes:
                addresses.append(fields[1].split(':')[0])
    return addresses


def _threads(pid: int) -> list:
    names = []
    for task in os.listdir(f'/proc/{pid}/task'):
        with open(f'/proc/{pid}/task/{task}/comm') as comm:
            names.append(comm.read().strip())
    return names


def test_localhost_node_uses_loopback_udp_and_talks_to_plain_localhost_processes():
    """A plant on LOCALHOST: no shared memory, UDP on 127.0.0.1, heard both ways."""
    environ = discovery_environment('LOCALHOST')   # conftest removed ROS_STATIC_PEERS
    plant = NodeProcess('omni_plant', CONFIG, env=environ)
    try:
        assert plant.wait_for_output('loopback only', TIMEOUT), plant.output()[-2000:]
        listener = subprocess.run(
            [sys.executable, '-c', LISTENER % {'current': CURRENT, 'timeout': TIMEOUT}],
            env=environ, capture_output=True, text=True, timeout=TIMEOUT + 30)
        assert listener.returncode == 0, listener.stderr[-2000:]
        seen = json.loads(listener.stdout.strip().splitlines()[-1])
        assert plant.alive(), plant.output()[-2000:]
        with open(f'/proc/{plant.pid}/maps') as maps:
            shared = [line.split()[-1] for line in maps if '/dev/shm/fastrtps_' in line]
        threads = _threads(plant.pid)
        addresses = _udp_addresses(plant.pid)
    finally:
        output = plant.stop()
    assert seen['states'] > 100, seen
    assert seen['largest_effort'] == pytest.approx(CURRENT, rel=1e-9), seen
    assert seen['own_shared_memory'], 'the plain LOCALHOST process should map shared memory'
    assert shared == [], shared
    assert not [name for name in threads if 'shm' in name.lower()], threads
    assert addresses and set(addresses) == {'0100007F'}, addresses   # 127.0.0.1
    assert 'Traceback' not in output, output[-4000:]
