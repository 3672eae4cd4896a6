<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rbot_sim</name>
  <version>0.1.0</version>
  <description>rbot-sim and the demo nodes: sensor data with a known ground truth, published over real topics.</description>
  <maintainer email="rbot@example.com">rbot maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages this package imports -->
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <!-- rbot packages -->
  <exec_depend>rbot_geometry</exec_depend>
  <exec_depend>rbot_kinematics</exec_depend>
  <exec_depend>rbot_msgs_py</exec_depend>
  <!-- Python packages by rosdep key; the -pip keys (trimesh) are pip-only -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-trimesh-pip</exec_depend>

  <!-- the launch files (ros2 launch) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
