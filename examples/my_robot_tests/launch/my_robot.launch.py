"""The stack under test: here rbot's paired_registration_node, named and wired as "your" robot names it.

    ros2 launch launch/my_robot.launch.py

Put your own nodes here. The tests in ../test start this file as it is, play a bag into it and check what comes out.
"""
from launch import LaunchDescription
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        Node(package="rbot_registration", executable="paired_registration_node", name="registration",
             output="screen",
             parameters=[{"fle": 0.000433}],  # the tracker's localisation error, m RMS: its datasheet's figure
             remappings=[("~/measured", "/tracker/fiducials"), ("~/model", "/tracker/model_fiducials")]),
    ])
