"""icp_node: registers every depth-camera scan to a model by ICP (RBOT101 §3.3, Algorithm 1).

The story: declare parameters (defaults from :class:`~rbot_registration.icp.IcpSettings`); load the model from
``model_path`` (PCD/PLY point cloud, STL/PLY/OBJ mesh) or the latched ``~/model`` PointCloud2 and prepare it once
(:func:`~rbot_registration.icp.prepare_target`); for each scan on ``~/scan`` convert it to points, call
:func:`~rbot_registration.icp.icp`, and publish, stamped with the scan's stamp:

- ``~/transform`` geometry_msgs/TransformStamped ``T_model_scan`` (header.frame_id = the model frame,
  child_frame_id = the scan's frame), when the result is good: converged and locked on (``fitness >= min_fitness``
  and inlier RMSE at most 0.2 of the correspondence distance, :func:`rbot_registration.spacing.lost_reasons`);
- ``~/pose``      geometry_msgs/PoseWithCovarianceStamped, the same good result as a pose of the moving frame
  (the scan's frame, or ``base_frame``) in the model frame, with the covariance ICP computes converted to ROS's
  ``(x, y, z, rot x, rot y, rot z)`` order (:mod:`rbot_msgs_py.registration_output`);
- ``/tf``          the good result as tf2_msgs/TFMessage when ``publish_tf`` (``invert_tf``, ``base_frame``:
  :mod:`rbot_registration.nodes.tf_output`, KISS-ICP's meaning);
- ``~/aligned``   sensor_msgs/PointCloud2 of the scan's finite points in the model frame (``publish_aligned``);
- ``/diagnostics`` fitness, inlier_rmse, iterations, stop reason, degeneracy, latency, dropped scans; a result
  that is not good is flagged here (WARN) and not published on ~/transform.

No backlog: the scans have a thread of their own (:class:`rbot_msgs_py.own_thread.OwnThreadSubscription`, sensor
QoS, depth 1), which takes a scan only when it has answered the last one, so a newer scan overwrites an older one in
DDS's queue of one and the newest wins, never deserialized when overtaken. A scan is taken raw and read in place
(:mod:`rbot_msgs_py.pointcloud2_cdr`): a VGA frame is 3.7 MB, and rclpy's deserializing of every frame on the
executor's thread cost as much CPU as the registration. ``/diagnostics`` counts every scan not answered and why:
``skipped_superseded`` (overtaken in the queue, or lost on the way: the gaps in the publisher's sequence numbers),
``skipped_no_model``, ``skipped_rejected`` (bad input or a result not vouched for); ``dropped_scans`` is their sum.
Latency is counted from DDS's receipt of the scan. A worker thread prepares the model, and a scan that arrives
meanwhile waits for it. With ``tracking`` each frame starts from the last good result, and with
``constant_velocity`` from it moved on by the last good frame-to-frame motion.

``association: projective`` is the depth-camera path (:mod:`rbot_registration.projective`): an organized scan
(height > 1, a pinhole depth image) is matched by projecting it into the model rendered at the start pose, coarse to
fine, point-to-plane (a noise model and a kernel included), no kd-tree search; a frame it does not lock on to (from
a start too far off) is registered again by the kd-tree (``ProjectiveTracker.register_or_nearest``). With another
method, trimming or matching both ways, and for unorganized scans or organized ones whose points are not on a
pinhole camera's pixels, the scan takes :func:`~rbot_registration.icp.icp` (``association`` on /diagnostics names
the one used).
"""
from __future__ import annotations

import dataclasses
import pathlib
import threading
import time

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from numpy.lib.recfunctions import structured_to_unstructured
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from rbot_geometry import se3
from rbot_msgs_py.geometry import matrix_to_transform_stamped
from rbot_msgs_py.lateness import Lateness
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
from rbot_msgs_py.own_thread import OwnThreadSubscription
from rbot_msgs_py.pointcloud2 import PointCloudError, cloud_to_array, cloud_to_xyz, create_cloud_xyz
from rbot_msgs_py.pointcloud2_cdr import CloudView, cloud_from_cdr
from rbot_msgs_py.registration_output import pose_with_covariance_stamped
from rbot_msgs_py.time import time_to_ns
from rbot_registration.icp import IcpResult, IcpSettings, Target, icp, prepare_target
from rbot_registration.models import load_target
from rbot_registration.nodes.icp_params import DEFAULTS, declare_parameters, initial_guess_matrix
from rbot_registration.nodes.tf_output import RegistrationTf, TfLookupError
from rbot_registration.nodes.tracking import Recovery
from rbot_registration.projective import NotPinholeError, ProjectiveTracker, organized_points
from rbot_registration.sanity import icp_problems, points_problems, scene_bounds
from rbot_registration.spacing import lost_reasons

__all__ = ["IcpNode", "main"]

#: Parameters that change how the model is prepared (normals, downsampling): the target is rebuilt for them.
_TARGET_PARAMS = {"method", "voxel_size", "downsample_target", "normal_k", "normal_radius", "model_path"}
_SCAN_QOS = sensor_qos(1)
MIN_SCAN_POINTS = 10  # fewer finite points than this cannot vouch for a 6-DOF pose (issue 13's quality rule)
#: Scans up to this size reuse the last one's memory (run_node's ``reuse_buffers_up_to``): 1280x720 xyz with
#: 16-byte points is 14.7 MB; at 30 Hz, fresh pages for each frame's copies cost more than its take.
SCAN_BUFFERS = 16 * 2**20


class IcpNode(Node):
    """ICP of the newest scan against a prepared model, in a worker thread; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__("icp_node", **kwargs)
        self._params = p = Parameters(self, cross_check=self._check, on_change=self._apply)
        declare_parameters(p)
        try:
            self._settings = self._make_settings({})
        except ValueError as exc:
            raise NodeConfigError(f"icp_node settings: {exc}") from None
        self._lock = threading.Condition()
        self._last_seq: int | None = None  # the last scan's publication sequence number (overtaken = the gaps)
        self._preparing = False  # the worker is preparing a model
        self._model_points: np.ndarray | None = None  # a ~/model cloud, kept to re-prepare it
        self._model_frame = "model"
        self._target: Target | None = None
        self._bounds = None  # the target's SceneBounds, set with it by the worker
        self._target_dirty = False
        self._last_good: np.ndarray | None = None
        self._motion: np.ndarray | None = None  # last good frame-to-frame motion (constant_velocity)
        self._tracker: ProjectiveTracker | None = None
        self._skipped = {"superseded": 0, "no_model": 0, "rejected": 0}
        self._last_ns: int | None = None
        self._used = "nearest"  # the association the last scan took (diagnostics)
        self._processed = 0
        self._stop = False
        path = p.value("model_path")
        if path:
            if not pathlib.Path(path).is_file():
                raise NodeConfigError(f"model_path {path!r} is not a file")
            self._target_dirty = True  # prepared by the worker, so startup stays quick

        self._pub_tf = self.create_publisher(TransformStamped, "~/transform", 10)
        self._pub_aligned = self.create_publisher(PointCloud2, "~/aligned", 2)
        self._pub_pose = self.create_publisher(PoseWithCovarianceStamped, "~/pose", 10)
        self._tf = RegistrationTf(self, p, "scan")
        self._recovery = Recovery(  # when tracking is lost (rbot_registration.nodes.tracking)
            self, p, self._tf, map_frame=lambda: self._params.value("model_frame_id") or self._model_frame)
        self._diag = Diagnostics(self, "icp")
        self._late = Lateness(self, p, default_ms=33.0, bounds="from a scan's receipt to its outputs published "
                              "(latency_ms; 33 ms is one frame at 30 Hz).")
        self.create_subscription(PointCloud2, "~/model", self._on_model, LATCHED_QOS)
        self._scan_sub = OwnThreadSubscription(self, PointCloud2, "~/scan", self._on_scan, _SCAN_QOS,
                                               name="icp_node-scan", raw=True, message_info=True)
        self._worker = threading.Thread(target=self._run, name="icp_node-worker", daemon=True)
        self._worker.start()
        p.ready()
        self.get_logger().info(f"ready: {self._settings.method}, model "
                               f"{'from ' + path if path else 'from ~/model (waiting)'}")

    # ------------------------------------------------------------------------------------------- parameters
    def _make_settings(self, changes: dict) -> IcpSettings:
        v = {k: changes.get(k, self._params.value(k)) for k in (
            "method", "max_correspondence_distance", "max_iterations", "tolerance", "transform_epsilon",
            "voxel_size", "downsample_target", "trim_fraction", "kernel", "kernel_scale", "noise_model", "normal_k",
            "normal_radius")}
        v["kernel_scale"] = v["kernel_scale"] or None
        v["max_correspondence_distance"] = v["max_correspondence_distance"] or None  # 0: derived per scan
        v["normal_radius"] = v["normal_radius"] or None
        return dataclasses.replace(DEFAULTS, **v)

    def _check(self, changes: dict) -> str | None:
        try:
            self._next_settings = self._make_settings(changes)
        except ValueError as exc:
            return str(exc)
        path = changes.get("model_path")
        if path and not pathlib.Path(path).is_file():
            return f"model_path {path!r} is not a file"
        return None

    def _apply(self, names: set[str]) -> None:
        with self._lock:
            self._settings = self._next_settings
            if names & _TARGET_PARAMS:
                self._target_dirty = True
            if "model_path" in names:
                self._model_points = None  # the file now wins over an earlier ~/model message
            if "initial_guess" in names or "model_path" in names:
                self._last_good = self._motion = None
            self._tracker = None  # made again with the new settings
            self._lock.notify_all()

    # ------------------------------------------------------------------------------------------- callbacks
    def _on_model(self, msg: PointCloud2) -> None:
        try:
            xyz, _ = cloud_to_xyz(msg)
            if xyz.shape[0] == 0:
                raise ValueError("model cloud has no finite points")
        except ValueError as exc:
            self._diag.reject("model PointCloud2", exc, msg.header.stamp)
            return
        with self._lock:
            self._model_points, self._model_frame = xyz, msg.header.frame_id or "model"
            self._target_dirty, self._last_good, self._motion = True, None, None
            self._lock.notify_all()

    def _on_scan(self, serialized: bytes, info: dict) -> None:
        """Register one scan, on the scan thread (module docstring): its bytes are read in place, not
        deserialized, and the next scan is only taken once this one is answered, so the newest waits in DDS."""
        received_ns = info.get("received_timestamp") or time.time_ns()
        try:
            msg = cloud_from_cdr(serialized)
        except PointCloudError as exc:
            with self._lock:
                self._skipped["rejected"] += 1
            self._diag.reject("scan", exc)
            return
        self._late.received(msg.header.stamp)
        self._count_overtaken(info.get("publication_sequence_number"))
        with self._lock:
            while (self._target_dirty or self._preparing) and not self._stop:
                self._lock.wait(0.1)  # a model is being prepared: this scan is registered against it
            if self._stop:
                return
            settings, target, init = self._settings, self._target, self._start()
        try:
            self._process(msg, received_ns, settings, target, init)
        except Exception as exc:  # last line of defence: the node must survive any bad scan
            if self.context.ok():  # else shutting down mid-scan: the publishers went with the context
                self._diag.reject("scan", exc, msg.header.stamp)

    def _count_overtaken(self, seq: int | None) -> None:
        """Scans the publisher sent since the last one taken were overtaken in the queue of one (or lost on the
        way): the gap in its publication sequence numbers. A number that goes back is a new publisher."""
        with self._lock:
            gap = seq - self._last_seq - 1 if seq is not None and self._last_seq is not None else 0
            self._last_seq = seq
            if gap > 0:
                self._skipped["superseded"] += gap
        for _ in range(max(gap, 0)):
            self._late.overtaken()

    # ------------------------------------------------------------------------------------------- worker
    def _run(self) -> None:
        """Prepares the model (from model_path or ~/model) whenever it or a setting it depends on changes."""
        while True:
            with self._lock:
                while not self._stop and not self._target_dirty:
                    self._lock.wait()
                if self._stop:
                    return
                settings, points = self._settings, self._model_points
                self._target_dirty, self._preparing = False, True
            try:
                self._prepare(settings, points)
            finally:
                with self._lock:
                    self._preparing = False
                    self._lock.notify_all()

    def _prepare(self, settings: IcpSettings, points: np.ndarray | None) -> None:
        path = self._params.value("model_path")
        t0 = time.monotonic()
        try:
            if points is not None:
                target, frame = prepare_target(points, settings=settings), self._model_frame
            elif path:
                target, frame = load_target(path, settings), "model"
            else:
                return
        except (ValueError, OSError) as exc:
            self._diag.reject("model", exc)
            return
        _warm_up(target, settings)
        with self._lock:
            self._target, self._model_frame, self._tracker = target, frame, None
            self._bounds = scene_bounds(target.points)  # only the worker reads it, with this target
        self.get_logger().info(f"model prepared: {target.kind}, {target.points.shape[0]} points"
                               f"{', normals' if target.has_normals else ''} in {time.monotonic() - t0:.2f} s")

    def _process(self, msg: CloudView | PointCloud2, received_ns: int, settings: IcpSettings, target: Target | None,
                 init: np.ndarray) -> None:
        if target is None:
            self._skipped["no_model"] += 1
            self._diag.publish(WARN, "no model yet (model_path or latched ~/model); scan skipped",
                               stamp=msg.header.stamp)
            return
        try:
            stamp_ns = time_to_ns(msg.header.stamp)
            xyz, bad_input, result = self._register(msg, settings, target, init(stamp_ns))
        except ValueError as exc:  # PointCloudError, RegistrationError (empty, all-NaN, too few matches)
            self._skipped["rejected"] += 1
            self._diag.reject("scan", exc, msg.header.stamp)
            return
        # The output-quality rule (rbot_registration.sanity): a result the scene cannot vouch for is an ERROR,
        # never published as good and never a tracking seed, whatever fitness says (1.0 at an infinite distance).
        problems = bad_input or icp_problems(result, xyz, self._bounds, min_overlap=self._params.value("min_fitness"),
                                             max_correspondence_distance=result.max_correspondence_distance)
        if problems:
            self._processed += 1
            self._skipped["rejected"] += 1
            self._recovery.update(False, msg.header.frame_id)
            values = _values(result, 0.0, self._skipped, self._processed, self._used) if result else None
            self._diag.reject("scan", "result not vouched for: " + "; ".join(problems), msg.header.stamp,
                              dict(values) if values else None)
            return
        lost = lost_reasons(result.fitness, result.inlier_rmse, result.max_correspondence_distance,
                            self._params.value("min_fitness"))
        good = result.converged and not lost
        recovery_note = self._recovery.update(good, msg.header.frame_id)
        frame = self._params.value("model_frame_id") or self._model_frame
        T = result.T_target_source
        if good:
            scan_frame = msg.header.frame_id or "scan"
            self._pub_tf.publish(matrix_to_transform_stamped(T, frame, scan_frame, stamp_ns))
            self._publish_pose(T, result.covariance, frame, scan_frame, stamp_ns, msg.header.stamp)
            self._remember(np.array(T), stamp_ns)
            if self._params.value("publish_aligned"):
                self._pub_aligned.publish(create_cloud_xyz(xyz @ T[:3, :3].T + T[:3, 3], frame, stamp_ns))
        self._processed += 1
        latency_ms = (time.time_ns() - received_ns) / 1e6  # from DDS's receipt (system clock, as its stamp)
        self._late.answered_ms(latency_ms)
        level, message = (OK, "ok") if good else (WARN, (
            f"not converged ({result.stop_reason})" if not result.converged else "lost: " + "; ".join(lost)) +
            ": transform flagged, not published")
        self._diag.publish(level, message + (f"; {recovery_note}" if recovery_note else ""),
                           _values(result, latency_ms, self._skipped, self._processed, self._used)
                           + self._recovery.values(), msg.header.stamp)

    def _register(self, msg: CloudView | PointCloud2, settings: IcpSettings, target: Target, init: np.ndarray):
        """(finite points the output rule checks, their problems, the IcpResult or None when they have some)."""
        if self._params.value("association") == "projective" and msg.height > 1 and _projective_applies(
                settings, target):
            arr = cloud_to_array(msg)
            if arr.dtype.names is None or not {"x", "y", "z"} <= set(arr.dtype.names):
                raise ValueError(f"scan has no x, y, z fields: {arr.dtype.names}")
            org = structured_to_unstructured(arr[["x", "y", "z"]], copy=False)  # a view of the scan's bytes
            if org.shape != arr.shape + (3,):
                raise ValueError(f"scan's x, y, z fields must be one number each, got {org.shape[-1]} numbers")
            xyz = organized_points(org, 4)  # the rule's checks are fractions and bounds: 1 pixel in 16 will do
            bad_input = points_problems(xyz, MIN_SCAN_POINTS)
            if bad_input:
                return xyz, bad_input, None
            tracker = self._tracker  # read once: a parameter change may drop it meanwhile
            if tracker is None or tracker.target is not target:
                tracker = self._tracker = ProjectiveTracker(target, settings)
            try:
                result, self._used = tracker.register_or_nearest(org, init, self._params.value("min_fitness"))
                return xyz, bad_input, result
            except NotPinholeError:  # e.g. a moved copy of a scan: its pixels are not a camera's; match by kd-tree
                pass
        xyz, _ = cloud_to_xyz(msg)
        bad_input = points_problems(xyz, MIN_SCAN_POINTS)
        self._used = "nearest"
        return xyz, bad_input, (None if bad_input else icp(xyz, target, settings, init))

    def _start(self):
        """``init(stamp_ns)``: the start of the next scan (the last good result, moved on at its velocity)."""
        seed = self._recovery.seed(self._last_good, initial_guess_matrix(self._params.value("initial_guess")))
        if seed is not None:  # a pose on ~/initialpose, or tracking lost
            return lambda stamp_ns: seed
        tracking = self._last_good is not None and self._params.value("tracking")
        if not tracking:
            guess = initial_guess_matrix(self._params.value("initial_guess"))
            return lambda stamp_ns: guess
        last, motion = self._last_good, self._motion if self._params.value("constant_velocity") else None
        if motion is None:
            return lambda stamp_ns: last
        xi, last_ns, dt_ns = motion

        def predict(stamp_ns: int) -> np.ndarray:
            scale = (stamp_ns - last_ns) / dt_ns
            return last if not 0 < scale <= 3 else last @ se3.exp(scale * xi)  # gaps beyond 3 frames: no guess
        return predict

    def _remember(self, T: np.ndarray, stamp_ns: int) -> None:
        """Keep a good result as the tracking seed, and the body-frame motion since the previous one per ns."""
        with self._lock:
            prev, prev_ns = self._last_good, getattr(self, "_last_ns", None)
            self._motion = None
            if prev is not None and prev_ns is not None and stamp_ns > prev_ns:
                self._motion = (se3.log(se3.inverse(prev) @ T), stamp_ns, stamp_ns - prev_ns)
            self._last_good, self._last_ns = T, stamp_ns

    def _publish_pose(self, T: np.ndarray, cov: np.ndarray, frame: str, scan_frame: str, stamp_ns: int,
                      stamp) -> None:
        """~/pose and /tf for the moving frame (the scan's, or base_frame's when its link is known)."""
        try:
            T_moving, moving = self._tf.moving(T, scan_frame)
        except TfLookupError as exc:
            self._diag.publish(WARN, f"{exc}: ~/pose and /tf skipped for this scan", stamp=stamp)
            return
        self._pub_pose.publish(pose_with_covariance_stamped(T_moving, cov, frame, stamp_ns))
        self._tf.publish(T_moving, frame, moving, stamp_ns)

    def destroy_node(self) -> None:
        with self._lock:
            self._stop = True
            self._lock.notify_all()
        self._scan_sub.close(timeout_s=5.0)
        self._worker.join(timeout=5.0)
        super().destroy_node()


def _warm_up(target: Target, settings: IcpSettings) -> None:
    """One small untimed registration of the model against itself, so that the compiled loops are loaded
    (or, on a machine's first run, compiled) here rather than while the first scan waits, when
    newer scans would be skipped. Its result is discarded; a model it cannot register still serves."""
    sample = target.points[:: max(1, target.points.shape[0] // 500)]
    try:
        icp(sample, target, dataclasses.replace(settings, max_iterations=2, voxel_size=0.0))
    except ValueError:  # e.g. too few matches on a sparse model: the first real scan reports its own errors
        return


def _projective_applies(settings: IcpSettings, target: Target) -> bool:
    """Projective association is point-to-plane (a noise model and a kernel included) against a point cloud with
    normals: with another method, trimming or matching both ways the scan takes kd-tree ICP (``association`` on
    /diagnostics says which ran)."""
    return (target.kind == "points" and target.normals is not None and settings.method == "point_to_plane"
            and settings.trim_fraction >= 1.0 and not settings.bidirectional)


def _values(r: IcpResult, latency_ms: float, skipped: dict, processed: int, used: str) -> list[tuple[str, object]]:
    return [
        ("association", used),
        ("fitness", r.fitness), ("inlier_rmse", r.inlier_rmse), ("iterations", r.iterations),
        ("converged", r.converged), ("stop_reason", r.stop_reason), ("num_inliers", r.num_inliers),
        ("num_source_points", r.num_source_points), ("degeneracy", r.degeneracy.classification),
        ("unconstrained", "; ".join(r.degeneracy.unconstrained) or "none"),
        ("condition_number", r.degeneracy.condition_number),
        ("latency_ms", latency_ms), ("dropped_scans", sum(skipped.values())), ("processed_scans", processed),
        *((f"skipped_{why}", n) for why, n in skipped.items()),
        ("T_model_scan", r.T_target_source.ravel()),
        ("covariance", r.covariance.ravel()),  # (6, 6) row-major, [ω; v] left perturbation (CONVENTIONS.md)
        ("max_correspondence_distance", r.max_correspondence_distance),  # the gate used (derived when 0)
    ]


def main(args: list[str] | None = None) -> int:
    return run_node(IcpNode, args, reuse_buffers_up_to=SCAN_BUFFERS)


if __name__ == "__main__":
    raise SystemExit(main())
