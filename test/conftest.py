"""Test-wide set-up: a private DDS domain and a writable ROS log folder per test process."""

import os
import tempfile

# Before anything imports rclpy: each pytest process gets its own ROS_DOMAIN_ID and stays on
# this machine, so parallel runs never talk to each other, and rclpy can log without HOME.
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
if not os.environ.get('ROS_LOG_DIR'):
    os.environ['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='ssl_omni_ros_log_')
