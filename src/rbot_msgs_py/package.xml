<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rbot_msgs_py</name>
  <version>0.1.0</version>
  <description>Conversions between ROS 2 messages or files and numpy arrays, and the node plumbing every rbot node shares.</description>
  <maintainer email="rbot@example.com">rbot maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages this package imports -->
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>  <!-- dds_defaults: where the shipped profile is -->
  <exec_depend>launch</exec_depend>  <!-- dds_defaults.shipped_dds_actions, for the launch files -->
  <!-- rbot packages -->
  <exec_depend>rbot_geometry</exec_depend>
  <!-- Python packages by rosdep key; the -pip keys (plyfile) are pip-only -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-plyfile-pip</exec_depend>
  <!-- PCD: written by pypcd4, read with numpy and lzf (python-neo-lzf, which pypcd4 needs too) -->
  <!-- pip-only (no rosdep key): pypcd4 python-neo-lzf -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
