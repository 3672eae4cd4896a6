"""Is an ICP solution a well-constrained minimum? Definiteness of the Gauss–Newton Hessian (RBOT101 ch. 2).

Near a stationary point the cost behaves like its quadratic form ``Q(ξ) = ξᵀ H ξ`` (RBOT101 eqs. 2.1.3–2.1.6,
there for two variables, here for the six of a rigid motion ``ξ = [ω; v]``). If ``Q > 0`` for every
``ξ ≠ 0`` (H positive definite) the stationary point is a strict local minimum: every motion raises the
cost. A Gauss–Newton Hessian ``Jᵀ W J`` is never indefinite, so the only other case is positive
*semi*definite: some motion leaves the cost (to second order) unchanged, i.e. the geometry does not fix it
— a plane lets the source slide in two directions and spin about the normal; a cylinder lets it slide
along and spin about the axis; a sphere lets it spin about any axis through its centre.

Eigenvalues of H are only comparable once rotation and translation have the same units, and the rotations
are about a sensible point. So the report works in a *normalised* frame: rotations about the centroid ``c``
of the matched source points, scaled by the RMS radius ``L`` of those points about ``c`` (so a unit of the
rotational coordinate moves a typical point by one metre, like a unit of translation), and H divided by the
total weight. Eigenvalues below ``threshold · λ_max`` count as zero; their eigenvectors span the
unconstrained motions, which are then split into pure translations and rotations and named in target-frame
axes, e.g. ``"translation along +z (0.00, 0.00, 1.00)"`` or ``"rotation about +z (0.00, 0.00, 1.00)
through (0.10, 0.00, 0.00)"``.

Twists here are ``[ω; v]`` (angular first, CONVENTIONS.md), a perturbation on the left of
``T_target_source``, expressed in the target frame about its origin unless said otherwise.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rbot_geometry import so3

from .errors import RegistrationError

__all__ = ["DegeneracyReport", "degeneracy_report", "normalised_hessian", "POSITIVE_DEFINITE",
           "POSITIVE_SEMIDEFINITE"]

POSITIVE_DEFINITE = "positive definite"
POSITIVE_SEMIDEFINITE = "positive semidefinite"
_AXES = np.eye(3)


@dataclass(frozen=True)
class DegeneracyReport:
    """Classification of the stationary point by the definiteness of its Hessian.

    Attributes:
        classification: ``"positive definite"`` (a well-constrained minimum) or ``"positive semidefinite"``
            (some motions are unconstrained: listed below).
        eigenvalues: (6,) ascending eigenvalues of the normalised Hessian (dimensionless; see module doc).
        eigenvectors: (6, 6) their eigenvectors as columns, normalised coordinates ``[L·ω; v]`` about ``centroid``.
        condition_number: ``λ_max / λ_min`` of the normalised Hessian (``inf`` when ``λ_min <= 0``).
        threshold: eigenvalues below ``threshold · λ_max`` count as zero.
        unconstrained: human-readable names of the unconstrained motions (empty when positive definite).
        unconstrained_twists: (k, 6) those motions as unit twists ``[ω; v]`` in the target frame about its
            origin (a rotation about an axis through point ``a`` is ``[ω; a × ω]``).
        centroid: (3,) the point rotations were taken about (matched source points, target frame), metres.
        length_scale: ``L``, the RMS radius about ``centroid``, metres.
        basis: which residual the Hessian was built from (e.g. ``"point-to-plane"``).
    """

    classification: str
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    condition_number: float
    threshold: float
    unconstrained: tuple[str, ...]
    unconstrained_twists: np.ndarray
    centroid: np.ndarray
    length_scale: float
    basis: str

    @property
    def is_degenerate(self) -> bool:
        """True when some motion is unconstrained (positive semidefinite)."""
        return self.classification != POSITIVE_DEFINITE


def normalised_hessian(hessian: np.ndarray, centroid: np.ndarray, length_scale: float,
                       total_weight: float) -> np.ndarray:
    """Move a Hessian over origin twists ``[ω; v]`` to normalised coordinates ``[L·ω; v_c]`` about ``centroid``.

    A motion about the origin ``(ω, v)`` is, about ``c``, ``(ω, v + ω × c)``; so ``ξ_c = A ξ`` with
    ``A = [[I, 0], [-[c]×, I]]`` and ``H_c = A⁻ᵀ H A⁻¹``, then ``S H_c S / total_weight`` with
    ``S = diag(1/L, 1/L, 1/L, 1, 1, 1)``.
    """
    a_inv = np.eye(6)
    a_inv[3:, :3] = so3.hat(centroid)  # A⁻¹ = [[I, 0], [[c]×, I]]
    h_c = a_inv.T @ hessian @ a_inv
    s = np.diag([1.0 / length_scale] * 3 + [1.0] * 3)
    return s @ h_c @ s / total_weight


def _fmt(vec: np.ndarray) -> str:
    shown = np.where(np.abs(vec) < 0.005, 0.0, vec)  # no "-0.00"
    return "(" + ", ".join(f"{x:.2f}" for x in shown) + ")"


def _axis_name(direction: np.ndarray) -> str:
    """``+z`` if the unit vector is within ~2.6° of a coordinate axis, else its components."""
    big = int(np.argmax(np.abs(direction)))
    if abs(direction[big]) > 0.999:
        return ("+" if direction[big] > 0 else "-") + "xyz"[big]
    return "axis"


def _canonical_sign(direction: np.ndarray) -> np.ndarray:
    big = int(np.argmax(np.abs(direction)))
    return direction if direction[big] >= 0 else -direction


def _aligned_basis(subspace: np.ndarray) -> list[np.ndarray]:
    """Orthonormal basis of the span of ``subspace`` columns (3, k), preferring target-frame axes."""
    basis: list[np.ndarray] = []
    proj = subspace @ subspace.T  # projector onto the span
    candidates = list(_AXES) + [subspace[:, j] for j in range(subspace.shape[1])]
    while len(basis) < subspace.shape[1]:
        best, best_norm = None, 0.0
        for cand in candidates:
            v = proj @ cand
            for b in basis:
                v = v - (b @ v) * b
            nrm = np.linalg.norm(v)
            if nrm > best_norm + 1e-9:
                best, best_norm = v / nrm, nrm
        if best is None:
            break
        basis.append(_canonical_sign(best))
    return basis


def degeneracy_report(hessian, centroid, length_scale: float, total_weight: float, threshold: float = 1e-3,
                      basis: str = "point-to-plane") -> DegeneracyReport:
    """Classify a (6, 6) Gauss–Newton Hessian over origin twists ``[ω; v]`` (RBOT101 ch. 2) and name its null motions.

    Args:
        hessian: (6, 6) symmetric positive semidefinite, for a left perturbation ``[ω; v]`` about the target
            origin (units: m² for ω-ω, m for ω-v, 1 for v-v, times the residual weight).
        centroid: (3,) centre for the rotations (the matched source points' centroid), metres.
        length_scale: RMS radius of those points about ``centroid`` (> 0), metres.
        total_weight: sum of the residual weights (> 0), to make eigenvalues comparable across clouds.
        threshold: relative eigenvalue below which a direction counts as unconstrained, in (0, 1).
        basis: label for which residual built the Hessian.

    Raises:
        RegistrationError: bad shapes or values.
    """
    h, c = _check_report_inputs(hessian, centroid, length_scale, total_weight, threshold)
    hn = normalised_hessian(0.5 * (h + h.T), c, length_scale, total_weight)
    evals, evecs = np.linalg.eigh(hn)
    lam_max = float(evals[-1])
    null = evals <= threshold * lam_max if lam_max > 0 else np.ones(6, bool)
    names: list[str] = []
    twists: list[np.ndarray] = []
    if null.any():
        n_space = evecs[:, null]  # (6, k) in [L·ω; v_c]
        _, sing, vt = np.linalg.svd(n_space[:3], full_matrices=True)
        rank_rot = int((sing > 1e-6).sum())
        for name, twist in (_translations(n_space @ vt[rank_rot:].T)
                            + _rotations(n_space @ vt[:rank_rot].T, c, length_scale)):
            names.append(name)
            twists.append(twist)
    return DegeneracyReport(
        classification=POSITIVE_SEMIDEFINITE if null.any() else POSITIVE_DEFINITE,
        eigenvalues=evals,
        eigenvectors=evecs,
        condition_number=float(lam_max / evals[0]) if evals[0] > 0 else float("inf"),
        threshold=float(threshold),
        unconstrained=tuple(names),
        unconstrained_twists=np.array(twists).reshape(-1, 6),
        centroid=c.copy(),
        length_scale=float(length_scale),
        basis=basis,
    )


def _check_report_inputs(hessian, centroid, length_scale, total_weight, threshold):
    h = np.asarray(hessian, dtype=np.float64)
    c = np.asarray(centroid, dtype=np.float64).reshape(-1)
    if h.shape != (6, 6) or not np.isfinite(h).all():
        raise RegistrationError(f"hessian must be a finite (6, 6) array, got shape {h.shape}")
    if c.shape != (3,) or not np.isfinite(c).all():
        raise RegistrationError(f"centroid must be a finite (3,) point, got shape {c.shape}")
    if not (np.isfinite(length_scale) and length_scale > 0):
        raise RegistrationError(f"length_scale must be a positive number of metres, got {length_scale!r}")
    if not (np.isfinite(total_weight) and total_weight > 0):
        raise RegistrationError(f"total_weight must be positive, got {total_weight!r}")
    if not (0.0 < threshold < 1.0):
        raise RegistrationError(f"threshold must be in (0, 1), got {threshold!r}")
    return h, c


def _translations(trans_motions: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """Names and origin twists of the pure-translation null motions (6, j) (no rotational part)."""
    if not trans_motions.size:
        return []
    t_space, _ = np.linalg.qr(trans_motions[3:])
    return [(f"translation along {_axis_name(d)} {_fmt(d)}".replace(" axis ", " "), np.concatenate([np.zeros(3), d]))
            for d in _aligned_basis(t_space)]


def _rotations(r_space: np.ndarray, c: np.ndarray, length_scale: float) -> list[tuple[str, np.ndarray]]:
    """Names and origin twists of the rotation-bearing null motions ``r_space`` (6, j), orthonormal, in
    normalised coordinates ``[L·ω; v_c]`` about ``c``."""
    out = []
    if not r_space.size:
        return out
    w_space, _ = np.linalg.qr(r_space[:3])
    for w_dir in _aligned_basis(w_space):
        # The null motion whose rotational part is along w_dir: solve for its combination.
        coef, *_ = np.linalg.lstsq(r_space[:3], w_dir, rcond=None)
        motion = r_space @ coef
        omega = motion[:3] / length_scale  # back to rad per unit
        scale = np.linalg.norm(omega)
        omega, v_c = omega / scale, motion[3:] / scale
        # About c the motion is ω × (p - c) + v_c; the axis passes through a = c + ω × v_c (|ω| = 1),
        # plus a pitch h = ω · v_c along the axis (a screw, zero for a pure rotation).
        point = c + np.cross(omega, v_c)
        pitch = float(omega @ v_c)
        text = f"rotation about {_axis_name(omega)} {_fmt(omega)} through {_fmt(point)}"
        if abs(pitch) > 1e-3:
            text += f" with pitch {pitch:.3f} m/rad"
        out.append((text.replace(" axis ", " "), np.concatenate([omega, v_c + np.cross(c, omega)])))
    return out
