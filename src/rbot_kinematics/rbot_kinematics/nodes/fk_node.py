"""fk_node: robot_state_publisher's job on the whole URDF tree, plus the chain's pose, twist and Jacobian.

The story: declare parameters, build the robot from ``robot_description`` (URDF text), ``model_path`` (a URDF
file, a YAML chain or ``ur5e``) or, when both are empty, the latched ``robot_description`` topic; merge every
JointState of the ``source_list`` topics (default ``joint_states``; each with its ``source_qos``; split publishers
are fine), newest value per joint, with ``constant_positions`` for joints no topic publishes; publish what
somebody listens to (never the joints in ``exclude_joints``):

- ``/tf``          tf2_msgs/TFMessage, for the moving joints a JointState names (revolute, continuous, prismatic,
  and the mimic joints that follow them), ``parent link <- child link``, stamped with the JointState's stamp;
- ``/tf_static``   every fixed joint once per model (transient local, depth 1, stamped when published);
- ``robot_description`` (latched std_msgs/String) the URDF, when it came from a parameter or a file;
- ``~/ee_pose``    geometry_msgs/PoseStamped, ``T_base_tip`` of the chain ``base_frame -> tip_frame``;
- ``~/link_poses`` tf2_msgs/TFMessage, ``T_base_frame`` of every chain frame (base first, tip last); each
  transform names its frame in ``child_frame_id`` (``header.frame_id`` = the base frame);
- ``~/ee_twist``   geometry_msgs/TwistStamped when the JointState carried velocities: ``twist_frame = body``
  gives ``V_b = J_b q̇`` in the tip frame, ``space`` gives ``V_s = J_s q̇`` in the base frame;
- ``~/jacobian``   std_msgs/Float64MultiArray, the (6, n) Jacobian of the same ``twist_frame``, row-major, rows
  ``[wx, wy, wz, vx, vy, vz]``, columns the chain's joints (the labels say so).

As in robot_state_publisher: ``publish_frequency`` (Hz, default 20) caps /tf by the JointStates' stamps (a message
is broadcast when its stamp is at least 1/f after the last broadcast of its joints); ``ignore_timestamp`` broadcasts
every JointState; ``frame_prefix`` prefixes every frame id; joints a JointState does not name keep their last
transform on /tf (they are not re-sent); floating and planar joints are left out with one warning; a JointState
whose positions do not match its names is ignored.

Where fk_node differs from robot_state_publisher (Jazzy, 3.3):
- an empty ``robot_description`` is allowed: the node then takes ``model_path`` or the latched topic (rsp refuses
  to start); the topic is republished only when the URDF came from a parameter or a file;
- ``publish_frequency = 0`` sends every JointState (rsp divides by it); the interval is exact, not whole ms;
- stamps that go backwards (a bag played again) send /tf at once (rsp resets only when its clock goes back);
- planar joints are skipped like floating ones (rsp publishes them as fixed on /tf_static, through kdl_parser),
  with one warning (rsp: a debug line);
- a JointState that names a mimic joint does not move it: mimic joints always follow their source;
- NaN/inf values and duplicate names are rejected too, with an ERROR diagnostic (rsp: length mismatch only);
- /tf_static is sent again when ``frame_prefix`` changes (rsp: only for a new robot_description).

The chain outputs answer every JointState once every chain joint is known. A URDF without the chain
``base_frame -> tip_frame`` (the launch's UR defaults on another robot) is still served on /tf and /tf_static, as by
robot_state_publisher: one WARN log line and a 1 Hz WARN on /diagnostics say the chain outputs are off; a
``base_frame``/``tip_frame`` set at runtime that is not a link of the tree is refused. Bad input (NaN, length mismatch,
duplicate names, names without positions, a robot_description that is too large, too deep or has no joints) is
rejected with one throttled log line and an ERROR diagnostic; the node waits for the next message.
"""
from __future__ import annotations

import threading
import time

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import NameValidationException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from tf2_msgs.msg import TFMessage

from rbot_kinematics.errors import KinematicsError
from rbot_kinematics.model import RobotModel
from rbot_kinematics.nodes.fk_outputs import DescriptionRefused, jacobian_msg
from rbot_kinematics.nodes.fk_params import MODEL_KEYS, declare_parameters
from rbot_kinematics.nodes.fk_robot import Robot, build_robot
from rbot_kinematics.nodes.fk_sources import (
    ConstantJoints,
    UnknownNames,
    names,
    parse_constants,
    source_profiles,
)
from rbot_kinematics.poe import jacobian_body, jacobian_space, poses_all
from rbot_msgs_py.joint_state import JointStateError, JointStateMerger
from rbot_msgs_py.lateness import Lateness
from rbot_msgs_py.node_utils import (
    LATCHED_QOS,
    OK,
    TF_QOS,
    WARN,
    Diagnostics,
    NodeConfigError,
    Parameters,
    run_node,
)
from rbot_msgs_py.own_thread import OwnThreadSubscription
from rbot_msgs_py.time import ns_to_time

__all__ = ["FkNode", "main"]

#: tf2_ros's StaticBroadcasterQoS: one latched message holds every fixed transform.
TF_STATIC_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Serialized std_msgs/String: a 4-byte CDR encapsulation header, a uint32 length, the text and its NUL.
CDR_STRING_OVERHEAD = 9
LISTENERS_PERIOD_NS = 20_000_000  # an output's subscribers are counted at most every 20 ms


class FkNode(Node):
    """robot_state_publisher's /tf and /tf_static for a URDF tree, and FK of one chain; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__("fk_node", **kwargs)
        self._lock = threading.Lock()
        self._params = Parameters(self, cross_check=self._check, on_change=self._apply)
        declare_parameters(self._params)
        self._robot: Robot | None = None
        self._next: Robot | None = None
        self._topic_urdf = ""  # the last robot_description taken from the topic
        self._merger: JointStateMerger | None = None
        self._constants = ConstantJoints(self.get_logger(), self._value("constant_positions"))
        self._unknown = UnknownNames(self.get_logger())
        self._last_tf = np.zeros(0, dtype=np.int64)  # per joint: stamp of its last /tf (publish_frequency)
        self._published = 0
        self._tf_rate = (self._params.value("publish_frequency"), self._params.value("ignore_timestamp"))
        self._make_outputs(self._params.value("qos_depth"))
        self._diag = Diagnostics(self, "forward kinematics")
        self._late = Lateness(self, self._params, default_ms=10.0, bounds="from a JointState's receipt to its "
                              "outputs published (/tf, ~/ee_pose, ~/link_poses, ~/ee_twist, ~/jacobian).")
        try:
            self._set_robot(self._build({}))
        except (KinematicsError, OSError) as exc:
            raise NodeConfigError(f"fk_node cannot load its robot model: {exc}") from None
        self._subscribe(self._params.value("qos_depth"))
        self._status_timer = self.create_timer(1.0, self._on_status)
        self._params.ready()
        self.get_logger().info("ready" + ("" if self._robot is not None else " (model: waiting for robot_description)"))

    def _make_outputs(self, depth: int) -> None:
        # No QoS event handlers on the outputs: each is one more entity that rclpy's executor walks for every
        # JointState, and a subscriber with incompatible QoS is reported on its own side.
        quiet = {"event_callbacks": PublisherEventCallbacks(use_default_callbacks=False)}
        # tf2's /tf QoS (reliable, volatile) with our outputs' depth instead of 100: a reliable writer whose queue
        # is full of samples a slow listener has not acknowledged blocks in publish, and so would the node.
        tf_qos = QoSProfile(history=TF_QOS.history, depth=depth, reliability=TF_QOS.reliability,
                            durability=TF_QOS.durability)
        self._pub_tf = self.create_publisher(TFMessage, "/tf", tf_qos, **quiet)
        self._pub_static = self.create_publisher(TFMessage, "/tf_static", TF_STATIC_PUB_QOS, **quiet)
        self._pub_desc = self.create_publisher(String, "robot_description", LATCHED_QOS, **quiet)
        self._pub_pose = self.create_publisher(PoseStamped, "~/ee_pose", depth, **quiet)
        self._pub_links = self.create_publisher(TFMessage, "~/link_poses", depth, **quiet)
        self._pub_twist = self.create_publisher(TwistStamped, "~/ee_twist", depth, **quiet)
        self._pub_jac = self.create_publisher(Float64MultiArray, "~/jacobian", depth, **quiet)
        self._outputs = {"tf": self._pub_tf, "pose": self._pub_pose, "links": self._pub_links,
                         "twist": self._pub_twist, "jac": self._pub_jac}
        self._listened_at = -LISTENERS_PERIOD_NS
        self._listening: dict[str, bool] = {}

    def _subscribe(self, depth: int) -> None:
        """Each joint source on a thread and wait set of its own: the executor's per-wake-up cost would be most of
        the node's time at 1 kHz (rbot_msgs_py.own_thread); _lock guards what they share with the executor."""
        topics = self._params.value("source_list")
        try:
            profiles = source_profiles(topics, self._params.value("source_qos"), depth)
            self._sources = [OwnThreadSubscription(self, JointState, t, self._on_joint_state, q,
                                                   name=f"fk_node {t}") for t, q in zip(topics, profiles)]
        except (ValueError, TypeError, NameValidationException) as exc:  # a bad topic name
            raise NodeConfigError(f"fk_node's source_list {list(topics)}: {exc}") from None
        # Raw: the serialized size is checked before a Python string is made of it (issue 22: a hostile 10 MB
        # description cost one more copy of itself, as a str, before its length could be looked at).
        self._sub_desc = self.create_subscription(String, "robot_description", self._on_description, LATCHED_QOS,
                                                  raw=True)
        if self._robot is None:
            self.get_logger().info("no robot_description or model_path parameter: waiting for the "
                                   "latched robot_description topic")

    def destroy_node(self) -> None:
        for source in getattr(self, "_sources", ()):
            source.close()  # each source's thread stops before its subscription goes
        super().destroy_node()

    def _value(self, name: str):
        """A parameter's value; None for a string array declared without a default and not set (rclpy would
        raise)."""
        return self.get_parameter_or(name, Parameter(name, value=None)).value

    # ------------------------------------------------------------------------------------------- the robot
    def _build(self, changes: dict, topic_urdf: str = "") -> Robot | None:
        v = {k: changes.get(k, self._value(k)) for k in MODEL_KEYS}
        urdf = v["robot_description"] or topic_urdf
        return build_robot(urdf, v["model_path"] if not urdf else "", v["base_frame"], v["tip_frame"],
                           v["frame_prefix"], self._params.value("max_description_bytes"),
                           republish=bool(v["robot_description"] or v["model_path"]),
                           exclude=frozenset(names(v["exclude_joints"])))

    def _check(self, changes: dict) -> str | None:
        """Reject a model change that would not load (the old model stays in use), a chain end or a joint name
        that the robot does not have (a typo)."""
        if changes.get("constant_positions") and self._robot is not None:
            extra = sorted(set(parse_constants(changes["constant_positions"])) - set(self._robot.names))
            if extra:
                return f"constant_positions: {extra} are not moving joints of the robot {list(self._robot.names)}"
        if not any(k in changes for k in MODEL_KEYS):
            return None
        try:
            self._next = self._build(changes, self._topic_urdf)
        except (KinematicsError, OSError) as exc:
            return f"robot model does not load with the new {', '.join(k for k in MODEL_KEYS if k in changes)}: {exc}"
        tree = self._next.tree if self._next is not None else None
        typos = [f"{k} {changes[k]!r}" for k in ("base_frame", "tip_frame") if changes.get(k) and tree is not None
                 and changes[k] not in tree.frames]
        if typos:
            # A chain end set now that names no link is a typo to refuse. One that is a link but makes no chain
            # with the other end yet (ros2 param set changes one at a time) loads, with the chain outputs off.
            return f"{' and '.join(typos)} is not a link of {tree.name!r}; links: {list(tree.frames)}"
        extra = sorted(set(names(changes.get("exclude_joints"))) - set(tree.joint_names if tree else ()))
        if extra and tree is not None:
            return f"exclude_joints: {extra} are not joints of {tree.name!r}"
        return None

    def _apply(self, changed: set[str]) -> None:
        self._tf_rate = (self._params.value("publish_frequency"), self._params.value("ignore_timestamp"))
        if "constant_positions" in changed:
            with self._lock:
                self._constants.set(self._value("constant_positions"))
                self._constants.preset(self._robot.index if self._robot else {}, self._merger)
        if changed & set(MODEL_KEYS) and self._next is not None:
            self._set_robot(self._next)
            self._next = None

    def _set_robot(self, robot: Robot | None) -> None:
        with self._lock:
            old = self._robot
            self._robot = robot
            if robot is None or not robot.names:
                self._merger = None
            elif old is None or old.names != robot.names or self._merger is None:  # the same joints keep their state
                self._merger = JointStateMerger(robot.names)
                self._unknown.clear()
                self._last_tf = np.full(len(robot.names), np.iinfo(np.int64).min // 2, dtype=np.int64)
            self._constants.preset(robot.index if robot else {}, self._merger)
        if robot is None:
            return
        log = self.get_logger()
        if robot.urdf:
            self._pub_desc.publish(String(data=robot.urdf))
        if robot.tree is not None:
            tree = robot.tree
            self._pub_static.publish(robot.broadcast.static_message(self.get_clock().now().to_msg()))
            log.info(f"tree {tree.name!r}: {tree.n_frames} frames from {tree.root!r}, {len(tree.variables)} joints "
                     f"on /tf ({robot.broadcast.n_moving} moving frames), {int(tree.fixed_frames.sum())} fixed on "
                     f"/tf_static")
            excluded = set(names(self._value("exclude_joints")))
            if excluded - set(tree.joint_names):
                log.warning(f"exclude_joints: {sorted(excluded - set(tree.joint_names))} are not joints of "
                            f"{tree.name!r}; ignored")
            if tree.skipped:
                log.warning(f"floating/planar joints {[j for j, _ in tree.skipped]} are not published (a JointState "
                            f"cannot set them), as robot_state_publisher does")
        if robot.chain is not None:
            c = robot.chain
            log.info(f"chain {c.base_frame} -> {c.tip_frame}: {c.n_joints} joints {list(c.joint_names)}, "
                     f"{len(c.frame_names)} frames")
        elif robot.chain_asked:  # /tf and /tf_static go on, as robot_state_publisher's do
            log.warning(f"{robot.note}; /tf and /tf_static are still published")
        else:
            log.info(robot.note)

    # ------------------------------------------------------------------------------------------- callbacks
    def _on_description(self, raw: bytes) -> None:
        """The latched robot_description topic, serialized (used while both model parameters are empty)."""
        if self._params.value("robot_description") or self._params.value("model_path"):
            return
        limit = self._params.value("max_description_bytes")
        if len(raw) - CDR_STRING_OVERHEAD > limit:
            self._diag.reject("robot_description", DescriptionRefused(
                f"robot_description has {len(raw) - CDR_STRING_OVERHEAD} bytes, more than max_description_bytes = "
                f"{limit}; refused before it was read"))
            return
        try:
            msg = deserialize_message(raw, String)
        except Exception as exc:  # rclpy raises a bare RuntimeError-like error for malformed CDR
            self._diag.reject("robot_description", f"cannot deserialize it: {exc}")
            return
        if msg.data == self._topic_urdf:
            return  # the same description again (e.g. a replayed bag): keep the merged joint state
        try:
            robot = self._build({}, msg.data)
        except KinematicsError as exc:
            self._diag.reject("robot_description", exc)
            return
        self._topic_urdf = msg.data
        self._set_robot(robot)

    def _on_joint_state(self, msg: JointState) -> None:
        received = self._late.received(msg.header.stamp)
        with self._lock:
            merger, robot = self._merger, self._robot
            if merger is None:
                if robot is None:
                    self._diag.publish(WARN, "no robot model yet; JointState ignored", stamp=msg.header.stamp)
                return  # a robot with no moving joints: /tf_static says it all
            if msg.name and len(msg.position) == 0:
                self._diag.reject("JointState", f"it names {len(msg.name)} joints but has no positions "
                                  f"(first: {msg.name[0]!r})", msg.header.stamp)
                return
            try:
                update = merger.update(msg)
            except (JointStateError, ValueError) as exc:
                self._diag.reject("JointState", exc, msg.header.stamp)
                return
            self._constants.heard(update.indices)  # a constant joint a topic sets is the topic's from now on
            if update.unknown_names:
                self._unknown.note(update.unknown_names, robot.names)
            if not update.updated:
                if not msg.name:
                    self._diag.reject("JointState", "the message names no joints", msg.header.stamp)
                return  # only other robots' joints (another publisher): nothing of ours changed
            self._publish(robot, merger, update, msg)
            self._late.answered(received)

    def _check_listeners(self) -> None:
        """Which outputs have subscribers, asked at most every LISTENERS_PERIOD_NS (not 5 queries per JointState)."""
        now = time.monotonic_ns()
        if now - self._listened_at < LISTENERS_PERIOD_NS:
            return
        self._listened_at = now
        self._listening = {k: pub.get_subscription_count() > 0 for k, pub in self._outputs.items()}

    def _publish(self, robot: Robot, merger: JointStateMerger, update, msg: JointState) -> None:
        """Every output somebody listens to, each sent as soon as it is made: ee_pose and link_poses, /tf, then
        twist and Jacobian."""
        self._check_listeners()
        q, stamp = merger.positions, msg.header.stamp
        try:
            q_chain = self._chain_poses(robot, q, stamp, len(msg.velocity) > 0) if robot.chain else None
            if robot.broadcast:
                self._broadcast(robot, q, update, stamp)
            if q_chain is not None:
                self._publish_velocity(robot.chain, q_chain, merger.velocities[robot.chain_index], stamp,
                                       self._listening["jac"], len(msg.velocity) > 0 and self._listening["twist"])
        except ValueError as exc:  # KinematicsError, TimeError: never into the executor
            self._diag.reject("forward kinematics", exc, stamp)

    def _on_status(self) -> None:
        """A 1 Hz summary on /diagnostics, stamped with the last JointState's stamp; held-back warnings; the
        constant joints on /tf while no JointState comes."""
        with self._lock:
            self._unknown.flush(self._robot.names if self._robot is not None else None)
            robot, merger = self._robot, self._merger
            if robot is not None and merger is not None and robot.broadcast is not None and self._constants.alone_due():
                moving = robot.broadcast.moving(merger.positions, self._constants.riding)
                if moving is not None:
                    serialized, xyz, quat = moving
                    self._pub_tf.publish(serialized.fill_poses(xyz, quat, self.get_clock().now().to_msg()))
        if robot is None:
            return
        stamp = ns_to_time(merger.stamp_ns) if merger is not None and merger.stamp_ns is not None else None
        values = {"published": self._published, "rejected": self._diag.rejected,
                  "joints": " ".join(robot.names), "chain": "on" if robot.chain is not None else robot.note}
        if robot.chain is None and robot.chain_asked:
            self._diag.publish(WARN, f"{robot.note}; /tf and /tf_static are published", values, stamp)
        elif stamp is not None:
            self._diag.publish(OK, "publishing", values, stamp)

    # ------------------------------------------------------------------------------------------- publishing
    def _broadcast(self, robot: Robot, q: np.ndarray, update, stamp: Time) -> None:
        """/tf for the joints this JointState named (robot_state_publisher's rule), if somebody listens and
        publish_frequency allows; notes the stamp it was sent with, per joint."""
        if not self._listening["tf"]:
            return
        index = list(update.indices)  # places in robot.names (the merger's order)
        hz, every = self._tf_rate
        if not every and hz > 0.0:
            last = self._last_tf[index]
            backwards = update.stamp_ns < int(last.max())  # a replayed bag started again: send at once
            if not backwards and update.stamp_ns < int(last.min()) + int(1e9 / hz):
                return
        moving = robot.broadcast.moving(q, self._constants.with_riding(update.indices))
        if moving is None:
            return
        serialized, xyz, quat = moving
        self._pub_tf.publish(serialized.fill_poses(xyz, quat, stamp))
        self._last_tf[index] = update.stamp_ns

    def _chain_poses(self, robot: Robot, q_all: np.ndarray, stamp: Time, has_velocity: bool) -> np.ndarray | None:
        """Publish the chain's pose outputs somebody listens to; returns q when the velocity outputs are wanted."""
        want_pose, want_links = self._listening["pose"], self._listening["links"]
        want_velocity = self._listening["jac"] or (has_velocity and self._listening["twist"])
        if not (want_pose or want_links or want_velocity):
            return None  # an output without subscribers is not computed
        chain, q = robot.chain, q_all[robot.chain_index]
        if not np.isfinite(q).all():
            missing = [n for n, v in zip(chain.joint_names, q) if not np.isfinite(v)]
            self._diag.publish(WARN, f"waiting for joints {missing}", stamp=stamp)
            return None
        if want_pose or want_links:
            xyz, quat = poses_all(chain, q)  # T_base_frame for every frame of the chain (RBOT101 eq. 5.3.15)
            if want_pose:
                self._pub_pose.publish(robot.ee.fill_poses(xyz[-1:], quat[-1:], stamp))
            if want_links:
                self._pub_links.publish(robot.links.fill_poses(xyz, quat, stamp))
        self._published += 1
        return q if want_velocity else None

    def _publish_velocity(self, chain: RobotModel, q: np.ndarray, qdot: np.ndarray, stamp: Time, want_jac: bool,
                          want_twist: bool) -> None:
        body = self._params.value("twist_frame") == "body"
        J = jacobian_body(chain, q) if body else jacobian_space(chain, q)
        frame = self._params.value("frame_prefix") + (chain.tip_frame if body else chain.base_frame)
        if want_jac:
            self._pub_jac.publish(jacobian_msg(J, frame, chain.joint_names))
        if want_twist and np.isfinite(qdot).all():
            twist = (J @ qdot).tolist()  # V = J q̇ (RBOT101 eqs. 5.7.9, 5.7.13)
            tw = TwistStamped()
            tw.header.stamp, tw.header.frame_id = stamp, frame
            tw.twist.angular.x, tw.twist.angular.y, tw.twist.angular.z = twist[:3]
            tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = twist[3:]
            self._pub_twist.publish(tw)


def main(args: list[str] | None = None) -> int:
    return run_node(FkNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
