"""The interface packages that tools/build_interfaces.sh builds from interfaces/ (or the system's, on a Jazzy host)
are Jazzy's own: every type's RIHS01 hash equals Jazzy's, and a TFMessage survives a round trip through another
process over DDS.

Where Jazzy's hashes come from (nothing here is our own output):
- messages: rosbags' ROS2_JAZZY typestore (``hash_rihs01``);
- services and actions, which that typestore does not hold: the table below, rosbags' ``hash_rihs01`` of the
  ``.srv``/``.action`` files of ros2/geometry2 (jazzy, 646342c) and ros2/rosbag2 (jazzy, 64717ee), composed the way
  rosidl does (``X_Request``, ``X_Response``, ``X_Event`` with ``service_msgs/ServiceEventInfo`` and ``[<=1]``
  request/response; actions add ``_SendGoal``, ``_GetResult``, ``_FeedbackMessage``), with rosidl's ``char`` ->
  ``uint8`` mapping (rosbags' own ServiceEventInfo keeps ``char[16]``). The same recipe reproduces the hashes of the
  std_srvs wheel from the ROS build farm. A service's or action's hash covers every type it references.
"""
from __future__ import annotations

import importlib
import json
import os
import pathlib
import sys
import time

import pytest

PACKAGES = ("tf2_msgs", "rosbag2_interfaces")

JAZZY_SERVICES_AND_ACTIONS = {
    "tf2_msgs/srv/FrameGraph": "RIHS01_0d1fbc6222c018ba5f33822904a2fdd4063705289956d3fdde07cd8c50fe8067",
    "tf2_msgs/action/LookupTransform": "RIHS01_0b8adf6bc0b5958879e3265b41a457e03558fe523890a81252c70eba97a82c5d",
    "rosbag2_interfaces/srv/Burst": "RIHS01_3cba361b055bbec262593fcb727aeb9fb6d096f70b50e6cd9b548b63296f2380",
    "rosbag2_interfaces/srv/GetRate": "RIHS01_c4f24894657b45b0cca8c720ce039924cfa1a5b8baa7d1ffd94881812d8700eb",
    "rosbag2_interfaces/srv/IsPaused": "RIHS01_c4d007c4a9ca1a76729d96b81c20db85b88b454eee371c0d8afe3aa31b899a40",
    "rosbag2_interfaces/srv/Pause": "RIHS01_b101e6aaf344c37f1405f5a1f484fee1c7d2acc61c6f04aeb636e9ab3f51a497",
    "rosbag2_interfaces/srv/Play": "RIHS01_e87b287e52219f5f32127c876a0688c537b8a5762612f33b8e740c3b89d19d2b",
    "rosbag2_interfaces/srv/PlayNext": "RIHS01_2b397d59555ce383e6af4b4e43142934ad4b208bd7da01409d472f1fa481d45b",
    "rosbag2_interfaces/srv/Resume": "RIHS01_fb4a116a8bdfc09c4c9f48df3b295d1f546053b4bb145bcbd4c92e7eef9896b8",
    "rosbag2_interfaces/srv/Seek": "RIHS01_6e9b6b38c44f111e36e43903da565fb2775ab0f0e69c02169a5fb0f130b23eb4",
    "rosbag2_interfaces/srv/SetRate": "RIHS01_571e1d5335cc99a8e4132c46e4ea9bf873e85c39f23d375146cb7d249d939629",
    "rosbag2_interfaces/srv/Snapshot": "RIHS01_0c8bc7656ce18075ff42f2b2296726cbf9b3bb2690289993f1eb99acb9290dcc",
    "rosbag2_interfaces/srv/SplitBagfile": "RIHS01_7e617148bb4bcd1feffcffea546caf0c23de6a1f94201625a4167f73bc8cea15",
    "rosbag2_interfaces/srv/Stop": "RIHS01_668ca94eac65895275ec6d59de0206e522deebe199d9978ffc5ddbaa84a3401e",
    "rosbag2_interfaces/srv/TogglePaused": "RIHS01_c4382ba5856616caf3fb7b3ecffd0eb244015814861263ccc8241b2f6c9463ae",
}


def _share(pkg: str) -> pathlib.Path:
    """The package's share directory: the sourced ROS's, else the venv's (where build_interfaces.sh installs)."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p] + [sys.prefix]
    for prefix in prefixes:
        share = pathlib.Path(prefix) / "share" / pkg
        if (share / "package.xml").is_file():
            return share
    raise FileNotFoundError(f"{pkg} is not installed under {prefixes}; run `make setup`")


def _built_hashes(pkg: str) -> dict[str, str]:
    """Every type's hash as rosidl generated it into the installed package (the typesupport carries the same)."""
    hashes = {}
    for description in sorted(_share(pkg).glob("*/*.json")):
        for entry in json.loads(description.read_text())["type_hashes"]:
            hashes[entry["type_name"]] = entry["hash_string"]
    return hashes


def _top_level_types(pkg: str, kind: str) -> list[str]:
    return sorted(f"{pkg}/{kind}/{f.stem}" for f in (_share(pkg) / kind).glob(f"*.{kind}"))


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_message_hash_is_jazzys(pkg):
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    jazzy = {name for name in store.fielddefs if name.startswith(f"{pkg}/msg/")}
    ours = _top_level_types(pkg, "msg")
    assert sorted(jazzy) == ours
    built = _built_hashes(pkg)
    for name in ours:
        assert built[name] == store.hash_rihs01(name), name


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_service_and_action_hash_is_jazzys(pkg):
    jazzy = {k: v for k, v in JAZZY_SERVICES_AND_ACTIONS.items() if k.startswith(pkg + "/")}
    ours = sorted(_top_level_types(pkg, "srv") + _top_level_types(pkg, "action"))
    assert sorted(jazzy) == ours
    built = _built_hashes(pkg)
    assert {name: built[name] for name in ours} == jazzy


@pytest.mark.parametrize("name", sorted(JAZZY_SERVICES_AND_ACTIONS) + ["tf2_msgs/msg/TFMessage",
                                                                      "tf2_msgs/msg/TF2Error",
                                                                      "rosbag2_interfaces/msg/ReadSplitEvent",
                                                                      "rosbag2_interfaces/msg/WriteSplitEvent"])
def test_every_type_imports_with_its_typesupport(name):
    from rclpy.type_support import check_for_type_support

    pkg, kind, cls = name.split("/")
    check_for_type_support(getattr(importlib.import_module(f"{pkg}.{kind}"), cls))


def test_play_services_have_their_jazzy_fields():
    from rosbag2_interfaces.srv import Burst, GetRate, Seek, SetRate

    assert Burst.Request.get_fields_and_field_types() == {"num_messages": "uint64"}
    assert Burst.Response.get_fields_and_field_types() == {"actually_burst": "uint64"}
    assert GetRate.Response.get_fields_and_field_types() == {"rate": "double"}
    assert Seek.Request.get_fields_and_field_types() == {"time": "builtin_interfaces/Time"}
    assert SetRate.Response.get_fields_and_field_types() == {"success": "boolean"}


_ECHO = """
import rclpy
from rclpy.executors import ExternalShutdownException
from tf2_msgs.msg import TFMessage
rclpy.init()
node = rclpy.create_node("rbot_tf_echo")
out = node.create_publisher(TFMessage, "/rbot_test/tf_out", 10)
node.create_subscription(TFMessage, "/rbot_test/tf_in", out.publish, 10)
print("ready", flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):  # the test's SIGINT: rclpy's handler may win the race
    pass
"""


@pytest.mark.live
def test_tfmessage_round_trip_through_another_process():
    """Another process receives a TFMessage and sends it back; both ends see Jazzy's hash on the wire."""
    import rclpy
    from geometry_msgs.msg import TransformStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rosbags.typesys import Stores, get_typestore
    from tf2_msgs.msg import TFMessage

    from rbot_testing.processes import NodeProcess

    sent = TFMessage()
    for i, (parent, child) in enumerate([("world", "base_link"), ("base_link", "tool0")]):
        t = TransformStamped()
        t.header.stamp.sec, t.header.stamp.nanosec, t.header.frame_id, t.child_frame_id = 7, 123 + i, parent, child
        t.transform.translation.x, t.transform.translation.z = 0.25 * (i + 1), -1.5
        t.transform.rotation.z, t.transform.rotation.w = 0.6, 0.8
        sent.transforms.append(t)
    jazzy_hash = get_typestore(Stores.ROS2_JAZZY).hash_rihs01("tf2_msgs/msg/TFMessage")

    echo = NodeProcess([sys.executable, "-c", _ECHO], name="tf_echo").start()
    context = Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    try:
        echo.wait_for_output(r"\bready\b", 30.0)
        node = rclpy.create_node("rbot_tf_round_trip", context=context)
        got: list[TFMessage] = []
        node.create_subscription(TFMessage, "/rbot_test/tf_out", got.append, 10)
        pub = node.create_publisher(TFMessage, "/rbot_test/tf_in", 10)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 30.0
        while not got and time.monotonic() < deadline:
            if pub.get_subscription_count() > 0:
                pub.publish(sent)
            executor.spin_once(timeout_sec=0.2)
        assert got, echo.describe()
        assert got[0] == sent
        (theirs,) = node.get_publishers_info_by_topic("/rbot_test/tf_out")
        assert str(theirs.topic_type_hash) == jazzy_hash
        (their_sub,) = node.get_subscriptions_info_by_topic("/rbot_test/tf_in")
        assert str(their_sub.topic_type_hash) == jazzy_hash
    finally:
        echo.stop(10.0)
        rclpy.try_shutdown(context=context)
    assert "Traceback" not in echo.output_text(), echo.describe()

