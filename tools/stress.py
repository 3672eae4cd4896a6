#!/usr/bin/env python3
"""`make stress`: the suite under load (issue 22 §1). A load generator, bounded in time, and the runs under it.

    python tools/stress.py load [--factor 4] [--seconds 60]
    python tools/stress.py run [--factor 4] [--max-minutes 30] -- COMMAND ...
    python tools/stress.py suite [--demo-runs 10] [--test-runs 3] [--factor 4] [--max-minutes 100] [--out DIR]

The load is ``factor`` x the CPU count worker processes at normal priority (a ``nice 19`` load hardly touches the
suite, since the scheduler gives it what the suite leaves), half of them spinning in Python and half streaming
64 MiB buffers through memory, so that caches and memory bandwidth are contended too, as on a robot's computer.
Every worker stops at its deadline by itself, and when this script dies (it checks its parent), whatever happens.

``suite`` runs ``make demo`` (tools/demo.py) ``--demo-runs`` times and the live tests (``pytest -m live``)
``--test-runs`` times under that load, one after another (a live-test run after each share of the demos, so that a
run cut short by ``--max-minutes`` has some of both), and prints one line per run (exit code, seconds, the
1-minute load average's min/mean/max while it ran, segfaults) and a summary. Core dumps are on
(RLIMIT_CORE unlimited for every child); a core file that appears in the repository or /tmp is moved to
``OUT/cores`` and backtraced with gdb (``thread apply all bt``) into ``OUT/cores/*.bt.txt``. Output of each run:
``OUT/<run>.log`` (default OUT: out/stress, git-ignored).
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import pathlib
import re
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
MEM_BYTES = 64 * 2**20


def _worker(kind: str, deadline: float, parent: int) -> None:
    """One busy process until ``deadline`` (monotonic) or until its parent is gone."""
    src = bytearray(MEM_BYTES) if kind == "mem" else None
    dst = bytearray(MEM_BYTES) if kind == "mem" else None
    x = 0
    while time.monotonic() < deadline and os.getppid() == parent:
        if kind == "mem":
            dst[:] = src  # a 64 MiB memmove: streams through the caches into memory and back
            src[::4096] = dst[1::4096]  # touch every page of both buffers
        else:
            for i in range(200_000):
                x ^= i * i
    sys.exit(0)


class Load:
    """``factor`` x CPU-count workers, half CPU, half memory, for at most ``seconds``."""

    def __init__(self, factor: float = 4.0, seconds: float = 3600.0) -> None:
        self.n = max(1, round(factor * (os.cpu_count() or 1)))
        self.seconds = seconds
        self.procs: list[mp.Process] = []

    def __enter__(self) -> Load:
        ctx = mp.get_context("fork")
        deadline = time.monotonic() + self.seconds
        for k in range(self.n):
            p = ctx.Process(target=_worker, args=("mem" if k % 2 else "cpu", deadline, os.getpid()), daemon=True)
            p.start()
            self.procs.append(p)
        return self

    def __exit__(self, *exc) -> None:
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            p.join(5.0)


class LoadSampler(threading.Thread):
    """The 1-minute load average every 2 s while a run goes on."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.samples: list[float] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.wait(2.0):
            self.samples.append(os.getloadavg()[0])

    def summary(self) -> str:
        s = self.samples or [os.getloadavg()[0]]
        return f"load {min(s):.1f}/{sum(s) / len(s):.1f}/{max(s):.1f}"


def _cores_enabled() -> None:
    resource.setrlimit(resource.RLIMIT_CORE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
    # a run started from a script's `&` job or nohup inherits SIGINT ignored, and so would every ros2 launch under
    # it: launch would never see a test's Ctrl-C while its nodes do, and respawn them (tests/_ros_tools.py)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _find_cores(since: float, max_depth: int = 5) -> list[pathlib.Path]:
    """Core files (kernel.core_pattern ``core``: in the crashed process's working directory, which for a test's
    process may be a pytest tmp dir) made since ``since``, in the repository and /tmp."""
    skip = {".venv", ".git", "ros2_ws", "node_modules", "out"}
    found = []
    for root in (REPO, pathlib.Path("/tmp")):
        for here, dirs, files in os.walk(root):
            depth = len(pathlib.Path(here).relative_to(root).parts)
            dirs[:] = [] if depth >= max_depth else [d for d in dirs if d not in skip]
            for name in files:
                path = pathlib.Path(here) / name
                try:
                    if re.fullmatch(r"core(\.\d+)?", name) and path.stat().st_mtime >= since:
                        found.append(path)
                except OSError:
                    continue
    return found


def _backtrace(core: pathlib.Path, out_dir: pathlib.Path) -> str:
    """Move ``core`` to ``out_dir``, write gdb's backtrace of every thread beside it; that file and the command line
    that dumped the core (tests/nodes/test_bringup_crash.py sends rbot-bringup a SIGSEGV on purpose)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    dest = out_dir / f"{core.name}.{int(core.stat().st_mtime)}"
    shutil.move(str(core), dest)
    exe = subprocess.run(["gdb", "-batch", "-ex", "info proc exe", "-c", str(dest)], capture_output=True, text=True,
                         timeout=120).stdout
    match = re.search(r"Core was generated by `(\S+)", exe)
    program = shutil.which(match.group(1)) if match else None
    bt = subprocess.run(["gdb", "-batch", "-ex", "thread apply all bt", program or sys.executable, str(dest)],
                        capture_output=True, text=True, timeout=300)
    text = dest.with_suffix(dest.suffix + ".bt.txt")
    text.write_text(bt.stdout + bt.stderr)
    generated = re.search(r"Core was generated by `([^']*)'", bt.stdout)
    return f"{text} (core of `{generated.group(1) if generated else '?'}`)"


def run_once(name: str, argv: list[str], out: pathlib.Path, timeout: float) -> dict:
    """``argv`` once (output to OUT/name.log); exit code, seconds, load, segfault, cores and their backtraces."""
    out.mkdir(parents=True, exist_ok=True)
    log = out / f"{name}.log"
    sampler = LoadSampler()
    sampler.start()
    t0, wall0 = time.monotonic(), time.time()
    with open(log, "w") as fh:
        proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO, preexec_fn=_cores_enabled,
                                start_new_session=True)
        try:
            rc = proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, 9)
            rc = proc.wait()
            fh.write(f"\n[stress] killed after {timeout:.0f} s\n")
    sampler.stop.set()
    text = log.read_text(errors="replace")
    segv = "Segmentation fault" in text or "exit code -11" in text or rc in (-11, 139)
    bts = [_backtrace(c, out / "cores") for c in _find_cores(wall0 - 1)]
    tail = re.findall(r"=+ (.*(?:passed|failed|error).*) in [\d.]+s", text)
    return {"name": name, "rc": rc, "seconds": time.monotonic() - t0, "load": sampler.summary(), "segfault": segv,
            "backtraces": [str(b) for b in bts], "pytest": tail[-1] if tail else ""}


def _line(r: dict) -> str:
    verdict = "PASS" if r["rc"] == 0 else f"FAIL (exit {r['rc']})"
    bits = [f"{r['name']}: {verdict}", f"{r['seconds']:.0f} s", r["load"]]
    if r["pytest"]:
        bits.append(r["pytest"])
    if r["segfault"]:
        bits.append("SEGFAULT")
    bits += [f"backtrace {b}" for b in r["backtraces"]]
    return ", ".join(bits)


def suite(args: argparse.Namespace) -> int:
    py = sys.executable
    demos = [(f"demo_{k + 1}", [py, "tools/demo.py", "--out", str(args.out / f"demo_{k + 1}")], 900.0)
             for k in range(args.demo_runs)]
    tests = [(f"live_tests_{k + 1}", [py, "-m", "pytest", "tests", "-m", "live", "-q", "-p", "no:cacheprovider"],
              3600.0) for k in range(args.test_runs)]
    # interleaved (a live-test run after each share of the demos), so that a run cut short has some of both
    runs, every = [], max(1, -(-len(demos) // max(1, len(tests))))
    for k, run in enumerate(demos):
        runs.append(run)
        if (k + 1) % every == 0 and tests:
            runs.append(tests.pop(0))
    runs += tests
    results, stop_at = [], time.monotonic() + args.max_minutes * 60
    args.out.mkdir(parents=True, exist_ok=True)
    summary = open(args.out / "summary.txt", "a")  # noqa: SIM115 - closed at the end of suite()

    def say(line: str) -> None:
        print(line, flush=True)
        summary.write(f"{time.strftime('%H:%M:%S', time.gmtime())} UTC {line}\n")
        summary.flush()

    say(f"stress: {len(runs)} runs under {round(args.factor * (os.cpu_count() or 1))} busy processes "
        f"({args.factor:g} x {os.cpu_count()} cores, normal priority, half memory traffic); logs in {args.out}")
    with Load(args.factor, args.max_minutes * 60):
        for name, argv, timeout in runs:
            if time.monotonic() > stop_at:
                say(f"{name}: not run (--max-minutes {args.max_minutes:g} reached)")
                continue
            results.append(run_once(name, argv, args.out, min(timeout, stop_at - time.monotonic() + 60)))
            say(_line(results[-1]))
    for kind in ("demo", "live_tests"):
        mine = [r for r in results if r["name"].startswith(kind)]
        if mine:
            say(f"{kind}: {sum(r['rc'] == 0 for r in mine)} of {len(mine)} passed, "
                f"{sum(r['segfault'] for r in mine)} segfaults")
    summary.close()
    return 0 if results and all(r["rc"] == 0 for r in results) else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("load", "run", "suite"):
        p = sub.add_parser(name)
        p.add_argument("--factor", type=float, default=4.0, help="busy processes per CPU (default 4)")
    sub.choices["load"].add_argument("--seconds", type=float, default=60.0)
    sub.choices["run"].add_argument("--max-minutes", type=float, default=30.0)
    sub.choices["run"].add_argument("--out", type=pathlib.Path, default=REPO / "out" / "stress")
    sub.choices["run"].add_argument("command", nargs=argparse.REMAINDER)
    sub.choices["suite"].add_argument("--demo-runs", type=int, default=10)
    sub.choices["suite"].add_argument("--test-runs", type=int, default=3)
    sub.choices["suite"].add_argument("--max-minutes", type=float, default=100.0)
    sub.choices["suite"].add_argument("--out", type=pathlib.Path, default=REPO / "out" / "stress")
    args = ap.parse_args(argv)
    if args.cmd == "load":
        with Load(args.factor, args.seconds):
            time.sleep(args.seconds)
        print(f"load average after {args.seconds:g} s: {os.getloadavg()}")
        return 0
    if args.cmd == "run":
        command = args.command[1:] if args.command[:1] == ["--"] else args.command
        if not command:
            ap.error("run: give the command after --")
        with Load(args.factor, args.max_minutes * 60):
            r = run_once("run", command, args.out, args.max_minutes * 60)
        print(_line(r))
        return 0 if r["rc"] == 0 else 1
    return suite(args)


if __name__ == "__main__":
    raise SystemExit(main())
