<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rosbag2_interfaces</name>
  <!-- The Jazzy release whose interface definitions these equal (same fields, same RIHS01 hashes). -->
  <version>0.26.5</version>
  <description>rosbag2's player/recorder services and split events, built by rbot where no ROS 2 install provides them.</description>
  <maintainer email="rbot@example.com">rbot</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>builtin_interfaces</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
