"""``rbot-bag record``'s ros2 bag options over real DDS: --regex / --exclude-topics / --exclude-regex, split by
size with file compression, and a QoS override file; the bag read back by rosbags and the mcap library."""
from __future__ import annotations

import pathlib
import signal
import sys
import time

import pytest
import yaml
from bag_makers import library_messages
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from rbot_bag.storage import open_bag
from rbot_testing.playback import bag_cli
from rbot_testing.processes import NodeProcess, running

pytestmark = pytest.mark.live
PUBLISHER = pathlib.Path(__file__).with_name("numbered_publisher.py")


def test_regex_exclude_split_compression_and_qos_override(tmp_path) -> None:
    qos = tmp_path / "qos.yaml"
    qos.write_text("/numbers:\n  reliability: best_effort\n  depth: 50\n")
    out = tmp_path / "bag"
    argv = bag_cli("record", "-o", out, "-e", "/(numbers|latched)", "--exclude-topics", "/latched",
                   "-b", "6000", "--compression-mode", "file", "--compression-format", "zstd",
                   "--qos-profile-overrides-path", qos, "--chunk-bytes", "1024")
    with running([sys.executable, str(PUBLISHER), "300", "300"]) as pub:
        recorder = NodeProcess(argv, name="recorder").start()
        try:
            pub.wait_for_output("done", timeout=60)
            recorder.wait_for_output("recording /numbers", timeout=5)
            time.sleep(0.5)
            recorder.send_signal(signal.SIGINT)
            assert recorder.wait(timeout=30) == 0, recorder.describe()
        finally:
            recorder.stop()
    log = recorder.stderr_text()
    assert "recording /numbers [std_msgs/msg/String] from 1 publisher(s), subscribed best_effort" in log, log
    assert "recording /latched" not in log
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    files = meta["relative_file_paths"]
    assert len(files) > 1 and all(f.endswith(".mcap.zstd") for f in files)
    assert meta["compression_mode"] == "file" and meta["compression_format"] == "zstd"
    with open_bag(out) as bag:
        assert set(bag.topics) == {"/numbers"}
        texts = [deserialize_message(m.data, String).data for m in bag.messages()]
        raw = [m.data for m in bag.messages()]
    numbers = [int(t.split()[1]) for t in texts]
    assert len(texts) > 250 and numbers == sorted(set(numbers))  # best effort may drop, never reorders
    assert [m[4] for m in library_messages(out)] == raw
