"""A small /tf listener: the newest transform of every frame heard on ``/tf`` and ``/tf_static``, composed along
the tree (tf2_ros's Buffer is not on PyPI, so nodes here that must look a transform up use this).

:meth:`TfTree.lookup` gives ``T_target_source`` through the two frames' nearest common ancestor, from the latest
transform of each edge: no time interpolation and no history, which is what static extrinsics (a sensor on its
base, a marker on a flange) and slowly moving frames need; use the stamps yourself for anything faster.
"""
from __future__ import annotations

import threading

import numpy as np
from rclpy.node import Node

from rbot_geometry import se3
from rbot_msgs_py.geometry import transform_to_matrix
from rbot_msgs_py.node_utils import TF_QOS, TF_STATIC_QOS

__all__ = ["TfLookupError", "TfTree"]

_MAX_DEPTH = 64  # a deeper chain is a loop in what was heard, not a robot
#: Child frames kept; beyond it the one heard least recently is forgotten (a robot cell has a few hundred frames,
#: and a publisher inventing new names must not grow the node without bound: issue 13).
MAX_FRAMES = 4096


class TfLookupError(ValueError):
    """Two frames are not (yet) connected by what ``/tf`` and ``/tf_static`` carried."""


class TfTree:
    """Newest ``T_parent_child`` of every child frame heard on ``/tf`` and ``/tf_static`` (tf2_ros's QoS)."""

    def __init__(self, node: Node) -> None:
        from tf2_msgs.msg import TFMessage  # built from its interface files where no /opt/ros provides it

        self._edges: dict[str, tuple[str, np.ndarray]] = {}
        self._lock = threading.Lock()
        node.create_subscription(TFMessage, "/tf", self._on_tf, TF_QOS)
        node.create_subscription(TFMessage, "/tf_static", self._on_tf, TF_STATIC_QOS)

    def _on_tf(self, msg) -> None:
        for tf in msg.transforms:
            try:
                T = transform_to_matrix(tf.transform)
            except ValueError:  # a broken transform from someone else: not ours to report, just not used
                continue
            with self._lock:
                self._edges.pop(tf.child_frame_id, None)  # re-inserted last: the dict is in order of hearing
                self._edges[tf.child_frame_id] = (tf.header.frame_id, T)
                if len(self._edges) > MAX_FRAMES:
                    del self._edges[next(iter(self._edges))]

    def _to_ancestors(self, frame: str) -> dict[str, np.ndarray]:
        """``{ancestor: T_ancestor_frame}`` from ``frame`` itself up to its root, nearest first."""
        out, T, f = {frame: np.eye(4)}, np.eye(4), frame
        with self._lock:
            for _ in range(_MAX_DEPTH):
                if f not in self._edges:
                    break
                f, T_parent_f = self._edges[f]
                T = T_parent_f @ T
                if f in out:
                    break
                out[f] = T
        return out

    def lookup(self, target: str, source: str) -> np.ndarray:
        """(4, 4) ``T_target_source`` through the two frames' nearest common ancestor; raises TfLookupError."""
        up_source, up_target = self._to_ancestors(source), self._to_ancestors(target)
        for ancestor, T_a_source in up_source.items():
            if ancestor in up_target:
                return se3.inverse(up_target[ancestor]) @ T_a_source
        raise TfLookupError(f"no transform between {target!r} and {source!r} on /tf or /tf_static yet")
