"""Whole-process cost, the way a person runs the commands: start, import, read, compute, print, exit.

    .venv/bin/python benchmarks/bench_process.py [--repeats 5] [--skip-help] [--skip-icp] [--stages]

1. ``rbot-register icp`` on the Kinect pair kinect_seq_0 -> kinect_seq_1, point-to-plane, 5 cm gate,
   against an Open3D script doing the same job in a process of its own: read both PCD files, drop the
   non-finite points, estimate the target's normals (k = 30), point-to-plane ICP from the identity, print
   the transform as JSON. Both stop by their own default rules (ours: ``tolerance`` 1e-12 m² or an update
   below 1e-6; Open3D: relative fitness / RMSE 1e-6, at most 50 iterations, as ours); the row says whether
   the two answers agree within 0.01 deg and 0.1 mm. Target: ours <= 1.0x Open3D in every run, so the ratio of
   each of our runs to the peer's run right after it is printed too, not only the best of each. Beside the wall
   times, each process's CPU time (user + system, all threads), which a shared machine's load disturbs less.
   ``--stages``
   runs both jobs again with a clock read between stages (imports, numba's start, reads, normals, ICP, output).
2. ``rbot-register paired`` on 7 fiducials (CSV files written once, untimed). Target: <= 0.5 s.
3. ``--help`` of every console script the packages declare (read from each ``src/*/setup.py``), as the venv's
   script and as the colcon install tree's (``ros2_ws/install/<pkg>/lib/<pkg>/<exe>``, what ``ros2 run`` execs,
   without the ``ros2`` command's own start), when that tree is built. Target: < 0.3 s each.

Floors, from the same run: ``python -c pass`` (interpreter start) and ``python -c "import numpy"``. Each
figure is the best of ``--repeats`` runs (a shared machine's load only ever adds time; ``uptime`` is printed),
with the process's peak RSS (``ru_maxrss``, see :func:`run_measured`) beside it. The numba cache is warm (one untimed
run first, as ``python -m rbot_registration.warmup`` leaves it at setup).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import re
import resource
import subprocess
import sys
import tempfile
import time
from typing import NamedTuple

REPO = pathlib.Path(__file__).resolve().parents[1]
BIN = pathlib.Path(sys.executable).parent
MAX_DIST = 0.05

OPEN3D_SCRIPT = r"""
import json, sys
import numpy as np
import open3d as o3d
reg = o3d.pipelines.registration
source = o3d.io.read_point_cloud(sys.argv[1]).remove_non_finite_points()
target = o3d.io.read_point_cloud(sys.argv[2]).remove_non_finite_points()
target.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
res = reg.registration_icp(source, target, float(sys.argv[3]), np.eye(4), reg.TransformationEstimationPointToPlane(),
                           reg.ICPConvergenceCriteria(max_iteration=50))
print(json.dumps({"T_target_source": np.asarray(res.transformation).tolist(), "fitness": res.fitness}))
"""

#: ``--stages``: the same two jobs, with a clock read between stages (wall and CPU time, from the interpreter's
#: first line; its start is the ``python -c pass`` floor). Ours calls what ``rbot-register icp`` calls (with its
#: process setting, one OpenBLAS thread), plus one tiny compiled call so that numba's own start is a stage of its
#: own instead of part of the kd-tree's.
_MARKS = r"""
import json, sys, time
marks = [("start", time.perf_counter(), time.process_time())]
def mark(name):
    marks.append((name, time.perf_counter(), time.process_time()))
"""
_MARKS_END = r"""
print(json.dumps([[n, w - w0, c - c0] for (n, w, c), (_, w0, c0) in zip(marks[1:], marks)]))
"""
OURS_STAGES = _MARKS + r"""
import contextlib, io, os
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as rbot-register's console_main sets it
import numpy as np
mark("import numpy")
from rbot_registration.cli import _print_json
from rbot_registration.icp import IcpSettings, icp, prepare_target
from rbot_registration.models import load_points
from rbot_registration import _kernels
mark("import the library (ours: numba)")
from rbot_msgs_py.files import read_points, structured_to_xyz
arr = read_points(sys.argv[1])
mark("read source file (+ reader import)")
source, _ = structured_to_xyz(arr, remove_nonfinite=True)
mark("drop non-finite source points")
target, normals = load_points(sys.argv[2])
mark("read target, drop non-finite")
if _kernels.transform_points is not None:
    _kernels.transform_points(np.zeros((1, 3)), np.eye(4), np.empty((1, 3)))
mark("numba runtime start (first compiled call)")
settings = IcpSettings(method="point_to_plane", max_correspondence_distance=float(sys.argv[3]))
tgt = prepare_target(target, normals, settings)
mark("normals (+ kd-tree)")
res = icp(source, tgt, settings)
mark("ICP (+ ours: quality; Open3D: kd-tree)")
with contextlib.redirect_stdout(io.StringIO()):
    _print_json(res)
mark("output")
""" + _MARKS_END
OPEN3D_STAGES = _MARKS + r"""
import numpy as np
mark("import numpy")
import open3d as o3d
reg = o3d.pipelines.registration
mark("import the library (ours: numba)")
source = o3d.io.read_point_cloud(sys.argv[1])
mark("read source file (+ reader import)")
source = source.remove_non_finite_points()
mark("drop non-finite source points")
target = o3d.io.read_point_cloud(sys.argv[2]).remove_non_finite_points()
mark("read target, drop non-finite")
mark("numba runtime start (first compiled call)")
target.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
mark("normals (+ kd-tree)")
res = reg.registration_icp(source, target, float(sys.argv[3]), np.eye(4), reg.TransformationEstimationPointToPlane(),
                           reg.ICPConvergenceCriteria(max_iteration=50))
mark("ICP (+ ours: quality; Open3D: kd-tree)")
json.dumps({"T_target_source": np.asarray(res.transformation).tolist(), "fitness": res.fitness})
mark("output")
""" + _MARKS_END

GNU_TIME = "/usr/bin/time"


class Run(NamedTuple):
    wall: float  # s
    rss: float  # peak RSS, MB
    stdout: str
    cpu: float = math.nan  # user + system CPU time of the process and its threads (s), where GNU time reports it


def run_measured(cmd: list[str], timeout: float = 300.0) -> Run:
    """Wall time, peak RSS, stdout and CPU time of one process.

    The peak RSS is the child's ``ru_maxrss``. Linux carries a process's high-water mark across ``exec``, so a
    child started straight from this (numpy-sized) process would report at least this process's size: where
    GNU time is installed it starts the command (from its own tiny process) and reports ``%M``; else
    the largest ``ru_maxrss`` of the children so far (``RUSAGE_CHILDREN``), an upper bound."""
    with tempfile.TemporaryDirectory() as tmp:
        rss_file = pathlib.Path(tmp) / "rss"
        full = [GNU_TIME, "-f", "%M %U %S", "-o", str(rss_file), *cmd] if os.path.exists(GNU_TIME) else cmd
        t0 = time.perf_counter()
        proc = subprocess.run(full, capture_output=True, text=True, timeout=timeout)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr.strip()[-400:]}")
        if rss_file.exists():
            kb, user, system = rss_file.read_text().split()[-3:]
            return Run(wall, int(kb) / 1024.0, proc.stdout, float(user) + float(system))
    return Run(wall, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0, proc.stdout)


def best(cmd: list[str], repeats: int, timeout: float = 300.0) -> tuple[float, float, str]:
    runs = [run_measured(cmd, timeout) for _ in range(repeats)]
    wall = min(r.wall for r in runs)
    return wall, max(r.rss for r in runs), runs[-1].stdout


def console_scripts() -> list[tuple[str, str]]:
    """(package, script) for every console script declared by a ``src/*/setup.py`` (``name = module:attr``)."""
    names = []
    for setup in sorted((REPO / "src").glob("*/setup.py")):
        text = setup.read_text(encoding="utf-8")
        block = re.search(r"console_scripts[\"']\s*:\s*\[(.*?)\]", text, re.S)
        if block:
            found = re.findall(r"[\"']\s*([\w.-]+)\s*=\s*[\w.]+:\w+\s*[\"']", block.group(1))
            names += [(setup.parent.name, name) for name in found]
    return names


def _diff(A, B) -> tuple[float, float]:
    import numpy as np

    D = np.linalg.inv(np.asarray(A)) @ np.asarray(B)
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(D[:3, :3]) - 1.0) / 2.0))))
    return angle, 1000.0 * float(np.linalg.norm(np.asarray(A)[:3, 3] - np.asarray(B)[:3, 3]))


def row(name: str, wall: float, rss: float, peer: str, peer_wall: float, peer_rss: float, note: str = "") -> None:
    ratio = f"ratio {wall / peer_wall:5.2f}x" if peer_wall == peer_wall else ""
    print(f"{name:<44} {wall:7.3f} s {rss:7.1f} MB | {peer:<22} {peer_wall:7.3f} s {peer_rss:7.1f} MB  {ratio}  "
          f"{note}", flush=True)


def bench_icp(repeats: int, data_dir: pathlib.Path) -> None:
    src, tgt = str(data_dir / "kinect_seq_0.pcd"), str(data_dir / "kinect_seq_1.pcd")
    ours = [str(BIN / "rbot-register"), "icp", "--source", src, "--target", tgt, "--method", "point_to_plane",
            "--max-correspondence-distance", str(MAX_DIST), "--json"]
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(OPEN3D_SCRIPT)
        script = f.name
    theirs = [sys.executable, script, src, tgt, str(MAX_DIST)]
    try:
        run_measured(ours)  # untimed: the numba cache is warm, as after setup
        a_runs, b_runs = [], []
        for _ in range(repeats):  # interleaved, so both see the same load
            a_runs.append(run_measured(ours))
            b_runs.append(run_measured(theirs))
    finally:
        os.unlink(script)
    a, b = min(a_runs, key=lambda r: r.wall), min(b_runs, key=lambda r: r.wall)
    deg, mm = _diff(json.loads(a.stdout)["T_target_source"], json.loads(b.stdout)["T_target_source"])
    agree = "equal accuracy" if deg <= 0.01 and mm <= 0.1 else "NOT equal accuracy"
    met = "met" if a.wall <= b.wall else "NOT met"
    row("rbot-register icp (Kinect 0->1, point-to-plane)", a.wall, a.rss, "Open3D script", b.wall, b.rss,
        f"target <= 1.0x: {met}; {agree}: {deg:.4f} deg {mm:.3f} mm apart")
    cpu_a, cpu_b = min(r.cpu for r in a_runs), min(r.cpu for r in b_runs)
    if cpu_a == cpu_a:  # CPU time (all threads) is less sensitive to a shared machine's load than wall time
        print(f"{'  CPU time (user + system, best)':<44} {cpu_a:7.3f} s {'':10} | {'Open3D script':<22} "
              f"{cpu_b:7.3f} s {'':10}  ratio {cpu_a / cpu_b:5.2f}x", flush=True)
    # each run beside the peer's run right after it (the same load): the target holds in every one, not only
    # in the best of them
    pairs = [a.wall / b.wall for a, b in zip(a_runs, b_runs)]
    print(f"{'  wall ratio of each run (ours / peer after)':<44} {' '.join(f'{r:.2f}' for r in pairs)}  "
          f"(worst {max(pairs):.2f}x: {'met' if max(pairs) <= 1.0 else 'NOT met'} in every run)", flush=True)
    if cpu_a == cpu_a:
        cpu_pairs = [a.cpu / b.cpu for a, b in zip(a_runs, b_runs)]
        print(f"{'  CPU ratio of each run':<44} {' '.join(f'{r:.2f}' for r in cpu_pairs)}  (worst "
              f"{max(cpu_pairs):.2f}x)", flush=True)


def bench_stages(repeats: int, data_dir: pathlib.Path) -> None:
    """Where each whole process spends its time: per stage, the best of ``repeats`` fresh processes (interleaved)."""
    args = [str(data_dir / "kinect_seq_0.pcd"), str(data_dir / "kinect_seq_1.pcd"), str(MAX_DIST)]
    best_of: dict[str, dict[str, list[float]]] = {"ours": {}, "Open3D": {}}
    with tempfile.TemporaryDirectory() as tmp:
        scripts = {}
        for name, text in (("ours", OURS_STAGES), ("Open3D", OPEN3D_STAGES)):
            scripts[name] = pathlib.Path(tmp) / f"{name}_stages.py"
            scripts[name].write_text(text, encoding="utf-8")
        for _ in range(repeats):
            for name, script in scripts.items():
                for stage, wall, cpu in json.loads(run_measured([sys.executable, str(script), *args]).stdout):
                    w, c = best_of[name].get(stage, [math.inf, math.inf])
                    best_of[name][stage] = [min(w, wall), min(c, cpu)]
    title = f"stage (best of {repeats}, s)"
    print(f"{title:<44} {'ours wall':>9} {'cpu':>7} | {'Open3D wall':>11} {'cpu':>7}")
    totals = [0.0, 0.0, 0.0, 0.0]
    for stage, (w, c) in best_of["ours"].items():
        w3, c3 = best_of["Open3D"].get(stage, [0.0, 0.0])
        totals = [t + v for t, v in zip(totals, (w, c, w3, c3))]
        print(f"  {stage:<42} {w:9.3f} {c:7.3f} | {w3:11.3f} {c3:7.3f}")
    print(f"  {'sum of the stages':<42} {totals[0]:9.3f} {totals[1]:7.3f} | {totals[2]:11.3f} {totals[3]:7.3f}",
          flush=True)


def bench_paired(repeats: int, floor: tuple[float, float]) -> None:
    import numpy as np

    rng = np.random.default_rng(7)
    model = rng.uniform(-0.1, 0.1, size=(7, 3))
    angle = 0.3
    R = np.array([[math.cos(angle), -math.sin(angle), 0.0], [math.sin(angle), math.cos(angle), 0.0], [0, 0, 1.0]])
    measured = (model - [0.01, 0.02, 0.03]) @ R + 1e-4 * rng.normal(size=(7, 3))
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for name, pts in (("model", model), ("measured", measured)):
            path = pathlib.Path(tmp) / f"{name}.csv"
            lines = [",".join(repr(float(v)) for v in row) for row in pts]
            path.write_text("x,y,z\n" + "\n".join(lines) + "\n", encoding="utf-8")
            paths.append(str(path))
        cmd = [str(BIN / "rbot-register"), "paired", "--model", paths[0], "--measured", paths[1]]
        wall, rss, _ = best(cmd, repeats)
    row("rbot-register paired (7 fiducials)", wall, rss, "python -c pass", *floor,
        f"target <= 0.5 s: {'met' if wall <= 0.5 else 'NOT met'}")


def bench_help(repeats: int, floor: tuple[float, float]) -> None:
    install = REPO / "ros2_ws" / "install"
    scripts = console_scripts()
    missed = []
    for label, path_of in (("", lambda pkg, name: BIN / name),
                           ("ros2 run ", lambda pkg, name: install / pkg / "lib" / pkg / name)):
        for pkg, name in scripts:
            exe = path_of(pkg, name)
            if not exe.exists():
                print(f"{label + name + ' --help':<44} not installed at {exe} (run tools/setup.sh)")
                continue
            wall, rss, _ = best([str(exe), "--help"], repeats, timeout=120)
            met = wall < 0.3
            missed += [] if met else [label + name]
            row(f"{label}{name} --help", wall, rss, "python -c pass", *floor,
                f"target < 0.3 s: {'met' if met else 'NOT met'}")
    print(f"--help under 0.3 s: {'met by every executable' if not missed else 'NOT met by ' + ', '.join(missed)}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--skip-help", action="store_true")
    p.add_argument("--skip-icp", action="store_true")
    p.add_argument("--stages", action="store_true", help="also time each stage of the two ICP processes")
    args = p.parse_args(argv)
    from rbot_msgs_py.data import data_dir

    print(f"load average at start: {os.getloadavg()}; cores: {os.cpu_count()}; python {sys.version.split()[0]}")
    bare = best([sys.executable, "-c", "pass"], args.repeats)[:2]
    numpy_floor = best([sys.executable, "-c", "import numpy"], args.repeats)[:2]
    row("floor: python -c pass", *bare, "python -c 'import numpy'", *numpy_floor)
    if not args.skip_icp:
        bench_icp(args.repeats, data_dir())
        if args.stages:
            bench_stages(args.repeats, data_dir())
    bench_paired(args.repeats, bare)
    if not args.skip_help:
        bench_help(args.repeats, bare)
    print(f"load average at end: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
