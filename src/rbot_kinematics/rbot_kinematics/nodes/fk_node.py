"""fk_node: product-of-exponentials forward kinematics on live joint states (RBOT101 eq. 5.3.15).

The story: declare parameters, build a :class:`~rbot_kinematics.model.RobotModel` from ``robot_description``
(URDF string, the parameter robot_state_publisher uses), ``model_path`` (URDF/YAML, or ``ur5e``) or, when
both are empty, the latched ``robot_description`` topic; merge every ``joint_states`` message into the chain's
joint order; call the core; publish, stamped with the JointState's stamp:

- ``~/ee_pose``     geometry_msgs/PoseStamped, ``T_base_tip`` in ``frame_prefix + base_frame``;
- ``~/link_poses``  geometry_msgs/PoseArray, every frame of the chain (base first, tip last) in the base frame;
- ``~/ee_twist``    geometry_msgs/TwistStamped, when the JointState carried velocities (and, merged, every joint
  has one):
  ``twist_frame = body`` (default) gives ``V_b = J_b q̇`` in the tip frame (linear = velocity of the tip origin),
  ``space`` gives ``V_s = J_s q̇`` in the base frame (linear = velocity of the body point at the base origin);
- ``~/jacobian``    std_msgs/Float64MultiArray, the (6, n) Jacobian of the same ``twist_frame``, row-major:
  ``layout.dim[0]`` = rows ``[wx, wy, wz, vx, vy, vz]`` (size 6, stride 6n), ``layout.dim[1]`` = joints in the
  chain's order (size n, stride n); the labels name the frame and the joints. (The message has no header: it is
  published right after the ee_pose of the same JointState.)

Bad input (NaN, length mismatch, duplicate names) is rejected by the merger; the node logs one throttled line,
publishes an ERROR diagnostic and answers the next good message. Unknown joint names are warned about once each.
"""
from __future__ import annotations

import threading

import numpy as np
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension, String

from rbot_kinematics.errors import KinematicsError
from rbot_kinematics.loader import load_model
from rbot_kinematics.model import RobotModel
from rbot_kinematics.poe import fk_all, jacobian_body, jacobian_space
from rbot_kinematics.urdf import model_from_urdf_string
from rbot_msgs_py.geometry import matrices_to_poses
from rbot_msgs_py.joint_state import JointStateError, JointStateMerger
from rbot_msgs_py.node_utils import (
    LATCHED_QOS,
    OK,
    WARN,
    Diagnostics,
    NodeConfigError,
    Parameters,
    run_node,
    sensor_qos,
)
from rbot_msgs_py.time import ns_to_time

__all__ = ["FkNode", "main"]

TWIST_FRAMES = ("body", "space")


def _build_model(robot_description: str, model_path: str, base_frame: str, tip_frame: str) -> RobotModel | None:
    """The chain from the first source given, or None when there is none (then the topic provides it)."""
    base, tip = base_frame or None, tip_frame or None
    if robot_description:
        return model_from_urdf_string(robot_description, base_frame=base, tip_frame=tip)
    if model_path:
        return load_model(model_path, base, tip)
    return None


class FkNode(Node):
    """Forward kinematics of a serial chain for every (merged) JointState; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__("fk_node", **kwargs)
        self._lock = threading.Lock()
        self._params = Parameters(self, cross_check=self._check, on_change=self._apply)
        p = self._params
        p.declare("robot_description", "", "URDF of the robot (as robot_state_publisher takes it); wins over "
                  "model_path. With both empty the node waits for the latched robot_description topic.")
        p.declare("model_path", "", "Robot model file: a .urdf, a .yaml in rbot's POE format, or 'ur5e' "
                  "(the shipped UR5e).")
        p.declare("base_frame", "", "Base frame of the chain (empty: the model's root / its base_frame).")
        p.declare("tip_frame", "", "Tip frame of the chain (empty: the URDF's only leaf / the model's tip_frame).")
        p.declare("frame_prefix", "", "Prepended to every frame id this node publishes (like "
                  "robot_state_publisher's frame_prefix); joint names are not prefixed.")
        p.declare("publish_frequency", 0.0, "Hz. 0 publishes for every JointState; > 0 publishes the latest "
                  "merged state at that rate (only when a new JointState arrived since the last publish).",
                  floating_range=(0.0, 10000.0))
        p.declare("twist_frame", "body", "Frame of ~/ee_twist and ~/jacobian: body (tip frame, V_b = J_b q̇) or "
                  "space (base frame, V_s = J_s q̇).", choices=TWIST_FRAMES)
        p.declare("qos_depth", 1000, "Queue depth of joint_states (sensor QoS: best effort, volatile) and of the "
                  "outputs: every JointState is answered, so a burst of this many is absorbed.",
                  read_only=True, integer_range=(1, 100000))

        self._model: RobotModel | None = None
        self._next_model: RobotModel | None = None
        self._topic_urdf = ""  # the last robot_description received on the topic
        self._merger: JointStateMerger | None = None
        self._warned_unknown: set[str] = set()
        self._pending = False
        self._has_velocity = False  # whether the latest JointState carried velocities
        self._timer = None
        try:
            self._set_model(_build_model(p.value("robot_description"), p.value("model_path"),
                                         p.value("base_frame"), p.value("tip_frame")))
        except (KinematicsError, OSError) as exc:
            raise NodeConfigError(f"fk_node cannot load its robot model: {exc}") from None

        depth = p.value("qos_depth")
        self._out_pose, self._out_links = PoseStamped(), PoseArray()
        self._pub_pose = self.create_publisher(PoseStamped, "~/ee_pose", depth)
        self._pub_links = self.create_publisher(PoseArray, "~/link_poses", depth)
        self._pub_twist = self.create_publisher(TwistStamped, "~/ee_twist", depth)
        self._pub_jac = self.create_publisher(Float64MultiArray, "~/jacobian", depth)
        self._diag = Diagnostics(self, "forward kinematics")
        self._sub_js = self.create_subscription(JointState, "joint_states", self._on_joint_state,
                                                sensor_qos(depth))
        self._sub_desc = self.create_subscription(String, "robot_description", self._on_description,
                                                  LATCHED_QOS)
        if self._model is None:
            self.get_logger().info("no robot_description or model_path parameter: waiting for the "
                                   "latched robot_description topic")
        self._apply({"publish_frequency"})
        self._published = 0
        self._status_timer = self.create_timer(1.0, self._on_status)
        p.ready()
        self.get_logger().info("ready" + ("" if self._model is not None else " (model: waiting for robot_description)"))

    # ------------------------------------------------------------------------------------------- parameters
    def _check(self, changes: dict) -> str | None:
        """Reject a model change that would not load (the old model stays in use)."""
        keys = ("robot_description", "model_path", "base_frame", "tip_frame")
        if not any(k in changes for k in keys):
            return None
        v = {k: changes.get(k, self._params.value(k)) for k in keys}
        try:
            model = _build_model(v["robot_description"] or self._topic_urdf, v["model_path"],
                                 v["base_frame"], v["tip_frame"])
        except (KinematicsError, OSError) as exc:
            return f"robot model does not load with the new {', '.join(k for k in keys if k in changes)}: {exc}"
        self._next_model = model
        return None

    def _apply(self, names: set[str]) -> None:
        if names & {"robot_description", "model_path", "base_frame", "tip_frame"}:
            if self._next_model is not None:
                self._set_model(self._next_model)
        if "publish_frequency" in names:
            if self._timer is not None:
                self.destroy_timer(self._timer)
                self._timer = None
            hz = self._params.value("publish_frequency")
            if hz > 0.0:
                self._timer = self.create_timer(1.0 / hz, self._on_timer)

    def _set_model(self, model: RobotModel | None) -> None:
        with self._lock:
            self._model = model
            self._merger = JointStateMerger(model.joint_names) if model is not None else None
            self._warned_unknown = set()
        if model is not None:
            self.get_logger().info(f"chain {model.base_frame} -> {model.tip_frame}: {model.n_joints} joints "
                                   f"{list(model.joint_names)}, {len(model.frame_names)} frames")

    # ------------------------------------------------------------------------------------------- callbacks
    def _on_description(self, msg: String) -> None:
        """The latched robot_description topic (used while both model parameters are empty)."""
        if self._params.value("robot_description") or self._params.value("model_path"):
            return
        if msg.data == self._topic_urdf:
            return  # the same description again (e.g. a replayed bag): keep the merged joint state
        try:
            model = _build_model(msg.data, "", self._params.value("base_frame"), self._params.value("tip_frame"))
        except KinematicsError as exc:
            self._diag.reject("robot_description", exc)
            return
        self._topic_urdf = msg.data
        self._set_model(model)

    def _on_joint_state(self, msg: JointState) -> None:
        with self._lock:
            merger, model = self._merger, self._model
            if merger is None:
                self._diag.publish(WARN, "no robot model yet; JointState ignored", stamp=msg.header.stamp)
                return
            try:
                update = merger.update(msg)
            except (JointStateError, ValueError) as exc:
                self._diag.reject("JointState", exc, msg.header.stamp)
                return
            new = [n for n in update.unknown_names if n not in self._warned_unknown]
            if new:
                self._warned_unknown.update(new)
                self.get_logger().warning(f"joint_states names {new} are not joints of the chain "
                                          f"{list(model.joint_names)}; ignoring them (warned once)")
            if not update.updated:
                if not msg.name:
                    self._diag.reject("JointState", "the message names no joints", msg.header.stamp)
                return  # only other robots' joints (another publisher): nothing of ours changed
            if not update.complete:
                self._diag.publish(WARN, f"waiting for joints {list(merger.missing)}", stamp=msg.header.stamp)
                return
            if self._timer is not None:
                self._pending = True
                self._has_velocity = len(msg.velocity) > 0
                return
            self._has_velocity = len(msg.velocity) > 0
            self._publish(model, merger, update.stamp_ns)

    def _on_timer(self) -> None:
        with self._lock:
            if not self._pending or self._merger is None:
                return
            self._pending = False
            self._publish(self._model, self._merger, self._merger.stamp_ns)

    def _on_status(self) -> None:
        """A 1 Hz OK summary on /diagnostics, stamped with the last JointState's stamp."""
        merger = self._merger
        if merger is None or merger.stamp_ns is None or not merger.complete:
            return
        self._diag.publish(OK, "publishing", {"published": self._published, "rejected": self._diag.rejected,
                                              "joints": " ".join(merger.joint_names)}, ns_to_time(merger.stamp_ns))

    # ------------------------------------------------------------------------------------------- publishing
    def _publish(self, model: RobotModel, merger: JointStateMerger, stamp_ns: int) -> None:
        """Compute and publish what someone listens to (an output without subscribers costs nothing)."""
        want_links = self._pub_links.get_subscription_count() > 0
        want_jac = self._pub_jac.get_subscription_count() > 0
        want_twist = self._has_velocity and self._pub_twist.get_subscription_count() > 0
        q = merger.positions
        body = self._params.value("twist_frame") == "body"
        prefix = self._params.value("frame_prefix")
        base = prefix + model.base_frame
        twist_frame = prefix + (model.tip_frame if body else model.base_frame)
        try:
            T = fk_all(model, q)  # (k, 4, 4): T_base_frame for every frame of the chain (RBOT101 eq. 5.3.15)
            J = twist = None
            if want_jac or want_twist:
                J = jacobian_body(model, q) if body else jacobian_space(model, q)
                qdot = merger.velocities
                # V = J q̇ (RBOT101 eqs. 5.7.9, 5.7.13): the product rbot_kinematics.poe.ee_twists forms.
                twist = J @ qdot if want_twist and np.isfinite(qdot).all() else None
            links = self._out_links
            if len(links.poses) != T.shape[0]:  # output buffers, refilled for every message
                links.poses = [Pose() for _ in range(T.shape[0])]
            if want_links:
                matrices_to_poses(T, links.poses)
            else:
                matrices_to_poses(T[-1:], links.poses[-1:])
            stamp = ns_to_time(stamp_ns)
        except ValueError as exc:  # KinematicsError, TimeError, a non-rigid pose: never into the executor
            self._diag.reject("forward kinematics", exc, ns_to_time(stamp_ns))
            return
        links.header.stamp, links.header.frame_id = stamp, base
        ee = self._out_pose
        ee.header, ee.pose = links.header, links.poses[-1]
        self._pub_pose.publish(ee)  # publish serialises at once, so the buffers can be refilled next time
        if want_links:
            self._pub_links.publish(links)
        if want_jac:
            self._pub_jac.publish(_jacobian_msg(J, twist_frame, model.joint_names))
        self._published += 1
        if twist is not None:
            tw = TwistStamped(header=Header(stamp=stamp, frame_id=twist_frame))
            tw.twist.angular.x, tw.twist.angular.y, tw.twist.angular.z = (float(v) for v in twist[:3])
            tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = (float(v) for v in twist[3:])
            self._pub_twist.publish(tw)


def _jacobian_msg(J: np.ndarray, frame: str, joint_names) -> Float64MultiArray:
    """(6, n) [ω; v] rows -> Float64MultiArray, row-major; labels name the frame and the joints."""
    n = J.shape[1]
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label=f"twist [wx wy wz vx vy vz] in {frame}", size=6, stride=6 * n),
        MultiArrayDimension(label="joints " + " ".join(joint_names), size=n, stride=n),
    ]
    msg.data = J.ravel().tolist()
    return msg


def main(args: list[str] | None = None) -> int:
    return run_node(FkNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
