"""Helpers for the topic-level node tests (imported by the test modules; the fixtures are in conftest.py): each
node runs as its own process (started once per module), and the test talks to it over real DDS through a
:class:`Probe` (its own rclpy context, spun in a thread).

Every wait is bounded; every child is stopped (SIGINT, then SIGKILL) by the fixture that started it.
"""
from __future__ import annotations

import contextlib
import json
import pathlib
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from rbot_testing.processes import NodeProcess

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"


def truth(name: str) -> dict:
    """The ground truth JSON written by rbot-sim beside bag ``name``."""
    return json.loads((FIXTURES / f"{name}.truth.json").read_text())


def node_argv(module: str, *ros_args: str) -> list[str]:
    """argv that runs a node module with this interpreter (no reliance on PATH)."""
    return [sys.executable, "-m", module, "--ros-args", *ros_args]


def start_node(argv: Sequence[str], ready: str = r"\bready\b", timeout: float = 60.0) -> NodeProcess:
    proc = NodeProcess(argv).start()
    try:
        proc.wait_for_output(ready, timeout)
    except BaseException:
        proc.stop(5.0)
        raise
    return proc


@contextlib.contextmanager
def node_running(argv: Sequence[str], ready: str = r"\bready\b", timeout: float = 60.0) -> Iterator[NodeProcess]:
    """:func:`start_node` for a ``with`` block (a module fixture's body); afterwards the node is stopped and its
    output must hold no Python traceback."""
    proc = start_node(argv, ready, timeout)
    try:
        yield proc
    finally:
        proc.stop(10.0)
    assert "Traceback" not in proc.output_text(), proc.describe()


class Probe:
    """A test-side ROS node in its own context: publishers, collecting subscriptions, parameter clients."""

    def __init__(self, name: str = "rbot_test_probe") -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.lock = threading.Lock()
        self.received: dict[str, list[tuple[int, Any]]] = {}
        self._pubs: dict[tuple[str, type], Any] = {}
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop and self.context.ok():
            self.executor.spin_once(timeout_sec=0.02)

    def publisher(self, cls: type, topic: str, qos: Any = 10):
        """One publisher per topic for the probe's life (a new one each test would race discovery)."""
        key = (topic, cls)
        if key not in self._pubs:
            self._pubs[key] = self.node.create_publisher(cls, topic, qos)
        return self._pubs[key]

    def collect(self, cls: type, topic: str, qos: Any = 1000) -> list[tuple[int, Any]]:
        """Subscribe (once per topic) and keep ``(receive_ns, msg)`` in arrival order; returns the live list."""
        with self.lock:
            if topic in self.received:
                return self.received[topic]
            items = self.received.setdefault(topic, [])

        def callback(msg: Any) -> None:
            with self.lock:
                items.append((time.time_ns(), msg))

        self.node.create_subscription(cls, topic, callback, qos)
        return items

    def wait_for(self, predicate: Callable[[], Any], timeout: float, what: str) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                value = predicate()
            if value:
                return value
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def publish_until(self, pub: Any, msg: Any, predicate: Callable[[], Any], timeout: float, what: str,
                      period: float = 0.25) -> Any:
        """Publish ``msg`` (or ``msg()``, a new one each time, when it is callable) every ``period`` s until
        ``predicate()`` holds (covers the first moments of discovery)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            pub.publish(msg() if callable(msg) else msg)
            try:
                return self.wait_for(predicate, min(period, max(0.01, deadline - time.monotonic())), what)
            except AssertionError:
                continue
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def wait_matched(self, pub: Any, timeout: float = 20.0) -> None:
        self.wait_for(lambda: pub.get_subscription_count() > 0, timeout, f"a subscriber on {pub.topic_name}")

    def wait_publisher(self, topic: str, timeout: float = 20.0) -> None:
        self.wait_for(lambda: self.node.count_publishers(topic) > 0, timeout, f"a publisher on {topic}")

    def set_parameters(self, node_name: str, params: dict[str, Any], timeout: float = 10.0) -> list[Any]:
        """Set parameters on a remote node; returns its SetParametersResult list."""
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(self.node, node_name)
        if not client.wait_for_services(timeout_sec=timeout):
            raise AssertionError(f"parameter services of {node_name} not available")
        future = client.set_parameters([Parameter(k, value=v) for k, v in params.items()])
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise AssertionError(f"set_parameters on {node_name} timed out")
            time.sleep(0.02)
        return list(future.result().results)

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def stamp_ns(msg: Any) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def diag_status(items: list[tuple[int, Any]], node: str, stamp: int | None = None) -> list[Any]:
    """DiagnosticStatus entries of ``node`` (optionally only those stamped ``stamp``) in arrival order."""
    out = []
    for _, arr in items:
        if stamp is not None and stamp_ns(arr) != stamp:
            continue
        out += [s for s in arr.status if s.name.startswith(node + ":")]
    return out


def diag_values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


# Reference readers for what the nodes publish: scipy's Rotation (x, y, z, w), not rbot_msgs_py's own conversion.
def tf_matrix(msg: Any) -> np.ndarray:
    """(4, 4) of a TransformStamped's transform."""
    t, q = msg.transform.translation, msg.transform.rotation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [t.x, t.y, t.z]
    return T


def pose_matrix(pose: Any) -> np.ndarray:
    """(4, 4) of a geometry_msgs/Pose."""
    T = np.eye(4)
    q = pose.orientation
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()  # scipy: (x, y, z, w)
    T[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
    return T
