<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rbot_bag</name>
  <version>0.1.0</version>
  <description>rbot-bag: record, play, inspect and reindex rosbag2 (mcap) bags (tests replay them with rbot_testing).</description>
  <maintainer email="rbot@example.com">rbot maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages this package imports -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosbag2_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <!-- Python packages by rosdep key; the -pip keys (rosbags) are pip-only -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- pip-only (no rosdep key): backports.zstd lz4 mcap -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
