"""rbot_testing.launch.PlayBag in a real launch.LaunchService: it plays only once every played topic has its
subscribers, losslessly (counts from rosbags' reader), and says when it is done (``on_done`` with the exit code);
a planted missing subscriber makes it exit 2 naming that topic, within its bounded wait. Skipped with the reason
where ROS 2's ``launch`` is not installed (the kit's pytest fixtures need only rclpy)."""
from __future__ import annotations

import pathlib
import shutil
import threading
import time

import pytest

launch = pytest.importorskip("launch", reason="ROS 2's launch is not installed (/opt/ros/jazzy, or make setup-test "
                                              "beside ../shared/ros2-jazzy-python): PlayBag is unavailable")

from geometry_msgs.msg import PoseArray  # noqa: E402
from launch.actions import EmitEvent, RegisterEventHandler, TimerAction  # noqa: E402
from launch.event_handlers import OnProcessIO  # noqa: E402
from launch.events import Shutdown  # noqa: E402
from launch.substitutions import LaunchConfiguration  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402

from rbot_testing.collect import TopicCollector, recorded_qos  # noqa: E402
from rbot_testing.launch import PlayBag  # noqa: E402

pytestmark = pytest.mark.live

TRACKER = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "bags" / "tracker"
FIDUCIALS, MODEL = "/tracker/fiducials", "/tracker/model_fiducials"


def _launch(play: PlayBag, bound: float) -> dict:
    """Run ``play`` in a LaunchService until it is done (or ``bound`` s); its exit code, output, done-reports."""
    got: dict = {"done": [], "output": []}

    def done(event, context):
        got["done"].append(event.returncode)
        return [EmitEvent(event=Shutdown(reason="bag played"))]

    play._on_done = done
    text = got["output"].append
    ld = launch.LaunchDescription([
        RegisterEventHandler(OnProcessIO(target_action=play, on_stdout=lambda e: text(e.text.decode()),
                                         on_stderr=lambda e: text(e.text.decode()))),
        play,
        TimerAction(period=float(bound), actions=[EmitEvent(event=Shutdown(reason="the test's bound"))]),
    ])
    service = launch.LaunchService()
    service.include_launch_description(ld)
    start = time.monotonic()
    service.run()
    got["took"], got["output"] = time.monotonic() - start, "".join(got["output"])
    return got


def test_a_missing_subscriber_stops_the_play_naming_it():
    bag = LaunchConfiguration("bag", default=str(TRACKER))  # the bag as a launch argument would give it
    with TopicCollector({MODEL: PoseArray}, qos=recorded_qos(TRACKER, MODEL)):  # only the model is listened to
        got = _launch(PlayBag(bag, expect=1, wait_timeout=6.0), bound=60)
    assert got["done"] == [2], got
    assert f"{FIDUCIALS} has 0 of 1" in got["output"] and f"{MODEL} has" not in got["output"], got["output"]
    assert got["took"] < 30, got


def test_the_bag_is_played_losslessly_and_reported_done():
    with AnyReader([TRACKER]) as reader:
        want = {c.topic: c.msgcount for c in reader.connections}
    with TopicCollector({t: PoseArray for t in want}, qos={t: recorded_qos(TRACKER, t) for t in want}) as collector:
        stop = threading.Event()
        spinner = threading.Thread(target=lambda: [collector.spin(0.02) for _ in iter(stop.is_set, True)])
        spinner.start()
        try:
            got = _launch(PlayBag(TRACKER, rate=4.0, expect={FIDUCIALS: 1, MODEL: 1}), bound=90)
            time.sleep(0.5)
        finally:
            stop.set()
            spinner.join(10)
        counts = {t: len(collector.out[t]) for t in want}
    assert got["done"] == [0], got
    assert counts == want, (counts, got["output"])


def _players_of(bag: pathlib.Path) -> list[str]:
    """Command lines of the live processes that play ``bag`` (a path of this test's own)."""
    out = []
    for cmdline in pathlib.Path("/proc").glob("[0-9]*/cmdline"):
        try:
            text = cmdline.read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if str(bag) in text:
            out.append(text)
    return out


def test_a_shutdown_while_playing_stops_the_player_too(tmp_path):
    bag = tmp_path / "tracker"
    shutil.copytree(TRACKER, bag)  # a path of its own: no other run's player has it on its command line
    with TopicCollector() as collector:
        collector.add_recorded(bag)  # subscribers, so that the play starts; at half rate the bag lasts 10 s
        got = _launch(PlayBag(bag, expect=1, rate=0.5), bound=4.0)
    assert got["done"] and got["done"][0] != 0, got  # interrupted, and said so
    deadline = time.monotonic() + 1.5  # launch returned once PlayBag's process exited, which stops its player first
    while _players_of(bag) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _players_of(bag), _players_of(bag)
