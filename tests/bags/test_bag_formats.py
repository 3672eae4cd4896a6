"""Every bag layout and MCAP feature the reader must take, each made by a writer we did not write (the mcap
library, rosbags) or by our writer and then read back with the mcap library / rosbags: messages, times,
sequence numbers and bytes must be the library's. Also: splitting, compression, convert and reindex."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys

import pytest
import yaml
from bag_makers import (
    T0,
    TYPESTORE,
    handmade_bag,
    library_channels,
    library_messages,
    mcap_library_bag,
    payloads,
    rosbags_bag,
)
from mcap.writer import CompressionType
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import CompressionMode, StoragePlugin

from rbot_bag.convert import convert, load_output_options, reindex
from rbot_bag.info import bag_info, format_info
from rbot_bag.storage import StreamingWriter, open_bag

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags"


def ours(bag: pathlib.Path) -> list[tuple]:
    with open_bag(bag) as contents:
        return [(m.topic, m.log_time, m.publish_time, m.sequence, m.data) for m in contents.messages()]


def anyreader(bag: pathlib.Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        for conn in reader.connections:
            out.setdefault(conn.topic, [])
        for conn, _t, raw in reader.messages():
            out[conn.topic].append(bytes(raw))
    return out


def by_topic(messages: list[tuple]) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    for m in messages:
        out.setdefault(m[0], []).append(m[4])
    return out


@pytest.mark.parametrize("name", ["tracker", "depth", "arm", "killed"])
def test_fixtures_equal_the_mcap_library_with_sequence_numbers(name: str) -> None:
    got = ours(FIXTURES / name)
    assert got == library_messages(FIXTURES / name)
    assert any(m[3] for m in got)  # the recorder writes per-channel sequence numbers


@pytest.mark.parametrize("compression", list(CompressionType))
@pytest.mark.parametrize("chunking,index", [(True, True), (True, False), (False, False)])
def test_mcap_library_files_every_compression_and_index_choice(tmp_path, compression, chunking, index) -> None:
    path = tmp_path / "lib.mcap"
    mcap_library_bag(path, compression=compression, chunking=chunking, index=index, attachments=True)
    got = ours(path)
    assert got == library_messages(path) and len(got) == 80
    with open_bag(path) as bag:
        assert bag.recovery.clean, bag.recovery.report()  # a closed bare file is not "missing metadata"


def test_padding_summary_only_channel_and_binary_schema(tmp_path) -> None:
    path = tmp_path / "hand.mcap"
    sent = handmade_bag(path, padding=b"\0" * 13, binary_schema=True)
    with open_bag(path) as bag:
        assert set(bag.topics) == {"/chatter", "/silent"} == library_channels(path)
        assert bag.topics["/silent"].count == 0 and bag.topics["/chatter"].schema_encoding == "protobuf"
        got = list(bag.messages())
    assert [m.data for m in got] == sent and [m.sequence for m in got] == [7, 8, 9, 10, 11]
    text = format_info(bag_info(path))
    assert "/silent" in text and "count: 0" in text


def test_summary_only_channel_without_padding_matches_library(tmp_path) -> None:
    path = tmp_path / "hand.mcap"
    handmade_bag(path)
    assert ours(path) == library_messages(path)
    with open_bag(path) as bag:
        assert set(bag.topics) == library_channels(path)


# (db3 with file compression and STORAGE mode are not combinations rosbag2 writes: left out.)
@pytest.mark.parametrize(
    "storage,mode",
    [
        (StoragePlugin.SQLITE3, None),
        (StoragePlugin.SQLITE3, CompressionMode.MESSAGE),
        (StoragePlugin.MCAP, None),
        (StoragePlugin.MCAP, CompressionMode.FILE),
        (StoragePlugin.MCAP, CompressionMode.MESSAGE),
        (StoragePlugin.MCAP, CompressionMode.STORAGE),
    ],
)
def test_rosbags_bags_db3_and_mcap_with_each_compression(tmp_path, storage, mode) -> None:
    bag = tmp_path / "bag"
    want = rosbags_bag(bag, storage, mode)
    got = by_topic(ours(bag))
    assert got == want
    with open_bag(bag) as contents:
        assert contents.topics["/empty"].count == 0 and contents.recovery.clean, contents.recovery.report()
    if storage == StoragePlugin.MCAP and mode != CompressionMode.MESSAGE:
        assert ours(bag) == library_messages(bag)


@pytest.mark.parametrize(
    "mode,chunks", [("none", ""), ("file", ""), ("message", ""), ("none", "zstd"), ("none", "lz4")]
)
def test_split_by_size_and_compressed_reads_like_rosbags_and_the_library(tmp_path, mode, chunks) -> None:
    bag = tmp_path / "split"
    writer = StreamingWriter(bag, chunk_bytes=2048, max_bag_size=8000, compression_mode=mode, chunk_compression=chunks)
    writer.open()
    conn = writer.add_connection("/joints", "sensor_msgs/msg/JointState", typestore=TYPESTORE)
    sent = payloads(400, "/joints")
    for i, data in enumerate(sent):
        writer.write_message(conn, T0 + i * 1_000_000, T0 + i, data)
    writer.close()
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    files = meta["relative_file_paths"]
    suffix = ".mcap.zstd" if mode == "file" else ".mcap"
    assert len(files) >= 3 and files == [f"split_{k}{suffix}" for k in range(len(files))]
    assert sorted(p.name for p in bag.iterdir() if p.name != "metadata.yaml") == sorted(files)
    assert sum(f["message_count"] for f in meta["files"]) == 400
    assert by_topic(ours(bag)) == {"/joints": sent} == anyreader(bag)
    if mode != "message":
        assert ours(bag) == library_messages(bag)
        assert [m[3] for m in ours(bag)] == list(range(1, 401))  # sequence numbers run on across files


def test_split_by_duration_and_no_metadata_reads_files_in_natural_order(tmp_path) -> None:
    bag = tmp_path / "dur"
    writer = StreamingWriter(bag, max_bag_duration=1.0)
    writer.open()
    conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=TYPESTORE)
    sent = payloads(120)
    for i, data in enumerate(sent):
        writer.write_message(conn, T0 + i * 100_000_000, T0, data)  # 10 Hz for 12 s: 12 files
    writer.close()
    assert len(list(bag.glob("*.mcap"))) == 12
    (bag / "metadata.yaml").unlink()
    with open_bag(bag) as contents:
        assert [f.name for f in contents.files][:3] == ["dur_0.mcap", "dur_1.mcap", "dur_2.mcap"]
        assert [m.data for m in contents.messages()] == sent
        assert "metadata.yaml: missing" in contents.recovery.report()


def test_convert_db3_split_recompress_and_filter(tmp_path, monkeypatch) -> None:
    db3 = tmp_path / "old"
    want = rosbags_bag(db3, StoragePlugin.SQLITE3, n=200)
    options = tmp_path / "out.yaml"
    options.write_text(
        yaml.safe_dump(
            {
                "output_bags": [
                    {"uri": str(tmp_path / "single"), "storage_id": "mcap", "all_topics": True},
                    {
                        "uri": str(tmp_path / "small"),
                        "max_bagfile_size": 4000,
                        "compression_mode": "file",
                        "compression_format": "zstd",
                        "topics": ["/joints"],
                        "storage_preset_profile": "zstd_fast",
                    },
                    {"uri": str(tmp_path / "noj"), "all_topics": True, "exclude_regex": "/jo.*"},
                ]
            }
        )
    )
    outputs = load_output_options(options)
    written = convert([db3], outputs)
    assert written == {tmp_path / "single": 400, tmp_path / "small": 200, tmp_path / "noj": 200}
    assert anyreader(tmp_path / "single") == {**want, "/empty": []}
    assert by_topic(ours(tmp_path / "small")) == {"/joints": want["/joints"]} == anyreader(tmp_path / "small")
    assert len(list((tmp_path / "small").glob("*.mcap.zstd"))) > 1
    assert by_topic(ours(tmp_path / "noj")) == {"/chatter": want["/chatter"]}
    # split -> single, through the command line
    out = tmp_path / "joined.yaml"
    out.write_text(yaml.safe_dump({"output_bags": [{"uri": str(tmp_path / "joined")}]}))
    proc = subprocess.run(
        [sys.executable, "-m", "rbot_bag.cli", "convert", "-i", str(tmp_path / "small"), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert len(list((tmp_path / "joined").glob("*.mcap"))) == 1
    assert by_topic(ours(tmp_path / "joined")) == {"/joints": want["/joints"]}


def test_reindex_split_killed_bag_keeps_every_file(tmp_path) -> None:
    bag = tmp_path / "k"
    writer = StreamingWriter(bag, chunk_bytes=1024, max_bag_size=6000)
    writer.open()
    conn = writer.add_connection("/joints", "sensor_msgs/msg/JointState", typestore=TYPESTORE)
    sent = payloads(300, "/joints")
    for i, data in enumerate(sent):
        writer.write_message(conn, T0 + i, T0 + i, data)
    flushed = writer.flushed_count
    writer.abort()  # as a kill -9: no summary in the open file, no metadata.yaml
    with open_bag(bag) as contents:
        got = [m.data for m in contents.messages()]
        assert contents.recovery.truncated and len(contents.files) > 2
    assert len(got) >= flushed and got == sent[: len(got)]
    reindex(bag)
    assert anyreader(bag) == {"/joints": got}
    assert by_topic(ours(bag)) == {"/joints": got} and bag_info(bag).recovery_note == ""


# ------------------------------------------------------------------------------ hostile layouts (issue 13)
def run_cli(*args, timeout: float = 20) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rbot_bag.cli", *map(str, args)], capture_output=True, text=True, timeout=timeout
    )


def test_bad_qos_in_metadata_directory_named_mcap_and_fifo_metadata(tmp_path) -> None:
    bag = tmp_path / "tracker"
    shutil.copytree(FIXTURES / "tracker", bag)
    meta = (bag / "metadata.yaml").read_text().replace("reliability: reliable", "reliability: {oops: [1, 2]}", 1)
    meta = meta.replace("history: keep_last", "history: 17", 1)
    (bag / "metadata.yaml").write_text(meta)
    proc = run_cli("info", bag)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert "QoS of" in proc.stdout

    named = tmp_path / "x.mcap"
    shutil.copytree(FIXTURES / "arm", named)
    proc = run_cli("info", named)
    assert proc.returncode == 0 and "/joint_states" in proc.stdout, proc.stderr
    (named / "inner.mcap").mkdir()
    proc = run_cli("info", named)
    assert proc.returncode == 0 and "inner.mcap is not a regular file" in proc.stdout, proc.stdout
    empty = tmp_path / "e.mcap"
    empty.mkdir()
    proc = run_cli("play", empty)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "no readable" in proc.stderr, proc.stderr

    fifo = tmp_path / "fifo"
    shutil.copytree(FIXTURES / "arm", fifo)
    (fifo / "metadata.yaml").unlink()
    os.mkfifo(fifo / "metadata.yaml")
    for cmd in ("info", "play"):
        extra = ["--rate", "50"] if cmd == "play" else []
        proc = run_cli(cmd, fifo, *extra, timeout=60)
        assert "Traceback" not in proc.stderr and proc.returncode == 0, proc.stderr
        assert "not a regular file" in proc.stdout


def test_metadata_naming_a_missing_file_says_so(tmp_path) -> None:
    bag = tmp_path / "arm"
    shutil.copytree(FIXTURES / "arm", bag)
    (mcap,) = bag.glob("*.mcap")
    mcap.rename(bag / "renamed.mcap")
    info = bag_info(bag)
    assert f"metadata.yaml names {mcap.name}, which is missing" in info.recovery_note
    assert "renamed.mcap is not listed in metadata.yaml" in info.recovery_note
    assert info.counts() == bag_info(FIXTURES / "arm").counts()


def test_qos_override_file_in_ros2_bag_format_parses_like_rclpy(tmp_path) -> None:
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from rbot_bag.player import PlayOptionError, apply_qos_override, load_qos_overrides

    path = tmp_path / "qos.yaml"
    path.write_text(
        "/a:\n  history: keep_all\n  reliability: best_available\n  durability: transient_local\n"
        "  deadline:\n    sec: 1\n    nsec: 500\n  avoid_ros_namespace_conventions: true\n"
        "/b:\n  reliability: nonsense\n"
    )
    overrides = load_qos_overrides(path)
    got = apply_qos_override(QoSProfile(depth=3), overrides["/a"])
    assert got.history == HistoryPolicy.get_from_short_key("keep_all") == HistoryPolicy.KEEP_ALL
    assert got.reliability == ReliabilityPolicy.BEST_AVAILABLE and got.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert got.deadline == Duration(seconds=1, nanoseconds=500) and got.avoid_ros_namespace_conventions
    with pytest.raises(PlayOptionError, match="nonsense"):
        apply_qos_override(QoSProfile(depth=3), overrides["/b"])
    (tmp_path / "bad.yaml").write_text("- just\n- a list\n")
    with pytest.raises(PlayOptionError):
        load_qos_overrides(tmp_path / "bad.yaml")


def test_a_kill_right_after_a_split_loses_nothing_written_before_it(tmp_path) -> None:
    bag = tmp_path / "s"
    writer = StreamingWriter(bag)
    writer.open()
    conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=TYPESTORE)
    sent = payloads(50)
    for i, data in enumerate(sent):
        writer.write_message(conn, T0 + i, T0 + i, data)
    writer.split()
    writer.abort()  # as a kill -9 between two files: the new file holds only its header and channel records
    with open_bag(bag) as contents:
        assert [m.data for m in contents.messages()] == sent and contents.recovery.truncated
        assert [f.name for f in contents.files] == ["s_0.mcap", "s_1.mcap"]


def test_a_chunk_compression_the_scan_does_not_know_goes_through_the_mcap_library(tmp_path) -> None:
    from bag_makers import _stream_messages

    path = tmp_path / "odd.mcap"
    mcap_library_bag(path, compression=CompressionType.LZ4, n=40)
    raw = bytearray(path.read_bytes())
    tag = b"\x03\x00\x00\x00lz4"
    first = raw.find(tag)
    second = raw.find(tag, first + 1)
    assert first > 0 and second > first
    raw[second + 4:second + 7] = b"xz9"  # the second chunk now claims a compression nobody reads
    path.write_bytes(bytes(raw))
    with open_bag(path) as bag:
        got = [(m.topic, m.log_time, m.publish_time, m.sequence, m.data) for m in bag.messages()]
        report = bag.recovery.report()
    library = _stream_messages(bytes(raw))
    assert got == sorted(library, key=lambda m: m[1]) and 0 < len(got) < 80
    assert "the mcap library stopped" in report, report
