"""``handeye_node``: hand-eye calibration from live topics, headless.

Robot poses ``T_base_flange`` come from a PoseStamped (``robot_source:=pose``, e.g. fk_node's ``~/ee_pose``
remapped onto ``~/robot_pose``) or from ``/tf`` (``robot_source:=tf``, ``base_frame`` → ``flange_frame``).
Sensor readings ``T_sensor_target`` come from a PoseStamped (``sensor_source:=pose``, ``~/sensor_pose``), a fiducial
PoseArray registered against the latched marker model (``sensor_source:=fiducials``, ``~/sensor_fiducials`` and
``~/sensor_model``, through rbot_registration's paired core; a reading with FRE above ``max_fre`` is refused;
with the tracker's ``fiducial_sigma`` each reading carries its covariance, and the refinement weights by it,
issue 23),
or ``/tf`` (``sensor_source:=tf``, ``sensor_frame`` → ``target_frame``).

Samples are taken on ``~/take_sample`` (std_srvs/Trigger) or a std_msgs/Empty on ``~/trigger``, and, with
``auto_sample``, whenever the arm has been still for ``still_time`` and has moved enough since the last sample.
From ``min_samples`` on, every sample updates the estimate: ``~/estimate`` (tf2_msgs/TFMessage with both
transforms), its quality on ``/diagnostics``, and with ``publish_tf_static`` the result on ``/tf_static``.
``~/compute`` runs the full solve (with leave-one-out), ``~/save`` writes ``result_path`` (YAML with covariance),
``~/reset`` forgets the samples.

``~/validate`` (std_srvs/Trigger) checks a calibration on stations it was not solved from (issue 23,
easy_handeye #53, #117): the one in ``calibration_path`` against every sample taken, or else the last ``~/compute``
result against the samples taken after it. The answer gives the worst prediction error (degrees, mm) beside the
covariance's prediction and whether the calibration still holds (success); every station's figures are on
/diagnostics (rbot_calibration.validate).
"""
from __future__ import annotations

import math
import threading

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.node import Node
from std_msgs.msg import Empty
from std_srvs.srv import Trigger

from rbot_geometry import se3
from rbot_msgs_py.geometry import fiducials_from_pose_array, matrix_to_transform_stamped, pose_stamped_to_matrix
from rbot_msgs_py.node_utils import (
    ERROR,
    LATCHED_QOS,
    OK,
    WARN,
    Diagnostics,
    NodeConfigError,
    Parameters,
    run_node,
    sensor_qos,
)
from rbot_msgs_py.time import ns_to_time, time_to_ns
from rbot_registration.paired import register_paired

from ..calibrate import METHODS, SETUPS, CalibrationError, calibrate
from ..io import load_result, save_result
from ..reading_noise import rigid_fit_covariance
from ..samples import StillSampler
from ..validate import calibration_of, validate


class HandEyeNode(Node):
    def __init__(self) -> None:
        super().__init__("handeye_node")
        self._declare_parameters()
        self.diag = Diagnostics(self, "hand-eye calibration")
        self._lock = threading.Lock()
        self._model: np.ndarray | None = None
        self._result = None
        self._held: tuple[dict, int] | None = self._load_held()  # (calibration, samples it was solved from)
        self._tf = None
        self._wire_inputs()
        self._wire_outputs()
        self.get_logger().info(f"handeye_node ready: {self.setup}, robot from {self.robot_source}, sensor from "
                               f"{self.sensor_source}")

    def _declare_parameters(self) -> None:
        p = self.params = Parameters(self)
        self.setup = p.declare("setup", "eye_to_hand", "eye_to_hand (tracker in the cell, marker on the flange) or "
                               "eye_in_hand (camera on the flange)", read_only=True, choices=SETUPS)
        p.declare("method", "park", "closed form that starts the refinement", choices=METHODS)
        self.robot_source = p.declare("robot_source", "pose", "T_base_flange from ~/robot_pose or /tf",
                                      read_only=True, choices=("pose", "tf"))
        self.sensor_source = p.declare("sensor_source", "pose", "T_sensor_target from ~/sensor_pose, fiducials "
                                       "or /tf", read_only=True, choices=("pose", "fiducials", "tf"))
        self.frames = {k: p.declare(f"{k}_frame", d, f"{k} frame name", read_only=True) for k, d in
                       (("base", "base_link"), ("flange", "tool0"), ("sensor", "tracker"), ("target", "marker"))}
        p.declare("auto_sample", True, "take a sample whenever the arm has been still and moved enough")
        self.sampler = StillSampler(
            still_time_s=p.declare("still_time", 0.5, "s the flange must be still", floating_range=(0.0, 60.0)),
            min_motion_deg=p.declare("min_motion_deg", 5.0, "rotation since the last sample [deg]",
                                     floating_range=(0.0, 180.0)),
            min_motion_m=p.declare("min_motion_m", 0.05, "or translation since the last sample [m]",
                                   floating_range=(0.0, 10.0)))
        self.min_samples = p.declare("min_samples", 6, "samples before the first estimate", integer_range=(3, 10000))
        self.max_fre = p.declare("max_fre", 0.001, "refuse fiducial readings above this FRE [m]",
                                 floating_range=(0.0, 1.0))
        p.declare("fiducial_sigma", 0.0, "the tracker's noise on each fiducial, standard deviation per axis [m] (0: "
                  "not known): each fiducial reading then carries its covariance and the refinement weights by it",
                  floating_range=(0.0, 0.01))
        self.publish_static = p.declare("publish_tf_static", False, "publish the estimate on /tf_static")
        self.result_path = p.declare("result_path", "", "YAML written by ~/save ('' = no file)")
        self.calibration_path = p.declare("calibration_path", "", "a saved calibration (rbot-handeye --out, ~/save) "
                                          "that ~/validate checks on every sample ('': the last ~/compute result, "
                                          "on the samples taken after it)", read_only=True)
        p.ready()

    def _load_held(self) -> tuple[dict, int] | None:
        if not self.calibration_path:
            return None
        try:
            cal = load_result(self.calibration_path)
        except (CalibrationError, OSError, KeyError, ValueError) as exc:
            raise NodeConfigError(f"calibration_path {self.calibration_path!r}: {exc}") from None
        if cal["setup"] != self.setup:
            raise NodeConfigError(f"calibration_path {self.calibration_path!r} is {cal['setup']}, the node "
                                  f"{self.setup}")
        return cal, 0

    # ------------------------------------------------------------------------------------------------ wiring
    def _wire_inputs(self) -> None:
        if "tf" in (self.robot_source, self.sensor_source):
            from rbot_msgs_py.tf_tree import TfTree

            self._tf = TfTree(self)
        if self.robot_source == "pose":
            self.create_subscription(PoseStamped, "~/robot_pose", self._on_robot_pose, sensor_qos(1000))
        if self.sensor_source == "pose":
            self.create_subscription(PoseStamped, "~/sensor_pose", self._on_sensor_pose, sensor_qos(1000))
        elif self.sensor_source == "fiducials":
            self.create_subscription(PoseArray, "~/sensor_model", self._on_model, LATCHED_QOS)
            self.create_subscription(PoseArray, "~/sensor_fiducials", self._on_fiducials, sensor_qos(1000))
        else:
            self.create_timer(0.02, self._poll_sensor_tf)
        self.create_subscription(Empty, "~/trigger", lambda _msg: self._take(), 10)

    def _wire_outputs(self) -> None:
        from tf2_msgs.msg import TFMessage  # built from its interface files where no /opt/ros provides it

        self._tf_type = TFMessage
        self.estimate_pub = self.create_publisher(TFMessage, "~/estimate", LATCHED_QOS)
        self.static_pub = self.create_publisher(TFMessage, "/tf_static", LATCHED_QOS) if self.publish_static else None
        for name, fn in (("~/take_sample", self._srv_take), ("~/compute", self._srv_compute),
                         ("~/save", self._srv_save), ("~/reset", self._srv_reset), ("~/validate", self._srv_validate)):
            self.create_service(Trigger, name, fn)
        self._last_sensor: tuple[int, np.ndarray] | None = None

    # ------------------------------------------------------------------------------------------------ inputs
    def _on_robot_pose(self, msg: PoseStamped) -> None:
        try:
            T, _frame, stamp = pose_stamped_to_matrix(msg)
        except ValueError as exc:
            self.diag.reject("robot pose", exc, msg.header.stamp)
            return
        with self._lock:
            made = self.sampler.add_robot(stamp, T)
        if made:
            self._estimate(full=False)

    def _on_sensor_pose(self, msg: PoseStamped) -> None:
        try:
            T, _frame, stamp = pose_stamped_to_matrix(msg)
        except ValueError as exc:
            self.diag.reject("sensor pose", exc, msg.header.stamp)
            return
        self._sensor(stamp, T)

    def _on_model(self, msg: PoseArray) -> None:
        try:
            xyz, ids = fiducials_from_pose_array(msg)
            if len(ids) != len(msg.poses) or len(ids) < 3:
                raise ValueError(f"the marker model needs 3 or more finite fiducials, got {len(ids)} of "
                                 f"{len(msg.poses)}")
        except ValueError as exc:
            self.diag.reject("marker model", exc, msg.header.stamp)
            return
        self._model = xyz

    def _on_fiducials(self, msg: PoseArray) -> None:
        stamp = time_to_ns(msg.header.stamp)
        try:
            if self._model is None:
                raise ValueError("no marker model yet on ~/sensor_model")
            xyz, ids = fiducials_from_pose_array(msg)
            if len(msg.poses) != len(self._model) or np.any(ids >= len(self._model)):
                raise ValueError(f"{len(msg.poses)} fiducials for a {len(self._model)}-fiducial marker model")
            res = register_paired(self._model[ids], xyz)
            if res.fre > self.max_fre:
                raise ValueError(f"FRE {1e3 * res.fre:.3f} mm > max_fre {1e3 * self.max_fre:.3f} mm")
        except ValueError as exc:
            self.diag.reject("sensor fiducials", exc, msg.header.stamp)
            return
        T = se3.inverse(res.T_model_measured)  # T_target_sensor -> T_sensor_target
        sigma = self.params.value("fiducial_sigma")
        self._sensor(stamp, T, rigid_fit_covariance(self._model[ids], T, sigma**2) if sigma > 0 else None)

    def _lookup(self, parent: str, child: str) -> np.ndarray | None:
        try:
            return self._tf.lookup(parent, child)
        except ValueError:
            return None

    def _poll_sensor_tf(self) -> None:
        T = self._lookup(self.frames["sensor"], self.frames["target"])
        if T is not None:
            self._sensor(self.get_clock().now().nanoseconds, T)

    def _sensor(self, stamp: int, T_sensor_target: np.ndarray, covariance=None) -> None:
        if self.robot_source == "tf":
            T_robot = self._lookup(self.frames["base"], self.frames["flange"])
            if T_robot is None:
                return
        auto = self.params.value("auto_sample")
        with self._lock:
            made = self.sampler.add_robot(stamp, T_robot) if self.robot_source == "tf" else []
            self._last_sensor = (stamp, T_sensor_target, covariance)
            if auto and self.sampler.add_sensor(stamp, T_sensor_target, covariance) is not None:
                made.append(True)
        if made:
            self._estimate(full=False)

    # ------------------------------------------------------------------------------------------------ solving
    def _take(self) -> str:
        with self._lock:
            if self._last_sensor is None or self.sampler.take(*self._last_sensor) is None:
                return "no fresh robot pose and sensor reading to pair"
        self._estimate(full=False)
        return f"{len(self.sampler.samples)} samples"

    def _estimate(self, full: bool) -> str:
        with self._lock:
            A, B = self.sampler.arrays()
            C = self.sampler.covariances()
        stamp = self.sampler.samples[-1].stamp_ns if self.sampler.samples else 0
        if len(A) < self.min_samples:
            self.diag.publish(WARN, f"{len(A)} of {self.min_samples} samples", {"samples": len(A)}, ns_to_time(stamp))
            return f"{len(A)} samples; {self.min_samples} needed"
        try:
            res = calibrate(A, B, setup=self.setup, method=self.params.value("method"), leave_one_out=full,
                            covariance=C)
        except CalibrationError as exc:
            self.diag.publish(ERROR, f"cannot calibrate yet: {exc}", {"samples": len(A)}, ns_to_time(stamp))
            return str(exc)
        self._result = res
        self._publish(res, stamp)
        return f"{int(res.used.sum())} of {len(A)} samples used, {len(res.bad_samples)} set aside"

    def _publish(self, res, stamp: int) -> None:
        f = self.frames
        x_child, y_child = (f["target"], f["sensor"]) if self.setup == "eye_to_hand" else (f["sensor"], f["target"])
        msg = self._tf_type(transforms=[matrix_to_transform_stamped(res.X, f["flange"], x_child, stamp),
                                        matrix_to_transform_stamped(res.Y, f["base"], y_child, stamp)])
        self.estimate_pub.publish(msg)
        if self.static_pub is not None:
            self.static_pub.publish(msg)
        std = res.std
        values = {"samples": len(res.used), "used": int(res.used.sum()),
                  "bad_samples": [b.index for b in res.bad_samples],
                  "sigma_rot_deg": math.degrees(res.sigma_rot), "sigma_trans_mm": 1e3 * res.sigma_trans,
                  f"{res.names[0]}_std_rot_deg": math.degrees(std[:3].max()),
                  f"{res.names[0]}_std_trans_mm": 1e3 * std[3:6].max(),
                  f"{res.names[1]}_std_rot_deg": math.degrees(std[6:9].max()),
                  f"{res.names[1]}_std_trans_mm": 1e3 * std[9:].max(),
                  "loo_rot_deg": res.loo_rot_deg, "loo_trans_mm": res.loo_trans_mm}
        for b in res.bad_samples:
            values[f"bad[{b.index}]"] = b.reason
        self.diag.publish(OK, f"calibrated from {int(res.used.sum())} samples", values, ns_to_time(stamp))
        self.get_logger().info(f"estimate from {int(res.used.sum())} of {len(res.used)} samples: {res.names[1]} "
                               f"±{values[res.names[1] + '_std_trans_mm']:.2f} mm, set aside "
                               f"{values['bad_samples']}")

    # ------------------------------------------------------------------------------------------------ services
    def _srv_take(self, _req, resp):
        resp.message = self._take()
        resp.success = not resp.message.startswith("no ")
        return resp

    def _srv_compute(self, _req, resp):
        resp.message = self._estimate(full=True)
        resp.success = self._result is not None
        if resp.success and not self.calibration_path:
            self._held = (calibration_of(self._result), len(self._result.used))
        return resp

    def _srv_validate(self, _req, resp):
        if self._held is None:
            resp.success, resp.message = False, "nothing to validate: call ~/compute first or set calibration_path"
            return resp
        calibration, first = self._held
        with self._lock:
            A, B = self.sampler.arrays()
            C = self.sampler.covariances()
            stamp = self.sampler.samples[-1].stamp_ns if self.sampler.samples else 0
        if len(A) <= first:
            resp.success, resp.message = False, f"no station taken since the calibration's {first} samples"
            return resp
        try:
            v = validate(calibration, A[first:], B[first:], covariance=None if C is None else C[first:])
        except (CalibrationError, ValueError) as exc:
            resp.success, resp.message = False, f"cannot validate: {exc}"
            return resp
        k = int(np.argmax(v.sigmas))
        verdict = "holds" if v.holds else f"does not hold (stations {[first + i for i in v.out]} out)"
        resp.success = v.holds
        resp.message = (f"{len(v.sigmas)} new stations: the calibration {verdict}; worst station {first + k}: "
                        f"{v.rot_deg[k]:.3f}° / {v.trans_mm[k]:.2f} mm, expected {v.expected_rot_deg[k]:.3f}° / "
                        f"{v.expected_trans_mm[k]:.2f} mm ({v.sigmas[k]:.1f} σ, bound {v.bound_sigmas:.1f} σ)")
        values = {f"station[{first + i}]": f"{v.rot_deg[i]:.4f} deg / {v.trans_mm[i]:.3f} mm, expected "
                  f"{v.expected_rot_deg[i]:.4f} deg / {v.expected_trans_mm[i]:.3f} mm, {v.sigmas[i]:.2f} sigma"
                  for i in range(len(v.sigmas))}
        self.diag.publish(OK if v.holds else WARN, "validation: " + resp.message, values, ns_to_time(stamp))
        return resp

    def _srv_save(self, _req, resp):
        if self._result is None or not self.result_path:
            resp.success, resp.message = False, "no result yet" if self._result is None else "result_path is empty"
            return resp
        with self._lock:
            stamps = [smp.stamp_ns for smp in self.sampler.samples]
        save_result(self.result_path, self._result, self.frames, stamps if len(stamps) == len(self._result.used)
                    else None)
        resp.success, resp.message = True, f"saved {self.result_path}"
        return resp

    def _srv_reset(self, _req, resp):
        with self._lock:
            self.sampler.samples.clear()
            self._result = None
        resp.success, resp.message = True, "samples cleared"
        return resp


def main(args=None) -> int:
    return run_node(HandEyeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
