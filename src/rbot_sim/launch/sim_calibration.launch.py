"""rbot-sim-calibration: the simulated hand-eye calibration scenario (arm, tracker, marker) over real topics.

    ros2 launch rbot_sim sim_calibration.launch.py [seed:=7] [stations:=16] [truth_path:=/tmp/truth.json]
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
        DeclareLaunchArgument("seed", default_value="7", description="seed of the scenario and the noise"),
        DeclareLaunchArgument("stations", default_value="16", description="stations the arm visits"),
        DeclareLaunchArgument("truth_path", default_value="", description="truth JSON written on exit"),
        Node(package="rbot_sim", executable="rbot-sim-calibration", output="screen",
             parameters=[{"seed": ParameterValue(arg("seed"), value_type=int),
                          "stations": ParameterValue(arg("stations"), value_type=int),
                          "truth_path": ParameterValue(arg("truth_path"), value_type=str)}]),
    ])
