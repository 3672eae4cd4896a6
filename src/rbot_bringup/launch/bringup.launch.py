"""The composed bringup: fk_node, paired_registration_node and icp_node in one process (rbot-bringup), from one
params file (README, rbot-bringup).

    ros2 launch rbot_bringup bringup.launch.py [params_file:=my_robot.yaml] [nodes:=fk_node,icp_node]
        [sim:=true]

``sim:=true`` also starts rbot-sim, so the bringup has joint states, tracker fiducials and depth scans to answer.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from rbot_msgs_py.dds_defaults import shipped_dds_actions


def generate_launch_description() -> LaunchDescription:
    arg = LaunchConfiguration
    return LaunchDescription([
        *shipped_dds_actions(),  # rbot's Fast DDS profile unless you chose yours (docs/dds.md)
        DeclareLaunchArgument("params_file", description="one ROS 2 params file for every node",
                              default_value=PathJoinSubstitution([FindPackageShare("rbot_bringup"), "config",
                                                                  "rbot_bringup.yaml"])),
        DeclareLaunchArgument("nodes", default_value="fk_node,paired_registration_node,icp_node",
                              description="comma-separated nodes to compose"),
        DeclareLaunchArgument("sim", default_value="false", description="also start rbot-sim"),
        # no name=: a __node remap would rename every node of the composed process
        Node(package="rbot_bringup", executable="rbot-bringup", output="screen",
             respawn=True, respawn_delay=1.0,  # a crashed node comes back (tests/reliability)
             arguments=[arg("params_file"), "--nodes", arg("nodes")]),
        Node(package="rbot_sim", executable="rbot-sim", name="rbot_sim", output="screen",
             condition=IfCondition(arg("sim"))),
    ])
