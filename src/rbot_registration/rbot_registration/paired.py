"""Paired-point registration (RBOT101 §3.2): weighted Kabsch and Horn's unit-quaternion closed form.

Convention: the result maps measured points onto model points,

    model_i ~= s * R @ measured_i + t,      T_model_measured = [[s R, t], [0, 1]],

so ``T_model_measured @ [measured_i; 1] ~= [model_i; 1]``, and transforms compose by their frame names:
``T_a_b @ T_b_c == T_a_c``. With ``with_scale=False`` (the default) ``s == 1`` and ``R`` is a rotation
(``det R = +1``, never a reflection). Quaternions are Hamilton, ordered ``(w, x, y, z)``.

Batched versions (B independent problems in one call) are in :mod:`rbot_registration.paired_batched`.

Both methods minimise the same weighted cost ``sum_i w_i |model_i - s R measured_i - t|^2`` and therefore give
the same answer (up to rounding):

* :func:`kabsch` (RBOT101 §3.2.1): SVD of the weighted cross-covariance ``H = sum_i w_i q'_i m'_i^T`` (``q'``,
  ``m'`` the measured and model points about their weighted centroids), ``R = V diag(1, 1, d) U^T`` with
  ``d = sign det(V U^T)``: the determinant correction that keeps ``R`` a rotation (Umeyama 1991).
* :func:`horn` (RBOT101 §3.2.3, Horn 1987): the translation from the centroids (eq. 3.2.22), the rotation from the
  eigenvector of the largest eigenvalue of the symmetric 4x4 matrix of eq. 3.2.30, the scale from eq. 3.2.27.

Scale: both use RBOT101's eq. 3.2.27, ``s = sum_i w_i m'_i . R q'_i / sum_i w_i |q'_i|^2``, the least-squares
scale of the stated (asymmetric) cost, which is also Umeyama's (1991) ``c = tr(D S) / sigma_x^2``. Horn's
symmetric scale ``sqrt(S_model / S_measured)`` minimises a different cost and is *not* used.

The course's typos in §3.1-3.2 and the Kabsch notebook's bugs, and what is implemented instead, are in
docs/ERRATA.md (eq. 3.2.30 itself is right once ``Sigma_lr`` is read measured first, as eq. 3.2.28 writes it).

The expected target registration error (Fitzpatrick, West & Maurer 1998, eq. 46 and the FRE relation)::

    <TRE^2(r)> ~= <FLE^2> / N * (1 + 1/3 * sum_k d_k^2 / f_k^2),      <FRE^2> ~= (1 - 2/N) <FLE^2>

``d_k`` is the distance of the target from principal axis ``k`` of the fiducial configuration and ``f_k`` the
RMS distance of the fiducials from that axis. A small FRE therefore does not mean a small error at a target far
from the fiducials' centroid or along their weak axis.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rbot_geometry.rotations import matrix_from_quaternion, quaternion_from_matrix

from .errors import (
    DegenerateConfigurationError,
    InvalidWeightsError,
    MismatchedPointsError,
    NonFiniteError,
    RegistrationError,
    TooFewPointsError,
)

__all__ = [
    "PairedResult",
    "kabsch",
    "horn",
    "register_paired",
    "expected_tre",
    "DEGENERACY_TOL",
]

#: Default relative tolerance for the collinearity test: sigma_2 <= tol * sigma_1.
DEGENERACY_TOL = 1e-6
_EPS = np.finfo(np.float64).eps


# --------------------------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class PairedResult:
    """The paired registration ``model_i ~= s R measured_i + t``.

    Attributes:
        R: (3, 3) rotation, det +1.
        t: (3,) translation (metres).
        s: scale (1.0 unless ``with_scale``).
        T_model_measured: (4, 4) homogeneous ``[[s R, t], [0, 1]]``: with a scale the rotation block holds
            ``s R`` (a similarity), so ``T @ [q; 1]`` is the registered point either way.
        fre: weighted RMS fiducial registration error ``sqrt(sum_i w_i |r_i|^2 / sum_i w_i)`` (metres).
        residuals: (N,) per-point ``|model_i - (s R measured_i + t)|``.
        condition: ratio of the largest to the smallest curvature of the rotational cost at the optimum,
            ``(sigma_1 + sigma_2) / (sigma_2 + d sigma_3)`` with ``sigma`` the singular values of the weighted
            cross-covariance and ``d = sign det`` (the Hessian of ``tr(R H)`` about ``R*`` has eigenvalues
            ``sigma_i + sigma_j``; for Horn's matrix the same ratio is ``(l1 - l4) / (l1 - l2)``). 1 is ideal,
            large means one rotation axis is weakly fixed (e.g. nearly collinear fiducials), ``inf`` none.
        method: ``"kabsch"`` or ``"horn"``.
        with_scale: whether ``s`` was estimated.
        quaternion_wxyz: (4,) unit quaternion of ``R``, (w, x, y, z), ``w >= 0``.
        fle: the assumed RMS fiducial localisation error (metres) if given, else None.
        fre_expected: ``sqrt((N - 2) / N) * fle`` if ``fle`` given (FWM 1998), else None.
        targets: (M, 3) target points in the model frame, if given.
        tre_expected: (M,) expected RMS target registration error at ``targets`` (FWM 1998), if given.
            Both expectations are the equal-weight, rigid formulas over the fiducials with positive weight
            (N counts those); with unequal weights or a scale they are approximations.
    """

    R: np.ndarray
    t: np.ndarray
    s: float
    T_model_measured: np.ndarray
    fre: float
    residuals: np.ndarray
    condition: float
    method: str
    with_scale: bool
    quaternion_wxyz: np.ndarray
    fle: float | None = None
    fre_expected: float | None = None
    targets: np.ndarray | None = None
    tre_expected: np.ndarray | None = None

    @property
    def T(self) -> np.ndarray:
        """(4, 4) alias of :attr:`T_model_measured`."""
        return self.T_model_measured

    @property
    def n_points(self) -> int:
        return int(self.residuals.shape[0])

    def apply(self, measured) -> np.ndarray:
        """Map measured points (K, 3) into the model frame: ``s R q + t``."""
        q = np.asarray(measured, dtype=np.float64)
        return self.s * q @ self.R.T + self.t

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict: arrays as (nested) lists, None kept."""
        out: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            if isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, (np.floating, np.integer)):
                v = v.item()
            if isinstance(v, float) and not np.isfinite(v):
                v = None if np.isnan(v) else ("inf" if v > 0 else "-inf")
            out[name] = v
        out["n_points"] = self.n_points
        return out


# --------------------------------------------------------------------------------------------------- helpers
def horn_matrix(H: np.ndarray) -> np.ndarray:
    """RBOT101 eq. 3.2.30 / Horn 1987's N, for cross-covariance(s) ``H = sum w q' m'^T`` (..., 3, 3) -> (..., 4, 4).

    ``Delta = [A_23, A_31, A_12]`` with ``A = H - H^T``;
    ``N = [[tr H, Delta^T], [Delta, H + H^T - tr(H) I]]``. ``q^T N q = sum w m' . R(q) q'`` for unit q.
    """
    tr = np.trace(H, axis1=-2, axis2=-1)
    A = H - np.swapaxes(H, -1, -2)
    delta = np.stack([A[..., 1, 2], A[..., 2, 0], A[..., 0, 1]], axis=-1)
    N = np.empty(H.shape[:-2] + (4, 4))
    N[..., 0, 0] = tr
    N[..., 0, 1:] = delta
    N[..., 1:, 0] = delta
    N[..., 1:, 1:] = H + np.swapaxes(H, -1, -2) - tr[..., None, None] * np.eye(3)
    return N


def _check_points(x, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise MismatchedPointsError(f"{name} must have shape (N, 3), got {np.shape(x)}")
    return arr


def _check_inputs(model, measured, weights):
    """Validate a single problem; return model, measured (N, 3) and normalised weights (N,) summing to 1."""
    m = _check_points(model, "model")
    q = _check_points(measured, "measured")
    if m.shape[0] != q.shape[0]:
        raise MismatchedPointsError(f"model and measured must have the same number of points: {m.shape} vs {q.shape}")
    n = m.shape[0]
    if n < 3:
        raise TooFewPointsError(f"paired registration needs at least 3 point pairs, got {n}")
    for arr, name in ((m, "model"), (q, "measured")):
        if not np.isfinite(arr).all():
            rows = np.flatnonzero(~np.isfinite(arr).all(axis=1))
            raise NonFiniteError(f"{name} has non-finite values in row(s) {rows[:10].tolist()} of {n}")
    w = _check_weights(weights, n)
    if np.count_nonzero(w) < 3:
        raise TooFewPointsError(f"only {np.count_nonzero(w)} point pair(s) have positive weight; at least 3 needed")
    return m, q, w


def _check_weights(weights, n: int) -> np.ndarray:
    if weights is None:
        return np.full(n, 1.0 / n)
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim == 2 and w.shape[1] == 1:
        w = w[:, 0]
    if w.shape != (n,):
        raise InvalidWeightsError(f"weights must have shape ({n},), got {np.shape(weights)}")
    if not np.isfinite(w).all():
        bad = np.flatnonzero(~np.isfinite(w))[:10].tolist()
        raise InvalidWeightsError(f"weights must be finite, got non-finite at {bad}")
    if (w < 0).any():
        raise InvalidWeightsError(f"weights must be >= 0, got min {w.min():g} at index {int(np.argmin(w))}")
    total = w.sum()
    if not total > 0:
        raise InvalidWeightsError("weights are all zero")
    return w / total


def _check_configuration(x: np.ndarray, w: np.ndarray, name: str, tol: float) -> None:
    """Raise DegenerateConfigurationError if the weighted set ``x`` is coincident or collinear.

    With ``x'`` the points about their weighted centroid and ``sigma_1 >= sigma_2 >= sigma_3`` the singular values
    of ``sqrt(w) x'`` (sum w = 1): the spread is ``sqrt(sum sigma^2)``, the weighted RMS distance from the centroid.
    Coincident: spread <= 1e3 eps * (largest |coordinate|), i.e. below the coordinates' rounding. Collinear:
    ``sigma_2 <= tol * sigma_1`` (the rotation about the line is then not determined).
    """
    c = w @ x
    xc = x - c
    S = (xc * w[:, None]).T @ xc
    ev = np.clip(np.linalg.eigvalsh(S)[::-1], 0.0, None)  # sigma^2, descending
    sigma = np.sqrt(ev)
    spread = float(np.sqrt(ev.sum()))
    scale = float(np.abs(x).max())
    if spread <= 1e3 * _EPS * max(scale, np.finfo(float).tiny):
        raise DegenerateConfigurationError(
            f"{name} points are coincident (weighted RMS spread {spread:.3g} about centroid {c.round(6).tolist()})",
            kind="coincident")
    if sigma[1] <= tol * sigma[0]:
        raise DegenerateConfigurationError(
            f"{name} points are collinear: singular values of the centred set {sigma.round(12).tolist()}, "
            f"sigma_2/sigma_1 = {sigma[1] / sigma[0]:.3g} <= {tol:g}; the rotation about their line is free",
            kind="collinear")


def condition_numbers(sig: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(sigma_1 + sigma_2) / (sigma_2 + d sigma_3) for singular values sorted descending (..., 3)."""
    num = sig[..., 0] + sig[..., 1]
    den = sig[..., 1] + d * sig[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 1e-15 * np.maximum(num, np.finfo(float).tiny), num / den, np.inf)


def expected_tre(fiducials, targets, fle: float) -> np.ndarray:
    """Expected RMS target registration error (Fitzpatrick, West & Maurer 1998).

    ``TRE^2(r) ~= FLE^2 / N * (1 + 1/3 sum_k d_k^2 / f_k^2)``: ``d_k`` the distance of ``r`` from the k-th principal
    axis of the fiducials (through their centroid), ``f_k`` the RMS distance of the fiducials from that axis.

    Args:
        fiducials: (N, 3) fiducial positions (model frame), N >= 3, not collinear.
        targets: (M, 3) target positions in the same frame.
        fle: RMS fiducial localisation error, the RMS *length* of the 3-D error vector (``sqrt(3) sigma`` for
            isotropic Gaussian noise of standard deviation ``sigma`` per axis; if both point sets are noisy,
            ``fle^2 = fle_model^2 + fle_measured^2``). Assumes equal weights and a rigid (unscaled) fit.
    Returns:
        (M,) expected RMS TRE (same unit as ``fle``).
    """
    x = _check_points(fiducials, "fiducials")
    r = _check_points(targets, "targets")
    fle = float(fle)
    if not (np.isfinite(fle) and fle >= 0):
        raise RegistrationError(f"fle must be finite and >= 0, got {fle!r}")
    if not np.isfinite(r).all():
        raise NonFiniteError("targets have non-finite values")
    n = x.shape[0]
    c = x.mean(axis=0)
    xc, rc = x - c, r - c
    _, _, Vt = np.linalg.svd(xc, full_matrices=False)  # rows: principal axes
    px = xc @ Vt.T  # (N, 3) coordinates along the axes
    pr = rc @ Vt.T
    sq_x = (px ** 2).sum(axis=1, keepdims=True)
    sq_r = (pr ** 2).sum(axis=1, keepdims=True)
    f2 = (sq_x - px ** 2).mean(axis=0)  # (3,) mean squared distance of fiducials from axis k
    d2 = sq_r - pr ** 2                 # (M, 3) squared distance of targets from axis k
    if (f2 <= 0).any():
        raise DegenerateConfigurationError("fiducials are collinear: TRE is unbounded", kind="collinear")
    return np.sqrt(fle ** 2 / n * (1.0 + (d2 / f2).sum(axis=1) / 3.0))


# --------------------------------------------------------------------------------------------------- single
def _solve(model, measured, weights, with_scale, method, targets, fle, degeneracy_tol) -> PairedResult:
    m, q, w = _check_inputs(model, measured, weights)
    _check_configuration(q, w, "measured", degeneracy_tol)
    _check_configuration(m, w, "model", degeneracy_tol)
    cm, cq = w @ m, w @ q                         # weighted centroids (eq. 3.2.18)
    mc, qc = m - cm, q - cq                       # eq. 3.2.19
    H = (qc * w[:, None]).T @ mc                  # weighted eq. 3.2.28: sum w q' m'^T (3, 3)
    U, sig, Vt = np.linalg.svd(H)
    d = 1.0 if np.linalg.det(H) >= 0 else -1.0
    if method == "kabsch":
        dd = np.sign(np.linalg.det(Vt.T @ U.T))
        R = Vt.T @ np.diag([1.0, 1.0, dd if dd != 0 else 1.0]) @ U.T
        q_wxyz = quaternion_from_matrix(R)
    else:  # horn
        N = horn_matrix(H)
        evals, evecs = np.linalg.eigh(N)
        q_wxyz = evecs[:, -1] * (1.0 if evecs[0, -1] >= 0 else -1.0)
        R = matrix_from_quaternion(q_wxyz)
    sq = float(np.einsum("i,ij,ij->", w, qc, qc))  # sum w |q'|^2
    s = float(np.einsum("ij,ij->", mc, (qc * w[:, None]) @ R.T) / sq) if with_scale else 1.0  # eq. 3.2.27
    if with_scale and not s > 0:
        raise DegenerateConfigurationError(f"estimated scale {s:g} is not positive", kind="collinear")
    t = cm - s * R @ cq                           # eq. 3.2.22
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = t
    res = np.linalg.norm(m - (s * q @ R.T + t), axis=1)
    fre = float(np.sqrt(w @ res ** 2))
    cond = float(condition_numbers(sig, d))

    tre = fre_exp = tgt = None
    if fle is not None:
        fle = float(fle)
        if not (np.isfinite(fle) and fle >= 0):
            raise RegistrationError(f"fle must be finite and >= 0, got {fle!r}")
        n = int(np.count_nonzero(w))  # zero-weight pairs are not fiducials
        fre_exp = float(np.sqrt((n - 2) / n) * fle)
    if targets is not None:
        if fle is None:
            raise RegistrationError("targets given without fle: the expected TRE needs the assumed FLE")
        tgt = np.array(_check_points(targets, "targets"), dtype=np.float64, copy=True)
        tre = expected_tre(m[w > 0], tgt, fle)
    arrays = [R, t, T, res, q_wxyz] + ([tgt, tre] if tgt is not None else [])
    for a in arrays:
        a.setflags(write=False)
    return PairedResult(R=R, t=t, s=s, T_model_measured=T, fre=fre, residuals=res, condition=cond, method=method,
                        with_scale=bool(with_scale), quaternion_wxyz=q_wxyz, fle=fle, fre_expected=fre_exp,
                        targets=tgt, tre_expected=tre)


def kabsch(model, measured, weights=None, *, with_scale: bool = False, targets=None, fle: float | None = None,
           degeneracy_tol: float = DEGENERACY_TOL) -> PairedResult:
    """Weighted Kabsch (RBOT101 §3.2.1): ``model_i ~= s R measured_i + t`` by SVD, never a reflection.

    Args:
        model: (N, 3) float64 model points (the frame the result maps into), N >= 3.
        measured: (N, 3) float64 measured points, row i corresponding to model row i.
        weights: (N,) non-negative, not all zero; normalised internally. None: equal.
        with_scale: also estimate ``s`` (eq. 3.2.27, = Umeyama 1991).
        targets: (M, 3) model-frame target points for the expected TRE (needs ``fle``).
        fle: assumed RMS fiducial localisation error (see :func:`expected_tre`).
        degeneracy_tol: collinearity threshold on ``sigma_2 / sigma_1`` of each centred set.
    Raises:
        MismatchedPointsError, TooFewPointsError, NonFiniteError, InvalidWeightsError,
        DegenerateConfigurationError (``kind`` "coincident" or "collinear").
    """
    return _solve(model, measured, weights, with_scale, "kabsch", targets, fle, degeneracy_tol)


def horn(model, measured, weights=None, with_scale: bool = False, *, targets=None, fle: float | None = None,
         degeneracy_tol: float = DEGENERACY_TOL) -> PairedResult:
    """Horn's unit-quaternion closed form (RBOT101 §3.2.3): same problem and arguments as :func:`kabsch`.

    The rotation is the unit eigenvector of the largest eigenvalue of the 4x4 matrix of eq. 3.2.30 built from
    the weighted cross-covariance; translation eq. 3.2.22; scale eq. 3.2.27 (Umeyama-consistent, not Horn's
    symmetric scale). A quaternion eigenvector is always a proper rotation, so no reflection can arise.
    """
    return _solve(model, measured, weights, with_scale, "horn", targets, fle, degeneracy_tol)


def register_paired(model, measured, method: str = "kabsch", with_scale: bool = False, weights=None, targets=None,
                    fle: float | None = None, degeneracy_tol: float = DEGENERACY_TOL) -> PairedResult:
    """Paired registration by ``method`` ("kabsch" or "horn"); the entry point of the CLI and the node."""
    if method not in ("kabsch", "horn"):
        raise RegistrationError(f"method must be 'kabsch' or 'horn', got {method!r}")
    return _solve(model, measured, weights, with_scale, method, targets, fle, degeneracy_tol)
