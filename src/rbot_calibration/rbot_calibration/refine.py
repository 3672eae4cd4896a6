"""Nonlinear least squares on SE(3) for ``A_i X = Y B_i``, its covariance, and its observability.

The residual of sample i is the twist that takes the sensor's reading to the model's prediction, in the
target (marker) frame:

    ``r_i = log(B_i⁻¹ Y⁻¹ A_i X) = [ω_i; v_i]``   (rad; m)

which is exactly ``-η`` when the sensor's pose carries right-multiplied noise ``B_i exp(η)`` and the robot is
exact.  The unknowns are perturbed on the right, ``X exp(δx)``, ``Y exp(δy)``; the parameter vector is
``[δx; δy]`` (12,), each ``[ω; v]``, and the covariance is over that vector.

Residuals are whitened by ``W`` with ``WᵀW = Σ⁻¹``, ``Σ`` the (6, 6) covariance of one sample's residual
(:mod:`rbot_calibration.calibrate` estimates it from the residuals: not two scalars ``σ_rot``, ``σ_trans``,
because a sensor's pose error is anisotropic and, away from the point it was measured about, couples rotation and
translation).  :func:`residuals` can also write the residual in the frame of ``B_i``'s parent, ``Ad(B_i) r_i``.
With ``E_i = B_i⁻¹ Y⁻¹ A_i X``, perturbing X gives ``E_i exp(δx)`` and perturbing Y gives
``E_i exp(-Ad(X⁻¹ A_i⁻¹ Y) δy)``, so to first order in
the (small) residual the Jacobian is ``[I, -Ad(X⁻¹ A_i⁻¹ Y)]`` per sample (the right Jacobian of log at ``r_i``
is I up to ``|r_i|/2``, a fraction of a percent here; the tests hold the result to a central-difference
Gauss–Newton).  The covariance is ``(JᵀJ)⁻¹`` of the whitened problem.

The second-order test of RBOT101 ch. 2 (the quadratic form of the Hessian must be positive definite at a
minimum) names the unobservable directions: eigenvectors of ``JᵀJ`` whose eigenvalue is negligible next to the
largest.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from rbot_geometry import se3

__all__ = ["residuals", "refine", "Refined", "unobservable_directions", "whitening", "PARAMETER_NAMES"]

#: Names of the 12 parameters, in order.
PARAMETER_NAMES = tuple(f"{u}.{c}" for u in ("X", "Y") for c in ("rot_x", "rot_y", "rot_z", "x", "y", "z"))
_STEP = 1e-7


FRAMES = ("child", "parent")


def residuals(A: np.ndarray, B: np.ndarray, X: np.ndarray, Y: np.ndarray, frame: str = "child") -> np.ndarray:
    """``log(B_i⁻¹ Y⁻¹ A_i X)`` for every sample, in the frame of ``B_i``'s child; with ``frame="parent"``,
    ``log(Y⁻¹ A_i X B_i⁻¹) = Ad(B_i) log(B_i⁻¹ Y⁻¹ A_i X)``, in the frame of its parent.  A, B: (N, 4, 4); X, Y:
    (4, 4) -> (N, 6) ``[ω; v]``.  Choose the frame of the object the sensor measured (its error is about the same
    there at every station): the marker (eye-to-hand, ``B = T_tracker_marker``) or the target (eye-in-hand,
    ``B = T_target_camera``)."""
    r = se3.log(se3.inverse(B) @ se3.inverse(Y) @ A @ X)
    return r if frame == "child" else np.einsum("nij,nj->ni", se3.adjoint(B), r)


def whitening(noise: np.ndarray) -> np.ndarray:
    """``W`` with ``WᵀW = noise⁻¹`` (the transposed Cholesky factor of the inverse); noise: (6, 6), or (N, 6, 6)
    one per sample (each sample's own covariance: its sensor's registration reported it) -> the same shape."""
    return np.swapaxes(np.linalg.cholesky(np.linalg.inv(noise)), -1, -2)


def _as_matrix(w: np.ndarray) -> np.ndarray:
    """A whitening given as (6,) per-component weights, a (6, 6) matrix or (N, 6, 6) per sample, as a matrix."""
    w = np.asarray(w, dtype=float)
    return np.diag(w) if w.ndim == 1 else w


def _apply(w: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``W_i x_i`` for every sample: x (N, 6, ...) and one W (6, 6) or one per sample (N, 6, 6)."""
    W = _as_matrix(w)
    return np.einsum("ij,nj...->ni...", W, x) if W.ndim == 2 else np.einsum("nij,nj...->ni...", W, x)


def _whitened(A, B, X, Y, w: np.ndarray, frame: str = "child") -> np.ndarray:
    return _apply(w, residuals(A, B, X, Y, frame)).reshape(-1)


def _jacobian(A, B, X, Y, w: np.ndarray, frame: str = "child") -> np.ndarray:
    """(6N, 12) Jacobian of the whitened residual with respect to ``[δx; δy]`` (module docstring; in the parent
    frame each block is ``Ad(B_i)`` times the child's); ``w``: (6,) weights or the (6, 6) whitening ``W``."""
    J = np.zeros((len(A), 6, 12))
    J[:, :, :6] = np.eye(6)
    J[:, :, 6:] = -se3.adjoint(se3.inverse(X) @ se3.inverse(A) @ Y)
    if frame == "parent":
        J = se3.adjoint(B) @ J
    return _apply(w, J).reshape(-1, 12)


def numeric_jacobian(A, B, X, Y, w: np.ndarray, frame: str = "child") -> np.ndarray:
    """(6N, 12) central-difference Jacobian of the exact whitened residual (the reference for :func:`_jacobian`)."""
    J = np.empty((6 * len(A), 12))
    E = se3.exp(np.eye(6) * _STEP), se3.exp(-np.eye(6) * _STEP)
    for k in range(6):
        J[:, k] = _whitened(A, B, X @ E[0][k], Y, w, frame) - _whitened(A, B, X @ E[1][k], Y, w, frame)
        J[:, 6 + k] = _whitened(A, B, X, Y @ E[0][k], w, frame) - _whitened(A, B, X, Y @ E[1][k], w, frame)
    return J / (2.0 * _STEP)


@dataclasses.dataclass(frozen=True)
class Refined:
    """A refined ``(X, Y)`` with its whitened normal matrix ``H = JᵀJ`` and residuals ``(N, 6)``."""

    X: np.ndarray
    Y: np.ndarray
    H: np.ndarray
    residuals: np.ndarray
    iterations: int


def refine(A, B, X0, Y0, noise: np.ndarray, *, frame: str = "child", max_iterations: int = 20,
           tolerance: float = 1e-9) -> Refined:
    """Gauss–Newton on ``Σ_i |W r_i|²`` from ``(X0, Y0)``, ``WᵀW = noise⁻¹``.

    A, B: (N, 4, 4); X0, Y0: (4, 4); noise: (6, 6) covariance of one residual ``[ω; v]`` (rad², m²) in
    ``frame`` (:func:`residuals`), or (N, 6, 6), each sample's own.  Stops when the step's norm is below ``tolerance``.
    """
    w = whitening(noise)
    X, Y = X0.copy(), Y0.copy()
    it = 0
    for it in range(1, max_iterations + 1):
        J = _jacobian(A, B, X, Y, w, frame)
        r = _whitened(A, B, X, Y, w, frame)
        step = -np.linalg.lstsq(J, r, rcond=None)[0]
        X, Y = X @ se3.exp(step[:6]), Y @ se3.exp(step[6:])
        if np.linalg.norm(step) < tolerance:
            break
    J = _jacobian(A, B, X, Y, w, frame)
    return Refined(X=X, Y=Y, H=J.T @ J, residuals=residuals(A, B, X, Y, frame), iterations=it)


def unobservable_directions(H: np.ndarray, rel_tol: float = 1e-9) -> list[str]:
    """Describe each eigenvector of ``H`` whose eigenvalue is below ``rel_tol`` × the largest (RBOT101 ch. 2).

    Returns one string per direction naming its dominant parameters, e.g. ``"X.z + Y.z"``.
    """
    vals, vecs = np.linalg.eigh(H)
    out = []
    for k in np.nonzero(vals <= rel_tol * vals.max())[0]:
        v = vecs[:, k]
        big = np.argsort(-np.abs(v))[: max(1, int(np.sum(np.abs(v) > 0.3)))]
        out.append(" ".join(("+" if v[i] > 0 else "-") + PARAMETER_NAMES[i] for i in big).lstrip("+"))
    return out
