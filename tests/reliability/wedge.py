"""The shared-memory wedge after a SIGKILLed reader (eProsima/Fast-DDS#5469), reproduced with nothing of rbot's.

    python wedge.py --rounds 10 [--profile FILE | --builtin UDPv4] [--model-kb 100] [--scan-kb 300] [--rate 10]
                    [--range SUBNET|LOCALHOST] [--early]

A writer process holds one latched (reliable, transient-local, depth 1) sample of ``--model-kb`` and streams
``--scan-kb`` samples at ``--rate`` Hz on a second reliable topic, as the restart test's probe does for icp_node.
Each round starts a victim that subscribes to both, waits until it has the model and a few scans, and kills it
with SIGKILL in the middle of the stream; then a fresh reader (latched_floor.py) must take the latched sample
within ``--timeout`` s. The script prints one line per round and a summary ``wedged N of M``: a wedged round is a
fresh reader that never got the sample. docs/dds.md has the figures for Fast DDS's default transports, rbot's
shipped profile and UDPv4 alone. The same DDS settings go to every process (the environment, as a user's would).
"""
from __future__ import annotations

import argparse
import os
import pathlib
import random
import signal
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
MODEL, SCAN = "/wedge/model", "/wedge/scan"


def _writer(model_kb: int, scan_kb: int, rate: float, seconds: float) -> int:
    import rclpy
    from std_msgs.msg import String

    from rbot_msgs_py.node_utils import LATCHED_QOS

    rclpy.init()
    node = rclpy.create_node("wedge_writer")
    model = node.create_publisher(String, MODEL, LATCHED_QOS)
    scans = node.create_publisher(String, SCAN, 10)
    model.publish(String(data="m" * (model_kb * 1024)))
    print("writer up", flush=True)
    scan = String(data="s" * (scan_kb * 1024))
    deadline = time.monotonic() + seconds  # bounded, whatever the driver does
    try:
        while time.monotonic() < deadline:
            scans.publish(scan)
            time.sleep(1.0 / rate)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _victim() -> int:
    import rclpy
    from std_msgs.msg import String

    from rbot_msgs_py.node_utils import LATCHED_QOS

    rclpy.init()
    node = rclpy.create_node("wedge_victim")
    got = {"model": 0, "scan": 0}
    node.create_subscription(String, MODEL, lambda m: got.__setitem__("model", got["model"] + 1), LATCHED_QOS)
    node.create_subscription(String, SCAN, lambda m: got.__setitem__("scan", got["scan"] + 1), 10)
    print("victim subscribed", flush=True)
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        if got["model"] and got["scan"] >= 3:
            print("victim streaming", flush=True)
            got["scan"] = -10**9  # print once; keep spinning until killed
    return 1


def _wait_line(proc: subprocess.Popen, text: str, timeout: float) -> float | None:
    """The number after ``text`` on the first stdout line that starts with it (else the monotonic time it was
    seen), or None after ``timeout`` s. What was read stays on ``proc.seen`` for the next call."""
    deadline = time.monotonic() + timeout
    os.set_blocking(proc.stdout.fileno(), False)
    while True:
        try:
            proc.seen += os.read(proc.stdout.fileno(), 65536).decode(errors="replace")
        except BlockingIOError:
            pass
        for line in proc.seen.splitlines():
            if line.startswith(text):
                rest = line[len(text):].split()
                return float(rest[0]) if rest and rest[0][0].isdigit() else time.monotonic()
        if time.monotonic() > deadline or proc.poll() is not None:
            return None
        time.sleep(0.02)


def _spawn(argv: list[str], env: dict[str, str]) -> subprocess.Popen:
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env,
                            start_new_session=True)
    proc.seen = ""
    return proc


def _stop(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, sig)
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5.0)


def run_rounds(rounds: int, env: dict[str, str], model_kb: int, scan_kb: int, rate: float,
               timeout: float, early: bool = False, seed: int = 0) -> tuple[int, list[float]]:
    """(wedged rounds, seconds each fresh reader took from ready to the sample, None-free)."""
    me = [sys.executable, str(pathlib.Path(__file__).resolve())]
    writer = _spawn(me + ["_writer", str(model_kb), str(scan_kb), str(rate), str(rounds * (timeout + 40.0))], env)
    wedged, took, rng = 0, [], random.Random(seed)
    try:
        if _wait_line(writer, "writer up", 60.0) is None:
            raise RuntimeError("the writer did not start")
        for k in range(rounds):
            victim = _spawn(me + ["_victim"], env)
            if early:  # during discovery and the latched hand-over, at a drawn moment
                _wait_line(victim, "victim subscribed", 30.0)
                time.sleep(rng.uniform(0.0, 1.5))
            streaming = early or _wait_line(victim, "victim streaming", 30.0)
            _stop(victim, signal.SIGKILL)  # mid-stream: scans keep flowing into its shared-memory port
            fresh = _spawn([sys.executable, str(HERE / "latched_floor.py"), MODEL, "std_msgs.msg/String"], env)
            ready = _wait_line(fresh, "ready", 30.0)
            got = _wait_line(fresh, "got", timeout)
            _stop(fresh)
            ok = ready is not None and got is not None
            wedged += not ok
            if ok:
                took.append(got - ready)
            print(f"round {k + 1}: victim {'streamed' if streaming else 'never streamed'}, fresh reader "
                  f"{f'got the sample after {got - ready:.2f} s' if ok else f'got nothing in {timeout:.0f} s'}",
                  flush=True)
    finally:
        _stop(writer)
    return wedged, took


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_writer":
        return _writer(int(argv[1]), int(argv[2]), float(argv[3]), float(argv[4]))
    if argv and argv[0] == "_victim":
        return _victim()
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--profile", help="FASTRTPS_DEFAULT_PROFILES_FILE for every process")
    ap.add_argument("--builtin", help="FASTDDS_BUILTIN_TRANSPORTS for every process (e.g. UDPv4)")
    ap.add_argument("--model-kb", type=int, default=100)
    ap.add_argument("--scan-kb", type=int, default=300)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--timeout", type=float, default=10.0)
    ap.add_argument("--range", default="SUBNET", help="ROS_AUTOMATIC_DISCOVERY_RANGE (default SUBNET)")
    ap.add_argument("--early", action="store_true", help="kill each victim 0-1.5 s after it subscribed")
    args = ap.parse_args(argv)
    env = {k: v for k, v in os.environ.items() if k not in ("FASTRTPS_DEFAULT_PROFILES_FILE",
                                                           "FASTDDS_BUILTIN_TRANSPORTS")}
    # LOCALHOST would make rmw_fastrtps put shared memory back into every participant, whatever the profile says
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = args.range
    env["PYTHONUNBUFFERED"] = "1"
    if args.profile:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = args.profile
    if args.builtin:
        env["FASTDDS_BUILTIN_TRANSPORTS"] = args.builtin
    wedged, took = run_rounds(args.rounds, env, args.model_kb, args.scan_kb, args.rate, args.timeout, args.early)
    took.sort()
    median = f"{took[len(took) // 2]:.2f} s" if took else "-"
    print(f"wedged {wedged} of {args.rounds} (profile={args.profile or '-'}, builtin={args.builtin or 'default'}, "
          f"range {args.range}, "
          f"{'early kills, ' if args.early else ''}model {args.model_kb} kB, scans {args.scan_kb} kB at "
          f"{args.rate:g} Hz); median time to the sample "
          f"{median}")
    return 1 if wedged else 0


if __name__ == "__main__":
    raise SystemExit(main())
