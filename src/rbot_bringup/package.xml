<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rbot_bringup</name>
  <version>0.1.0</version>
  <description>rbot-bringup: every rbot node composed in one process from one params file (and the launch files).</description>
  <maintainer email="rbot@example.com">rbot maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages this package imports -->
  <exec_depend>rclpy</exec_depend>
  <!-- rbot packages -->
  <exec_depend>rbot_kinematics</exec_depend>
  <exec_depend>rbot_msgs_py</exec_depend>
  <exec_depend>rbot_registration</exec_depend>
  <exec_depend>rbot_sim</exec_depend>  <!-- bringup.launch.py sim:=true -->
  <!-- Python packages by rosdep key -->
  <exec_depend>python3-yaml</exec_depend>

  <!-- the launch files (ros2 launch) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
