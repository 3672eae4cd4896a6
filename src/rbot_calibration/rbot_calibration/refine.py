"""Nonlinear least squares on SE(3) for ``A_i X = Y B_i``, its covariance, and its observability.

The residual of sample i is the twist that takes the sensor's reading to the model's prediction, in the
target (marker) frame:

    ``r_i = log(B_i⁻¹ Y⁻¹ A_i X) = [ω_i; v_i]``   (rad; m)

which is exactly ``-η`` when the sensor's pose carries right-multiplied noise ``B_i exp(η)`` and the robot is
exact.  The unknowns are perturbed on the right, ``X exp(δx)``, ``Y exp(δy)``; the parameter vector is
``[δx; δy]`` (12,), each ``[ω; v]``, and the covariance is over that vector.

Residuals are whitened by ``w_rot = 1/σ_rot`` and ``w_trans = 1/σ_trans``.  With ``E_i = B_i⁻¹ Y⁻¹ A_i X``,
perturbing X gives ``E_i exp(δx)`` and perturbing Y gives ``E_i exp(-Ad(X⁻¹ A_i⁻¹ Y) δy)``, so to first order in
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

__all__ = ["residuals", "refine", "Refined", "unobservable_directions", "PARAMETER_NAMES"]

#: Names of the 12 parameters, in order.
PARAMETER_NAMES = tuple(f"{u}.{c}" for u in ("X", "Y") for c in ("rot_x", "rot_y", "rot_z", "x", "y", "z"))
_STEP = 1e-7


def residuals(A: np.ndarray, B: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``log(B_i⁻¹ Y⁻¹ A_i X)`` for every sample.  A, B: (N, 4, 4); X, Y: (4, 4) -> (N, 6) ``[ω; v]``."""
    return se3.log(se3.inverse(B) @ se3.inverse(Y) @ A @ X)


def _whitened(A, B, X, Y, w: np.ndarray) -> np.ndarray:
    return (residuals(A, B, X, Y) * w).reshape(-1)


def _jacobian(A, B, X, Y, w: np.ndarray) -> np.ndarray:
    """(6N, 12) Jacobian of the whitened residual with respect to ``[δx; δy]`` (module docstring)."""
    J = np.zeros((len(A), 6, 12))
    J[:, :, :6] = np.eye(6)
    J[:, :, 6:] = -se3.adjoint(se3.inverse(X) @ se3.inverse(A) @ Y)
    return (J * w[None, :, None]).reshape(-1, 12)


def numeric_jacobian(A, B, X, Y, w: np.ndarray) -> np.ndarray:
    """(6N, 12) central-difference Jacobian of the exact whitened residual (the reference for :func:`_jacobian`)."""
    J = np.empty((6 * len(A), 12))
    E = se3.exp(np.eye(6) * _STEP), se3.exp(-np.eye(6) * _STEP)
    for k in range(6):
        J[:, k] = _whitened(A, B, X @ E[0][k], Y, w) - _whitened(A, B, X @ E[1][k], Y, w)
        J[:, 6 + k] = _whitened(A, B, X, Y @ E[0][k], w) - _whitened(A, B, X, Y @ E[1][k], w)
    return J / (2.0 * _STEP)


@dataclasses.dataclass(frozen=True)
class Refined:
    """A refined ``(X, Y)`` with its whitened normal matrix ``H = JᵀJ`` and residuals ``(N, 6)``."""

    X: np.ndarray
    Y: np.ndarray
    H: np.ndarray
    residuals: np.ndarray
    iterations: int


def refine(A, B, X0, Y0, sigma_rot: float, sigma_trans: float, *, max_iterations: int = 20,
           tolerance: float = 1e-9) -> Refined:
    """Gauss–Newton on ``Σ_i |W r_i|²`` from ``(X0, Y0)``, ``W = diag(1/σ_rot ×3, 1/σ_trans ×3)``.

    A, B: (N, 4, 4); X0, Y0: (4, 4); σ in rad and m.  Stops when the step's norm is below ``tolerance``.
    """
    w = np.repeat([1.0 / sigma_rot, 1.0 / sigma_trans], 3)
    X, Y = X0.copy(), Y0.copy()
    it = 0
    for it in range(1, max_iterations + 1):
        J = _jacobian(A, B, X, Y, w)
        r = _whitened(A, B, X, Y, w)
        step = -np.linalg.lstsq(J, r, rcond=None)[0]
        X, Y = X @ se3.exp(step[:6]), Y @ se3.exp(step[6:])
        if np.linalg.norm(step) < tolerance:
            break
    J = _jacobian(A, B, X, Y, w)
    return Refined(X=X, Y=Y, H=J.T @ J, residuals=residuals(A, B, X, Y), iterations=it)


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
