"""Bounded memory (issue 13): the per-frame cache of /tf that the registration nodes keep has a bound, and a frame
that keeps being heard is never the one forgotten."""
from __future__ import annotations

from geometry_msgs.msg import TransformStamped
from tf2_msgs.msg import TFMessage

from rbot_msgs_py import tf_tree


class _FakeNode:
    def __init__(self) -> None:
        self.callbacks = {}

    def create_subscription(self, _type, topic, callback, _qos):
        self.callbacks[topic] = callback


def _tf(parent: str, child: str) -> TransformStamped:
    t = TransformStamped()
    t.header.frame_id, t.child_frame_id = parent, child
    t.transform.rotation.w = 1.0
    return t


def test_tf_cache_keeps_at_most_max_frames_and_the_ones_still_heard() -> None:
    node = _FakeNode()
    tree = tf_tree.TfTree(node)
    n = tf_tree.MAX_FRAMES + 2000
    for start in range(0, n, 500):
        node.callbacks["/tf"](TFMessage(transforms=[_tf("base_link", "camera")] +
                                        [_tf(f"p{i}", f"c{i}") for i in range(start, min(n, start + 500))]))
    assert len(tree._edges) == tf_tree.MAX_FRAMES
    assert "camera" in tree._edges and f"c{n - 1}" in tree._edges and "c0" not in tree._edges
