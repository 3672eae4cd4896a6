"""Screws, twists and wrenches (RBOT101 §5.1).

Twists are ``[ω; v]`` (angular first; RBOT101's ``T_1..T_6`` with ``ω = (T1, T2, T3)``, RBOT101 eq. 5.1.5).
Wrenches are ``[m; f]`` (moment at the origin first, then force; CONVENTIONS.md) so that the reciprocal
product (the power a wrench does on a twist) is the plain dot product ``ξᵀ F = ω·m + v·f``.  RBOT101 writes
a wrench the other way round, ``(W1..W3) = f``, ``(W4..W6) = m`` (RBOT101 §5.1.2); :func:`wrench_pitch` and
:func:`reciprocal_product` take rbot's ``[m; f]``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._checks import as_array
from .errors import GeometryError

__all__ = [
    "twist_from_axis",
    "pitch",
    "magnitude",
    "screw_axis",
    "ScrewAxis",
    "wrench_pitch",
    "reciprocal_product",
]

_ZERO = 1e-12


def twist_from_axis(q, omega, h: float, theta_dot: float = 1.0) -> np.ndarray:
    """Twist of a screw through point ``q`` with direction ``omega`` and pitch ``h``: ``[ω; -ω × q + h ω]``.

    ``omega`` is normalised; ``theta_dot`` scales the result (a unit twist by default).  Infinite pitch
    (``h = inf``) is a pure translation along ``omega``: ``[0; ω]`` (``q`` is then irrelevant).  RBOT101 eq. 5.1.3
    and eq. 5.3.6 (the zero-pitch case ``v = -ω × q``).

    q: (3,), omega: (3,) non-zero -> (6,) float64.
    """
    qv = as_array(q, (3,), "q")
    w = as_array(omega, (3,), "omega")
    nw = np.linalg.norm(w)
    if w.ndim != 1 or nw < _ZERO:
        raise GeometryError(f"omega: expected a non-zero 3-vector, got {omega!r}")
    w = w / nw
    if np.isinf(h):
        return theta_dot * np.concatenate([np.zeros(3), np.sign(h) * w])
    if not np.isfinite(h):
        raise GeometryError(f"h: expected a number or ±inf, got {h!r}")
    return theta_dot * np.concatenate([w, -np.cross(w, qv) + h * w])


def pitch(xi) -> float:
    """Pitch ``h = ω·v / ω·ω`` of a twist ``[ω; v]``; ``inf`` when ω = 0 (RBOT101 eq. 5.1.6).  xi: (6,) -> float."""
    x = as_array(xi, (6,), "xi")
    w, v = x[:3], x[3:]
    ww = float(w @ w)
    return float(w @ v) / ww if ww > _ZERO**2 else float("inf")


def magnitude(xi) -> float:
    """``|ω|``, or ``|v|`` when ω = 0 (infinite pitch) (RBOT101 eqs. 5.1.3-5.1.4, 5.1.7).  xi: (6,) -> float."""
    x = as_array(xi, (6,), "xi")
    nw = float(np.linalg.norm(x[:3]))
    return nw if nw > _ZERO else float(np.linalg.norm(x[3:]))


@dataclass(frozen=True)
class ScrewAxis:
    """The axis, pitch and magnitude of a twist (RBOT101 §5.1.1, Definitions 1-3).

    plucker:   (6,) Plücker coordinates ``(L, M, N, P, Q, R)`` of the axis as in RBOT101 eq. 5.1.5:
               ``(L, M, N) = ω`` and ``(P, Q, R) = v - h ω`` (the moment of the axis line about the origin,
               scaled by |ω|).  (RBOT101's eq. 5.1.1b misprints Q: see docs/ERRATA.md.)
               For infinite pitch (ω = 0) the axis is taken through the origin along v (Murray, Li &
               Sastry 2.2): ``(v, 0)``.
    direction: (3,) unit direction of the axis.
    point:     (3,) the point of the axis closest to the origin (``ω × v / |ω|²``; 0 for infinite pitch).
    moment:    (3,) ``point × direction`` (the normalised moment).
    pitch:     float, ``inf`` for a pure translation.
    magnitude: float.
    """

    plucker: np.ndarray
    direction: np.ndarray
    point: np.ndarray
    moment: np.ndarray
    pitch: float
    magnitude: float


def screw_axis(xi) -> ScrewAxis:
    """The :class:`ScrewAxis` of a non-zero twist ``[ω; v]``.  xi: (6,) -> ScrewAxis."""
    x = as_array(xi, (6,), "xi")
    if x.ndim != 1:
        raise GeometryError(f"xi: expected one twist (6,), got shape {x.shape}")
    w, v = x[:3], x[3:]
    h = pitch(x)
    mag = magnitude(x)
    if mag < _ZERO:
        raise GeometryError("xi: the zero twist has no axis")
    if np.isinf(h):
        d = v / mag
        return ScrewAxis(np.concatenate([v, np.zeros(3)]), d, np.zeros(3), np.zeros(3), h, mag)
    moment = v - h * w
    d = w / mag
    point = np.cross(w, v) / (mag * mag)
    return ScrewAxis(np.concatenate([w, moment]), d, point, moment / mag, h, mag)


def wrench_pitch(F) -> float:
    """Pitch ``f·m / f·f`` of a wrench ``[m; f]``; ``inf`` for a pure moment (f = 0) (RBOT101 eq. 5.1.9).

    F: (6,) ordered ``[m; f]`` (rbot), i.e. RBOT101's ``(W4, W5, W6, W1, W2, W3)``.
    """
    x = as_array(F, (6,), "F")
    m, f = x[:3], x[3:]
    ff = float(f @ f)
    return float(f @ m) / ff if ff > _ZERO**2 else float("inf")


def reciprocal_product(xi, F) -> float:
    """Reciprocal product of a twist ``[ω; v]`` and a wrench ``[m; f]``: ``ω·m + v·f`` (the power F does on ξ).

    The screws are reciprocal when it is 0 (RBOT101 homework 6).  In RBOT101's ordering of both as
    ``(S1..S6)`` this is ``T1 W4 + T2 W5 + T3 W6 + T4 W1 + T5 W2 + T6 W3``.
    xi: (6,), F: (6,) -> float.
    """
    x = as_array(xi, (6,), "xi")
    f = as_array(F, (6,), "F")
    return float(np.sum(x * f, axis=-1))
