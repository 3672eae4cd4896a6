"""icp_node's recovery when scan-to-model tracking is lost: localisation in a prior map (issue 23, KISS-ICP's most
asked-for feature: #213, #406, #444, #475; docs/localization.md).

icp_node tracks: each scan starts from the last good result. When ``lost_after`` scans in a row are not good (not
converged, lost, or not vouched for), tracking is *lost*, and every scan from then on starts from the recovery
pose until one is good again:

- ``recovery: last_good``: the last good pose, without the velocity that carried the tracker off;
- ``recovery: initial_guess``: the ``initial_guess`` parameter, a known place to start again (the dock);
- a pose on ``~/initialpose`` (geometry_msgs/PoseWithCovarianceStamped, the name AMCL and RViz's "2D Pose
  Estimate" use) re-initialises at once, lost or not: the pose of the moving frame (``base_frame``, else the scan's)
  in the map. Its ``header.frame_id`` must be the map's (the model frame) or empty; a pose in another frame
  (``odom``, a camera's) is refused with a log line naming both, since no transform between them is assumed.

Each change is said on /diagnostics (``tracking_state``: tracking, lost, initialising; ``recovery_source``;
``lost_scans``; ``recoveries``) and in one log line. The node calls :meth:`Recovery.update` once per scan and
:meth:`Recovery.seed` for the start of the next.
"""
from __future__ import annotations

import threading
from typing import Callable

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped

from rbot_geometry import se3
from rbot_msgs_py.geometry import pose_to_matrix
from rbot_msgs_py.node_utils import Parameters
from rbot_registration.nodes.tf_output import RegistrationTf, TfLookupError

__all__ = ["Recovery", "RECOVERIES"]

RECOVERIES = ("last_good", "initial_guess")


class Recovery:
    """Declares ``recovery`` and ``lost_after`` on ``params``, listens on ``~/initialpose``, and keeps the state."""

    def __init__(self, node, params: Parameters, tf: RegistrationTf, map_frame: Callable[[], str]) -> None:
        params.declare("recovery", "last_good", "When tracking is lost (lost_after bad scans in a row), start every "
                       "scan from: last_good (the last good pose) or initial_guess (the initial_guess parameter). "
                       "A pose on ~/initialpose re-initialises at once.", choices=RECOVERIES)
        params.declare("lost_after", 5, "Scans in a row that are not good before tracking counts as lost.",
                       integer_range=(1, 10000))
        self._node, self._params, self._tf, self._map_frame = node, params, tf, map_frame
        self._lock = threading.Lock()
        self._bad = 0  # not-good scans in a row
        self._state = "tracking"
        self._source = ""
        self._given: np.ndarray | None = None  # T_model_scan from ~/initialpose, used by the next scan
        self._scan_frame = "scan"
        self._recoveries = 0
        node.create_subscription(PoseWithCovarianceStamped, "~/initialpose", self._on_initialpose, 10)

    @property
    def state(self) -> str:
        return self._state

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        frame = msg.header.frame_id
        if frame and frame != self._map_frame():
            self._node.get_logger().error(f"~/initialpose refused: its frame_id '{frame}' is not the map frame "
                                          f"'{self._map_frame()}' (give the pose in the map, or leave frame_id empty)")
            return
        try:
            T_model_moving = pose_to_matrix(msg.pose.pose)
            T_scan_moving, _ = self._tf.moving(np.eye(4), self._scan_frame)  # identity without base_frame
        except (ValueError, TfLookupError) as exc:
            self._node.get_logger().error(f"~/initialpose refused: {exc}")
            return
        with self._lock:
            self._given = T_model_moving @ se3.inverse(T_scan_moving)
            self._state, self._source = "initialising", "initialpose"
        self._node.get_logger().info("~/initialpose: the next scan starts from the given pose")

    def seed(self, last_good: np.ndarray | None, initial_guess: np.ndarray) -> np.ndarray | None:
        """The start of the next scan when the recovery decides it (a given pose, or lost); None: track as usual."""
        with self._lock:
            if self._given is not None:
                return self._given
            if self._state != "lost":
                return None
            if self._source == "last_good" and last_good is not None:
                return last_good
            return initial_guess

    def update(self, good: bool, scan_frame: str) -> str:
        """Note one scan's outcome; returns what changed ("" if nothing), for the node's diagnostics."""
        with self._lock:
            self._scan_frame = scan_frame or "scan"
            if good:
                self._given = None
                was, self._bad = self._state, 0
                if was == "tracking":
                    return ""
                self._state = "tracking"
                self._recoveries += 1
                note = f"tracking again, recovered from {self._source}"
            else:
                self._bad += 1
                if self._state != "tracking" or self._bad < self._params.value("lost_after"):
                    return ""
                self._state, self._source = "lost", self._params.value("recovery")
                note = f"tracking lost after {self._bad} bad scans: starting each scan from {self._source}"
        self._node.get_logger().warning(note) if not good else self._node.get_logger().info(note)
        return note

    def values(self) -> list[tuple[str, object]]:
        with self._lock:
            return [("tracking_state", self._state), ("recovery_source", self._source or "none"),
                    ("lost_scans", self._bad), ("recoveries", self._recoveries)]
