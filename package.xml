<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>delay_control</name>
  <version>0.1.0</version>
  <description>
    Predictor-based input-delay compensation for robot arms (Sharma, Bhasin, Wang, Dixon,
    Automatica 2011): PID+CTR and PD+CTR beside traditional PID and PD, a simulated two-link
    direct-drive arm, an input-delay relay, MCAP recording and offline analysis.
  </description>
  <maintainer email="delay_control@example.com">delay_control maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosidl_runtime_py</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- Not in rosdep's base keys: install with pip (see README). -->
  <!-- mcap, rosbags, zstandard (the bag extra); optional numba (python3-numba) speeds up the offline sweeps. -->
  <exec_depend>python3-numba</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
