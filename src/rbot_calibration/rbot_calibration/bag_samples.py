"""Calibration samples from a recorded bag, through :class:`StillSampler`.

Robot poses: a ``geometry_msgs/PoseStamped`` topic (``T_base_flange``, e.g. fk_node's ``~/ee_pose``) or a
``sensor_msgs/JointState`` topic, turned into ``T_base_flange`` by product-of-exponentials FK of a chain model
(the bag's ``/robot_description``, or ``model``: a URDF path, an rbot YAML model or ``ur5e``).
Sensor readings: a PoseStamped topic (``T_sensor_target``) or a fiducial ``geometry_msgs/PoseArray`` topic,
registered (rbot_registration's paired core) against the marker model on ``model_topic``; readings with an FRE
above ``max_fre`` are left out, as handeye_node does. With the tracker's ``fiducial_sigma`` (its noise per axis,
m) each fiducial reading carries its covariance (:func:`rbot_calibration.reading_noise.rigid_fit_covariance`),
as handeye_node's do, and ``with_covariance`` returns them for :func:`rbot_calibration.calibrate` to weight by.
"""
from __future__ import annotations

import pathlib

import numpy as np

from .calibrate import CalibrationError
from .samples import StillSampler

__all__ = ["samples_from_bag"]

POSE, JOINTS, FIDUCIALS = "geometry_msgs/msg/PoseStamped", "sensor_msgs/msg/JointState", "geometry_msgs/msg/PoseArray"


class _Decoder:
    """Turns one recorded message of a topic into ``(stamp_ns, (4, 4))`` or None (a reading to leave out)."""

    def __init__(self, bag, topic: str, kinds: tuple[str, ...], model: str | None, model_topic: str | None,
                 max_fre: float, fiducial_sigma: float = 0.0) -> None:
        from rclpy.serialization import deserialize_message

        from rbot_bag.typesupport import message_class

        if topic not in bag.topics:
            raise CalibrationError(f"{bag.path}: no topic {topic}; it has {', '.join(sorted(bag.topics))}")
        self.kind = bag.topics[topic].msgtype
        if self.kind not in kinds:
            raise CalibrationError(f"{topic} is {self.kind}; expected one of {', '.join(kinds)}")
        self.cls = message_class(self.kind)
        self._deserialize = deserialize_message
        self.max_fre = max_fre
        self.fiducial_sigma = fiducial_sigma
        if self.kind == JOINTS:
            self._fk = self._chain(bag, model)
        if self.kind == FIDUCIALS:
            self._marker = self._marker_model(bag, model_topic)

    def _first(self, bag, topic: str, msgtype: str):
        from rbot_bag.typesupport import message_class

        if topic not in bag.topics:
            raise CalibrationError(f"{bag.path}: no topic {topic} to read the model from")
        for m in bag.messages([topic]):
            return self._deserialize(m.data, message_class(msgtype))
        raise CalibrationError(f"{topic} holds no message")

    def _chain(self, bag, model: str | None):
        from rbot_kinematics import load_model
        from rbot_kinematics.poe import fk_all
        from rbot_kinematics.urdf import model_from_urdf_string

        chain = load_model(model) if model else model_from_urdf_string(
            self._first(bag, "/robot_description", "std_msgs/msg/String").data)
        names = list(chain.joint_names)
        return lambda msg: fk_all(chain, [dict(zip(msg.name, msg.position))[n] for n in names])[-1]

    def _marker_model(self, bag, model_topic: str | None) -> np.ndarray:
        from rbot_msgs_py.geometry import fiducials_from_pose_array

        xyz, _ = fiducials_from_pose_array(self._first(bag, model_topic or "", FIDUCIALS))
        return xyz

    def __call__(self, data: bytes) -> tuple[int, np.ndarray, np.ndarray | None] | None:
        from rbot_msgs_py.geometry import fiducials_from_pose_array, pose_stamped_to_matrix
        from rbot_msgs_py.time import time_to_ns

        msg = self._deserialize(data, self.cls)
        stamp = time_to_ns(msg.header.stamp)
        if self.kind == POSE:
            return stamp, pose_stamped_to_matrix(msg)[0], None
        if self.kind == JOINTS:
            try:
                return stamp, self._fk(msg), None
            except (KeyError, ValueError):
                return None  # a partial JointState: no flange pose from it
        from rbot_geometry import se3
        from rbot_registration.paired import register_paired

        xyz, ids = fiducials_from_pose_array(msg)
        if len(ids) < 3 or np.any(ids >= len(self._marker)):
            return None
        from .reading_noise import rigid_fit_covariance

        res = register_paired(self._marker[ids], xyz)
        if res.fre > self.max_fre:
            return None
        T = se3.inverse(res.T_model_measured)
        sigma = self.fiducial_sigma
        return stamp, T, (rigid_fit_covariance(self._marker[ids], T, sigma**2) if sigma > 0 else None)


def samples_from_bag(path: pathlib.Path, robot_topic: str, sensor_topic: str, *, model: str | None = None,
                     model_topic: str | None = "/tracker/marker_model", max_fre: float = 0.001,
                     fiducial_sigma: float = 0.0, with_covariance: bool = False, **sampler_args):
    """(T_base_flange, T_sensor_target) stacks from a bag, in header-stamp order (module docstring); with
    ``with_covariance``, also the readings' (N, 6, 6) covariances, or None unless every one has one.

    ``sampler_args`` go to :class:`StillSampler` (``still_time`` is accepted for ``still_time_s``).
    """
    from rbot_bag.storage import BagError, open_bag

    if "still_time" in sampler_args:
        sampler_args["still_time_s"] = sampler_args.pop("still_time")
    sampler = StillSampler(**sampler_args)
    events = []
    try:
        with open_bag(path) as bag:
            robot = _Decoder(bag, robot_topic, (POSE, JOINTS), model, None, max_fre)
            sensor = _Decoder(bag, sensor_topic, (POSE, FIDUCIALS), None, model_topic, max_fre, fiducial_sigma)
            for m in bag.messages([robot_topic, sensor_topic]):
                got = (sensor if m.topic == sensor_topic else robot)(m.data)
                if got is not None:
                    events.append((got[0], m.topic == sensor_topic, got[1], got[2]))
    except BagError as exc:
        raise CalibrationError(str(exc)) from None
    for stamp, is_sensor, T, C in sorted(events, key=lambda e: (e[0], e[1])):
        if is_sensor:
            sampler.add_sensor(stamp, T, C)
        else:
            sampler.add_robot(stamp, T)
    return (*sampler.arrays(), sampler.covariances()) if with_covariance else sampler.arrays()
