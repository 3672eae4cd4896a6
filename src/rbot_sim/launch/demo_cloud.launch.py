"""The cloud demo pair: cloud_publisher_node publishes a point file as PointCloud2, cloud_summary_node reads it.

    ros2 launch rbot_sim demo_cloud.launch.py path:=/path/to/scan.pcd [topic:=cloud] [rate_hz:=2.0]
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from rbot_msgs_py.dds_defaults import shipped_dds_actions


def generate_launch_description() -> LaunchDescription:
    arg = LaunchConfiguration
    topic = ParameterValue(arg("topic"), value_type=str)
    return LaunchDescription([
        *shipped_dds_actions(),  # rbot's Fast DDS profile unless you chose yours (docs/dds.md)
        DeclareLaunchArgument("path", description="point file to publish (.pcd, .ply, .csv)"),
        DeclareLaunchArgument("topic", default_value="cloud", description="PointCloud2 topic between the two"),
        DeclareLaunchArgument("rate_hz", default_value="2.0", description="publishing rate"),
        Node(package="rbot_sim", executable="cloud_publisher_node", name="cloud_publisher", output="screen",
             parameters=[{"path": ParameterValue(arg("path"), value_type=str), "topic": topic,
                          "rate_hz": ParameterValue(arg("rate_hz"), value_type=float)}]),
        Node(package="rbot_sim", executable="cloud_summary_node", name="cloud_summary", output="screen",
             parameters=[{"topic": topic}]),
    ])
