<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rbot_testing</name>
  <version>0.1.0</version>
  <description>A kit for topic-level tests of ROS 2 nodes: bag playback once the subscribers are there, collectors, truth comparison in degrees and millimetres, pytest fixtures with an isolated ROS_DOMAIN_ID, a launch action that plays a bag.</description>
  <maintainer email="rbot@example.com">rbot maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages this package imports (launch only in rbot_testing.launch) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <!-- rbot packages -->
  <exec_depend>rbot_bag</exec_depend>
  <exec_depend>rbot_msgs_py</exec_depend>
  <!-- Python packages by rosdep key -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-pytest</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
