"""handeye_node alone: hand-eye calibration from live topics (README, handeye_node's table).

    ros2 launch rbot_calibration handeye_node.launch.py [setup:=eye_to_hand|eye_in_hand] [method:=park]
        [publish_tf_static:=true]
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
        DeclareLaunchArgument("setup", default_value="eye_to_hand", description="eye_to_hand or eye_in_hand"),
        DeclareLaunchArgument("method", default_value="park", description="closed form that starts the refinement"),
        DeclareLaunchArgument("publish_tf_static", default_value="false",
                              description="publish the estimate on /tf_static"),
        Node(package="rbot_calibration", executable="handeye_node", name="handeye_node", output="screen",
             respawn=True, respawn_delay=1.0,  # a crashed node comes back (tests/reliability)
             parameters=[{"setup": ParameterValue(arg("setup"), value_type=str),
                          "method": ParameterValue(arg("method"), value_type=str),
                          "publish_tf_static": ParameterValue(arg("publish_tf_static"), value_type=bool)}]),
    ])
