"""fk_node alone: forward kinematics and the robot's frames from joint states (README, fk_node's table).

    ros2 launch rbot_kinematics fk_node.launch.py [model_path:=ur5e|/path/robot.urdf|topic] [params_file:=my_fk.yaml]

With ``model_path:=topic`` (and no ``robot_description`` in the params file) fk_node takes the URDF from the
latched ``/robot_description`` topic, as robot_state_publisher's listeners do: ``ros2 launch`` refuses an empty
value (``model_path:=`` is malformed, and ``model_path:=''`` passes the two quotes), so the empty string the
node's parameter takes for that cannot be typed.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

from rbot_msgs_py.dds_defaults import shipped_dds_actions

FROM_TOPIC = "topic"  # model_path:=topic -> the node's model_path '' (the URDF from /robot_description)


def _fk_node(context) -> list[Node]:
    arg = LaunchConfiguration
    model = arg("model_path").perform(context)
    return [Node(package="rbot_kinematics", executable="fk_node", name="fk_node", output="screen",
                 respawn=True, respawn_delay=1.0,  # a crashed node comes back (tests/reliability)
                 parameters=[arg("params_file"),
                             {"model_path": ParameterValue("" if model == FROM_TOPIC else model, value_type=str)}],
                 remappings=[("joint_states", arg("joint_states_topic"))])]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        *shipped_dds_actions(),  # rbot's Fast DDS profile unless you chose yours (docs/dds.md)
        DeclareLaunchArgument("params_file", description="fk_node's ROS 2 params file",
                              default_value=PathJoinSubstitution([FindPackageShare("rbot_kinematics"), "config",
                                                                  "fk_node.yaml"])),
        DeclareLaunchArgument("model_path", default_value="ur5e",
                              description="a .urdf, a .yaml in rbot's POE format, a built-in model name, or "
                                          "'topic': the URDF from the latched /robot_description topic"),
        DeclareLaunchArgument("joint_states_topic", default_value="joint_states", description="JointState in"),
        OpaqueFunction(function=_fk_node),
    ])
