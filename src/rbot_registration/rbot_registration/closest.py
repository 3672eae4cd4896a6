"""Closest-point operators (RBOT101 §3.1): point sets, segments, triangles, parametric and implicit entities.

Every model type answers the same question with the same verb::

    result = model.closest(query, max_distance=np.inf)     # query: (M, 3) float64
    result.points      # (M, 3) the closest point on the model (NaN where none within max_distance)
    result.distances   # (M,)   Euclidean distance to it (inf where none within max_distance)
    result.index       # (M,)   int64 index of the model element (point, segment, face); -1 where none

Models: :class:`PointSet` (RBOT101 eq. 3.1.3), :class:`SegmentSet` (eqs. 3.1.4-3.1.5), :class:`TriangleMesh`
(eqs. 3.1.6-3.1.7). The single-element operators :func:`closest_point_on_segments` and
:func:`closest_point_on_triangle` are closed forms vectorised over many (query, element) pairs.
Parametric curves and surfaces are solved by Newton's method from a tessellated start (eqs. 3.1.10-3.1.13),
implicit surfaces ``g(r) = 0`` by Newton on the Lagrange system (eqs. 3.1.16-3.1.17).

Exactness of the kd-tree searches over segments and triangles
---------------------------------------------------------------
Each element ``j`` (a segment or a triangle) lies inside a ball with centre ``c_j`` and radius ``rho_j``
(segment: midpoint and half-length; triangle: its smallest enclosing ball). For a query ``q``, by the triangle
inequality every point ``x`` of element ``j`` has ``|q - x| >= |q - c_j| - rho_j``. The elements are grouped
into buckets of similar radius; within a bucket with largest radius ``H``, let the kd-tree over the centres
return the ``k`` nearest centres, the ``k``-th at distance ``r_k``. Every element *not* returned has
``|q - c_j| >= r_k`` and therefore distance ``>= r_k - H``. If ``r_k - H >= d*`` (``d*`` the best exact
distance found so far, over all buckets) or ``r_k - H >= max_distance``, no unreturned element can do better,
so the bucket is finished for that query; otherwise ``k`` is doubled and the query repeated. When the bucket
has fewer than ``k`` elements, or fewer than ``k`` centres lie within ``max_distance + H``, every element that
could matter has been examined. Queries still open after ``k`` passes 32 (far from the model) take, instead, all
centres within ``min(d*, max_distance) + H`` in one ball query: by the same bound no other element can be
nearer than ``d*``. Hence the answer equals brute force (up to ties between equidistant elements).

RBOT101 typos (implemented correctly here): eq. 3.1.4 writes the endpoints "bmr_1, r_2" and the point both
``p`` and ``r``; eq. 3.1.6 gives the second vertex as ``(x, y, z)`` instead of ``(x_2, y_2, z_2)``;
eq. 3.1.17 is written for a vector ``lambda``; for one scalar constraint it is ``2(r - p) + lambda grad g = 0``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from .errors import EmptyInputError, MismatchedPointsError, NonFiniteError, RegistrationError

__all__ = [
    "ClosestResult",
    "PointSet",
    "SegmentSet",
    "TriangleMesh",
    "closest_point_on_segments",
    "closest_point_on_triangle",
    "ParametricClosestResult",
    "closest_point_on_curve",
    "closest_point_on_surface",
    "ImplicitClosestResult",
    "ImplicitSurface",
    "Sphere",
    "Plane",
    "Cylinder",
]

# Pairs (query, candidate) evaluated at once in the exact searches; bounds the temporary memory (~100 MB).
_PAIR_CHUNK = 1 << 18
# Past this many nearest centres per query, the rest of a bucket's search is one radius query.
_BALL_SWITCH_K = 32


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
        index: (M,) int64, the model element (point, segment or face index); ``-1`` where none.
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


# --------------------------------------------------------------------------------------------------- points
class PointSet:
    """A point cloud model, searched with :class:`scipy.spatial.cKDTree` (RBOT101 eq. 3.1.3).

    Args:
        points: (N, 3) float64, finite; copied, so later changes by the caller do not reach the tree.
        leafsize: kd-tree leaf size.
    """

    def __init__(self, points, leafsize: int = 16) -> None:
        pts = np.array(_as_points(points, "points"), dtype=np.float64, copy=True)
        pts.setflags(write=False)
        self.points = pts
        self.tree = cKDTree(pts, leafsize=leafsize, balanced_tree=False, compact_nodes=False)

    def __len__(self) -> int:
        return self.points.shape[0]

    def closest(self, query, max_distance: float = np.inf, workers: int = -1) -> ClosestResult:
        """Nearest model point of each query.

        Args:
            query: (M, 3) float64.
            max_distance: only points within this distance count (the ICP maximum correspondence distance).
            workers: threads for the kd-tree query (-1: all cores).
        Returns:
            ClosestResult with ``index`` into ``self.points``.
        """
        q = _as_points(query, "query", allow_empty=True)
        md = _check_max_distance(max_distance)
        dist, idx = self.tree.query(q, k=1, distance_upper_bound=md, workers=workers)
        idx = np.asarray(idx, dtype=np.int64)
        miss = idx >= len(self)
        idx = np.where(miss, -1, idx)
        pts = self.points[np.where(miss, 0, idx)] if len(q) else np.empty((0, 3))
        return _finish(pts, np.asarray(dist, dtype=np.float64) ** 2, idx, md)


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


# --------------------------------------------------------------------------------------------------- bounded search
class _BallIndex:
    """kd-trees over element bounding-ball centres, bucketed by radius; the exact search described above."""

    def __init__(self, centres: np.ndarray, radii: np.ndarray, ratio: float = 4.0) -> None:
        self.n = centres.shape[0]
        self.centres = np.asarray(centres, dtype=np.float64)
        self.radii = np.asarray(radii, dtype=np.float64)
        rmin = max(float(radii[radii > 0].min()) if (radii > 0).any() else 1.0, 1e-300)
        level = np.floor(np.log(np.maximum(radii, rmin) / rmin) / np.log(ratio)).astype(np.int64)
        self.buckets = []  # (tree, element ids (n_b,), max radius)
        for lv in np.unique(level):
            ids = np.flatnonzero(level == lv)
            tree = cKDTree(centres[ids], balanced_tree=False, compact_nodes=False)
            self.buckets.append((tree, ids, float(radii[ids].max())))
        self.buckets.sort(key=lambda bucket: -len(bucket[1]))  # big buckets first: a good d* early

    def search(self, query: np.ndarray, exact: Callable, max_distance: float, k0: int, workers: int):
        """Return (points (M,3), squared distances (M,), element index (M,)) of the exact nearest element.

        ``exact(q (K,3), ids (K,)) -> closest points (K,3)`` evaluates query/element pairs. A candidate is
        evaluated only when its own lower bound ``|q - c_j| - rho_j`` is below the best distance so far, and
        the nearest centre is evaluated first so that bound bites early.
        """
        m = query.shape[0]
        best_d2 = np.full(m, np.inf)
        best_i = np.full(m, -1, dtype=np.int64)
        best_p = np.full((m, 3), np.nan)
        md = max_distance

        def evaluate(qi, elem, lb, mask):
            """Exact distances for the candidate grid (queries qi (m,), elements elem (m, kk)) where mask holds and
            the bound lb (m, kk) can still win; update the best per query."""
            keep = mask & (lb < np.minimum(np.sqrt(best_d2[qi]), md)[:, None])
            rows, cols = np.nonzero(keep)
            if rows.size == 0:
                return
            qr = qi[rows]
            pts = exact(query[qr], elem[rows, cols])
            diff = pts - query[qr]
            d2 = np.full(keep.shape, np.inf)
            d2[rows, cols] = _dot(diff, diff)
            j = np.argmin(d2, axis=1)
            ar = np.arange(keep.shape[0])
            dmin = d2[ar, j]
            better = np.flatnonzero(dmin < best_d2[qi])
            if better.size == 0:
                return
            slot = np.full(keep.shape, -1, dtype=np.int64)
            slot[rows, cols] = np.arange(rows.size)
            pick = slot[better, j[better]]
            qb = qi[better]
            best_d2[qb] = dmin[better]
            best_i[qb] = elem[better, j[better]]
            best_p[qb] = pts[pick]

        def evaluate_flat(qr, elem):
            """Exact distances for flat pairs (query qr (K,), element elem (K,)), grouped by query; update best."""
            lb = np.linalg.norm(query[qr] - self.centres[elem], axis=1) - self.radii[elem]
            keep = lb < np.minimum(np.sqrt(best_d2[qr]), md)
            qr, elem = qr[keep], elem[keep]
            if qr.size == 0:
                return
            pts = exact(query[qr], elem)
            diff = pts - query[qr]
            d2 = _dot(diff, diff)
            order = np.lexsort((d2, qr))  # by query, then distance: the first of each query is its best
            qs = qr[order]
            first = np.ones(qs.size, dtype=bool)
            first[1:] = qs[1:] != qs[:-1]
            sel = order[first]
            better = sel[d2[sel] < best_d2[qr[sel]]]
            best_d2[qr[better]] = d2[better]
            best_i[qr[better]] = elem[better]
            best_p[qr[better]] = pts[better]

        for tree, ids, h in self.buckets:
            nb = len(ids)
            ub = md + h if np.isfinite(md) else np.inf
            todo = np.arange(m)
            # r_prev: per query, the k-th centre distance of the previous round. Every centre strictly
            # nearer was returned then (whatever the order among ties), so only dc >= r_prev is new.
            r_prev = np.full(m, -np.inf)
            k_prev, k = 0, min(k0, nb)
            while todo.size:
                step = max(1, _PAIR_CHUNK // k)
                still = []
                for s in range(0, todo.size, step):
                    qi = todo[s:s + step]
                    dc, ic = tree.query(query[qi], k=k, distance_upper_bound=ub, workers=workers)
                    dc = np.asarray(dc).reshape(len(qi), k)
                    ic = np.asarray(ic).reshape(len(qi), k)
                    valid = ic < nb
                    new = valid & (dc >= r_prev[qi][:, None])
                    elem = ids[np.where(valid, ic, 0)]
                    lb = dc - self.radii[elem]
                    # The nearest centre first (a good d* for the bounds), then the other new columns.
                    for cols in (slice(0, k_prev + 1), slice(k_prev + 1, k)):
                        if cols.start < cols.stop:
                            evaluate(qi, elem[:, cols], lb[:, cols], new[:, cols])
                    r_prev[qi] = dc[:, -1]
                    # Resolved (see module docstring): all elements seen, fewer than k within ub,
                    # or the k-th centre is too far for any unseen element to beat d* or max_distance.
                    if k >= nb:
                        continue
                    lower = dc[:, -1] - h
                    done = (~valid[:, -1]) | (lower >= np.sqrt(best_d2[qi])) | (lower >= md)
                    still.append(qi[~done])
                todo = np.concatenate(still) if still else np.empty(0, dtype=np.int64)
                k_prev, k = k, min(2 * k, nb)
                if todo.size and k > _BALL_SWITCH_K and k < nb:
                    # Far queries need many candidates: fetch, in one ball query, every centre within
                    # min(d*, max_distance) + H -- by the bound above, the complete candidate set.
                    self._ball_round(tree, ids, h, query, todo, best_d2, md, evaluate_flat, workers)
                    break
        return best_p, best_d2, best_i

    @staticmethod
    def _ball_round(tree, ids, h, query, todo, best_d2, md, evaluate_flat, workers) -> None:
        step = max(1, _PAIR_CHUNK // (4 * _BALL_SWITCH_K))
        for s in range(0, todo.size, step):
            qi = todo[s:s + step]
            radius = np.minimum(np.sqrt(best_d2[qi]), md) + h
            lists = tree.query_ball_point(query[qi], radius, workers=workers, return_sorted=False)
            counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
            if counts.sum() == 0:
                continue
            local = np.fromiter((j for x in lists for j in x), dtype=np.int64, count=int(counts.sum()))
            evaluate_flat(np.repeat(qi, counts), ids[local])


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
        self._index = _BallIndex(0.5 * (a + b), 0.5 * np.linalg.norm(b - a, axis=1))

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
        self._index = _BallIndex(centre, radius)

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


# --------------------------------------------------------------------------------------------------- parametric
@dataclass(frozen=True)
class ParametricClosestResult:
    """Closest points on a parametric curve or surface.

    Attributes:
        points: (M, 3) closest points ``r(u*)``.
        distances: (M,) ``|r(u*) - p|``.
        params: (M,) curve parameter ``t*`` or (M, 2) surface parameters ``(u*, v*)``.
        converged: (M,) bool, the Newton step fell below tolerance (or the minimum is on the domain boundary).
        iterations: Newton iterations run.
    """

    points: np.ndarray
    distances: np.ndarray
    params: np.ndarray
    converged: np.ndarray
    iterations: int


def _call(fn, *args, name: str, n: int) -> np.ndarray:
    out = np.asarray(fn(*args), dtype=np.float64)
    if out.shape != (n, 3):
        raise MismatchedPointsError(f"{name} must map parameters of length {n} to shape ({n}, 3), got {out.shape}")
    return out


def _wrap(x, lo, hi, periodic):
    if periodic:
        return lo + np.mod(x - lo, hi - lo)
    return np.clip(x, lo, hi)


def closest_point_on_curve(query, f: Callable, df: Callable, ddf: Callable, t_range: Sequence[float],
                           n_init: int = 64, periodic: bool = False, max_iterations: int = 50,
                           tol: float = 1e-12) -> ParametricClosestResult:
    """Closest point on a parametric space curve ``r(t)``, ``t in t_range`` (RBOT101 eqs. 3.1.8-3.1.13).

    Start: tessellate the curve into ``n_init`` polyline segments and take the parameter of the closest
    polyline point (interpolated along its segment). Then Newton on ``f(t) = |r(t) - p|^2`` (eq. 3.1.10):
    ``f' = 2 r'.(r - p)``, ``f'' = 2 r''.(r - p) + 2 r'.r'`` (eqs. 3.1.12a/c) and ``t <- t - f'/f''``
    (eq. 3.1.13), with a backtracking line search so ``f`` never increases, and a gradient step where
    ``f'' <= 0``. Parameters are clipped to ``t_range`` (or wrapped when ``periodic``).

    Args:
        query: (M, 3) float64.
        f, df, ddf: vectorised callables, (K,) parameters -> (K, 3) position, first and second derivative.
        t_range: (t0, t1).
        n_init: polyline segments of the start tessellation; it must be fine enough that the closest
            polyline point lies in the basin of the true minimum.
    """
    p = _as_points(query, "query", allow_empty=True)
    t0, t1 = (float(x) for x in t_range)
    if not t1 > t0:
        raise RegistrationError(f"t_range must be increasing, got {t_range}")
    if n_init < 2:
        raise RegistrationError(f"n_init must be >= 2, got {n_init}")
    ts = np.linspace(t0, t1, n_init + 1)
    poly = _call(f, ts, name="f", n=ts.size)
    res = SegmentSet.from_polyline(poly).closest(p)
    seg = res.index
    a, b = poly[seg], poly[seg + 1]
    ab = b - a
    den = _dot(ab, ab)
    u = np.where(den > 0, _dot(res.points - a, ab) / np.where(den > 0, den, 1.0), 0.0)
    t = ts[seg] + np.clip(u, 0, 1) * (ts[seg + 1] - ts[seg])

    def objective(tt):
        r = _call(f, tt, name="f", n=tt.size)
        return _dot(r - p_act, r - p_act), r

    m = p.shape[0]
    converged = np.zeros(m, dtype=bool)
    active = np.arange(m)
    it = 0
    span = t1 - t0
    for it in range(1, max_iterations + 1):
        if active.size == 0:
            it -= 1
            break
        p_act, ta = p[active], t[active]
        r = _call(f, ta, name="f", n=ta.size)
        r1 = _call(df, ta, name="df", n=ta.size)
        r2 = _call(ddf, ta, name="ddf", n=ta.size)
        e = r - p_act
        g = 2.0 * _dot(r1, e)
        h = 2.0 * _dot(r2, e) + 2.0 * _dot(r1, r1)
        fcur = _dot(e, e)
        step = np.where(h > 0, -g / np.where(h > 0, h, 1.0), -np.sign(g) * 1e-3 * span)
        step = np.clip(step, -0.25 * span, 0.25 * span)
        alpha = np.ones(active.size)
        tn = _wrap(ta + step, t0, t1, periodic)
        fn, _ = objective(tn)
        for _ in range(30):  # backtracking: never accept an increase of f
            worse = (fn > fcur) & ~((h > 0) & (np.abs(step) <= 1e-6 * span))
            if not worse.any():
                break
            alpha[worse] *= 0.5
            tn[worse] = _wrap(ta[worse] + alpha[worse] * step[worse], t0, t1, periodic)
            fn, _ = objective(tn)
        # In the quadratic regime (h > 0, tiny step) f cannot resolve the decrease: trust Newton there.
        worse = (fn > fcur) & ~((h > 0) & (np.abs(step) <= 1e-6 * span))
        tn[worse] = ta[worse]
        moved = np.abs(tn - ta)
        t[active] = tn
        done = (moved <= tol * max(1.0, span)) | worse
        converged[active[done]] = True
        active = active[~done]
    r = _call(f, t, name="f", n=t.size) if m else np.empty((0, 3))
    d = np.linalg.norm(r - p, axis=1)
    return ParametricClosestResult(points=r, distances=d, params=t, converged=converged, iterations=it)


def closest_point_on_surface(query, f: Callable, fu: Callable, fv: Callable, fuu: Callable, fuv: Callable,
                             fvv: Callable, u_range: Sequence[float], v_range: Sequence[float],
                             n_init: int | tuple[int, int] = 32, periodic: tuple[bool, bool] = (False, False),
                             max_iterations: int = 50, tol: float = 1e-12) -> ParametricClosestResult:
    """Closest point on a parametric surface ``r(u, v)`` (RBOT101 eqs. 3.1.10-3.1.13).

    Start: tessellate the ``(u, v)`` domain into an ``n_u x n_v`` grid of triangles, find the exact closest
    point on that mesh and interpolate ``(u, v)`` barycentrically. Then Newton on ``f = |r - p|^2``
    with gradient ``[f_u, f_v]`` (eqs. 3.1.12a-b) and Hessian (eq. 3.1.11, entries eqs. 3.1.12c-e); where the
    Hessian is not positive definite it is shifted (Levenberg) to be so; a backtracking line search keeps
    ``f`` from increasing. Parameters are clipped to the ranges, or wrapped for periodic directions.

    Args:
        query: (M, 3) float64.
        f, fu, fv, fuu, fuv, fvv: vectorised callables ``(u (K,), v (K,)) -> (K, 3)``: position and partials.
        u_range, v_range: parameter intervals.
        n_init: grid cells per direction (int or (n_u, n_v)).
        periodic: per direction, wrap instead of clip.
    """
    p = _as_points(query, "query", allow_empty=True)
    lo = np.array([float(u_range[0]), float(v_range[0])])
    hi = np.array([float(u_range[1]), float(v_range[1])])
    if not (hi > lo).all():
        raise RegistrationError(f"u_range and v_range must be increasing, got {u_range}, {v_range}")
    nu, nv = (n_init, n_init) if np.isscalar(n_init) else n_init
    if nu < 1 or nv < 1:
        raise RegistrationError(f"n_init must be >= 1 per direction, got {n_init}")
    us, vs = np.linspace(lo[0], hi[0], nu + 1), np.linspace(lo[1], hi[1], nv + 1)
    uu, vv = np.meshgrid(us, vs, indexing="ij")
    grid_uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    verts = _call(f, grid_uv[:, 0], grid_uv[:, 1], name="f", n=grid_uv.shape[0])
    ii, jj = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    v00 = (ii * (nv + 1) + jj).ravel()
    v10, v01, v11 = v00 + (nv + 1), v00 + 1, v00 + nv + 2
    faces = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    mesh = TriangleMesh(verts, faces)
    res = mesh.closest(p)
    bary = mesh.barycentric(res.points, res.index) if p.shape[0] else np.empty((0, 3))
    uv = np.einsum("kj,kji->ki", bary, grid_uv[faces[res.index]]) if p.shape[0] else np.empty((0, 2))
    uv = np.clip(uv, lo, hi)
    per = np.asarray(periodic, dtype=bool)
    span = hi - lo

    def wrap(x):
        return np.where(per, lo + np.mod(x - lo, span), np.clip(x, lo, hi))

    def objective(x, pp):
        r = _call(f, x[:, 0], x[:, 1], name="f", n=x.shape[0])
        return _dot(r - pp, r - pp)

    m = p.shape[0]
    converged = np.zeros(m, dtype=bool)
    active = np.arange(m)
    it = 0
    for it in range(1, max_iterations + 1):
        if active.size == 0:
            it -= 1
            break
        pa, x = p[active], uv[active]
        k = x.shape[0]
        args = (x[:, 0], x[:, 1])
        e = _call(f, *args, name="f", n=k) - pa
        ru, rv = _call(fu, *args, name="fu", n=k), _call(fv, *args, name="fv", n=k)
        ruu, ruv, rvv = (_call(fn, *args, name=nm, n=k) for fn, nm in ((fuu, "fuu"), (fuv, "fuv"), (fvv, "fvv")))
        g = 2.0 * np.stack([_dot(ru, e), _dot(rv, e)], axis=1)                          # eq. 3.1.12a-b
        huu = 2.0 * _dot(ruu, e) + 2.0 * _dot(ru, ru)                                   # eq. 3.1.12c
        hvv = 2.0 * _dot(rvv, e) + 2.0 * _dot(rv, rv)                                   # eq. 3.1.12d
        huv = 2.0 * _dot(ruv, e) + 2.0 * _dot(ru, rv)                                   # eq. 3.1.12e
        H = np.stack([np.stack([huu, huv], -1), np.stack([huv, hvv], -1)], -2)          # eq. 3.1.11
        lam_min = 0.5 * (huu + hvv) - np.sqrt(0.25 * (huu - hvv) ** 2 + huv ** 2)
        shift = np.where(lam_min > 0, 0.0, -lam_min + 1e-6 * (np.abs(huu) + np.abs(hvv) + 1e-12))
        H = H + shift[:, None, None] * np.eye(2)
        step = -np.linalg.solve(H, g[..., None])[..., 0]                                 # eq. 3.1.13
        step = np.clip(step, -0.25 * span, 0.25 * span)
        fcur = _dot(e, e)
        alpha = np.ones(k)
        xn = wrap(x + step)
        fn = objective(xn, pa)
        quad = (lam_min > 0) & (np.abs(step) <= 1e-6 * span).all(axis=1)  # trust Newton (see the curve case)
        for _ in range(30):
            worse = (fn > fcur) & ~quad
            if not worse.any():
                break
            alpha[worse] *= 0.5
            xn[worse] = wrap(x[worse] + alpha[worse, None] * step[worse])
            fn = objective(xn, pa)
        worse = (fn > fcur) & ~quad
        xn[worse] = x[worse]
        moved = np.abs(xn - x).max(axis=1)
        uv[active] = xn
        done = (moved <= tol * max(1.0, float(span.max()))) | worse
        converged[active[done]] = True
        active = active[~done]
    r = _call(f, uv[:, 0], uv[:, 1], name="f", n=m) if m else np.empty((0, 3))
    d = np.linalg.norm(r - p, axis=1)
    return ParametricClosestResult(points=r, distances=d, params=uv, converged=converged, iterations=it)


# --------------------------------------------------------------------------------------------------- implicit
@dataclass(frozen=True)
class ImplicitClosestResult:
    """Closest points on an implicit surface ``g(r) = 0``.

    Attributes:
        points: (M, 3) the solution ``r*`` of the Lagrange system.
        distances: (M,) ``|r* - p|``.
        multipliers: (M,) Lagrange multipliers ``lambda``.
        converged: (M,) bool, the Newton step and ``|g(r*)|`` fell below tolerance.
        iterations: Newton iterations run.
    """

    points: np.ndarray
    distances: np.ndarray
    multipliers: np.ndarray
    converged: np.ndarray
    iterations: int


class ImplicitSurface:
    """A surface ``g(r) = 0`` given by ``g``, its gradient and (optionally) its Hessian.

    Args:
        g: (K, 3) -> (K,).
        grad: (K, 3) -> (K, 3).
        hess: (K, 3) -> (K, 3, 3), or None for central finite differences of ``grad``.
        fd_step: finite-difference step (metres) when ``hess`` is None.
    """

    def __init__(self, g: Callable, grad: Callable, hess: Callable | None = None, fd_step: float = 1e-6) -> None:
        self._g, self._grad, self._hess, self.fd_step = g, grad, hess, float(fd_step)

    def g(self, r: np.ndarray) -> np.ndarray:
        return np.asarray(self._g(r), dtype=np.float64)

    def grad(self, r: np.ndarray) -> np.ndarray:
        return np.asarray(self._grad(r), dtype=np.float64)

    def hess(self, r: np.ndarray) -> np.ndarray:
        if self._hess is not None:
            return np.asarray(self._hess(r), dtype=np.float64)
        h = self.fd_step
        cols = [(self.grad(r + h * e) - self.grad(r - h * e)) / (2 * h) for e in np.eye(3)]
        H = np.stack(cols, axis=-1)
        return 0.5 * (H + np.swapaxes(H, -1, -2))

    def closest(self, query, r0=None, max_iterations: int = 50, tol: float = 1e-12) -> ImplicitClosestResult:
        """Closest point on ``g = 0`` by Newton on the Lagrange system (RBOT101 eqs. 3.1.16-3.1.17).

        Minimise ``|r - p|^2`` subject to ``g(r) = 0``: solve ``F(r, lambda) = [2 (r - p) + lambda grad g(r);
        g(r)] = 0`` with the Jacobian ``[[2 I + lambda hess g, grad g], [grad g^T, 0]]``. Start from ``r0``
        (e.g. the closest point on a tessellation, as RBOT101 suggests) or, by default, from a few
        Newton projections of ``p`` onto ``g = 0`` along the gradient; ``lambda0`` is the least-squares
        multiplier at the start. Newton converges to the stationary point near the start, so the start must be
        in the basin of the nearest point (``converged`` does not tell a nearest from a farther stationary point).

        Args:
            query: (M, 3) float64.
            r0: (M, 3) optional start.
        """
        p = _as_points(query, "query", allow_empty=True)
        m = p.shape[0]
        if r0 is None:
            r = p.copy()
            for _ in range(2):  # two Newton projections along the gradient: a start, not the answer
                gv, gr = self.g(r), self.grad(r)
                n2 = _dot(gr, gr)
                r = r - np.where(n2 > 0, gv / np.where(n2 > 0, n2, 1.0), 0.0)[:, None] * gr
        else:
            r = np.array(_as_points(r0, "r0", allow_empty=True), dtype=np.float64, copy=True)
            if r.shape != p.shape:
                raise MismatchedPointsError(f"r0 must match query: {r.shape} vs {p.shape}")
        gr = self.grad(r)
        n2 = _dot(gr, gr)
        lam = np.where(n2 > 0, -2.0 * _dot(r - p, gr) / np.where(n2 > 0, n2, 1.0), 0.0)
        converged = np.zeros(m, dtype=bool)
        active = np.arange(m)
        it = 0
        scale = 1.0 + (np.abs(p).max() if m else 0.0)
        for it in range(1, max_iterations + 1):
            if active.size == 0:
                it -= 1
                break
            ra, pa, la = r[active], p[active], lam[active]
            gv, gr, H = self.g(ra), self.grad(ra), self.hess(ra)
            F = np.concatenate([2.0 * (ra - pa) + la[:, None] * gr, gv[:, None]], axis=1)
            J = np.zeros((ra.shape[0], 4, 4))
            J[:, :3, :3] = 2.0 * np.eye(3) + la[:, None, None] * H
            J[:, :3, 3] = gr
            J[:, 3, :3] = gr
            ok = np.abs(np.linalg.det(J)) > 1e-300
            delta = np.zeros((ra.shape[0], 4))
            if ok.any():
                delta[ok] = np.linalg.solve(J[ok], -F[ok][..., None])[..., 0]
            r[active] = ra + delta[:, :3]
            lam[active] = la + delta[:, 3]
            small = np.abs(delta[:, :3]).max(axis=1) <= tol * scale
            on = np.abs(self.g(r[active])) <= 1e3 * tol * scale * np.maximum(1.0, np.linalg.norm(gr, axis=1))
            done = (small & on) | ~ok
            converged[active[done & ok]] = True
            active = active[~done]
        d = np.linalg.norm(r - p, axis=1)
        return ImplicitClosestResult(points=r, distances=d, multipliers=lam, converged=converged, iterations=it)


def _unit(v, name):
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(v).all() or n == 0:
        raise RegistrationError(f"{name} must be a finite non-zero 3-vector, got {v}")
    return v / n


class Sphere(ImplicitSurface):
    """Sphere ``g(r) = |r - c|^2 - rho^2`` (centre (3,), radius > 0)."""

    def __init__(self, centre, radius: float) -> None:
        self.centre = np.asarray(centre, dtype=np.float64).reshape(3)
        self.radius = float(radius)
        if not self.radius > 0:
            raise RegistrationError(f"sphere radius must be > 0, got {radius}")
        c, rho = self.centre, self.radius
        super().__init__(lambda r: _dot(r - c, r - c) - rho ** 2, lambda r: 2.0 * (r - c),
                         lambda r: np.broadcast_to(2.0 * np.eye(3), (r.shape[0], 3, 3)).copy())


class Plane(ImplicitSurface):
    """Plane ``g(r) = n . (r - r0)`` through ``point`` (3,) with normal ``normal`` (3,) (normalised here)."""

    def __init__(self, point, normal) -> None:
        self.point = np.asarray(point, dtype=np.float64).reshape(3)
        self.normal = _unit(normal, "normal")
        r0, n = self.point, self.normal
        super().__init__(lambda r: (r - r0) @ n, lambda r: np.broadcast_to(n, r.shape).copy(),
                         lambda r: np.zeros((r.shape[0], 3, 3)))


class Cylinder(ImplicitSurface):
    """Infinite circular cylinder ``g(r) = |(I - a a^T)(r - c)|^2 - rho^2`` (axis through ``point`` along ``axis``)."""

    def __init__(self, point, axis, radius: float) -> None:
        self.point = np.asarray(point, dtype=np.float64).reshape(3)
        self.axis = _unit(axis, "axis")
        self.radius = float(radius)
        if not self.radius > 0:
            raise RegistrationError(f"cylinder radius must be > 0, got {radius}")
        c, a, rho = self.point, self.axis, self.radius
        P = np.eye(3) - np.outer(a, a)

        def g(r):
            d = (r - c) @ P
            return _dot(d, d) - rho ** 2

        super().__init__(g, lambda r: 2.0 * (r - c) @ P,
                         lambda r: np.broadcast_to(2.0 * P, (r.shape[0], 3, 3)).copy())
