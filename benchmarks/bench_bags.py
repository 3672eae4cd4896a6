"""Benchmarks for rbot-bag: playback throughput and timing, recording without drops, read speed vs peers.

    .venv/bin/python benchmarks/bench_bags.py                      # full run (record for 30 s)
    .venv/bin/python benchmarks/bench_bags.py --record-duration 10 # shorter recording

Targets (issue 5): play as fast as possible >= 20,000 small msg/s; play at 1x with p99 timing error <= 2 ms
on JointState at 500 Hz; record 1 kHz JointState + 10 Hz full Kinect PointCloud2 (640x480) with 0 drops;
read speed compared with rosbags' AnyReader and the mcap library (+ mcap-ros2-support) in the same run.

The recording runs with rbot's Fast DDS large-data profile in the simulator and the recorder
(rbot_bag.LARGE_DATA_PROFILE; --default-transport adds a run without it). The player's target is judged
under normal scheduling; --realtime PRIO adds a run with the player's SCHED_FIFO option.

Uses its own ROS_DOMAIN_ID (default 94), localhost discovery. Timings on a shared machine are noisy: the
script prints the load average next to the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

os.environ.setdefault("ROS_DOMAIN_ID", "94")
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from rbot_bag.storage import StreamingWriter, open_bag  # noqa: E402
from rbot_testing.playback import bag_cli  # noqa: E402
from rbot_testing.processes import NodeProcess  # noqa: E402

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def load() -> str:
    return "load average %.2f %.2f %.2f on %d cores" % (*os.getloadavg(), os.cpu_count() or 0)


def synthetic_bag(path: pathlib.Path, topic: str, msgtype: str, messages: list[bytes], rate_hz: float) -> None:
    writer = StreamingWriter(path, chunk_bytes=1 << 20, flush_interval=3600)
    writer.open()
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from rbot_bag.storage import qos_to_rosbags

    # Recorded as offered by one reliable KEEP_LAST 100 publisher (without it the player would offer best effort).
    offered = [qos_to_rosbags(QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))]
    conn = writer.add_connection(topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=offered)
    t0 = time.time_ns()
    for i, data in enumerate(messages):
        t = t0 + int(i * 1e9 / rate_hz)
        writer.write_message(conn, t, t, data)
    writer.close()


def _in_process_player(bag: pathlib.Path, lossy: bool = False):
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from rbot_bag.player import Player

    context = Context()
    rclpy.init(context=context)
    node = Node("bench_player", context=context)
    contents = open_bag(bag)
    return context, node, contents, Player(node, contents, lossy=lossy)


def bench_play_fast(tmp: pathlib.Path, n: int) -> None:
    """--as-fast-as-possible into ``rbot-bag record`` in another process, lossless (KEEP_ALL, the default) and
    --lossy (KEEP_LAST 100). Lossless throughput is the reader's pace (the publisher waits for acknowledgements);
    the lossy figure is the player side alone."""
    import rclpy

    bag = tmp / "small"
    synthetic_bag(
        bag, "/small", "std_msgs/msg/String", [serialize_message(String(data=f"m{i}")) for i in range(n)], 1000.0
    )
    for lossy in (False, True):
        rec_dir = tmp / f"small_rec_{lossy}"
        recorder = NodeProcess(bag_cli("record", "-o", rec_dir, "--topics", "/small"), name="recorder").start()
        context, node, contents, player = _in_process_player(bag, lossy=lossy)
        try:
            player.wait_for_subscribers(1, timeout=60)
            summary = player.play(as_fast_as_possible=True)
            time.sleep(2.0)
        finally:
            contents.close()
            node.destroy_node()
            rclpy.try_shutdown(context=context)
            recorder.stop(timeout=30)
        with open_bag(rec_dir) as got:
            received = got.message_count
        rate = summary.total / summary.wall_s
        how = "--lossy (KEEP_LAST 100)" if lossy else "lossless (KEEP_ALL flow control)"
        verdict = ("PASS" if rate >= 20000 else "FAIL") if lossy else "n/a: paced by the reader"
        print(
            f"play --as-fast-as-possible {how}: {summary.total} std_msgs/String in {summary.wall_s:.3f} s = "
            f"{rate:,.0f} msg/s (target >= 20,000: {verdict}); rbot-bag record in another process received "
            f"{received}/{summary.total}"
        )


def _pacing_peer(period_ns: int, n: int, spin_margin_ns: int = 800_000) -> tuple[np.ndarray, float]:
    """The player's sleep-then-spin pacing with no ROS, no bag and no publish: the machine's own floor.

    Returns (errors in ms, ms the thread spent runnable but waiting for a CPU).
    """
    from rbot_bag.player import _runqueue_wait_ns, _sleep_until

    errors = np.empty(n, np.int64)
    wait0 = _runqueue_wait_ns()
    t0 = time.perf_counter_ns()
    for i in range(n):
        target = t0 + i * period_ns
        _sleep_until(target, spin_margin_ns)
        errors[i] = time.perf_counter_ns() - target
    wait1 = _runqueue_wait_ns()
    return errors / 1e6, ((wait1 - wait0) / 1e6 if wait0 is not None and wait1 is not None else float("nan"))


def bench_play_timing(tmp: pathlib.Path, seconds: float, realtime: int = 0, hz: float = 500.0) -> None:
    """1x playback of JointState at ``hz`` (500 Hz, 1 kHz) into a recorder in another process.

    Timing error (the issue's figure) is measured in the player: time publish() is called minus the message's
    due time on the schedule. As a check from the outside, the recorder's receive times (DDS reception stamps,
    another process) are compared with the same schedule: jitter_i = (recv_i - sched_i) - min_j(recv_j - sched_j).
    The peer is the same pacing loop without ROS, run in this process just before, over the same schedule.
    """
    import rclpy

    n = int(hz * seconds)
    names = [
        "wrist_3_joint",
        "shoulder_pan_joint",
        "elbow_joint",
        "wrist_1_joint",
        "shoulder_lift_joint",
        "wrist_2_joint",
    ]
    msgs = [serialize_message(JointState(name=names, position=[0.001 * i] * 6, velocity=[0.0] * 6)) for i in range(n)]
    bag = tmp / f"js{hz:.0f}_{realtime}"
    synthetic_bag(bag, "/joint_states", "sensor_msgs/msg/JointState", msgs, hz)
    peer, peer_wait = _pacing_peer(int(1e9 / hz), n)
    print(
        f"  peer (same sleep+spin loop, no ROS) at load {os.getloadavg()[0]:.2f}: "
        f"p50 {np.percentile(peer, 50):.3f} ms, "
        f"p99 {np.percentile(peer, 99):.3f} ms, max {peer.max():.3f} ms; waited {peer_wait:.0f} ms for a CPU"
    )
    rec_dir = tmp / f"js{hz:.0f}_{realtime}_rec"
    recorder = NodeProcess(bag_cli("record", "-o", rec_dir, "--topics", "/joint_states"), name="recorder").start()
    context, node, contents, player = _in_process_player(bag)
    try:
        player.wait_for_subscribers(1, timeout=60)
        summary = player.play(rate=1.0, realtime_priority=realtime)
        time.sleep(1.0)
    finally:
        contents.close()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        recorder.stop(timeout=30)
    with open_bag(bag) as sent, open_bag(rec_dir) as got:
        sched = np.array([e[0] for e in sent.entries], np.int64)
        recv = np.array([e[0] for e in got.entries], np.int64)
    how = (
        f"SCHED_FIFO {realtime} (an option, not the target's judge)"
        if realtime
        else "normal scheduling (the target's judge)"
    )
    verdict = ("PASS" if summary.timing_error_p99_ms <= 2.0 else "FAIL") if not realtime else "n/a"
    floor_ok = np.percentile(peer, 99) < 0.5
    print(
        f"  floor p99 {np.percentile(peer, 99):.3f} ms ({'under' if floor_ok else 'NOT under'} 0.5 ms: the 2 ms target "
        f"{'applies' if floor_ok else 'is not judged'}); player p99 - floor p99 = "
        f"{summary.timing_error_p99_ms - np.percentile(peer, 99):.3f} ms"
    )
    print(
        f"play 1x, JointState at {hz:.0f} Hz for {seconds:.0f} s ({summary.total} msgs), {how}: timing error p50 "
        f"{summary.timing_error_p50_ms:.3f} ms, p99 {summary.timing_error_p99_ms:.3f} ms, max "
        f"{summary.timing_error_max_ms:.3f} ms (target p99 <= 2 ms: {verdict}); ratio p99 player/peer "
        f"{summary.timing_error_p99_ms / max(np.percentile(peer, 99), 1e-3):.2f}; player thread waited "
        f"{summary.runqueue_wait_ms:.0f} ms for a CPU, {summary.gc_ms:.1f} ms in gc"
    )
    if len(recv) == len(sched):
        d = (recv - sched) - np.min(recv - sched)
        d = d / 1e6
        print(
            f"  seen from the recorder process (receive time vs schedule, {len(recv)} msgs): jitter p50 "
            f"{np.percentile(d, 50):.3f} ms, p99 {np.percentile(d, 99):.3f} ms, max {d.max():.3f} ms"
        )
    else:
        print(f"  the recorder process received {len(recv)} of {len(sched)}: no receive-side figure")


def bench_record(tmp: pathlib.Path, seconds: float, default_transport: bool = False) -> pathlib.Path:
    """rbot-sim (1 kHz JointState + 10 Hz full Kinect clouds, reliable) into ``rbot-bag record``, both as children.

    Drops are counted per topic from the publisher's side: the simulator's truth file lists every publish()
    call in order (JointState by header stamp); a drop is a published message whose stamp is not in the bag.
    Unless ``default_transport``, both processes use rbot's Fast DDS large-data profile (LARGE_DATA_PROFILE).
    """
    import rbot_bag as bagpkg

    bag = tmp / ("big_default" if default_transport else "big")
    truth = bag.with_suffix(".truth.json")
    env = {} if default_transport else {"FASTRTPS_DEFAULT_PROFILES_FILE": str(bagpkg.LARGE_DATA_PROFILE)}
    recorder = NodeProcess(
        bag_cli("record", "-o", bag, "--topics", "/joint_states", "/camera/depth/points"), name="recorder", env=env
    ).start()
    sim_argv = [
        sys.executable,
        "-m",
        "rbot_sim.sim_node",
        "--ros-args",
        "-p",
        "tracker:=false",
        "-p",
        "arm_rate:=1000.0",
        "-p",
        "camera_decimation:=1",
        "-p",
        "wait_for_subscribers:=1",
        "-p",
        f"duration:={seconds}",
        "-p",
        f"truth_path:={truth}",
        "-p",
        "arm_missing_every:=0",
    ]
    sim = NodeProcess(sim_argv, name="rbot-sim", env=env).start()
    t0 = time.monotonic()
    try:
        sim.wait(timeout=seconds + 120)
        time.sleep(2.0)
        recorder.stop(timeout=60)
    finally:
        sim.stop()
        recorder.stop()
    wall = time.monotonic() - t0
    published = json.loads(truth.read_text())
    sent = {
        "/joint_states": len(published["arm"]["messages"]),
        "/camera/depth/points": len(published["camera"]["frames"]),
    }
    with open_bag(bag) as got:
        counts = {t: i.count for t, i in got.topics.items()}
        size = got.mcap_path.stat().st_size
        stamps, lat = [], []
        for m in got.messages(["/joint_states"]):
            st = deserialize_message(m.data, JointState).header.stamp
            stamps.append(st.sec * 10**9 + st.nanosec)
            lat.append(m.log_time - stamps[-1])
    drops = {t: sent[t] - counts.get(t, 0) for t in sent}
    sent_stamps = np.array([m["stamp_ns"] for m in published["arm"]["messages"]], np.int64)
    missing = np.flatnonzero(~np.isin(sent_stamps, np.array(stamps, np.int64)))
    lat_ms = np.array(lat, np.float64) / 1e6
    rates = {t: sent[t] / seconds for t in sent}
    print(
        f"record {seconds:.0f} s of JointState (sim sent {sent['/joint_states']}, {rates['/joint_states']:.0f} Hz) + "
        f"full 640x480 PointCloud2 (sent {sent['/camera/depth/points']}, {rates['/camera/depth/points']:.1f} Hz): "
        f"recorded {counts}, drops {drops} ({'PASS' if not any(drops.values()) else 'FAIL'}); "
        f"bag {size / 2**20:.0f} MiB, {size / 2**20 / seconds:.1f} MiB/s; wall {wall:.0f} s; Fast DDS transport: "
        f"{'default (512 KiB SHM segment)' if default_transport else 'rbot large-data profile in both processes'}"
    )
    print(
        f"  drops = published (sim truth: every publish() call) - recorded, per topic; JointStates missing by "
        f"header stamp: {len(missing)}"
        + (f" (publish indices {missing[:5].tolist()}..{missing[-1]} of {len(sent_stamps)})" if len(missing) else "")
        + (
            f"; JointState delivery (DDS receive time - stamp) p50 {np.percentile(lat_ms, 50):.1f} ms, p99 "
            f"{np.percentile(lat_ms, 99):.1f} ms, max {lat_ms.max():.1f} ms"
            if len(lat_ms)
            else ""
        )
    )
    if rates["/joint_states"] < 950:
        print(f"  note: the simulator itself only reached {rates['/joint_states']:.0f} Hz on this loaded machine")
    return bag


def bench_read(bag: pathlib.Path, label: str) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    mcap = next(bag.glob("*.mcap"))  # single-file bags: the fixture and the recording

    results = {}

    def run(name, fn):
        t = time.perf_counter()
        n, nbytes = fn()
        results[name] = (time.perf_counter() - t, n, nbytes)

    def ours():
        n = b = 0
        with open_bag(bag) as contents:
            for m in contents.messages():
                n += 1
                b += len(m.data)
        return n, b

    def anyreader():
        n = b = 0
        with AnyReader([bag], default_typestore=TYPESTORE) as reader:
            for _c, _t, raw in reader.messages():
                n += 1
                b += len(raw)
        return n, b

    def mcap_raw():
        n = b = 0
        with open(mcap, "rb") as fh:
            for _s, _c, m in make_reader(fh).iter_messages(log_time_order=True):
                n += 1
                b += len(m.data)
        return n, b

    for name, fn in (
        ("rbot open_bag (raw)", ours),
        ("rosbags AnyReader (raw)", anyreader),
        ("mcap make_reader (raw)", mcap_raw),
    ):
        run(name, fn)
    base = results["rbot open_bag (raw)"][0]
    print(f"read {label} ({mcap.stat().st_size / 2**20:.1f} MiB):")
    for name, (secs, n, nbytes) in results.items():
        print(
            f"  {name:<28} {n:>7} msgs {secs:7.3f} s  {n / secs:>10,.0f} msg/s  {nbytes / 2**20 / secs:8.0f} MiB/s"
            f"  time ratio vs rbot {secs / base:5.2f}"
        )

    # decoded: mcap-ros2-support's decoder vs our raw read + rclpy deserialize (JointState only, to keep it short)
    t = time.perf_counter()
    n1 = 0
    with open(mcap, "rb") as fh:
        for _s, ch, _m, _d in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/joint_states"]
        ):
            n1 += 1
    mcap_dec = time.perf_counter() - t
    t = time.perf_counter()
    n2 = 0
    with open_bag(bag, topics=["/joint_states"]) as contents:
        for m in contents.messages():
            deserialize_message(m.data, JointState)
            n2 += 1
    ours_dec = time.perf_counter() - t
    if n1:
        print(
            f"  decoded /joint_states: mcap-ros2-support {n1} in {mcap_dec:.3f} s ({n1 / mcap_dec:,.0f}/s); "
            f"rbot open_bag + rclpy deserialize {n2} in {ours_dec:.3f} s ({n2 / ours_dec:,.0f}/s); "
            f"ratio {mcap_dec / ours_dec:.2f}x"
        )


def bench_read_formats(tmp: pathlib.Path, n: int = 20_000) -> None:
    """The hand-written scan against the mcap library's reader on files the library wrote, per chunk compression
    (small 600-byte chunks, the worst case for per-chunk overhead), best of 3. The scan is kept only where it wins."""
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests" / "bags"))
    from bag_makers import mcap_library_bag
    from mcap.reader import make_reader
    from mcap.writer import CompressionType

    for comp in CompressionType:
        path = tmp / f"lib_{comp.name.lower()}.mcap"
        mcap_library_bag(path, compression=comp, n=n // 2)

        def ours(path=path):
            with open_bag(path) as bag:
                return sum(len(m.data) for m in bag.messages())

        def lib(path=path):
            with open(path, "rb") as fh:
                return sum(len(m.data) for _s, _c, m in make_reader(fh).iter_messages(log_time_order=True))

        best = {}
        for name, fn in (("rbot scan", ours), ("mcap library", lib)):
            times = []
            for _ in range(3):
                t = time.perf_counter()
                fn()
                times.append(time.perf_counter() - t)
            best[name] = min(times)
        print(f"read {n} msgs, {comp.name.lower()} chunks: rbot scan {best['rbot scan']:.3f} s, mcap library "
              f"{best['mcap library']:.3f} s, library/rbot time ratio {best['mcap library'] / best['rbot scan']:.2f}")


def bench_merge(fixtures: pathlib.Path) -> None:
    """``play -i A -i B``'s merged index (rbot_bag.merge.open_bags) against rosbags' AnyReader, which merges
    several bags by time too: open + every payload, best of 3; and ``--order header``'s sort against a
    deserialize-and-sort with rclpy."""
    from geometry_msgs.msg import PoseArray
    from rosbags.highlevel import AnyReader

    from rbot_bag.merge import header_order, open_bags

    paths = [fixtures / "tracker", fixtures / "arm"]

    def ours():
        with open_bags(paths) as bags:
            return sum(len(bags.data(e)) for e in bags.entries)

    def peer():
        with AnyReader(paths, default_typestore=TYPESTORE) as reader:
            return sum(len(raw) for _c, _t, raw in reader.messages())

    def order_ours():
        with open_bags(paths) as bags:
            return len(header_order(bags, ["/tracker/fiducials"]))

    def order_brute():
        with open_bags(paths) as bags:
            items = [(deserialize_message(bags.data(e), PoseArray).header.stamp, e) for e in bags.entries
                     if bags.channel_topics[e[1]] == "/tracker/fiducials"]
            return len(sorted(items, key=lambda x: (x[0].sec, x[0].nanosec)))

    best = {}
    for name, fn in (("rbot open_bags", ours), ("rosbags AnyReader", peer), ("rbot header_order", order_ours),
                     ("deserialize + sort", order_brute)):
        times = []
        for _ in range(3):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        best[name] = min(times)
    print(f"merge tracker + arm: rbot {best['rbot open_bags']:.4f} s, rosbags AnyReader {best['rosbags AnyReader']:.4f}"
          f" s, AnyReader/rbot time ratio {best['rosbags AnyReader'] / best['rbot open_bags']:.2f}")
    print(f"--order header on /tracker/fiducials: rbot {best['rbot header_order']:.4f} s, rclpy deserialize + sort "
          f"{best['deserialize + sort']:.4f} s, ratio {best['deserialize + sort'] / best['rbot header_order']:.2f}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--record-duration", type=float, default=30.0, help="seconds of recording (default 30)")
    parser.add_argument("--fast-messages", type=int, default=50_000)
    parser.add_argument("--timing-seconds", type=float, default=10.0)
    parser.add_argument("--skip-record", action="store_true")
    parser.add_argument(
        "--default-transport",
        action="store_true",
        help="also record once with Fast DDS's default transports (the before figure)",
    )
    parser.add_argument(
        "--realtime",
        type=int,
        default=0,
        metavar="PRIO",
        help="also play once with the player's SCHED_FIFO option (not used to judge the target)",
    )
    parser.add_argument("--only-record", action="store_true")
    parser.add_argument("--only-merge", action="store_true", help="only the merge / --order header figures")
    args = parser.parse_args()
    fixtures = pathlib.Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "bags"
    if args.only_merge:
        print(f"rbot-bag benchmarks ({load()})")
        bench_merge(fixtures)
        return 0
    print(f"rbot-bag benchmarks ({load()}, ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']})")
    with tempfile.TemporaryDirectory(prefix="bench_bags_") as d:
        tmp = pathlib.Path(d)
        if not args.only_record:
            bench_play_fast(tmp, args.fast_messages)
            print(f"  ({load()})")
            for hz in (500.0, 1000.0):
                bench_play_timing(tmp, args.timing_seconds, hz=hz)
                print(f"  ({load()})")
            if args.realtime:
                for hz in (500.0, 1000.0):
                    bench_play_timing(tmp, args.timing_seconds, realtime=args.realtime, hz=hz)
                    print(f"  ({load()})")
            bench_read(fixtures / "arm", "fixture arm (small JointState)")
            bench_read_formats(tmp)
            bench_merge(fixtures)
        if not args.skip_record:
            big = bench_record(tmp, args.record_duration)
            print(f"  ({load()})")
            if args.default_transport:
                bench_record(tmp, args.record_duration, default_transport=True)
                print(f"  ({load()})")
            bench_read(big, "the recorded 1 kHz JointState + full Kinect bag")
    return 0


if __name__ == "__main__":
    sys.exit(main())
