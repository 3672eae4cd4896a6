"""icp_node alone: ICP of every depth scan against a model (README, icp_node's table).

    ros2 launch rbot_registration icp_node.launch.py model_path:=/path/to/model.pcd [scan_topic:=/camera/points]
        [model_topic:=/camera/depth/model_points] [publish_tf:=true] [invert_tf:=true] [base_frame:=base_link]
        [params_file:=my_icp.yaml]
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
        DeclareLaunchArgument("params_file", description="icp_node's ROS 2 params file",
                              default_value=PathJoinSubstitution([FindPackageShare("rbot_registration"), "config",
                                                                  "icp_node.yaml"])),
        DeclareLaunchArgument("model_path", default_value="",
                              description="model .pcd/.ply cloud or .stl/.ply/.obj mesh; empty: the latched ~/model"),
        DeclareLaunchArgument("scan_topic", default_value="/camera/depth/points", description="PointCloud2 scans in"),
        DeclareLaunchArgument("model_topic", default_value="/camera/depth/model_points",
                              description="latched model PointCloud2 in, used while model_path is empty"),
        DeclareLaunchArgument("publish_tf", default_value="false", description="broadcast the result on /tf"),
        DeclareLaunchArgument("invert_tf", default_value="false",
                              description="true: publish scan frame (or base_frame) -> model, the inverse"),
        DeclareLaunchArgument("base_frame", default_value="", description="give the pose of this frame instead"),
        Node(package="rbot_registration", executable="icp_node", name="icp_node", output="screen",
             respawn=True, respawn_delay=1.0,  # a crashed node comes back (tests/reliability)
             parameters=[arg("params_file"), {
                 "model_path": ParameterValue(arg("model_path"), value_type=str),
                 "publish_tf": ParameterValue(arg("publish_tf"), value_type=bool),
                 "invert_tf": ParameterValue(arg("invert_tf"), value_type=bool),
                 "base_frame": ParameterValue(arg("base_frame"), value_type=str),
             }],
             remappings=[("~/scan", arg("scan_topic")), ("~/model", arg("model_topic"))]),
    ])
