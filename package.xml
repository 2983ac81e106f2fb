<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ssl_omni_control</name>
  <version>0.1.0</version>
  <description>
    Model, simulated plant and controllers of a four-wheel omnidirectional RoboCup Small Size
    League robot, after the ITAndroids Small Size dynamics report.
  </description>
  <maintainer email="ssl-omni-control@example.org">ssl_omni_control developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- The grSim bridge's generated protobuf code needs protobuf 6.31.1 or newer; where the
       distribution's python3-protobuf is older (Ubuntu 24.04: 3.21), pip install
       protobuf==6.33.6 (README, "With grSim"). -->
  <exec_depend>python3-protobuf</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
