"""rbot_msgs_py.own_thread over real DDS in this process: messages reach the callback on the subscription's own
thread, in order and all of them, while an executor spinning the same node never takes one; a callback that
raises is logged and the next message still arrives; close() stops the thread."""
from __future__ import annotations

import threading
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32

from rbot_msgs_py.own_thread import OwnThreadSubscription

pytestmark = pytest.mark.live

N = 200


def _wait(pred, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def test_every_message_on_its_own_thread_and_none_through_the_executor(context):
    node = rclpy.create_node("own_thread_test", context=context)
    sender = rclpy.create_node("own_thread_sender", context=context)
    got, threads = [], set()

    def on_msg(msg: Int32) -> None:
        threads.add(threading.current_thread().name)
        if msg.data == 3:
            raise RuntimeError("a bug in the callback")
        got.append(msg.data)

    qos = QoSProfile(depth=N, reliability=ReliabilityPolicy.RELIABLE)
    sub = OwnThreadSubscription(node, Int32, "own_thread_topic", on_msg, qos, name="the hot input")
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    # The subscription is the node's, but the executor must skip it: spinning takes nothing.
    executed = []
    sub.subscription.callback = lambda msg: executed.append(msg)
    spin = threading.Thread(target=lambda: [executor.spin_once(timeout_sec=0.01) for _ in range(300)], daemon=True)
    spin.start()
    pub = sender.create_publisher(Int32, "own_thread_topic", qos)
    _wait(lambda: pub.get_subscription_count() == 1, 10, "discovery")
    for k in range(N):
        pub.publish(Int32(data=k))
    _wait(lambda: len(got) == N - 1, 10, f"{N - 1} messages")
    spin.join(10)
    assert got == [k for k in range(N) if k != 3], "lost, repeated or reordered"
    assert threads == {"the hot input"}
    assert executed == []
    sub.close()
    assert not sub._thread.is_alive()
    pub.publish(Int32(data=N))
    time.sleep(0.3)
    assert got[-1] == N - 1, "a closed subscription's thread still delivers"
    executor.shutdown()
    node.destroy_node()
    sender.destroy_node()
