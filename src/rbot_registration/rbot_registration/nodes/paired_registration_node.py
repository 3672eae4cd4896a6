"""paired_registration_node: a tracker's measured fiducials against a model, by Kabsch or Horn (RBOT101 §3.2).

The story: declare parameters; take the model from the latched ``~/model`` PoseArray or the ``model_points`` file
(PCD/PLY/CSV, row i = marker i); for every measurement (``~/measured`` PoseArray, or ``~/measured_cloud``
PointCloud2) pair each measured marker with its model row by marker id; call
:func:`~rbot_registration.paired.register_paired`; publish, stamped with the measurement's stamp:

- ``~/transform``  geometry_msgs/TransformStamped ``T_model_measured`` (header.frame_id = the model frame,
  child_frame_id = the measurement frame), only when ``FRE <= max_fre``;
- ``~/fre``        std_msgs/Float64, the RMS fiducial registration error in metres, for every solved measurement;
- ``/tf``          the good result as tf2_msgs/TFMessage when ``publish_tf`` (``invert_tf``, ``base_frame``:
  :mod:`rbot_registration.nodes.tf_output`, KISS-ICP's meaning);
- ``~/markers``    visualization_msgs/MarkerArray in the model frame, for every solved measurement while someone
  subscribes: the model fiducials, the measured ones mapped into the model frame (``s R q + t``) and a residual
  line between each pair, so a person sees the fit in RViz;
- ``/diagnostics`` FRE, per-fiducial residuals, condition, scale, expected TRE and the status. A result with
  ``FRE > max_fre`` is flagged here (WARN, with the rejected transform) and *not* published as good.

Marker ids (how a dropped marker is handled): in a PoseArray, ``poses[i]`` is marker ``i``, and a marker the
tracker did not see is sent with a NaN position; in a PointCloud2 an ``id`` field names each point's marker (so a
shorter cloud is fine), or without it the same index/NaN rule holds. A shorter PoseArray without NaN
placeholders carries no ids: it is rejected with a clear error, never paired by guesswork.
"""
from __future__ import annotations

import inspect
import math
import threading

import numpy as np
from geometry_msgs.msg import PoseArray, TransformStamped
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float64, Header
from visualization_msgs.msg import MarkerArray

from rbot_msgs_py.files import read_points, structured_to_xyz
from rbot_msgs_py.geometry import fiducials_from_pose_array, matrix_to_transform_stamped, pose_array_to_numpy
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
from rbot_msgs_py.pointcloud2 import fiducials_from_cloud
from rbot_msgs_py.registration_output import fiducial_markers
from rbot_msgs_py.time import time_to_ns
from rbot_registration.errors import EmptyInputError, MismatchedPointsError, TooFewPointsError
from rbot_registration.nodes.tf_output import RegistrationTf, TfLookupError
from rbot_registration.paired import PairedResult, register_paired
from rbot_registration.sanity import paired_problems, points_problems

__all__ = ["PairedRegistrationNode", "main"]

#: The core's defaults are the node's defaults (one source of truth).
_CORE = {k: v.default for k, v in inspect.signature(register_paired).parameters.items()}
METHODS = ("kabsch", "horn")
MIN_POINTS = 3  # the fewest fiducials a rigid registration can use
_MAX_LISTED = 64  # per-fiducial entries in one diagnostic (a huge measurement must not make a huge status)


def _load_model_file(path: str) -> np.ndarray:
    """(N, 3) model fiducials of a point file, row i = marker i; every row must be finite."""
    xyz, finite = structured_to_xyz(read_points(path), remove_nonfinite=False)
    if not finite.all():
        raise ValueError(f"model_points {path!r}: rows {np.flatnonzero(~finite).tolist()} are not finite")
    if xyz.shape[0] < MIN_POINTS:
        raise TooFewPointsError(f"model_points {path!r} has {xyz.shape[0]} points; at least {MIN_POINTS} needed")
    return xyz


def pair_by_id(model: np.ndarray, xyz: np.ndarray, ids: np.ndarray,
               n_entries: int | None) -> tuple[np.ndarray, np.ndarray]:
    """The model rows and measured rows that belong together: ``(model (K, 3), measured (K, 3))``.

    ``ids`` are the marker ids (model rows) of the measured points ``xyz``. ``n_entries`` is None when the ids
    were carried explicitly (an ``id`` field); otherwise it is the message's length, and the ids are positions
    in it, which only mean marker ids when the message has one entry (NaN for unseen) per model marker.
    """
    n = model.shape[0]
    if n_entries == 0 or ids.size == 0:
        raise EmptyInputError("measurement holds no finite fiducials")
    if n_entries is not None and n_entries != n:
        raise MismatchedPointsError(
            f"measurement has {n_entries} fiducials but the model has {n}, and it carries no marker ids (send one "
            "entry per marker with NaN for an unseen one, or a PointCloud2 with an 'id' field)")
    if ids.size and int(ids.min()) < 0:  # a reader's bug must be an error here, never a negative index
        raise MismatchedPointsError(f"measurement has negative marker ids {ids[ids < 0].tolist()[:10]}")
    if ids.size and int(ids.max()) >= n:
        raise MismatchedPointsError(f"measurement has marker ids {ids[ids >= n].tolist()[:_MAX_LISTED]}, but the "
                                    f"model has only "
                                    f"{n} markers (ids 0..{n - 1})")
    if np.unique(ids).size != ids.size:
        raise MismatchedPointsError(f"measurement repeats marker ids: {ids.tolist()[:_MAX_LISTED]}")
    return model[ids], xyz


def _declare_parameters(p: Parameters) -> None:
    """Every parameter but RegistrationTf's (publish_tf, invert_tf, base_frame), with its description and range."""
    p.declare("method", _CORE["method"], "Closed form: kabsch (SVD, RBOT101 §3.2.1) or horn (unit quaternion, "
              "RBOT101 §3.2.3); both minimise the same cost.", choices=METHODS)
    p.declare("with_scale", _CORE["with_scale"], "Also estimate a scale s (model ~= s R measured + t, "
              "RBOT101 eq. 3.2.27).")
    p.declare("min_points", MIN_POINTS, "Fewest paired fiducials to register (after dropping unseen markers).",
              integer_range=(MIN_POINTS, 10000))
    p.declare("max_fre", 1e-3, "Metres. A result whose FRE exceeds this is flagged in /diagnostics and not "
              "published on ~/transform; inf disables the check.", floating_range=(0.0, math.inf))
    p.declare("degeneracy_tolerance", _CORE["degeneracy_tol"], "Collinearity test: sigma_2 <= tol * sigma_1 "
              "of the centred fiducials rejects the set.", floating_range=(0.0, 1.0))
    p.declare("fle", 0.0, "Metres: assumed RMS fiducial localisation error for the expected TRE (FWM 1998) "
              "in /diagnostics; 0 = do not report.", floating_range=(0.0, 1.0))
    p.declare("target_points", [0.0, 0.0, 0.0], "Flat [x, y, z, ...] targets in the model frame for the "
              "expected TRE (needs fle > 0).", constraints="3k finite values (k >= 1), metres",
              check=lambda v: None if len(v) % 3 == 0 and len(v) > 0
              and all(math.isfinite(x) for x in v) else f"needs 3k finite values, got {len(v)}")
    p.declare("model_points", "", "Model fiducials from a file (.csv with x,y,z columns, .pcd, .ply), row "
              "i = marker i. Empty: use the latched ~/model topic (a later ~/model message replaces it).")
    p.declare("output_frame_id", "", "header.frame_id of ~/transform (the model frame). Empty: the ~/model "
              "message's frame_id, or 'model' for a file model.")
    p.declare("child_frame_id", "", "child_frame_id of ~/transform. Empty: the measurement's frame_id.")
    p.declare("qos_depth", 50, "Queue depth of ~/measured and ~/measured_cloud (sensor QoS: best effort, "
              "volatile). Each measurement is solved in about a millisecond, so a deep queue costs no lag "
              "in steady state and absorbs a stall of depth / rate seconds (50 at a 60 Hz tracker: 0.8 s) "
              "instead of dropping measurements; the sensor-QoS default of 5 lost 4 % of a 54 Hz tracker "
              "bag on a busy machine.", read_only=True, integer_range=(1, 100000))
    p.declare("marker_diameter", 0.01, "Metres: sphere size of ~/markers (residual lines are a fifth of it).",
              floating_range=(1e-6, 10.0))


class PairedRegistrationNode(Node):
    """Registers measured fiducials to the model for every measurement; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__("paired_registration_node", **kwargs)
        self._lock = threading.Lock()
        self._model: np.ndarray | None = None
        self._model_frame = "model"
        self._file_model: np.ndarray | None = None
        self._params = p = Parameters(self, cross_check=self._check, on_change=self._apply)
        _declare_parameters(p)
        path = p.value("model_points")
        if path:
            try:
                self._set_model(_load_model_file(path), "model")
            except (ValueError, OSError) as exc:
                raise NodeConfigError(f"model_points {path!r} does not load: {exc}") from None

        self._pub_tf = self.create_publisher(TransformStamped, "~/transform", 10)
        self._pub_fre = self.create_publisher(Float64, "~/fre", 10)
        self._pub_markers = self.create_publisher(MarkerArray, "~/markers", 10)
        self._tf = RegistrationTf(self, p, "measurement")
        self._diag = Diagnostics(self, "paired registration")
        self._late = Lateness(self, p, default_ms=20.0, bounds="from a measurement's receipt to its outputs "
                              "published (~/fre, ~/transform, /tf, ~/markers).")
        self.create_subscription(PoseArray, "~/model", self._on_model, LATCHED_QOS)
        self.create_subscription(PoseArray, "~/measured", self._on_measured_poses, sensor_qos(p.value("qos_depth")))
        self.create_subscription(PointCloud2, "~/measured_cloud", self._on_measured_cloud,
                                 sensor_qos(p.value("qos_depth")))
        p.ready()
        self.get_logger().info(f"ready: {p.value('method')}"
                               f"{' with scale' if p.value('with_scale') else ''}, model "
                               f"{'from ' + path if path else 'from ~/model (waiting)'}")

    # ------------------------------------------------------------------------------------------- parameters
    def _check(self, changes: dict) -> str | None:
        if "model_points" in changes and changes["model_points"]:
            try:
                self._file_model = _load_model_file(changes["model_points"])
            except (ValueError, OSError) as exc:
                return f"model_points {changes['model_points']!r} does not load: {exc}"
        return None

    def _apply(self, names: set[str]) -> None:
        if "model_points" in names and self._params.value("model_points") and self._file_model is not None:
            self._set_model(self._file_model, "model")

    def _set_model(self, model: np.ndarray, frame_id: str) -> None:
        with self._lock:
            self._model, self._model_frame = model, frame_id or "model"
        self.get_logger().info(f"model: {model.shape[0]} fiducials in frame {self._model_frame!r}")

    # ------------------------------------------------------------------------------------------- callbacks
    def _on_model(self, msg: PoseArray) -> None:
        try:
            xyz, _ = pose_array_to_numpy(msg)
            if xyz.shape[0] < MIN_POINTS:
                raise TooFewPointsError(f"model has {xyz.shape[0]} fiducials; at least {MIN_POINTS} needed")
        except ValueError as exc:
            self._diag.reject("model PoseArray", exc, msg.header.stamp)
            return
        self._set_model(xyz, msg.header.frame_id)

    def _on_measured_poses(self, msg: PoseArray) -> None:
        received = self._late.received(msg.header.stamp)
        xyz, ids = fiducials_from_pose_array(msg)
        self._register(xyz, ids, len(msg.poses), msg.header, "measured PoseArray", received)

    def _on_measured_cloud(self, msg: PointCloud2) -> None:
        received = self._late.received(msg.header.stamp)
        try:
            xyz, ids, has_ids = fiducials_from_cloud(msg)
        except ValueError as exc:
            self._diag.reject("measured PointCloud2", exc, msg.header.stamp)
            return
        self._register(xyz, ids, None if has_ids else msg.width * msg.height, msg.header, "measured PointCloud2",
                       received)

    def _register(self, xyz: np.ndarray, ids: np.ndarray, n_entries: int | None, header: Header, what: str,
                  received: int) -> None:
        """Register one measurement received at ``received`` (monotonic ns, rbot_msgs_py.lateness)."""
        with self._lock:
            model, model_frame = self._model, self._model_frame
        if model is None:
            self._diag.publish(WARN, "no model yet (latched ~/model or model_points); measurement ignored",
                               stamp=header.stamp)
            return
        p = self._params
        fle = p.value("fle")
        try:
            m, q = pair_by_id(model, xyz, ids, n_entries)
            if q.shape[0] < p.value("min_points"):
                raise TooFewPointsError(f"{q.shape[0]} of {model.shape[0]} fiducials seen (ids "
                                        f"{ids.tolist()[:_MAX_LISTED]}); "
                                        f"min_points is {p.value('min_points')}")
            bad_input = points_problems(q, MIN_POINTS, check_collinear=False)  # the core checks collinearity
            if bad_input:
                raise MismatchedPointsError("; ".join(bad_input))
            result = register_paired(m, q, method=p.value("method"), with_scale=p.value("with_scale"),
                                     targets=np.reshape(p.value("target_points"), (-1, 3)) if fle > 0 else None,
                                     fle=fle if fle > 0 else None,
                                     degeneracy_tol=p.value("degeneracy_tolerance"))
            stamp_ns = time_to_ns(header.stamp)
            frame = p.value("output_frame_id") or model_frame
            child = p.value("child_frame_id") or header.frame_id or "measured"
            T = np.eye(4)  # the rigid part: a TransformStamped cannot carry a scale (reported in /diagnostics)
            T[:3, :3], T[:3, 3] = result.R, result.t
            tf = matrix_to_transform_stamped(T, frame, child, stamp_ns)
        except ValueError as exc:  # RegistrationError, PoseError, TimeError: never into the executor
            self._diag.reject(what, exc, header.stamp, {"marker_ids": ids.tolist()[:_MAX_LISTED]})
            return
        problems = paired_problems(result, m)  # the output-quality rule: never good when it cannot be vouched for
        if problems:
            self._diag.reject(what, "result not vouched for: " + "; ".join(problems), header.stamp,
                              dict(_values(result, ids, model.shape[0])))
            return
        self._pub_fre.publish(Float64(data=result.fre))
        good = result.fre <= p.value("max_fre")
        if good:
            self._pub_tf.publish(tf)
            self._broadcast(T, frame, child, stamp_ns, header)
        if self._pub_markers.get_subscription_count():
            mapped = result.s * q @ result.R.T + result.t
            self._pub_markers.publish(fiducial_markers(m, mapped, frame, stamp_ns,
                                                       diameter=p.value("marker_diameter")))
        self._late.answered(received)
        self._diag.publish(OK if good else WARN,
                           "ok" if good else f"FRE {result.fre:.6g} m > max_fre {p.value('max_fre'):.6g} m: "
                                             "transform flagged, not published",
                           _values(result, ids, model.shape[0]), header.stamp)

    def _broadcast(self, T: np.ndarray, frame: str, child: str, stamp_ns: int, header: Header) -> None:
        """/tf for the moving frame (the measurement's, or base_frame's once its link to it is known)."""
        try:
            T_moving, moving = self._tf.moving(T, child)
        except TfLookupError as exc:
            self._diag.publish(WARN, f"{exc}: /tf skipped for this measurement", stamp=header.stamp)
            return
        self._tf.publish(T_moving, frame, moving, stamp_ns)


def _values(r: PairedResult, ids: np.ndarray, n_model: int) -> list[tuple[str, object]]:
    missing = sorted(set(range(n_model)) - set(ids.tolist()))[:_MAX_LISTED]
    vals: list[tuple[str, object]] = [
        ("fre", r.fre), ("condition", r.condition), ("method", r.method), ("scale", r.s),
        ("n_fiducials", r.n_points), ("missing_ids", missing),
        ("translation", r.t), ("quaternion_wxyz", r.quaternion_wxyz),
    ]
    vals += [(f"residual[{int(i)}]", float(e)) for i, e in zip(ids[:_MAX_LISTED], r.residuals)]
    if r.fre_expected is not None:
        vals.append(("fre_expected", r.fre_expected))
    if r.tre_expected is not None:
        vals.append(("tre_expected", r.tre_expected))
    return vals


def main(args: list[str] | None = None) -> int:
    return run_node(PairedRegistrationNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
