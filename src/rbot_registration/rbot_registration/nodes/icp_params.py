"""icp_node's parameters: each with its description and range, its defaults from the core's ``IcpSettings()``
(one source of truth), and the reading of ``initial_guess``. icp_node declares them with :func:`declare_parameters`;
RegistrationTf and the tracking recovery declare their own."""
from __future__ import annotations

import math

import numpy as np

from rbot_geometry.rotations import matrix_from_rpy
from rbot_geometry.se3 import check_rigid
from rbot_msgs_py.node_utils import Parameters
from rbot_registration.icp import KERNELS, METHODS, IcpSettings
from rbot_registration.sensor_noise import NOISE_MODELS

__all__ = ["DEFAULTS", "ASSOCIATIONS", "declare_parameters", "initial_guess_matrix"]

DEFAULTS = IcpSettings()  # the core's defaults are the node's defaults
ASSOCIATIONS = ("nearest", "projective")


def initial_guess_matrix(values) -> np.ndarray:
    """(4, 4) ``T_model_scan`` from 16 row-major values, or 6 values ``x, y, z, roll, pitch, yaw`` (metres,
    radians, URDF's fixed-axis convention ``R = Rz(yaw) Ry(pitch) Rx(roll)``). Raises ValueError."""
    v = np.asarray(values, dtype=np.float64)
    if not np.isfinite(v).all():
        raise ValueError(f"initial_guess must be finite, got {v.tolist()}")
    if v.size == 6:
        T = np.eye(4)
        T[:3, :3] = matrix_from_rpy(v[3:])
        T[:3, 3] = v[:3]
        return T
    if v.size == 16:
        return check_rigid(v.reshape(4, 4), name="initial_guess (16 values, row-major)")  # NotRigidError: a ValueError
    raise ValueError(f"initial_guess needs 16 values (4x4 row-major) or 6 (x y z roll pitch yaw), got {v.size}")


def declare_parameters(p: Parameters) -> None:
    """Every parameter of icp_node's own, in the order ``ros2 param list`` shows them."""
    d = DEFAULTS
    p.declare("method", d.method, "point_to_point (Besl-McKay), point_to_plane (Chen-Medioni; model "
              "normals estimated when absent) or gicp (plane-to-plane, Segal et al.; point-cloud models).",
              choices=METHODS)
    p.declare("max_correspondence_distance", 0.0, "Metres: matches farther than this are ignored (inf keeps "
              "all). 0 = derived from the model: 20 median point spacings (rbot_registration.spacing), so that "
              "fitness tells a locked-on scan from a lost one.", floating_range=(0.0, math.inf))
    p.declare("max_iterations", d.max_iterations, "At most this many ICP updates per scan.",
              integer_range=(1, 100000))
    p.declare("tolerance", d.tolerance, "m^2: stop when the mean-square residual changes by less (RBOT101's tau); "
              "0 = off.", floating_range=(0.0, 1.0))
    p.declare("transform_epsilon", d.transform_epsilon, "Stop when the update's twist norm |[w; v]| is below "
              "this (rad, m); 0 = off.", floating_range=(0.0, 1.0))
    p.declare("voxel_size", d.voxel_size, "Metres: voxel edge the scan is downsampled to; 0 = off.",
              floating_range=(0.0, 10.0))
    p.declare("downsample_target", d.downsample_target, "Also downsample a point-cloud model at voxel_size.")
    p.declare("trim_fraction", d.trim_fraction, "Keep this best fraction of the matches (trimmed ICP); 1 = all.",
              floating_range=(0.0, 1.0), check=lambda v: None if v > 0 else f"must be > 0, got {v}")
    p.declare("kernel", d.kernel, "Robust kernel on the residuals.", choices=KERNELS)
    p.declare("kernel_scale", d.kernel_scale or 0.0, "Metres: the kernel's threshold; 0 = adapt it from the "
              "residuals (MAD).", floating_range=(0.0, 10.0))
    p.declare("noise_model", d.noise_model, "point_to_plane only: 'kinect_v1' weighs each residual by 1/sigma^2 "
              "of a Kinect v1's depth noise along the normal (maximum likelihood; scans in the camera's optical "
              "frame, z forward; rbot_registration.sensor_noise); 'none' = all alike.", choices=NOISE_MODELS)
    p.declare("normal_k", d.normal_k, "Neighbours for model normal estimation (point_to_plane).",
              integer_range=(3, 1000))
    p.declare("normal_radius", d.normal_radius or 0.0, "Metres: neighbours within this for normals; 0 = the "
              "normal_k nearest only.", floating_range=(0.0, 10.0))
    p.declare("initial_guess", [0.0] * 6, "T_model_scan to start from: 16 values (4x4 row-major) or 6 "
              "(x y z roll pitch yaw, metres/radians, URDF rpy).",
              constraints="16 finite values (a rigid 4x4) or 6 finite values",
              check=lambda v: _reason(initial_guess_matrix, v))
    p.declare("tracking", True, "Start each scan from the last good result (else always from initial_guess).")
    p.declare("constant_velocity", True, "With tracking: start from the last good result moved on by the motion "
              "between the last two good results (consecutive scans only).")
    p.declare("association", "nearest", "nearest: kd-tree nearest points (rbot_registration.icp); projective: "
              "organized depth scans matched by projection into the model rendered at the start pose, coarse to "
              "fine (rbot_registration.projective), where it applies: organized pinhole scans, plain "
              "point_to_plane (no noise_model, no kernel); other scans and settings take nearest.",
              choices=ASSOCIATIONS)
    p.declare("min_fitness", 0.3, "A result is good when ICP converged, fitness (matched fraction) is at "
              "least this and the inlier RMSE at most 0.2 of the correspondence distance (a lost frame fails "
              "one of them); only good results are published and used for tracking.", floating_range=(0.0, 1.0))
    p.declare("publish_aligned", False, "Publish ~/aligned, the scan in the model frame.")
    p.declare("model_path", "", "Model file: .pcd/.ply point cloud or .stl/.ply/.obj mesh. Empty: the latched "
              "~/model PointCloud2.")
    p.declare("model_frame_id", "", "header.frame_id of the outputs (the model frame). Empty: the ~/model "
              "message's frame_id, or 'model' for a file model.")


def _reason(fn, value) -> str | None:
    try:
        fn(value)
    except ValueError as exc:
        return str(exc)
    return None
