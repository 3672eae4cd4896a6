"""Registration results -> the messages a ROS system reads: ``/tf``, PoseWithCovarianceStamped, MarkerArray.

Conventions (CONVENTIONS.md): ``T_model_sensor`` maps sensor points into the model frame; the cores' covariance
of a transform is ``(6, 6)`` in ``[ω; v]`` order for a left perturbation ``T ← exp(ξ^) T`` (``ξ = [ω; v]`` in the
parent frame, about its origin), in rad², rad·m, m².

ROS's ``geometry_msgs/PoseWithCovariance`` orders its covariance ``(x, y, z, rot x, rot y, rot z)``: the pose's
position in the header frame, then small rotations about that frame's fixed axes. To first order the left
perturbation moves the pose ``(R, t)`` to ``(exp(ω) R, t + ω × t + v)``, so

    [δt; δθ] = J [ω; v],   J = [[-[t]×, I], [I, 0]],   Σ_ros = J Σ_ωv Jᵀ.

The position block is *not* simply the ``v`` block unless ``t = 0``: ``v`` is the velocity of the frame's origin
point only when that point sits at the parent's origin. :func:`covariance_to_ros` and
:func:`covariance_from_ros` are each other's inverse; this module is the only place that converts.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point, PoseWithCovarianceStamped
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from rbot_msgs_py.geometry import PoseError, matrix_to_pose
from rbot_msgs_py.time import ns_to_time

__all__ = [
    "covariance_to_ros",
    "covariance_from_ros",
    "pose_with_covariance_stamped",
    "tf_message",
    "fiducial_markers",
]


def _jacobian(T: np.ndarray) -> np.ndarray:
    """``J`` with ``[δt; δθ] = J [ω; v]`` at the pose ``T`` (module docstring)."""
    J = np.zeros((6, 6))
    J[:3, :3] = np.cross(np.asarray(T, dtype=np.float64)[:3, 3], np.eye(3))  # row i: t × e_i, i.e. -[t]×
    J[:3, 3:] = np.eye(3)
    J[3:, :3] = np.eye(3)
    return J


def _check_covariance(cov: np.ndarray, what: str) -> np.ndarray:
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (6, 6) or not np.isfinite(c).all():
        raise PoseError(f"{what} must be a finite (6, 6) matrix, got shape {c.shape}")
    return c


def covariance_to_ros(cov_wv: np.ndarray, T_parent_child: np.ndarray) -> np.ndarray:
    """(6, 6) covariance in ROS's ``(x, y, z, rot x, rot y, rot z)`` order of the pose ``T_parent_child``, from
    the cores' ``[ω; v]`` left-perturbation covariance. Raises PoseError for a wrong shape or non-finite value."""
    J = _jacobian(T_parent_child)
    return J @ _check_covariance(cov_wv, "covariance [w; v]") @ J.T


def covariance_from_ros(cov_ros: np.ndarray, T_parent_child: np.ndarray) -> np.ndarray:
    """The inverse of :func:`covariance_to_ros`: ``[ω; v]`` covariance from a ROS-ordered one at ``T``."""
    J_inv = np.linalg.inv(_jacobian(T_parent_child))
    return J_inv @ _check_covariance(cov_ros, "covariance (x y z rx ry rz)") @ J_inv.T


def pose_with_covariance_stamped(T_frame_body: np.ndarray, cov_wv: np.ndarray, frame_id: str,
                                 stamp_ns: int) -> PoseWithCovarianceStamped:
    """The pose of ``body`` in ``frame_id`` with its covariance converted to ROS order (row-major, 36 values)."""
    msg = PoseWithCovarianceStamped()
    msg.header = Header(stamp=ns_to_time(stamp_ns), frame_id=frame_id)
    msg.pose.pose = matrix_to_pose(T_frame_body)
    cov = covariance_to_ros(cov_wv, T_frame_body)
    msg.pose.covariance = [float(v) for v in (0.5 * (cov + cov.T)).ravel()]
    return msg


def tf_message(transforms: Sequence):
    """A tf2_msgs/TFMessage holding ``transforms`` (TransformStamped)."""
    from tf2_msgs.msg import TFMessage  # built from its interface files where no /opt/ros provides it

    return TFMessage(transforms=list(transforms))


def _points(xyz: np.ndarray) -> list[Point]:
    return [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in np.asarray(xyz, dtype=np.float64)]


def _marker(kind: int, ns: str, header: Header, scale: float, rgba: tuple[float, float, float, float],
            points: list[Point]) -> Marker:
    m = Marker(header=header, ns=ns, id=0, type=kind, action=Marker.ADD, points=points,
               lifetime=Duration(sec=0, nanosec=0), frame_locked=False)
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = float(scale)
    m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    return m


def fiducial_markers(model: np.ndarray, mapped: np.ndarray, frame_id: str, stamp_ns: int, *,
                     diameter: float = 0.01) -> MarkerArray:
    """RViz markers of a paired registration, all in the model frame ``frame_id``:

    - ``model_fiducials``: the model fiducials ``(K, 3)`` (green spheres of ``diameter`` metres);
    - ``measured_fiducials``: the measured fiducials mapped into the model frame, ``(K, 3)`` (red spheres);
    - ``residuals``: one line from each model fiducial to its mapped measurement (yellow, diameter / 5 wide).

    Row ``i`` of ``model`` and ``mapped`` belong together. Raises PoseError for shapes that do not match.
    """
    a, b = np.asarray(model, dtype=np.float64), np.asarray(mapped, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
        raise PoseError(f"fiducial markers need two (K, 3) arrays of one shape, got {a.shape} and {b.shape}")
    header = Header(stamp=ns_to_time(stamp_ns), frame_id=frame_id)
    lines = np.empty((2 * a.shape[0], 3))
    lines[0::2], lines[1::2] = a, b
    return MarkerArray(markers=[
        _marker(Marker.SPHERE_LIST, "model_fiducials", header, diameter, (0.1, 0.8, 0.1, 1.0), _points(a)),
        _marker(Marker.SPHERE_LIST, "measured_fiducials", header, diameter, (0.9, 0.1, 0.1, 1.0), _points(b)),
        _marker(Marker.LINE_LIST, "residuals", header, diameter / 5, (0.9, 0.8, 0.1, 1.0), _points(lines)),
    ])
