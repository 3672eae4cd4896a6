"""paired_registration_node alone: a tracker's fiducials against a model (README, paired_registration_node's table).

    ros2 launch rbot_registration paired_registration_node.launch.py [measured_topic:=/tracker/fiducials]
        [model_topic:=/tracker/model_fiducials] [publish_tf:=true] [invert_tf:=true] [base_frame:=base_link]
        [params_file:=my_tracker.yaml]
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

from rbot_msgs_py.dds_defaults import shipped_dds_actions


def generate_launch_description() -> LaunchDescription:
    arg = LaunchConfiguration
    return LaunchDescription([
        *shipped_dds_actions(),  # rbot's Fast DDS profile unless you chose yours (docs/dds.md)
        DeclareLaunchArgument("params_file", description="paired_registration_node's ROS 2 params file",
                              default_value=PathJoinSubstitution([FindPackageShare("rbot_registration"), "config",
                                                                  "paired_registration_node.yaml"])),
        DeclareLaunchArgument("measured_topic", default_value="/tracker/fiducials",
                              description="measured fiducials in (PoseArray)"),
        DeclareLaunchArgument("model_topic", default_value="/tracker/model_fiducials",
                              description="latched model fiducials in (PoseArray)"),
        DeclareLaunchArgument("publish_tf", default_value="false", description="broadcast the result on /tf"),
        DeclareLaunchArgument("invert_tf", default_value="false",
                              description="true: publish measurement frame (or base_frame) -> model, the inverse"),
        DeclareLaunchArgument("base_frame", default_value="", description="give the pose of this frame instead"),
        Node(package="rbot_registration", executable="paired_registration_node", name="paired_registration_node",
             respawn=True, respawn_delay=1.0,  # a crashed node comes back (tests/reliability)
             output="screen",
             parameters=[arg("params_file"), {
                 "publish_tf": ParameterValue(arg("publish_tf"), value_type=bool),
                 "invert_tf": ParameterValue(arg("invert_tf"), value_type=bool),
                 "base_frame": ParameterValue(arg("base_frame"), value_type=str),
             }],
             remappings=[("~/measured", arg("measured_topic")), ("~/model", arg("model_topic"))]),
    ])
