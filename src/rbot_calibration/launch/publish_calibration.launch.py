"""A saved hand-eye calibration on /tf_static (calibration_publisher).

    ros2 launch rbot_calibration publish_calibration.launch.py calibration_file:=/path/to/cell.yaml [frame_prefix:=]
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from rbot_msgs_py.dds_defaults import shipped_dds_actions


def generate_launch_description() -> LaunchDescription:
    arg = LaunchConfiguration
    return LaunchDescription([
        *shipped_dds_actions(),  # rbot's Fast DDS profile unless you chose yours (docs/dds.md)
        DeclareLaunchArgument("calibration_file", description="YAML from rbot-handeye --out or handeye_node ~/save"),
        DeclareLaunchArgument("frame_prefix", default_value="", description="prepended to every frame name"),
        Node(package="rbot_calibration", executable="calibration_publisher", name="calibration_publisher",
             respawn=True, respawn_delay=1.0,  # a crashed node comes back (tests/reliability)
             output="screen",
             parameters=[{"calibration_file": ParameterValue(arg("calibration_file"), value_type=str),
                          "frame_prefix": ParameterValue(arg("frame_prefix"), value_type=str)}]),
    ])
