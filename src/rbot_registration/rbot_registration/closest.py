"""Discrete closest-point operators (RBOT101 §3.1): segments and triangles, one at a time and as sets.

Every model type answers the same question with the same verb::

    result = model.closest(query, max_distance=np.inf)     # query: (M, 3) float64
    result.points      # (M, 3) the closest point on the model (NaN where none within max_distance)
    result.distances   # (M,)   Euclidean distance to it (inf where none within max_distance)
    result.index       # (M,)   int64 index of the model element (segment, face); -1 where none

Models: :class:`SegmentSet` (eqs. 3.1.4-3.1.5) and :class:`TriangleMesh` (eqs. 3.1.6-3.1.7), searched exactly
through kd-trees over bounding balls (:mod:`._ball_index`). A point set (eq. 3.1.3) is
:class:`rbot_registration.kdtree.KdTree`. The single-element operators :func:`closest_point_on_segments` and
:func:`closest_point_on_triangle` are closed forms vectorised over many (query, element) pairs. Parametric and
implicit entities, solved by Newton's method, are in :mod:`.closest_analytic`.

RBOT101's eqs. 3.1.4 and 3.1.6 have typos in their symbols (see docs/ERRATA.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._ball_index import BallIndex
from .errors import EmptyInputError, MismatchedPointsError, NonFiniteError, RegistrationError

__all__ = ["ClosestResult", "SegmentSet", "TriangleMesh", "closest_point_on_segments", "closest_point_on_triangle"]


# --------------------------------------------------------------------------------------------------- inputs
def _as_points(x, name: str, allow_empty: bool = False) -> np.ndarray:
    """Validate ``x`` as an (N, 3) finite float64 array (a new array or a read-only view; never written to)."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise MismatchedPointsError(f"{name} must have shape (N, 3), got {np.shape(x)}")
    if arr.shape[0] == 0 and not allow_empty:
        raise EmptyInputError(f"{name} is empty (shape {arr.shape})")
    if not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr).all(axis=1)).sum())
        raise NonFiniteError(f"{name} has {bad} non-finite row(s) of {arr.shape[0]}; drop them first")
    return arr


def _check_max_distance(max_distance) -> float:
    md = float(max_distance)
    if not (md > 0.0) or np.isnan(md):
        raise RegistrationError(f"max_distance must be > 0 (or inf), got {max_distance!r}")
    return md


# --------------------------------------------------------------------------------------------------- result
@dataclass(frozen=True)
class ClosestResult:
    """Closest points of M queries on a model.

    Attributes:
        points: (M, 3) float64, the closest model point; NaN rows where nothing lies within ``max_distance``.
        distances: (M,) float64, ``|query - points|``; ``inf`` where nothing lies within ``max_distance``.
        index: (M,) int64, the model element (segment or face index); ``-1`` where none.
    """

    points: np.ndarray
    distances: np.ndarray
    index: np.ndarray

    @property
    def found(self) -> np.ndarray:
        """(M,) bool: a model point was found within ``max_distance``."""
        return self.index >= 0


def _finish(points: np.ndarray, d2: np.ndarray, index: np.ndarray, max_distance: float) -> ClosestResult:
    dist = np.sqrt(d2)
    miss = (index < 0) | (dist > max_distance)
    if miss.any():
        points = points.copy()
        points[miss] = np.nan
        dist[miss] = np.inf
        index = np.where(miss, -1, index)
    for a in (points, dist, index):
        a.setflags(write=False)
    return ClosestResult(points=points, distances=dist, index=index.astype(np.int64, copy=False))


# --------------------------------------------------------------------------------------------------- closed forms
def closest_point_on_segments(query, a, b) -> np.ndarray:
    """Closest point on segment ``[a, b]`` to ``query``, pairwise (RBOT101 eq. 3.1.4, homework 1).

    Closed form: ``x(u) = a + u (b - a)`` with ``u = clip(((q - a) . (b - a)) / |b - a|^2, 0, 1)``; a
    zero-length segment gives ``a``.

    Args:
        query, a, b: (..., 3) float64, broadcast against each other.
    Returns:
        (..., 3) float64 closest points.
    """
    q, a, b = np.broadcast_arrays(np.asarray(query, float), np.asarray(a, float), np.asarray(b, float))
    ab = b - a
    den = np.einsum("...i,...i->...", ab, ab)
    num = np.einsum("...i,...i->...", q - a, ab)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(den > 0.0, num / np.where(den > 0.0, den, 1.0), 0.0)
    u = np.clip(u, 0.0, 1.0)
    return a + u[..., None] * ab


def _dot(x, y):
    return np.einsum("...i,...i->...", x, y)


def _triangle_constants(ab: np.ndarray, ac: np.ndarray):
    """Per-triangle constants of the region method: (|ab|^2, |ac|^2, ab.ac, degenerate mask), each (F,)."""
    aa, cc, e = _dot(ab, ab), _dot(ac, ac), _dot(ab, ac)
    area2 = aa * cc - e * e  # |ab x ac|^2
    degenerate = ~(area2 > 1e-20 * aa * cc) | (aa == 0.0) | (cc == 0.0)
    return aa, cc, e, degenerate


def _triangle_vw(d1, d2, aa, cc, e):
    """Ericson's Voronoi-region method (Real-Time Collision Detection, 2005, section 5.1.5), vectorised.

    With ``d1 = ab.ap``, ``d2 = ac.ap`` and the triangle constants, the other four dot products of Ericson's
    ``ClosestPtPointTriangle`` follow without touching the points again: ``d3 = ab.bp = d1 - |ab|^2``,
    ``d4 = ac.bp = d2 - ab.ac``, ``d5 = ab.cp = d1 - ab.ac``, ``d6 = ac.cp = d2 - |ac|^2``. The regions are
    tested in Ericson's order (vertex A, vertex B, edge AB, vertex C, edge AC, edge BC, else the face) and the
    closest point is ``a + v ab + w ac``. Returns (v, w), (K,) each. Non-degenerate triangles only.
    """
    d3, d4, d5, d6 = d1 - aa, d2 - e, d1 - e, d2 - cc
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        v_ab = d1 / aa                          # d1 / (d1 - d3)
        w_ac = d2 / cc                          # d2 / (d2 - d6)
        w_bc = (d4 - d3) / (aa + cc - 2.0 * e)  # (d4 - d3) / ((d4 - d3) + (d5 - d6)) = ... / |c - b|^2
        inv = 1.0 / (va + vb + vc)              # = 1 / |ab x ac|^2
    conds = [
        (d1 <= 0) & (d2 <= 0),                          # vertex A
        (d3 >= 0) & (d4 <= d3),                         # vertex B
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),              # edge AB
        (d6 >= 0) & (d5 <= d6),                         # vertex C
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),              # edge AC
        (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),  # edge BC
    ]
    zero, one = np.zeros_like(d1), np.ones_like(d1)
    with np.errstate(invalid="ignore"):  # inf * 0 on degenerate faces, which the caller replaces
        v = np.select(conds, [zero, one, v_ab, zero, zero, 1.0 - w_bc], default=vb * inv)
        w = np.select(conds, [zero, zero, zero, one, w_ac, w_bc], default=vc * inv)
    return v, w


def _closest_on_triangles(p, a, ab, ac, consts) -> np.ndarray:
    """Closest points of p (K, 3) on triangles given as (a, ab = b - a, ac = c - a) (K, 3) with their constants.

    Degenerate (zero-area) triangles, where the region tests divide by zero, take the nearest of their edges.
    """
    aa, cc, e, degenerate = consts
    ap = p - a
    d1 = _dot(ab, ap)
    d2 = _dot(ac, ap)
    v, w = _triangle_vw(d1, d2, aa, cc, e)
    out = a + v[:, None] * ab + w[:, None] * ac
    if degenerate.any():
        s = degenerate
        ps, as_, bs, cs = p[s], a[s], a[s] + ab[s], a[s] + ac[s]
        cands = np.stack([closest_point_on_segments(ps, as_, bs), closest_point_on_segments(ps, bs, cs),
                          closest_point_on_segments(ps, cs, as_)], axis=1)  # (k, 3, 3)
        dd = np.einsum("kji,kji->kj", cands - ps[:, None], cands - ps[:, None])
        out[s] = cands[np.arange(ps.shape[0]), np.argmin(dd, axis=1)]
    return out


def closest_point_on_triangle(query, a, b, c) -> np.ndarray:
    """Exact closest point on triangle ``(a, b, c)`` to ``query``, pairwise (RBOT101 eq. 3.1.6, homework 2).

    Minimises ``|x r1 + y r2 + z r3 - p|`` over ``x + y + z = 1``, ``x, y, z >= 0`` in closed form by the
    Voronoi regions of the triangle (vertex, edge and face regions; Ericson 2005, section 5.1.5).

    Args:
        query, a, b, c: (..., 3) float64, broadcast against each other.
    Returns:
        (..., 3) float64 closest points.
    """
    arrs = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (query, a, b, c)))
    shape = arrs[0].shape
    if shape[-1] != 3:
        raise MismatchedPointsError(f"closest_point_on_triangle needs (..., 3) arrays, got {shape}")
    p, a, b, c = (np.ascontiguousarray(x.reshape(-1, 3)) for x in arrs)
    ab, ac = b - a, c - a
    return _closest_on_triangles(p, a, ab, ac, _triangle_constants(ab, ac)).reshape(shape)


# --------------------------------------------------------------------------------------------------- segments
class SegmentSet:
    """A set of line segments ``[a_j, b_j]`` (RBOT101 eq. 3.1.5), searched exactly through a kd-tree.

    Args:
        a, b: (S, 3) float64 endpoints, finite, copied.
    """

    def __init__(self, a, b) -> None:
        a = np.array(_as_points(a, "a"), dtype=np.float64, copy=True)
        b = np.array(_as_points(b, "b"), dtype=np.float64, copy=True)
        if a.shape != b.shape:
            raise MismatchedPointsError(f"segment endpoints must match: a {a.shape} vs b {b.shape}")
        for x in (a, b):
            x.setflags(write=False)
        self.a, self.b = a, b
        self._index = BallIndex(0.5 * (a + b), 0.5 * np.linalg.norm(b - a, axis=1))

    @classmethod
    def from_polyline(cls, vertices) -> "SegmentSet":
        """Segments joining consecutive rows of ``vertices`` (P, 3), P >= 2."""
        v = _as_points(vertices, "vertices")
        if v.shape[0] < 2:
            raise EmptyInputError(f"a polyline needs at least 2 vertices, got {v.shape[0]}")
        return cls(v[:-1], v[1:])

    def __len__(self) -> int:
        return self.a.shape[0]

    def closest(self, query, max_distance: float = np.inf, workers: int = -1) -> ClosestResult:
        """Exact closest point on the segment set for each query: (M, 3) -> ClosestResult (index = segment)."""
        q = _as_points(query, "query", allow_empty=True)
        md = _check_max_distance(max_distance)
        pts, d2, idx = self._index.search(
            q, lambda qq, j: closest_point_on_segments(qq, self.a[j], self.b[j]), md, k0=4, workers=workers)
        return _finish(pts, d2, idx, md)


# --------------------------------------------------------------------------------------------------- triangles
def _min_enclosing_balls(a, b, c):
    """Smallest enclosing ball of each triangle: circumball if acute, else the longest edge's midpoint ball."""
    ab, ac, bc = b - a, c - a, c - b
    # Obtuse (or right, or degenerate) at a vertex when the dot product of its two edges is <= 0.
    obt_a = _dot(ab, ac) <= 0
    obt_b = _dot(-ab, bc) <= 0
    obt_c = _dot(-ac, -bc) <= 0
    cr = np.cross(ab, ac)
    den = 2.0 * _dot(cr, cr)
    with np.errstate(divide="ignore", invalid="ignore"):
        circ = a + (np.cross(cr, ab) * _dot(ac, ac)[:, None] + np.cross(ac, cr) * _dot(ab, ab)[:, None]) \
            / den[:, None]
    centre = circ
    centre = np.where(obt_a[:, None], 0.5 * (b + c), centre)
    centre = np.where(obt_b[:, None], 0.5 * (a + c), centre)
    centre = np.where(obt_c[:, None], 0.5 * (a + b), centre)
    bad = ~np.isfinite(centre).all(axis=1)
    centre[bad] = ((a + b + c) / 3.0)[bad]
    # The radius is measured from the chosen centre, so it bounds the triangle whatever rounding did.
    radius = np.sqrt(np.max(np.stack([_dot(centre - v, centre - v) for v in (a, b, c)]), axis=0))
    return centre, radius


class TriangleMesh:
    """A triangle set (RBOT101 eq. 3.1.7) with exact closest points through a kd-tree over bounding balls.

    Args:
        vertices: (V, 3) float64, finite; copied.
        faces: (F, 3) integer vertex indices.
    Attributes:
        vertices (V, 3), faces (F, 3) int64, face_normals (F, 3) unit normals (right-hand rule on the
        vertex order; zero for degenerate faces).
    """

    def __init__(self, vertices, faces) -> None:
        v = np.array(_as_points(vertices, "vertices"), dtype=np.float64, copy=True)
        f = np.asarray(faces)
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
            raise MismatchedPointsError(f"faces must have shape (F, 3) with F >= 1, got {f.shape}")
        if not np.issubdtype(f.dtype, np.integer):
            if not np.all(np.mod(f, 1) == 0):
                raise MismatchedPointsError("faces must hold integer vertex indices")
        f = np.array(f, dtype=np.int64, copy=True)
        if f.min() < 0 or f.max() >= v.shape[0]:
            raise MismatchedPointsError(
                f"face indices must lie in [0, {v.shape[0]}), got range [{f.min()}, {f.max()}]")
        self.vertices, self.faces = v, f
        tri = v[f]  # (F, 3, 3)
        self._a = np.ascontiguousarray(tri[:, 0])
        self._b = np.ascontiguousarray(tri[:, 1])
        self._c = np.ascontiguousarray(tri[:, 2])
        self._ab = self._b - self._a
        self._ac = self._c - self._a
        self._consts = _triangle_constants(self._ab, self._ac)
        n = np.cross(self._ab, self._ac)
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        self.face_normals = np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)
        for x in (self.vertices, self.faces, self.face_normals, self._a, self._b, self._c, self._ab, self._ac,
                  *self._consts):
            x.setflags(write=False)
        centre, radius = _min_enclosing_balls(self._a, self._b, self._c)
        self._index = BallIndex(centre, radius)

    @classmethod
    def from_file(cls, path) -> "TriangleMesh":
        """Load an STL, PLY or OBJ mesh with trimesh (scenes are concatenated into one mesh)."""
        import trimesh

        try:
            mesh = trimesh.load(str(path), force="mesh")
        except (ValueError, KeyError, IndexError) as exc:  # trimesh's parse errors
            raise RegistrationError(f"cannot read a mesh from {path}: {exc}") from exc
        faces = getattr(mesh, "faces", None)
        if faces is None or len(faces) == 0:
            raise EmptyInputError(f"{path} holds no triangles")
        return cls(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64))

    def __len__(self) -> int:
        return self.faces.shape[0]

    def closest(self, query, max_distance: float = np.inf, workers: int = -1) -> ClosestResult:
        """Exact closest point on the mesh surface for each query: (M, 3) -> ClosestResult (index = face)."""
        q = _as_points(query, "query", allow_empty=True)
        md = _check_max_distance(max_distance)
        pts, d2, idx = self._index.search(
            q, lambda qq, j: _closest_on_triangles(qq, self._a[j], self._ab[j], self._ac[j],
                                                   tuple(x[j] for x in self._consts)), md, k0=8, workers=workers)
        return _finish(pts, d2, idx, md)

    def barycentric(self, points, face_index) -> np.ndarray:
        """Barycentric coordinates (K, 3) of ``points`` (K, 3) in faces ``face_index`` (K,) (least squares)."""
        p = np.asarray(points, dtype=np.float64)
        j = np.asarray(face_index, dtype=np.int64)
        a, b, c = self._a[j], self._b[j], self._c[j]
        v0, v1, v2 = b - a, c - a, p - a
        d00, d01, d11 = _dot(v0, v0), _dot(v0, v1), _dot(v1, v1)
        d20, d21 = _dot(v2, v0), _dot(v2, v1)
        den = d00 * d11 - d01 * d01
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.where(den > 0, (d11 * d20 - d01 * d21) / den, 0.0)
            w = np.where(den > 0, (d00 * d21 - d01 * d20) / den, 0.0)
        return np.stack([1.0 - v - w, v, w], axis=1)
