"""Damaged bags and bad days for the recorder (issue 13): a few hundred corruptions of a fixture bag, each read
by ``info`` and ``play`` under a timeout (0 hangs, 0 tracebacks, every chunk before the damage recovered);
a full disk under the recorder; record -> split -> kill -9 -> reindex -> play; a publisher killed under the
recorder."""

from __future__ import annotations

import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from rbot_bag.convert import reindex
from rbot_bag.info import bag_info, format_info
from rbot_bag.storage import open_bag
from rbot_testing.playback import bag_cli, play_and_collect
from rbot_testing.processes import NodeProcess, running

pytestmark = pytest.mark.full  # fault drills: the `full` tier (make test-all; docs/testing.md)
FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"
PUBLISHER = pathlib.Path(__file__).with_name("numbered_publisher.py")
N_CORRUPTIONS = 240


def _chunk_ends(mcap: bytes) -> list[int]:
    """End offsets of the top-level chunk records of a closed rbot-bag file."""
    ends, pos = [], 8
    while pos + 9 <= len(mcap):
        op, length = mcap[pos], int.from_bytes(mcap[pos + 1 : pos + 9], "little")
        pos += 9 + length
        if op == 0x06:
            ends.append(pos)
        if op == 0x0F:
            break
    return ends


def _corrupt(rng: np.random.Generator, data: bytes, k: int) -> tuple[bytes, int, str]:
    """(damaged bytes, offset of the first damaged byte, what was done)."""
    kind = ("flip", "truncate", "zero", "flip")[k % 4]
    at = int(rng.integers(8, len(data)))
    if kind == "flip":
        b = bytearray(data)
        b[at] ^= 1 << int(rng.integers(0, 8))
        return bytes(b), at, f"flip at {at}"
    if kind == "truncate":
        return data[:at], at, f"truncate at {at}"
    n = int(rng.integers(1, 4096))
    return data[:at] + b"\0" * min(n, len(data) - at) + data[at + n :], at, f"zero {n} at {at}"


def _special(case: int, bag: pathlib.Path, mcap_name: str) -> str:
    meta = bag / "metadata.yaml"
    if case == 0:
        meta.write_text("rosbag2_bagfile_information: [unclosed")
        return "bad yaml"
    if case == 1:
        meta.write_text(
            meta.read_text().replace("offered_qos_profiles:", "offered_qos_profiles: {x: [1, 2]}\n  old:", 1)
        )
        return "bad qos"
    if case == 2:
        (bag / mcap_name).unlink()
        return "missing file"
    if case == 3:
        meta.unlink()
        os.mkfifo(meta)
        return "fifo metadata"
    if case == 4:
        (bag / mcap_name).unlink()
        os.mkfifo(bag / mcap_name)
        return "fifo mcap"
    if case == 5:
        (bag / mcap_name).unlink()
        (bag / mcap_name).mkdir()
        return "directory mcap"
    if case == 6:
        meta.write_bytes(os.urandom(3000))
        return "binary metadata"
    meta.unlink()
    meta.symlink_to("/dev/zero")
    return "metadata -> /dev/zero"


def _run_all(cases: list, timeout: float, parallel: int = 8):
    """Run ``rbot-bag ARGV`` for each ``(what, argv)``, ``parallel`` at a time (they mostly wait on DDS
    start-up); yields ``(what, argv, (returncode, stderr) or None if it was still running after timeout)``."""
    for start in range(0, len(cases), parallel):
        batch = [
            (
                what,
                argv,
                subprocess.Popen(
                    [sys.executable, "-m", "rbot_bag.cli", *map(str, argv)],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.PIPE,
                    text=True,
                ),
            )
            for what, argv in cases[start : start + parallel]
        ]
        deadline = time.monotonic() + timeout
        for what, argv, popen in batch:
            try:
                _out, err = popen.communicate(timeout=max(0.1, deadline - time.monotonic()))
                yield what, argv, (popen.returncode, err)
            except subprocess.TimeoutExpired:
                popen.kill()
                popen.communicate()
                yield what, argv, None


def test_hundreds_of_corruptions_no_hang_no_traceback_and_the_intact_prefix_recovered(tmp_path) -> None:
    src = FIXTURES / "arm"
    (mcap,) = src.glob("*.mcap")
    data = mcap.read_bytes()
    with open_bag(src) as bag:
        full = [(m.topic, m.log_time, m.data) for m in bag.messages()]
        offsets = sorted(e[4] for e in bag.entries)  # payload offsets in the (uncompressed) file, file order
    ends = _chunk_ends(data)
    rng = np.random.default_rng(13)
    hangs, tracebacks, lost, cli_cases, misblamed = [], [], [], [], []
    for k in range(N_CORRUPTIONS + 8):
        bag = tmp_path / f"c{k}"
        shutil.copytree(src, bag)
        if k < N_CORRUPTIONS:
            damaged, at, what = _corrupt(rng, data, k)
            (bag / mcap.name).write_bytes(damaged)
        else:
            at, what = 0, _special(k - N_CORRUPTIONS, bag, mcap.name)
        # in-process read: every message of the chunks that end before the damage is there, unchanged
        try:
            with open_bag(bag) as got:
                have = {(m.topic, m.log_time, m.data) for m in got.messages()}
            format_info(bag_info(bag))  # what `info` prints, in-process for every case
        except ValueError:  # BagError: nothing readable (the CLI prints it as one line, exit 2)
            have = set()
        intact = sum(1 for off in offsets if any(off < end <= at for end in ends))
        missing = [m for m in full[:intact] if m not in have]
        if missing and k < N_CORRUPTIONS:
            lost.append((what, len(missing)))
        if k % 40 == 0 or k >= N_CORRUPTIONS:  # the CLI (a process each) on every 40th case and every special
            cli_cases += [(what, ("info", bag)), (what, ("play", bag, "--rate", "200", "--lossy"))]
        else:
            shutil.rmtree(bag, ignore_errors=True)
    t_cli = time.monotonic()
    for what, argv, proc in _run_all(cli_cases, timeout=90):
        if proc is None:
            hangs.append((what, argv[0]))
        elif "Traceback" in proc[1] or proc[0] not in (0, 2):
            tracebacks.append((what, argv[0], proc[0], proc[1][-600:]))
        elif proc[0] == 2 and (not any(n in proc[1] for n in (mcap.name, "metadata.yaml", str(argv[1])))
                               or "selected" in proc[1] or "the bag has no topic" in proc[1]):
            misblamed.append((what, argv[0], proc[1][-400:]))  # issue 22: the file is the subject, not the selection
    print(
        f"corruptions: {N_CORRUPTIONS} + 8 special files; hangs {len(hangs)}, tracebacks {len(tracebacks)}, "
        f"cases that lost an intact message {len(lost)}; "
        f"{len(cli_cases)} CLI runs took {time.monotonic() - t_cli:.0f} s"
    )
    assert hangs == [] and tracebacks == [] and lost == []
    assert misblamed == [], misblamed[:3]


def _tmpfs(path: pathlib.Path, size: str) -> bool:
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    path.mkdir()
    return (
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
        ).returncode
        == 0
    )


@pytest.mark.live
def test_disk_full_stops_the_recorder_with_a_clear_error_and_the_bag_reads(tmp_path) -> None:
    disk = tmp_path / "disk"
    if not _tmpfs(disk, "1m"):
        pytest.skip("needs root and a tmpfs mount (mount -t tmpfs) to fill a small file system")
    try:
        out = disk / "bag"
        with running([sys.executable, str(PUBLISHER), "0", "1000"]):
            rec = NodeProcess(
                bag_cli("record", "-o", out, "--topics", "/numbers", "--chunk-bytes", "8192"), name="recorder"
            ).start()
            try:
                code = rec.wait(timeout=120)
            finally:
                rec.stop()
        err = rec.stderr_text()
        assert code == 2 and "No space left on device" in err and "Traceback" not in err, rec.describe()
        copy = tmp_path / "copy"
        shutil.copytree(out, copy)
        with open_bag(copy) as bag:
            before = [deserialize_message(m.data, String).data for m in bag.messages()]
            assert bag.recovery.truncated  # the file system filled in the middle of a chunk
        reindex(copy)
        with open_bag(copy) as bag:
            after = [deserialize_message(m.data, String).data for m in bag.messages()]
            assert bag.recovery.clean
        numbers = [int(t.split()[1]) for t in after]
        assert after == before and len(after) > 1000 and numbers == sorted(set(numbers)) and numbers[0] == 0
        print(
            f"disk full: recorder exit {code}, {len(after)} messages readable after reindex; "
            f"stderr: {err.strip().splitlines()[-1]}"
        )
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


@pytest.mark.live
def test_record_split_kill9_reindex_play_round_trip(tmp_path) -> None:
    out = tmp_path / "split"
    rec = NodeProcess(
        bag_cli(
            "record",
            "-o",
            out,
            "--topics",
            "/numbers",
            "/latched",
            "-b",
            "20000",
            "--chunk-bytes",
            "2048",
            "--progress",
        ),
        name="recorder",
    ).start()
    try:
        with running([sys.executable, str(PUBLISHER), "0", "500"]):
            deadline = time.monotonic() + 60
            while len(list(out.glob("*.mcap"))) < 4:
                assert time.monotonic() < deadline and rec.poll() is None, rec.describe()
                time.sleep(0.05)
            os.kill(rec.pid, signal.SIGKILL)
            rec.popen.wait(timeout=10)
    finally:
        rec.stop()
    import re

    flushed = int(re.findall(r"flushed (\d+)", rec.stderr_text())[-1])
    with open_bag(out) as bag:
        assert bag.recovery.truncated and len(bag.files) >= 4
        texts = [deserialize_message(m.data, String).data for m in bag.messages(["/numbers"])]
    assert len(texts) + 1 >= flushed and texts == [f"n {i}" for i in range(len(texts))]
    reindex(out)
    got = play_and_collect(out, {"/numbers": String, "/latched": String}, rate=5.0, timeout=90, wait_for_publishers=0.5)
    assert [m.data for _, m in got["/numbers"]] == texts, got.player_output
    assert "not closed" not in got.player_output


@pytest.mark.live
def test_publisher_killed_under_the_recorder_other_topics_continue_and_it_resumes(tmp_path) -> None:
    out = tmp_path / "bag"
    with running(bag_cli("record", "-o", out, "--topics", "/numbers", "/other")) as rec:
        with running([sys.executable, "-c", _OTHER]) as other:
            other.wait_for_output("other up", 30)
            first = NodeProcess([sys.executable, str(PUBLISHER), "0", "100"], name="pub1").start()
            first.wait_for_output("publishing", 30)
            time.sleep(1.0)
            first.kill()  # kill -9: its /numbers stops mid-stream
            time.sleep(1.5)
            second = NodeProcess([sys.executable, str(PUBLISHER), "0", "100"], name="pub2").start()
            second.wait_for_output("publishing", 30)
            time.sleep(1.0)
            second.stop()
        rec.wait_for_output("recording /numbers", 5)
    with open_bag(out) as bag:
        numbers = [(m.log_time, deserialize_message(m.data, String).data) for m in bag.messages(["/numbers"])]
        other_times = np.array([m.log_time for m in bag.messages(["/other"])])
    restarts = [k for k in range(1, len(numbers)) if numbers[k][1] == "n 0"]
    assert len(restarts) == 1, "the second publisher's messages were recorded too"
    gap = (numbers[restarts[0] - 1][0], numbers[restarts[0]][0])
    during = ((other_times > gap[0]) & (other_times < gap[1])).sum()
    assert during >= 10, f"/other kept flowing while /numbers had no publisher ({during} messages in the gap)"


_OTHER = """
import time, rclpy
from std_msgs.msg import String
rclpy.init(); n = rclpy.create_node('other'); p = n.create_publisher(String, '/other', 10)
print('other up', flush=True)
try:
    while True:
        p.publish(String(data='o')); time.sleep(0.02)
except KeyboardInterrupt:
    pass
"""


def _chunk_messages(path: pathlib.Path, full: list) -> list[tuple[int, int, set]]:
    """``(start, end, messages)`` per chunk of a clean file: its byte range and the messages it holds, read with
    the mcap library (the reference), the messages matched by log time."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    return [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length,
             {m for m in full if c.message_start_time <= m[1] <= c.message_end_time}) for c in chunks]


def test_corrupted_zstd_chunks_with_crcs_keep_every_message_before_the_damage(tmp_path) -> None:
    """Damage inside compressed chunks: a chunk that does not decompress, or whose CRC32 does not match, is left
    out. Every message of the chunks before the damage is read, and what is read is in order and unaltered
    (chunks after the damage may be read too, or not, depending on whether the damage lets the scan go on)."""
    from bag_makers import mcap_library_bag
    from mcap.writer import CompressionType

    clean = tmp_path / "clean.mcap"
    mcap_library_bag(clean, compression=CompressionType.ZSTD, n=300)
    data = clean.read_bytes()
    with open_bag(clean) as bag:
        full = [(m.topic, m.log_time, m.data) for m in bag.messages()]
    chunks = _chunk_messages(clean, full)
    assert len(chunks) > 20 and sum(len(c[2]) for c in chunks) == len(full)
    rng = np.random.default_rng(7)
    bad, checked = [], 0
    for k in range(120):
        damaged, at, what = _corrupt(rng, data, k)
        path = tmp_path / f"z{k}.mcap"
        path.write_bytes(damaged)
        try:
            with open_bag(path) as bag:
                got = [(m.topic, m.log_time, m.data) for m in bag.messages()]
        except ValueError:
            got = []
        # A flipped opcode can turn an index record into a (garbage) top-level message, which is valid MCAP and
        # cannot be told from a real one: allow one such stranger per damage, never an altered real one.
        known = set(full)
        real = [m for m in got if m in known]
        in_order = real == [m for m in full if m in set(real)]
        before = set().union(*[msgs for _start, end, msgs in chunks if end <= at])
        checked += len(before)
        lost = before - set(real)
        if not in_order or lost or len(got) - len(real) > 1:
            bad.append(f"{what}: {len(lost)} lost from the chunks before it, in order {in_order}")
        path.unlink()
    assert bad == []
    assert checked > 120 * len(full) // 4  # the damage falls all over the file: most cases have chunks before it
