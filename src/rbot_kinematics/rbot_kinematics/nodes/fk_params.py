"""fk_node's parameters, each with its description, range and check (the README's fk_node table and
docs/fk_node.md list them): where the robot comes from and how /tf is sent (robot_state_publisher's), then the
joint sources (:mod:`rbot_kinematics.nodes.fk_sources`)."""
from __future__ import annotations

from rclpy.parameter import Parameter

from rbot_kinematics.nodes.fk_sources import SOURCE_QOS, check_constants, check_names, check_qos, check_topics
from rbot_msgs_py.node_utils import Parameters

__all__ = ["MODEL_KEYS", "TWIST_FRAMES", "declare_parameters"]

TWIST_FRAMES = ("body", "space")
#: The parameters a change of which rebuilds the robot (and is checked by loading it first).
MODEL_KEYS = ("robot_description", "model_path", "base_frame", "tip_frame", "frame_prefix", "exclude_joints")


def declare_parameters(p: Parameters) -> None:
    _declare_model(p)
    _declare_sources(p)


def _declare_model(p: Parameters) -> None:
    """Where the robot comes from, its chain, and how /tf is sent (robot_state_publisher's parameters)."""
    p.declare("robot_description", "", "URDF of the robot (robot_state_publisher's parameter); wins over "
              "model_path. With both empty the node waits for the latched robot_description topic.")
    p.declare("model_path", "", "Robot model file: a .urdf, a .yaml chain in rbot's POE format, or 'ur5e' "
              "(the shipped UR5e chain). Only a URDF gives /tf.")
    p.declare("base_frame", "", "Base frame of the chain outputs (empty: the URDF's root / the model's). A "
              "URDF without this chain is still served on /tf, with the chain outputs off.")
    p.declare("tip_frame", "", "Tip frame of the chain outputs (empty: the URDF's only leaf; a branching tree "
              "without tip_frame has no chain outputs, /tf still works).")
    p.declare("frame_prefix", "", "Prepended to every frame id this node publishes (robot_state_publisher's "
              "frame_prefix); joint names are not prefixed.")
    p.declare("publish_frequency", 20.0, "Hz, robot_state_publisher's: the most often /tf is sent for a joint, "
              "judged by the JointStates' stamps. 0: every JointState.", floating_range=(0.0, 1000.0))
    p.declare("ignore_timestamp", False, "robot_state_publisher's: send /tf for every JointState, whatever "
              "publish_frequency and the stamps say.")
    p.declare("twist_frame", "body", "Frame of ~/ee_twist and ~/jacobian: body (tip frame, V_b = J_b q̇) or "
              "space (base frame, V_s = J_s q̇).", choices=TWIST_FRAMES)
    p.declare("qos_depth", 1000, "Queue depth of each joint source, of /tf and of the chain outputs: a burst "
              "of this many is absorbed.", read_only=True, integer_range=(1, 100000))
    p.declare("max_description_bytes", 4 << 20, "Largest robot_description accepted (bytes of the URDF); a "
              "longer one is refused before it is parsed.", read_only=True, integer_range=(1024, 256 << 20))


def _declare_sources(p: Parameters) -> None:
    """Which topics give the joints, which joints are constant, which are not ours to publish (fk_sources)."""
    p.declare("source_list", ["joint_states"], "JointState topics merged (joint_state_publisher's name): the "
              "newest value of each joint, whichever topic sent it; /tf is stamped per message.",
              read_only=True, check=check_topics)
    p.declare("source_qos", ["sensor_data"], "QoS of each source_list topic (one entry for all, or one per "
              "topic): " + ", ".join(SOURCE_QOS) + ".", read_only=True, check=check_qos)
    p.declare("constant_positions", Parameter.Type.STRING_ARRAY, "'joint=position' (rad or m) for joints no "
              "topic publishes (a passive wheel, a locked axis): on /tf with every JointState, at 1 Hz "
              "without any; a topic that publishes the joint wins.", check=check_constants)
    p.declare("exclude_joints", Parameter.Type.STRING_ARRAY, "Joints whose transforms fk_node does not "
              "publish on /tf or /tf_static (another node owns them); the chain outputs still use them.",
              check=check_names)
