"""rbot-sim: the simulated tracker, depth camera and arm with a known ground truth (README, rbot-sim's table).

    ros2 launch rbot_sim sim.launch.py [duration:=30.0] [seed:=7] [truth_path:=/tmp/truth.json]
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
        DeclareLaunchArgument("duration", default_value="0.0", description="simulated seconds (0: until stopped)"),
        DeclareLaunchArgument("seed", default_value="7", description="seed of the model, trajectories and noise"),
        DeclareLaunchArgument("truth_path", default_value="", description="ground-truth JSON written on exit"),
        Node(package="rbot_sim", executable="rbot-sim", name="rbot_sim", output="screen",
             parameters=[{
                 "duration": ParameterValue(arg("duration"), value_type=float),
                 "seed": ParameterValue(arg("seed"), value_type=int),
                 "truth_path": ParameterValue(arg("truth_path"), value_type=str),
             }]),
    ])
