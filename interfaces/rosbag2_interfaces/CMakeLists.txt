# rosbag2_interfaces built from the PyPI rosidl/ament_cmake wheels, for hosts without /opt/ros/jazzy
# (tools/build_interfaces.sh).
cmake_minimum_required(VERSION 3.16)
project(rosbag2_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  msg/ReadSplitEvent.msg
  msg/WriteSplitEvent.msg
  srv/Burst.srv
  srv/GetRate.srv
  srv/IsPaused.srv
  srv/Pause.srv
  srv/Play.srv
  srv/PlayNext.srv
  srv/Resume.srv
  srv/Seek.srv
  srv/SetRate.srv
  srv/Snapshot.srv
  srv/SplitBagfile.srv
  srv/Stop.srv
  srv/TogglePaused.srv
  DEPENDENCIES builtin_interfaces
)
ament_export_dependencies(rosidl_default_runtime)
ament_package()
