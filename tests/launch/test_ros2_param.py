"""Every node's parameters as ``ros2 param`` sees them, through the real CLI against a node started by ``ros2 run``:

- ``ros2 param dump`` gives a params file that starts the node with the same configuration: a second run from
  the dump dumps the same values (a round trip; the first run is given non-default values);
- ``ros2 param describe`` shows a description for every parameter, and a range for every integer and double
  (``Min value``/``Max value``) or, for a numeric array, its constraints in words;
- ``ros2 param set`` of a read-only parameter is refused with a reason naming it;
- a good runtime change by ``ros2 param set`` takes effect on the next message (fk_node's frame_prefix,
  paired_registration_node's output_frame_id, icp_node's model_frame_id).
"""
from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import yaml
from _ros_tools import Launch, requires_ros_tools, ros2
from geometry_msgs.msg import PoseArray, PoseStamped, TransformStamped
from sensor_msgs.msg import JointState, PointCloud2

from rbot_msgs_py.files import read_pcd, structured_to_xyz
from rbot_msgs_py.geometry import numpy_to_pose_array
from rbot_msgs_py.node_utils import LATCHED_QOS
from rbot_msgs_py.pointcloud2 import create_cloud_xyz

pytestmark = [pytest.mark.live, requires_ros_tools]

UP_S = 60.0
WAIT = ("--timeout", "60")  # each call waits (bounded) until the node is in the daemon's graph


@pytest.fixture(scope="module", autouse=True)
def daemon():
    """The ROS 2 daemon of this session's domain, for this module: it keeps the graph, so each CLI call need not
    discover it again (half the time of --no-daemon here); stopped afterwards."""
    ros2("daemon", "start", check=False)
    try:
        yield
    finally:
        ros2("daemon", "stop", check=False)


def _cell_yaml(tmp_path):
    from scipy.spatial.transform import Rotation

    from rbot_calibration import calibrate, io

    A = np.tile(np.eye(4), (6, 1, 1))
    A[:, :3, :3] = Rotation.random(6, random_state=2).as_matrix()
    A[:, :3, 3] = np.random.default_rng(2).uniform(-0.5, 0.5, (6, 3))
    path = tmp_path / "cell.yaml"
    io.save_result(path, calibrate(A, A, leave_one_out=False))
    return path


#: node -> (package, executable, non-default -p values of the first run, (read-only parameter, a new value)).
NODES = {
    "fk_node": ("rbot_kinematics", "fk_node", {"model_path": "ur5e", "frame_prefix": "a/", "twist_frame": "space"},
                ("qos_depth", "7")),
    "paired_registration_node": ("rbot_registration", "paired_registration_node",
                                 {"method": "horn", "max_fre": "0.002"}, ("qos_depth", "7")),
    "icp_node": ("rbot_registration", "icp_node", {"model_path": "{bun0}", "max_iterations": "17"},
                 ("start_type_description_service", "false")),
    "handeye_node": ("rbot_calibration", "handeye_node", {"setup": "eye_in_hand", "method": "tsai"},
                     ("setup", "eye_to_hand")),
    "calibration_publisher": ("rbot_calibration", "calibration_publisher",
                              {"calibration_file": "{cell}", "frame_prefix": "c/"}, ("frame_prefix", "d/")),
    "rbot_sim": ("rbot_sim", "rbot-sim", {"seed": "3", "camera": "false", "wait_for_subscribers": "3"}, ("seed", "4")),
    "rbot_sim_calibration": ("rbot_sim", "rbot-sim-calibration", {"stations": "5", "wait_for_subscribers": "3"},
                             ("stations", "6")),  # waits for 3 subscribers: stays up, not done in seconds
    "cloud_publisher": ("rbot_sim", "cloud_publisher_node", {"path": "{bun0}", "rate_hz": "1.0"}, ("rate_hz", "3.0")),
    "cloud_summary": ("rbot_sim", "cloud_summary_node", {"topic": "/param_test/cloud"}, ("topic", "/x")),
}


def _run(tmp_path, name: str, *ros_args: str) -> Launch:
    pkg, exe = NODES[name][:2]
    return Launch(pkg, exe, "--ros-args", "-r", f"__node:={name}", *ros_args, log=tmp_path / f"{name}.log",
                  command="ros2 run").start()


def _param(*args: str) -> subprocess.CompletedProcess:
    """``ros2 param ARGS`` against a running node, given up on after 40 s and tried again, 3 times at most. The CLI
    waits for the service (``--timeout``), but not for its reply: a request or reply that DDS loses (seen once in a
    stress run, 9 nodes starting at load 12) leaves it waiting forever (ros2/ros2cli#1159), and a user would
    Ctrl-C and run it again. A node that never answers still fails, after the third try."""
    for attempt in range(3):
        try:
            return ros2("param", *args, timeout=40)
        except subprocess.TimeoutExpired:
            if attempt == 2:
                raise


def _dump(name: str) -> dict:
    return yaml.safe_load(_param("dump", *WAIT, f"/{name}").stdout)


def _describe_problems(text: str) -> list[str]:
    """Parameters of ``ros2 param describe`` output with no description, or a number without its range."""
    problems = []
    for block in re.split(r"^Parameter name: ", text, flags=re.M)[1:]:
        name, kind = block.split("\n", 1)[0], re.search(r"Type: (\w[\w ]*)", block).group(1)
        if not re.search(r"Description: \S", block):
            problems.append(f"{name}: no description")
        if kind in ("integer", "double") and not ("Min value" in block and "Max value" in block):
            problems.append(f"{name}: {kind} without a range")
        if kind in ("integer array", "double array") and not re.search(r"Additional constraints: \S", block):
            problems.append(f"{name}: {kind} without constraints")
    return problems


def _first_values(name: str, tmp_path, data_dir) -> dict[str, str]:
    values = {k: v.format(bun0=data_dir / "bun0.pcd", cell=tmp_path / "cell.yaml") for k, v in NODES[name][2].items()}
    if "{cell}" in NODES[name][2].values():
        _cell_yaml(tmp_path)
    return values


def _check_first_run(name: str, values: dict[str, str]) -> dict:
    """dump, describe and a refused set of the read-only parameter, against the running first run; the dump."""
    first = _dump(name)
    params = first[f"/{name}"]["ros__parameters"]
    assert {k: str(params[k]).lower() for k in values} == {k: v.lower() for k, v in values.items()}, params
    described = _param("describe", *WAIT, f"/{name}", *sorted(params)).stdout
    assert _describe_problems(described) == [], described
    ro, new = NODES[name][3]
    done = _param("set", *WAIT, f"/{name}", ro, new)
    refused = done.stdout + done.stderr  # the CLI says a refusal on stderr
    assert "Setting parameter failed" in refused and ro in refused, refused
    return first


def _each(names, step, failed: dict[str, BaseException]) -> dict:
    """``step(name)`` for every name not yet failed, all at once (threads that only wait on ``ros2`` CLI
    processes); a step's exception is kept as that node's failure."""
    names = [n for n in names if n not in failed]
    out = {}
    with ThreadPoolExecutor(max_workers=len(names) or 1) as pool:
        futures = {n: pool.submit(step, n) for n in names}
        for n, future in futures.items():
            try:
                out[n] = future.result()
            except Exception as e:  # noqa: BLE001 - reported by that node's test
                failed[n] = e
    return out


def _ctrl_c_all(runs: dict[str, Launch], failed: dict[str, BaseException]) -> None:
    """A Ctrl-C to every node at once, then each must have exited cleanly."""
    for n, run in runs.items():
        with contextlib.suppress(ProcessLookupError):
            os.killpg(run.proc.pid, signal.SIGINT)
    for n, run in runs.items():
        try:
            run.assert_clean_exit(run.wait(30.0))
        except Exception as e:  # noqa: BLE001 - reported by that node's test
            failed.setdefault(n, e)
        finally:
            run.close()


@pytest.fixture(scope="module")
def round_trips(tmp_path_factory, data_dir) -> dict[str, BaseException | None]:
    """Every node's first run (non-default -p values) and second run (from the first's dump), all nodes at once:
    each in its own process, as serial runs would be, so only the waiting is shared. Started from this thread
    (Launch gives each child SIGINT at its default in a preexec hook, which is unsafe from other threads); the
    CLI calls run in threads. -> {node: its first failure, or None}."""
    dirs = {n: tmp_path_factory.mktemp(n) for n in NODES}
    failed: dict[str, BaseException] = {}
    values = {n: _first_values(n, dirs[n], data_dir) for n in NODES}
    runs = {n: _run(dirs[n], n, *[a for k, v in values[n].items() for a in ("-p", f"{k}:={v}")]) for n in NODES}
    try:
        firsts = _each(NODES, lambda n: _check_first_run(n, values[n]), failed)
    finally:
        _ctrl_c_all(runs, failed)
    for n, first in firsts.items():
        (dirs[n] / "dump.yaml").write_text(yaml.safe_dump(first))
    again = {n: _run(dirs[n], n, "--params-file", str(dirs[n] / "dump.yaml")) for n in firsts if n not in failed}
    try:
        dumps = _each(again, _dump, failed)
    finally:
        _ctrl_c_all(again, failed)
    for n, dump in dumps.items():
        if n not in failed and dump != firsts[n]:
            failed[n] = AssertionError(f"the run from the dump dumps other values:\n{dump}\n!=\n{firsts[n]}")
    return {n: failed.get(n) for n in NODES}


@pytest.mark.parametrize("name", sorted(NODES))
def test_dump_describe_and_read_only(name, round_trips):
    if round_trips[name] is not None:
        raise round_trips[name]


def _set(name: str, param: str, value: str) -> None:
    out = _param("set", *WAIT, f"/{name}", param, value).stdout
    assert "Set parameter successful" in out, out


def test_fk_node_frame_prefix_takes_effect_on_the_next_joint_state(tmp_path, probe):
    poses = probe.collect(PoseStamped, "/fk_node/ee_pose")
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint"]
    js = probe.publisher(JointState, "/joint_states", 10)
    with _run(tmp_path, "fk_node", "-p", "model_path:=ur5e") as node:
        probe.wait_matched(js, UP_S)
        for sec, prefix in ((100, ""), (200, "right/")):
            if prefix:
                _set("fk_node", "frame_prefix", prefix)
            msg = JointState(name=names, position=[0.1] * 6)
            msg.header.stamp.sec = sec
            got = probe.publish_until(js, msg, lambda s=sec: [p for _, p in poses if p.header.stamp.sec == s], 20,
                                      f"ee_pose at {sec} s")
            assert got[0].header.frame_id == f"{prefix}base_link"
        node.assert_clean_exit(node.ctrl_c())


def test_paired_output_frame_takes_effect_on_the_next_measurement(tmp_path, probe):
    fid = np.random.default_rng(8).uniform(-0.05, 0.05, (6, 3))
    tfs = probe.collect(TransformStamped, "/paired_registration_node/transform")
    with _run(tmp_path, "paired_registration_node", "-r", "~/measured:=/param_test/fiducials",
              "-r", "~/model:=/param_test/model") as node:
        probe.publisher(PoseArray, "/param_test/model", LATCHED_QOS).publish(numpy_to_pose_array(fid, frame_id="m"))
        meas = probe.publisher(PoseArray, "/param_test/fiducials", 10)
        probe.wait_matched(meas, UP_S)
        for sec, frame in ((300, "m"), (400, "registered")):
            if frame != "m":
                _set("paired_registration_node", "output_frame_id", frame)
            msg = numpy_to_pose_array(fid + [0.01, 0.0, 0.0], frame_id="tracker", stamp_ns=sec * 10**9)
            got = probe.publish_until(meas, msg, lambda s=sec: [t for _, t in tfs if t.header.stamp.sec == s], 20,
                                      f"transform at {sec} s")
            assert got[0].header.frame_id == frame
        node.assert_clean_exit(node.ctrl_c())


def test_icp_model_frame_takes_effect_on_the_next_scan(tmp_path, probe, data_dir):
    xyz, _ = structured_to_xyz(read_pcd(data_dir / "bun0.pcd"))
    tfs = probe.collect(TransformStamped, "/icp_node/transform")
    with _run(tmp_path, "icp_node", "-p", f"model_path:={data_dir / 'bun0.pcd'}",
              "-r", "~/scan:=/param_test/scan") as node:
        node.wait_for_output(r"model prepared", UP_S)
        scan = probe.publisher(PointCloud2, "/param_test/scan", 10)
        probe.wait_matched(scan, UP_S)
        for sec, frame in ((500, "model"), (600, "bunny")):
            if frame != "model":
                _set("icp_node", "model_frame_id", frame)
            cloud = create_cloud_xyz(xyz + [0.001, 0.0, 0.0], "cam", sec * 10**9)
            got = probe.publish_until(scan, cloud, lambda s=sec: [t for _, t in tfs if t.header.stamp.sec == s], 60,
                                      f"icp transform at {sec} s")
            assert got[0].header.frame_id == frame
        node.assert_clean_exit(node.ctrl_c())
