"""Point-to-plane correspondences taken both ways (``IcpSettings(bidirectional=True)``), for scan-to-scan.

One-way ICP sums over the source points only, on the target's normals, so registering ``B`` onto ``A`` and
``A`` onto ``B`` are two different problems, and ``T_A_B`` need not be ``inv(T_B_A)``: each answer carries the
bias of the cloud whose normals it used. Summing both ways (each source point to its nearest target point on the
target's normal, and each target point to its nearest source point on the source's normal: points selected
from both meshes, one of the variants of Rusinkiewicz & Levoy 2001, "Efficient variants of the ICP algorithm",
§3) makes the cost invariant under swapping the clouds with ``T ↔ T⁻¹``, so the two answers are each other's
inverse to the solver's tolerance, and both clouds' noise and sampling average into one estimate.

It is for two views that overlap, which see the same surfaces: against a whole model, the model's unseen side
would be pulled onto the view's edges. Keep one-way ICP for a model (``icp_node``'s job).

Each reverse match (target point ``q``, its nearest source point ``p`` with the source normal ``nₛ``) is one row
of the same Gauss–Newton step as the forward ones, in the target frame: with ``b = R nₛ`` its residual is
``b · (T p − q)`` and, for ``T ← exp(ξ^) T``, its Jacobian is ``[q × b; b]`` (the plane turns with the source:
``δ(b · (Tp − q)) = (ω × b)·(Tp − q) + b·(ω × Tp + v) = ω·(q × b) + b·v``). So :func:`combined` hands the
solvers and :mod:`.quality` forward-shaped matches: ``pT`` holds ``q``, the normal rows ``b``.
"""
from __future__ import annotations

import math

import numpy as np

from rbot_geometry import se3

from .kdtree import TrackedNearest
from .matching import Matches, match
from .settings import IcpSettings
from .target import Target

__all__ = ["BothWays", "combined"]


class BothWays:
    """The matches of both ways for one pair of point clouds with normals, re-made at each ``T``."""

    def __init__(self, source: Target, target: Target, settings: IcpSettings) -> None:
        self.source, self.target, self.settings = source, target, settings
        gate = settings.max_correspondence_distance
        self.forward = TrackedNearest(target.tree, gate)
        self.reverse = TrackedNearest(source.tree, gate)
        self.size = source.points.shape[0] + target.points.shape[0]

    def match(self, T: np.ndarray, final: bool = False) -> Matches:
        """Both ways' matches at ``T`` (T_target_source), as one forward-shaped set (module docstring)."""
        Ti = se3.inverse(T)
        P = self.source.points @ T[:3, :3].T + T[:3, 3]
        Q = self.target.points @ Ti[:3, :3].T + Ti[:3, 3]
        forward = match(P, self.target, self.settings, self.forward, final=final, T=T)
        # the reverse way's sensor is the target's, at Ti in the source frame (a noise model weighs by it)
        reverse = match(Q, self.source, self.settings, self.reverse, final=final, T=Ti)
        return combined(forward, reverse, T, self.target.points, self.size)


def combined(forward: Matches, reverse: Matches, T: np.ndarray, target_points: np.ndarray, size: int) -> Matches:
    """One forward-shaped set of point-to-plane matches from both ways' (module docstring); ``size``: the points
    of both clouds, the denominator of its fitness."""
    R, t = T[:3, :3], T[:3, 3]
    nf, nr = forward.r.size, reverse.r.size
    q = target_points if reverse.sel is None else target_points[reverse.sel]
    rows = np.empty((9, nf + nr))
    rows[3:, :nf] = forward.rows[3:]
    rows[3:6, nf:] = R @ reverse.rows[3:6]  # b = R nₛ
    rows[6:, nf:] = R @ reverse.rows[6:] + t[:, None]  # the matched source points, moved: T p
    pT = np.empty((3, nf + nr))
    pT[:, :nf], pT[:, nf:] = forward.pT, q.T
    r = np.concatenate([forward.r, -reverse.r])  # reverse.r = nₛ · (T⁻¹q − p) = −b · (Tp − q)
    w = _joined(forward.w, reverse.w, nf, nr)
    wh = None if forward.wh is None and reverse.wh is None else _joined(
        forward.w if forward.wh is None else forward.wh, reverse.w if reverse.wh is None else reverse.wh, nf, nr)
    return Matches(None, np.concatenate([forward.feature, reverse.feature]),
                   np.concatenate([forward.d2, reverse.d2]), q=rows[6:].T, rows=rows, pT=pT, r=r, w=w, wh=wh,
                   mse=float(np.dot(r, r)) / r.size, fitness=(nf + nr) / size if size else math.nan)


def _joined(a: np.ndarray | None, b: np.ndarray | None, na: int, nb: int) -> np.ndarray | None:
    """Two ways' weights as one array (None, all ones, when neither has any)."""
    if a is None and b is None:
        return None
    return np.concatenate([np.ones(na) if a is None else a, np.ones(nb) if b is None else b])
