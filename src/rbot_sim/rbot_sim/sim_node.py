"""``rbot-sim``: publishes sensor data with a known ground truth through real topics, for recording fixtures.

Topics (all stamps from this node's clock; sensors are offered *reliable* volatile, which matches both
reliable and best-effort subscribers, so any consumer can connect):

- ``/tracker/fiducials`` (geometry_msgs/PoseArray, 60 Hz): measured markers, ``T_tracker_model(t) @ model`` +
  N(0, σ²) per axis, some frames dropped;
- ``/tracker/model_fiducials`` (geometry_msgs/PoseArray, latched): the model markers (frame ``model``), same order;
- ``/camera/depth/points`` (sensor_msgs/PointCloud2, 10 Hz): a real Kinect scan (organized, NaNs kept,
  decimated), moved by ``T_camera_scan(t)``;
- ``/camera/depth/model_points`` (sensor_msgs/PointCloud2, latched, frame ``depth_model``): the first scan's
  finite points, unmoved, as the model for icp_node (on that scan's frames ``T_depth_model_camera`` is
  ``inv(T_camera_scan)``);
- ``/joint_states`` (sensor_msgs/JointState, 500 Hz): UR5e joints on a smooth trajectory, non-alphabetical
  order, 1 in 50 lacks a joint;
- ``/robot_description`` (std_msgs/String, latched): the UR5e URDF (rbot_kinematics/data/ur5e.urdf).

With ``camera_source:=simulated`` the depth frames are instead ray-cast from a table scene by a Kinect-like camera
(:mod:`rbot_sim.sim_depth`, noise model in docs/depth_sim.md), with ``T_scene_camera`` as each frame's truth and
the scene mesh written beside the truth file.

The ground truth (parameters, and every published frame's exact transform or joint values) is written as
JSON to ``truth_path`` when the node stops. With ``wait_for_subscribers`` > 0 the clock of the simulation
(``t = 0``) starts only once every enabled sensor topic has that many subscribers; with ``duration`` > 0
the node stops by itself after that many seconds of simulation.
"""
from __future__ import annotations

import hashlib
import json
import pathlib
import struct
import threading
import time
from typing import Any

import numpy as np
import rclpy.duration
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String

from rbot_msgs_py.data import DataFileNotFoundError, data_dir, repo_relative
from rbot_msgs_py.files import read_pcd
from rbot_msgs_py.geometry import numpy_to_pose_array
from rbot_msgs_py.node_utils import LATCHED_QOS, NodeConfigError, Parameters, finite, run_node
from rbot_msgs_py.pointcloud2 import array_to_cloud, cloud_to_array, create_cloud_xyz, unpack_rgb
from rbot_msgs_py.time import ns_to_time
from rbot_sim import ground_truth as gt
from rbot_sim.sim_depth import SimulatedDepth

DEFAULT_SCANS = "kinect_seq_0.pcd,kinect_seq_1.pcd,kinect_seq_2.pcd"
#: The latched model cloud (the first scan, unmoved) for icp_node; its frame is the scans' own.
MODEL_CLOUD_TOPIC = "/camera/depth/model_points"
MODEL_CLOUD_FRAME = "depth_model"


def _scan_folder(scan_dir: str) -> pathlib.Path:
    """The ``scan_dir`` parameter as a folder: '' is the shared data lookup (``rbot_msgs_py.data``)."""
    if scan_dir:
        return pathlib.Path(scan_dir)
    try:
        return data_dir()
    except DataFileNotFoundError as exc:
        raise NodeConfigError(str(exc)) from exc


def _default_urdf() -> str:
    try:
        import rbot_kinematics

        return str(pathlib.Path(rbot_kinematics.__file__).parent / "data" / "ur5e.urdf")
    except ImportError:
        return ""


def _sensor_qos(depth: int) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _traj_dict(traj: Any) -> dict:
    import dataclasses

    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(traj).items()}


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("rbot_sim")
        rates, scan_dir, scans, urdf_path = self._declare()
        self.rng = np.random.default_rng(self.seed)
        self.t0_ns: int | None = None
        self.sensor_pubs: list[Any] = []
        self.truth: dict[str, Any] = {
            "description": "rbot-sim ground truth. Transforms are T_target_source (maps source points into the "
                           "target frame), 4x4 row-major, metres; stamps are ns since the epoch; t is seconds "
                           "since the simulation started (start_ns).",
            "seed": self.seed,
        }
        if self.use_tracker:
            self._start_tracker(rates["tracker"])
        if self.use_camera:
            self._start_camera(rates["camera"], scan_dir, scans)
        if self.use_arm:
            self._start_arm(rates["arm"], urdf_path)
        self.create_timer(0.02, self._start_and_stop)
        self.get_logger().info(f"rbot-sim ready (seed {self.seed}); waiting for {self.wait_subs} subscriber(s)")

    def _declare(self) -> tuple[dict[str, float], str, str, str]:
        """Declare every parameter; returns the rates, the scan folder and names, and the URDF path."""
        p = Parameters(self)
        self.seed = p.declare("seed", 7, "seed of the model, trajectories and noise", read_only=True,
                              integer_range=(0, 2**31 - 1))
        self.duration = p.declare("duration", 0.0, "stop after this many simulated seconds (0: run until stopped)",
                                  read_only=True, floating_range=(0.0, 1e6))
        self.wait_subs = p.declare("wait_for_subscribers", 0, "start t=0 once every sensor topic has this many "
                                   "subscribers", read_only=True, integer_range=(0, 100))
        self.truth_path = p.declare("truth_path", "", "write the ground-truth JSON here on exit ('' = don't)",
                                    read_only=True)
        self.use_tracker = p.declare("tracker", True, "publish the tracker topics", read_only=True)
        self.use_camera = p.declare("camera", True, "publish the depth camera", read_only=True)
        self.use_arm = p.declare("arm", True, "publish joint states and robot_description", read_only=True)
        tracker_rate = p.declare("tracker_rate", 60.0, "tracker frame rate [Hz]", read_only=True,
                                 floating_range=(1.0, 1000.0))
        self.n_fid = p.declare("num_fiducials", 7, "markers on the tracked body", read_only=True, integer_range=(6, 8))
        self.noise = p.declare("tracker_noise", 0.00025, "σ of the Gaussian noise per axis [m]", read_only=True,
                               floating_range=(0.0, 0.01), check=finite)
        self.drop_p = p.declare("tracker_drop_probability", 0.03, "probability that a frame is not published",
                                read_only=True, floating_range=(0.0, 1.0))
        camera_rate = p.declare("camera_rate", 10.0, "depth frame rate [Hz]", read_only=True,
                                floating_range=(0.1, 60.0))
        self.decimation = p.declare("camera_decimation", 4, "keep every n-th row and column of the 640x480 scans "
                                    "(4 gives 160x120, 1 the full frame)", read_only=True, integer_range=(1, 16))
        scan_dir = p.declare("scan_dir", "", "folder of the Kinect scans ('' = rbot_msgs_py.data.data_dir(): "
                             "$RBOT_DATA_DIR, else the repository's data/pcl)", read_only=True)
        scans = p.declare("scans", DEFAULT_SCANS, "comma-separated organized PCD files, used in turn",
                          read_only=True)
        self.camera_source = p.declare("camera_source", "scans", "depth frames: 'scans' (the real Kinect scans "
                                       "moved) or 'simulated' (the ray-cast table scene, rbot_sim.sim_depth)",
                                       read_only=True, choices=("scans", "simulated"))
        arm_rate = p.declare("arm_rate", 500.0, "joint state rate [Hz]", read_only=True,
                             floating_range=(1.0, 5000.0))
        self.missing_every = p.declare("arm_missing_every", 50, "every n-th joint state lacks one joint (0: never)",
                                       read_only=True, integer_range=(0, 100000))
        urdf_path = p.declare("robot_description_path", _default_urdf(), "URDF published on /robot_description",
                              read_only=True)
        p.ready()
        return {"tracker": tracker_rate, "camera": camera_rate, "arm": arm_rate}, scan_dir, scans, urdf_path

    def _start_tracker(self, tracker_rate: float) -> None:
        self.model = gt.model_fiducials(self.n_fid, self.seed)
        self.T_tracker_model = gt.tracker_trajectory(self.seed)
        self.fid_pub = self.create_publisher(PoseArray, "/tracker/fiducials", _sensor_qos(10))
        self.model_pub = self.create_publisher(PoseArray, "/tracker/model_fiducials", LATCHED_QOS)
        self.model_pub.publish(numpy_to_pose_array(self.model, None, "model", self.get_clock().now().nanoseconds))
        self.sensor_pubs.append(self.fid_pub)
        self.truth["tracker"] = {
            "topic": "/tracker/fiducials", "model_topic": "/tracker/model_fiducials", "frame_id": "tracker",
            "model_frame_id": "model", "rate_hz": tracker_rate, "noise_sigma_per_axis_m": self.noise,
            "drop_probability": self.drop_p, "model_fiducials": self.model.tolist(),
            "correspondence": "pose i of each PoseArray is model fiducial i",
            "trajectory_T_tracker_model": _traj_dict(self.T_tracker_model), "frames": [],
        }
        self.create_timer(1.0 / tracker_rate, self._tracker_tick)

    def _start_camera(self, camera_rate: float, scan_dir: str, scans: str) -> None:
        if self.camera_source == "simulated":
            self.sim_depth = SimulatedDepth(self.seed, self.decimation)
            self.cloud_pub = self.create_publisher(PointCloud2, "/camera/depth/points", _sensor_qos(20))
            self.sensor_pubs.append(self.cloud_pub)
            mesh_name = pathlib.Path(self.truth_path).with_suffix(".ply").name if self.truth_path else ""
            self.truth["camera"] = {"topic": "/camera/depth/points", "rate_hz": camera_rate,
                                    "decimation": self.decimation, **self.sim_depth.truth_header(mesh_name)}
            self.create_timer(1.0 / camera_rate, self._sim_camera_tick)
        else:
            scan_path = _scan_folder(scan_dir)
            self._load_scans(scan_path, [s.strip() for s in scans.split(",") if s.strip()])
            self.T_camera_scan = gt.camera_trajectory(self.seed)
            self.cloud_pub = self.create_publisher(PointCloud2, "/camera/depth/points", _sensor_qos(20))
            self.sensor_pubs.append(self.cloud_pub)
            self._publish_model_cloud()
            self.truth["camera"] = {
                "topic": "/camera/depth/points", "frame_id": "camera_depth_optical_frame", "rate_hz": camera_rate,
                "model_topic": MODEL_CLOUD_TOPIC, "model_frame_id": MODEL_CLOUD_FRAME, "model_scan": self.scan_names[0],
                "scan_dir": repo_relative(scan_path), "scans": self.scan_names, "decimation": self.decimation,
                "decimation_rule": "scan[::decimation, ::decimation] of the (480, 640) organized scan",
                "organized_shape": list(self.scan_shape), "fields": "x y z rgb (float32); NaN pixels kept",
                "trajectory_T_camera_scan": _traj_dict(self.T_camera_scan), "frames": [],
            }
            self.create_timer(1.0 / camera_rate, self._camera_tick)

    def _start_arm(self, arm_rate: float, urdf_path: str) -> None:
        self.arm = gt.arm_trajectory(self.seed)
        self.js_pub = self.create_publisher(JointState, "/joint_states", _sensor_qos(1000))
        self.sensor_pubs.append(self.js_pub)
        self.arm_count = 0
        self.truth["arm"] = {
            "topic": "/joint_states", "rate_hz": arm_rate, "names": list(self.arm.names),
            "missing_every": self.missing_every,
            "missing_rule": "message k (0-based) with (k+1) % missing_every == 0 lacks joint "
                            "names[(k // missing_every) % 6]",
            "trajectory": _traj_dict(self.arm), "messages": [],
        }
        if urdf_path:
            path = pathlib.Path(urdf_path)
            if not path.is_file():
                raise NodeConfigError(f"robot_description_path {urdf_path!r} is not a file")
            urdf = path.read_text()
            self.desc_pub = self.create_publisher(String, "/robot_description", LATCHED_QOS)
            self.desc_pub.publish(String(data=urdf))
            self.truth["robot_description"] = {"topic": "/robot_description", "path": repo_relative(path),
                                               "sha256": hashlib.sha256(urdf.encode()).hexdigest()}
        # A paced thread rather than an rclpy timer: a 500 Hz timer in a Python executor that also builds
        # point clouds misses ticks; this keeps the period (the stamps are still the real send times).
        self._arm_period_ns = int(1e9 / arm_rate)
        self._arm_stop = threading.Event()
        self._arm_thread = threading.Thread(target=self._arm_loop, name="rbot-sim-arm", daemon=True)
        self._arm_thread.start()

    def _publish_model_cloud(self) -> None:
        """The first scan's finite points, unmoved (``T = I``: the scan frame), latched: the model icp_node
        registers every frame against, so that the bringup answers with no model file."""
        xyz = self.scan_xyz[0][np.isfinite(self.scan_xyz[0]).all(axis=1)]
        self.model_cloud_pub = self.create_publisher(PointCloud2, MODEL_CLOUD_TOPIC, LATCHED_QOS)
        self.model_cloud_pub.publish(create_cloud_xyz(xyz, MODEL_CLOUD_FRAME, self.get_clock().now().nanoseconds))

    def _load_scans(self, scan_dir: pathlib.Path, names: list[str]) -> None:
        self.scan_names, self.scan_xyz, self.scan_template, self.scan_wire = names, [], [], []
        d = self.decimation
        for name in names:
            arr = read_pcd(scan_dir / name)
            if arr.ndim != 2:
                raise NodeConfigError(f"{scan_dir / name} is not organized (shape {arr.shape})")
            arr = arr[::d, ::d]
            self.scan_shape = arr.shape
            flat = arr.reshape(-1)
            self.scan_xyz.append(np.stack([flat["x"], flat["y"], flat["z"]], axis=1).astype(np.float64))
            rgb = unpack_rgb(flat) if ("rgba" in flat.dtype.names or "rgb" in flat.dtype.names) else None
            # The cloud's point array, built once per scan; each frame only rewrites x, y, z.
            self.scan_template.append(cloud_to_array(create_cloud_xyz(self.scan_xyz[-1], rgb=rgb,
                                                                      organized_shape=arr.shape)).copy())
            # rclpy's conversion of a 5 MB uint8[] is too slow for 10 Hz at full resolution, so the
            # node serializes one message per scan here and, per frame, patches the stamp and the point bytes
            # into a copy of it (CDR: 4-byte encapsulation, header.stamp.sec, .nanosec, ...; data[] is followed
            # only by the 1-byte is_dense). The bytes equal serialize_message() of the same message.
            template = array_to_cloud(self.scan_template[-1], "camera_depth_optical_frame", 0)
            wire = serialize_message(template)
            n = len(template.data)
            offset = len(wire) - 1 - n
            if wire[offset:offset + n] != bytes(template.data):
                raise NodeConfigError("unexpected PointCloud2 CDR layout; cannot patch serialized clouds")
            self.scan_wire.append((bytearray(wire), offset, n))

    # -- time
    def _now(self) -> tuple[int, float] | None:
        if self.t0_ns is None:
            return None
        stamp = self.get_clock().now().nanoseconds
        return stamp, (stamp - self.t0_ns) / 1e9

    def _start_and_stop(self) -> None:
        if self.t0_ns is None:
            if all(p.get_subscription_count() >= self.wait_subs for p in self.sensor_pubs):
                self.t0_ns = self.get_clock().now().nanoseconds
                self.truth["start_ns"] = self.t0_ns
                self.get_logger().info("simulation started")
        elif self.duration > 0 and (self.get_clock().now().nanoseconds - self.t0_ns) / 1e9 >= self.duration:
            self.get_logger().info(f"simulated {self.duration} s; stopping")
            if self.use_arm:
                self._arm_stop.set()
                self._arm_thread.join(timeout=1.0)
            self.write_truth()
            # Let reliable readers take what is still in flight: exiting drops the writers' histories with it.
            for pub in self.sensor_pubs:
                pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0))
            self.context.try_shutdown()

    # -- sensors
    def _tracker_tick(self) -> None:
        now = self._now()
        if now is None:
            return
        stamp, t = now
        T = self.T_tracker_model.at(t)
        dropped = bool(self.rng.random() < self.drop_p)
        measured = gt.transform_points(T, self.model) + self.rng.normal(0.0, self.noise, self.model.shape)
        self.truth["tracker"]["frames"].append({"stamp_ns": stamp, "t": t, "dropped": dropped,
                                                 "T_tracker_model": T.tolist()})
        if not dropped:
            self.fid_pub.publish(numpy_to_pose_array(measured, None, "tracker", stamp))

    def _camera_tick(self) -> None:
        now = self._now()
        if now is None:
            return
        stamp, t = now
        k = len(self.truth["camera"]["frames"]) % len(self.scan_xyz)
        T = self.T_camera_scan.at(t)
        xyz = gt.transform_points(T, self.scan_xyz[k])
        points = self.scan_template[k].copy()
        points["x"], points["y"], points["z"] = (xyz[:, i].reshape(self.scan_shape) for i in range(3))
        wire, offset, n = self.scan_wire[k]
        struct.pack_into("<iI", wire, 4, *divmod(stamp, 10**9))
        np.frombuffer(wire, dtype=np.uint8)[offset:offset + n] = points.reshape(-1).view(np.uint8)
        wire[-1] = int(bool(np.isfinite(xyz).all()))
        self.cloud_pub.publish(bytes(wire))
        self.truth["camera"]["frames"].append({"stamp_ns": stamp, "t": t, "scan": self.scan_names[k],
                                                "T_camera_scan": T.tolist()})

    def _sim_camera_tick(self) -> None:
        now = self._now()
        if now is None:
            return
        stamp, t = now
        frames = self.truth["camera"]["frames"]
        points, T = self.sim_depth.frame(len(frames), t)
        self.cloud_pub.publish(create_cloud_xyz(points.reshape(-1, 3), "camera_depth_optical_frame", stamp,
                                                organized_shape=self.sim_depth.shape))
        frames.append({"index": len(frames), "stamp_ns": stamp, "t": t, "T_scene_camera": T.tolist()})

    def _arm_loop(self) -> None:
        next_ns = time.monotonic_ns()
        while not self._arm_stop.is_set():
            next_ns += self._arm_period_ns
            delay = next_ns - time.monotonic_ns()
            if delay > 0:
                self._arm_stop.wait(delay / 1e9)
            elif delay < -50 * self._arm_period_ns:
                next_ns = time.monotonic_ns()  # far behind (process was stopped): don't burst to catch up
            if not self.context.ok():
                return  # Ctrl-C or SIGTERM shut the context down before destroy_node stopped this thread
            try:
                self._arm_tick()
            except Exception as exc:  # noqa: BLE001 - never kill the thread; say why once per error kind
                if not self.context.ok():
                    return  # the context went down between the check and the publish
                self.get_logger().error(f"arm tick failed: {exc!r}", throttle_duration_sec=5.0)

    def _arm_tick(self) -> None:
        now = self._now()
        if now is None:
            return
        stamp, t = now
        q, dq = self.arm.at(t)
        names = list(self.arm.names)
        k = self.arm_count
        self.arm_count += 1
        missing = None
        if self.missing_every and (k + 1) % self.missing_every == 0:
            j = (k // self.missing_every) % len(names)
            missing = names[j]
            keep = [i for i in range(len(names)) if i != j]
            names, q, dq = [names[i] for i in keep], q[keep], dq[keep]
        msg = JointState(name=names, position=q.tolist(), velocity=dq.tolist())
        msg.header.stamp = ns_to_time(stamp)
        self.js_pub.publish(msg)
        self.truth["arm"]["messages"].append({"stamp_ns": stamp, "t": t, "missing": missing,
                                               "position": q.tolist()})

    def write_truth(self) -> None:
        if self.truth_path and not getattr(self, "_truth_written", False):
            path = pathlib.Path(self.truth_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(self.truth, indent=1))
            if self.use_camera and self.camera_source == "simulated":
                self.sim_depth.write_mesh(path.with_suffix(".ply"))  # the truth's mesh_file, beside it
            self._truth_written = True

    def destroy_node(self) -> None:
        if self.use_arm:
            self._arm_stop.set()
            self._arm_thread.join(timeout=1.0)
        self.write_truth()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
