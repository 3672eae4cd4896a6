"""Calibration samples from a recorded bag: robot and sensor PoseStamped topics through :class:`StillSampler`."""
from __future__ import annotations

import pathlib

import numpy as np

from .calibrate import CalibrationError
from .samples import StillSampler

__all__ = ["samples_from_bag"]


def samples_from_bag(path: pathlib.Path, robot_topic: str, sensor_topic: str, **sampler_args) -> tuple[np.ndarray,
                                                                                                      np.ndarray]:
    """(T_base_flange, T_sensor_target) stacks from a bag's two ``geometry_msgs/PoseStamped`` topics.

    Messages are taken in header-stamp order; ``sampler_args`` go to :class:`StillSampler`
    (``still_time`` is accepted as a short name for ``still_time_s``).
    """
    from rclpy.serialization import deserialize_message

    from rbot_bag.storage import open_bag
    from rbot_bag.typesupport import message_class
    from rbot_msgs_py.geometry import pose_stamped_to_matrix

    if "still_time" in sampler_args:
        sampler_args["still_time_s"] = sampler_args.pop("still_time")
    sampler = StillSampler(**sampler_args)
    events = []
    with open_bag(path, topics=[robot_topic, sensor_topic]) as bag:
        for topic in (robot_topic, sensor_topic):
            if topic not in bag.topics:
                raise CalibrationError(f"{path}: no topic {topic}; it has {', '.join(sorted(bag.topics))}")
            if bag.topics[topic].msgtype != "geometry_msgs/msg/PoseStamped":
                raise CalibrationError(f"{topic} is {bag.topics[topic].msgtype}, expected geometry_msgs/msg/PoseStamped")
        cls = message_class("geometry_msgs/msg/PoseStamped")
        for m in bag.messages([robot_topic, sensor_topic]):
            T, _frame, stamp = pose_stamped_to_matrix(deserialize_message(m.data, cls))
            events.append((stamp, m.topic == sensor_topic, T))
    for stamp, is_sensor, T in sorted(events, key=lambda e: (e[0], e[1])):
        if is_sensor:
            sampler.add_sensor(stamp, T)
        else:
            sampler.add_robot(stamp, T)
    return sampler.arrays()
