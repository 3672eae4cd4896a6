<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rbot_calibration</name>
  <version>0.1.0</version>
  <description>Hand-eye (AX = XB) and robot-world-hand-eye (AX = YB) calibration with honest accuracy figures.</description>
  <maintainer email="rbot@example.com">rbot maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>rbot_geometry</exec_depend>
  <exec_depend>rbot_kinematics</exec_depend>
  <exec_depend>rbot_msgs_py</exec_depend>
  <exec_depend>rbot_registration</exec_depend>
  <exec_depend>rbot_bag</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <!-- the launch files (ros2 launch) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <!-- test only, pip: opencv-python-headless (the reference for calibrateHandEye / calibrateRobotWorldHandEye) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
