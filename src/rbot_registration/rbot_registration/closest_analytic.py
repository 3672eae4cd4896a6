"""Analytic closest points (RBOT101 §3.1): parametric curves and surfaces by Newton's method from a tessellated
start (eqs. 3.1.8-3.1.13), implicit surfaces ``g(r) = 0`` by Newton on the Lagrange system (eqs. 3.1.16-3.1.17),
with :class:`Sphere`, :class:`Plane` and :class:`Cylinder` as implicit surfaces.

The tessellated starts use the exact discrete operators of :mod:`rbot_registration.closest`.

For one scalar constraint eq. 3.1.17 is ``2(r - p) + lambda grad g = 0`` (see docs/ERRATA.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .closest import SegmentSet, TriangleMesh, _as_points, _dot
from .errors import MismatchedPointsError, RegistrationError

__all__ = ["ParametricClosestResult", "closest_point_on_curve", "closest_point_on_surface", "ImplicitClosestResult",
           "ImplicitSurface", "Sphere", "Plane", "Cylinder"]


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


def _descend(x, p, newton, objective, wrap, tol_abs: float, max_iterations: int):
    """Damped Newton per query on parameters ``x`` ((M,) or (M, 2), updated in place) for the queries ``p``.

    ``newton(x, p) -> (step, f, quad)``: the clipped Newton step, the current ``f = |r - p|²`` and where the
    quadratic regime holds (positive curvature, tiny step: there ``f`` cannot resolve the decrease, so Newton
    is trusted). A backtracking line search never accepts an increase of ``f`` elsewhere. Returns
    ``(converged (M,) bool, iterations)``.
    """
    m = p.shape[0]
    converged = np.zeros(m, dtype=bool)
    active = np.arange(m)
    it = 0
    for it in range(1, max_iterations + 1):
        if active.size == 0:
            it -= 1
            break
        pa, xa = p[active], x[active]
        step, fcur, quad = newton(xa, pa)
        alpha = np.ones(active.size)
        shape = (-1,) + (1,) * (xa.ndim - 1)
        xn = wrap(xa + step)
        fn = objective(xn, pa)
        for _ in range(30):  # backtracking: never accept an increase of f
            worse = (fn > fcur) & ~quad
            if not worse.any():
                break
            alpha[worse] *= 0.5
            xn[worse] = wrap(xa[worse] + alpha[worse].reshape(shape) * step[worse])
            fn = objective(xn, pa)
        worse = (fn > fcur) & ~quad
        xn[worse] = xa[worse]
        moved = np.abs(xn - xa).reshape(active.size, -1).max(axis=1)
        x[active] = xn
        done = (moved <= tol_abs) | worse
        converged[active[done]] = True
        active = active[~done]
    return converged, it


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
    span = t1 - t0
    t = _curve_start(p, f, np.linspace(t0, t1, n_init + 1))

    def objective(tt, pp):
        r = _call(f, tt, name="f", n=tt.size)
        return _dot(r - pp, r - pp)

    def newton(ta, pa):
        e = _call(f, ta, name="f", n=ta.size) - pa
        r1 = _call(df, ta, name="df", n=ta.size)
        r2 = _call(ddf, ta, name="ddf", n=ta.size)
        g = 2.0 * _dot(r1, e)
        h = 2.0 * _dot(r2, e) + 2.0 * _dot(r1, r1)
        step = np.where(h > 0, -g / np.where(h > 0, h, 1.0), -np.sign(g) * 1e-3 * span)
        step = np.clip(step, -0.25 * span, 0.25 * span)
        return step, _dot(e, e), (h > 0) & (np.abs(step) <= 1e-6 * span)

    converged, it = _descend(t, p, newton, objective, lambda x: _wrap(x, t0, t1, periodic),
                             tol * max(1.0, span), max_iterations)
    r = _call(f, t, name="f", n=t.size) if p.shape[0] else np.empty((0, 3))
    d = np.linalg.norm(r - p, axis=1)
    return ParametricClosestResult(points=r, distances=d, params=t, converged=converged, iterations=it)


def _curve_start(p, f, ts):
    """Parameters of the closest points of ``p`` on the polyline through ``f(ts)`` (interpolated per segment)."""
    poly = _call(f, ts, name="f", n=ts.size)
    res = SegmentSet.from_polyline(poly).closest(p)
    seg = res.index
    a, b = poly[seg], poly[seg + 1]
    ab = b - a
    den = _dot(ab, ab)
    u = np.where(den > 0, _dot(res.points - a, ab) / np.where(den > 0, den, 1.0), 0.0)
    return ts[seg] + np.clip(u, 0, 1) * (ts[seg + 1] - ts[seg])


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
    uv = np.clip(_surface_start(p, f, lo, hi, nu, nv), lo, hi)
    per = np.asarray(periodic, dtype=bool)
    span = hi - lo

    def objective(x, pp):
        r = _call(f, x[:, 0], x[:, 1], name="f", n=x.shape[0])
        return _dot(r - pp, r - pp)

    def newton(x, pa):
        k, args = x.shape[0], (x[:, 0], x[:, 1])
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
        step = -np.linalg.solve(H + shift[:, None, None] * np.eye(2), g[..., None])[..., 0]  # eq. 3.1.13
        step = np.clip(step, -0.25 * span, 0.25 * span)
        return step, _dot(e, e), (lam_min > 0) & (np.abs(step) <= 1e-6 * span).all(axis=1)

    def wrap(x):
        return np.where(per, lo + np.mod(x - lo, span), np.clip(x, lo, hi))

    converged, it = _descend(uv, p, newton, objective, wrap, tol * max(1.0, float(span.max())), max_iterations)
    r = _call(f, uv[:, 0], uv[:, 1], name="f", n=p.shape[0]) if p.shape[0] else np.empty((0, 3))
    d = np.linalg.norm(r - p, axis=1)
    return ParametricClosestResult(points=r, distances=d, params=uv, converged=converged, iterations=it)


def _surface_start(p, f, lo, hi, nu: int, nv: int) -> np.ndarray:
    """(M, 2) parameters of the closest points of ``p`` on an ``nu x nv`` triangle grid of the domain
    (barycentric interpolation of the closest face's corner parameters)."""
    us, vs = np.linspace(lo[0], hi[0], nu + 1), np.linspace(lo[1], hi[1], nv + 1)
    uu, vv = np.meshgrid(us, vs, indexing="ij")
    grid_uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    verts = _call(f, grid_uv[:, 0], grid_uv[:, 1], name="f", n=grid_uv.shape[0])
    ii, jj = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    v00 = (ii * (nv + 1) + jj).ravel()
    v10, v01, v11 = v00 + (nv + 1), v00 + 1, v00 + nv + 2
    faces = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    mesh = TriangleMesh(verts, faces)
    if p.shape[0] == 0:
        return np.empty((0, 2))
    res = mesh.closest(p)
    bary = mesh.barycentric(res.points, res.index)
    return np.einsum("kj,kji->ki", bary, grid_uv[faces[res.index]])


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
