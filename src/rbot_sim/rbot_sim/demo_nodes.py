"""Two small nodes for the live demo: publish a real scan as PointCloud2, and summarise the clouds received.

``cloud_publisher_node`` (publisher_main)
    Reads a PCD/PLY/CSV file once (default: the Kinect frame ``kinect_seq_0.pcd`` through
    ``rbot_msgs_py.data.data_file``: ``$RBOT_DATA_DIR``, else the repository's ``data/pcl``) and publishes it on
    ``cloud`` at ``rate_hz``, restamped with the node clock each time, as a driver would. Parameters: ``path``,
    ``topic``, ``frame_id``, ``rate_hz``, ``reliable``, ``max_count``.

``cloud_summary_node`` (summary_main)
    Subscribes to ``cloud``, and for each message logs one line and prints one JSON object per line on stdout:
    frame, stamp, width x height, points, finite count, bounds, centroid. Parameters: ``topic``, ``reliable``,
    ``max_messages`` (exit after that many; 0 = run until stopped), ``save_xyz`` (write the last received
    (N, 3) float64 xyz, NaN kept, to this .npy).

Both use the sensor-data QoS (best effort, depth 5) unless ``reliable`` is true (reliable, depth 1, for tests
that must not lose the one large message).
"""
from __future__ import annotations

import json
import pathlib
import subprocess
import sys
from typing import Any, Mapping, Optional

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

from rbot_msgs_py.data import DataFileNotFoundError, data_file
from rbot_msgs_py.files import PointFileError, read_points
from rbot_msgs_py.node_utils import answer_help, describe_use_sim_time, ignore_further_interrupts
from rbot_msgs_py.pointcloud2 import PointCloudError, array_to_cloud, cloud_to_xyz
from rbot_msgs_py.time import time_to_ns

DEFAULT_SCAN = "kinect_seq_0.pcd"


def _qos(reliable: bool) -> QoSProfile:
    if not reliable:
        return qos_profile_sensor_data
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)


def summarise_cloud(msg: PointCloud2) -> dict:
    """A JSON-able summary of one cloud: sizes, finite count, axis-aligned bounds and centroid of finite points."""
    xyz, mask = cloud_to_xyz(msg)
    out = {
        "frame_id": msg.header.frame_id,
        "stamp_ns": time_to_ns(msg.header.stamp),
        "width": int(msg.width),
        "height": int(msg.height),
        "points": int(mask.size),
        "finite": int(xyz.shape[0]),
        "fields": [f.name for f in msg.fields],
    }
    if xyz.shape[0]:
        out["min"] = [round(float(v), 4) for v in xyz.min(axis=0)]
        out["max"] = [round(float(v), 4) for v in xyz.max(axis=0)]
        out["centroid"] = [round(float(v), 4) for v in xyz.mean(axis=0)]
    return out


class CloudPublisher(Node):
    """Publishes one point file as a PointCloud2, over and over."""

    def __init__(self) -> None:
        super().__init__("cloud_publisher")
        describe_use_sim_time(self)
        self.declare_parameter("path", "", ParameterDescriptor(
            description=f"point file to publish (.pcd, .ply, .csv; '' = {DEFAULT_SCAN} from the data folder)",
            read_only=True))
        self.declare_parameter("topic", "cloud", ParameterDescriptor(description="output topic", read_only=True))
        self.declare_parameter("frame_id", "camera_depth_optical_frame", ParameterDescriptor(
            description="header.frame_id of the published cloud"))
        self.declare_parameter("rate_hz", 2.0, ParameterDescriptor(
            description="publish rate", read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=100.0)]))
        self.declare_parameter("reliable", False, ParameterDescriptor(
            description="reliable QoS instead of sensor-data (best effort)", read_only=True))
        self.declare_parameter("max_count", 0, ParameterDescriptor(
            description="stop publishing after this many messages (0 = no limit)", read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=2**31 - 1, step=1)]))
        self.add_on_set_parameters_callback(self._on_set)

        path = pathlib.Path(self.get_parameter("path").value or data_file(DEFAULT_SCAN))
        self._cloud = array_to_cloud(read_points(path), self.get_parameter("frame_id").value)
        self._max = int(self.get_parameter("max_count").value)
        self._sent = 0
        reliable = bool(self.get_parameter("reliable").value)
        self._pub = self.create_publisher(PointCloud2, self.get_parameter("topic").value, _qos(reliable))
        self._timer = self.create_timer(1.0 / float(self.get_parameter("rate_hz").value), self._tick)
        self.get_logger().info(
            f"publishing {path.name} ({self._cloud.width}x{self._cloud.height}, {len(self._cloud.data)} bytes) on "
            f"{self._pub.topic_name} at {self.get_parameter('rate_hz').value} Hz, "
            f"{'reliable' if reliable else 'sensor-data'} QoS")

    def _on_set(self, params) -> SetParametersResult:
        for p in params:
            if p.name == "frame_id" and (p.type_ != ParameterType.PARAMETER_STRING or not p.value):
                return SetParametersResult(successful=False, reason="frame_id must be a non-empty string")
        return SetParametersResult(successful=True)

    @property
    def done(self) -> bool:
        return bool(self._max) and self._sent >= self._max

    def _tick(self) -> None:
        if self.done:
            return
        self._cloud.header.stamp = self.get_clock().now().to_msg()
        self._cloud.header.frame_id = self.get_parameter("frame_id").value
        self._pub.publish(self._cloud)
        self._sent += 1


class CloudSummary(Node):
    """Receives PointCloud2 messages and prints a one-line JSON summary of each."""

    def __init__(self) -> None:
        super().__init__("cloud_summary")
        describe_use_sim_time(self)
        self.declare_parameter("topic", "cloud", ParameterDescriptor(description="input topic", read_only=True))
        self.declare_parameter("reliable", False, ParameterDescriptor(
            description="reliable QoS instead of sensor-data (best effort)", read_only=True))
        self.declare_parameter("max_messages", 0, ParameterDescriptor(
            description="exit after this many clouds (0 = run until stopped)", read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=2**31 - 1, step=1)]))
        self.declare_parameter("save_xyz", "", ParameterDescriptor(
            description="if set, write the last cloud's (N, 3) float64 xyz (NaN kept) to this .npy path"))
        self._max = int(self.get_parameter("max_messages").value)
        self.received = 0
        self._last_error_ns = 0
        reliable = bool(self.get_parameter("reliable").value)
        self._sub = self.create_subscription(PointCloud2, self.get_parameter("topic").value, self._on_cloud,
                                             _qos(reliable))

    @property
    def done(self) -> bool:
        return bool(self._max) and self.received >= self._max

    def _on_cloud(self, msg: PointCloud2) -> None:
        if self.done:
            return
        try:
            summary = summarise_cloud(msg)
            save = self.get_parameter("save_xyz").value
            if save:
                xyz, _ = cloud_to_xyz(msg, remove_nonfinite=False)
                np.save(save, xyz)
        except (PointCloudError, ValueError) as exc:  # a bad cloud is logged, never raised into the executor
            now = self.get_clock().now().nanoseconds
            if now - self._last_error_ns > 1_000_000_000:
                self.get_logger().warning(f"dropping a malformed cloud: {exc}")
                self._last_error_ns = now
            return
        self.received += 1
        self.get_logger().info(
            f"cloud {self.received}: {summary['points']} points, {summary['finite']} finite, "
            f"centroid {summary.get('centroid')}")
        print(json.dumps(summary), flush=True)


def _run(make_node, args: list[str] | None) -> int:
    if answer_help(make_node, args):
        return 0
    rclpy.init(args=args)
    node: Optional[Node] = None
    try:
        node = make_node()
        while rclpy.ok() and not node.done:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (PointFileError, PointCloudError, DataFileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        ignore_further_interrupts()  # launch's own SIGINT follows the terminal's
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def publisher_main(args: list[str] | None = None) -> int:
    """Entry point of ``cloud_publisher_node``."""
    return _run(CloudPublisher, args)


def summary_main(args: list[str] | None = None) -> int:
    """Entry point of ``cloud_summary_node``."""
    return _run(CloudSummary, args)


def spawn(which: str, params: Mapping[str, Any], **popen: Any) -> subprocess.Popen:
    """Start one demo node as its own process: ``python -m rbot_sim.demo_nodes WHICH --ros-args -p k:=v ...``
    with this interpreter. ``which`` is ``"publisher"`` or ``"summary"``; ``popen`` (stdout, stderr, env, cwd)
    goes to ``subprocess.Popen`` (text mode)."""
    args = [sys.executable, "-m", "rbot_sim.demo_nodes", which, "--ros-args"]
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    return subprocess.Popen(args, text=True, **popen)


def stop(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    """SIGTERM a node started by :func:`spawn` if it still runs; SIGKILL it if it has not exited after ``timeout`` s."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout)


if __name__ == "__main__":  # python -m rbot_sim.demo_nodes {publisher|summary} [--ros-args ...]
    which = sys.argv.pop(1) if len(sys.argv) > 1 else ""
    if which not in ("publisher", "summary"):
        sys.exit("usage: python -m rbot_sim.demo_nodes {publisher|summary} [--ros-args -p name:=value ...]")
    sys.exit(publisher_main() if which == "publisher" else summary_main())
