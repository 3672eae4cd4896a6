"""Localise a depth camera in a saved map: icp_node's scan-to-model tracking against a .ply/.pcd model, publishing
``map -> camera`` (or ``map -> base_frame``) on /tf and its pose with covariance, and recovering when tracking is
lost (docs/localization.md; KISS-ICP's users ask for it: #213, #406, #444, #475).

    ros2 launch rbot_registration localize.launch.py map_path:=/path/to/map.ply
        [initial_pose:='[x, y, z, roll, pitch, yaw]' or 16 values] [scan_topic:=/camera/depth/points]
        [map_frame:=map] [base_frame:=base_link] [recovery:=last_good|initial_guess] [lost_after:=5]
        [params_file:=my_localize.yaml]

Outputs (icp_node): ``/tf`` (``map_frame -> scan frame``, or ``-> base_frame``), ``/icp_node/pose``
(PoseWithCovarianceStamped), ``/icp_node/transform``, ``/diagnostics`` (tracking_state, recovery_source). Give a
new pose at any time on ``/icp_node/initialpose`` (RViz's "2D Pose Estimate" publishes ``/initialpose``: remap it).
"""
from typing import List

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
        DeclareLaunchArgument("params_file", description="icp_node's ROS 2 params file for localisation",
                              default_value=PathJoinSubstitution([FindPackageShare("rbot_registration"), "config",
                                                                  "localize.yaml"])),
        DeclareLaunchArgument("map_path", description="the saved map: a .pcd/.ply point cloud or .stl/.ply/.obj mesh"),
        DeclareLaunchArgument("initial_pose", default_value="[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
                              description="T_map_scan to start from (and to recover to with recovery:=initial_guess): "
                                          "[x, y, z, roll, pitch, yaw] (m, rad) or 16 values, row-major"),
        DeclareLaunchArgument("scan_topic", default_value="/camera/depth/points", description="PointCloud2 scans in"),
        DeclareLaunchArgument("map_frame", default_value="map", description="frame of the map (the parent on /tf)"),
        DeclareLaunchArgument("base_frame", default_value="",
                              description="empty: map -> the scan's frame; else map -> this frame (via /tf)"),
        DeclareLaunchArgument("recovery", default_value="last_good",
                              description="when lost: restart from last_good or from initial_guess"),
        DeclareLaunchArgument("lost_after", default_value="5", description="bad scans in a row that mean lost"),
        Node(package="rbot_registration", executable="icp_node", name="icp_node", output="screen",
             respawn=True, respawn_delay=1.0,  # a crashed node comes back (tests/reliability)
             parameters=[arg("params_file"), {
                 "model_path": ParameterValue(arg("map_path"), value_type=str),
                 "model_frame_id": ParameterValue(arg("map_frame"), value_type=str),
                 "initial_guess": ParameterValue(arg("initial_pose"), value_type=List[float]),
                 "base_frame": ParameterValue(arg("base_frame"), value_type=str),
                 "recovery": ParameterValue(arg("recovery"), value_type=str),
                 "lost_after": ParameterValue(arg("lost_after"), value_type=int),
             }],
             remappings=[("~/scan", arg("scan_topic"))]),
    ])
