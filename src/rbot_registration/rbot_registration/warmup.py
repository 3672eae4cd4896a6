"""Fill numba's on-disk cache with every compiled loop of rbot_registration, at setup, so no user run pays it.

    python -m rbot_registration.warmup        # tools/setup.sh runs this after installing the packages

The loops of :mod:`rbot_registration._kernels` and :mod:`rbot_registration._kdtree_numba` are compiled with
``cache=True``: the first process on a machine that calls one compiles it and writes the machine code next to
the source (``__pycache__``, or ``$NUMBA_CACHE_DIR``); later processes load it. numba compiles one version per
argument type, so this runs the public functions the CLI, the nodes and the benchmarks call (ICP both ways,
plain point-to-plane's lean path (:mod:`.icp_plane`) and the general one,
normals with and without a radius, voxel downsampling, the kd-tree and its tracker) on a small synthetic scan,
with the same array types as real data. A second run only loads the cache and is cheap. Without numba it
does nothing and says so.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from . import _gicp_kernels, _kernels, _plane_kernels, _projective_kernels, projective
from .icp import IcpSettings, icp, prepare_target
from .kdtree import KdTree, TrackedNearest
from .normals import estimate_normals
from .preprocess import voxel_downsample

__all__ = ["warm_up", "compiled_loops"]


def _scan(n: int = 4000, seed: int = 0) -> np.ndarray:
    """A wavy sheet with a bump: enough structure for both ICP methods to converge."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.2, 0.2, size=(n, 2))
    z = 0.02 * np.sin(12 * xy[:, 0]) * np.cos(9 * xy[:, 1]) + 0.05 * np.exp(-40 * (xy ** 2).sum(axis=1))
    return np.column_stack([xy, 1.0 + z])


def compiled_loops() -> dict[str, int]:
    """Each compiled loop and how many type signatures it has compiled or loaded in this process."""
    from . import _kdtree_numba

    loops = {name: getattr(_kernels, name) for name in _kernels.__all__ if name != "numba"}
    loops.update({name: getattr(_gicp_kernels, name) for name in _gicp_kernels.__all__})
    loops.update({name: getattr(_projective_kernels, name) for name in _projective_kernels.__all__})
    loops.update({name: getattr(_plane_kernels, name) for name in _plane_kernels.__all__})
    tree_loops = ("build", "query1", "query_k", "query_rows")
    loops.update({f"_kdtree_numba.{n}": getattr(_kdtree_numba, n) for n in tree_loops})
    return {name: len(fn.signatures) for name, fn in loops.items()}


def _warm_projective() -> None:
    """The projective tracker on an organized 64x48 view of a wavy sheet, serial and parallel."""
    v, u = np.mgrid[0:48, 0:64].astype(np.float64)
    x, y = (u - 31.5) / 60.0, (v - 23.5) / 60.0
    z = 1.0 + 0.02 * np.sin(12 * x) * np.cos(9 * y) + 0.05 * np.exp(-40 * (x * x + y * y))
    organized = np.stack([x * z, y * z, z], axis=-1)
    settings = IcpSettings(method="point_to_plane", max_correspondence_distance=0.05)
    target = prepare_target(organized.reshape(-1, 3), settings=settings)
    start = np.eye(4)
    start[:3, 3] = [0.003, -0.002, 0.004]
    saved, projective.PARALLEL_FROM = projective.PARALLEL_FROM, 0
    try:
        for _ in range(2):
            projective.ProjectiveTracker(target, settings).register(organized.astype(np.float32), start)
            projective.PARALLEL_FROM = saved
    finally:
        projective.PARALLEL_FROM = saved


def warm_up() -> dict[str, int]:
    """Run every compiled path once (see the module docstring); return :func:`compiled_loops`."""
    if _kernels.numba is None:
        return {}
    target = _scan()
    angle = 0.02
    R = np.array([[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0.0, 0.0, 1.0]])
    source = (target[::2] - [0.004, -0.003, 0.002]) @ R.T
    for method in ("point_to_plane", "point_to_point", "gicp"):
        for voxel in (0.0, 0.01):
            settings = IcpSettings(method=method, max_correspondence_distance=0.05, max_iterations=30,
                                   voxel_size=voxel)
            icp(source, prepare_target(target, settings=settings), settings)
    # a read-only source (a zero-copy view of a message's buffer) is another type to numba: the lean path's loops
    # read the source itself, so compile that too
    frozen = source.copy()
    frozen.setflags(write=False)
    settings = IcpSettings(method="point_to_plane", max_correspondence_distance=0.05)
    icp(frozen, prepare_target(target, settings=settings), settings)
    # point-to-plane's general path (icp_plane takes the plain one above): trimmed, and both ways
    for extra in ({"trim_fraction": 0.9}, {"bidirectional": True}):
        settings = IcpSettings(method="point_to_plane", max_correspondence_distance=0.05, **extra)
        icp(source, prepare_target(target, settings=settings), settings)
    saved, _gicp_kernels.PARALLEL_FROM = _gicp_kernels.PARALLEL_FROM, 0  # GICP's parallel loops too
    try:
        settings = IcpSettings(method="gicp", max_correspondence_distance=0.05, max_iterations=5)
        icp(source, prepare_target(target, settings=settings), settings)
    finally:
        _gicp_kernels.PARALLEL_FROM = saved
    _warm_projective()
    estimate_normals(target, k=10, radius=0.02)
    voxel_downsample(target, 0.01, return_inverse=True)
    tree = KdTree(target)
    tree.query(source, k=1)
    tree.query(source, k=2, max_distance=0.05)
    tracked = TrackedNearest(tree, 0.05)
    for step in range(4):  # small motions: the certificate is switched on and used
        tracked.query(source + 1e-6 * step)
    return compiled_loops()


def main() -> int:
    t0 = time.perf_counter()
    loops = warm_up()
    if not loops:
        print("rbot_registration.warmup: numba is not installed; the numpy paths need no compiling")
        return 0
    missing = [name for name, n in loops.items() if n == 0]
    print(f"rbot_registration.warmup: {len(loops) - len(missing)} of {len(loops)} compiled loops in numba's cache "
          f"({time.perf_counter() - t0:.1f} s)" + (f"; not reached: {', '.join(missing)}" if missing else ""))
    return 1 if missing else 0


if __name__ == "__main__":
    sys.exit(main())
