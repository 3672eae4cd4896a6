"""A fleet's discovery (issue 22 §3): Fast DDS's Discovery Server instead of multicast, across five network
namespaces that stand for five machines.

Namespace ``ds`` holds a bridge and ``fast-discovery-server``; the four hosts are joined to the bridge by one veth
pair each: h1 the robot's inputs (fleet_peer.py inputs), h2 fk_node and paired_registration_node, h3 icp_node, h4
the subscriber of every output (fleet_peer.py outputs). The addresses are a private /24 that exists only inside
these namespaces, and there is no multicast route: discovery can only go through the server
(``ROS_DISCOVERY_SERVER``), over UDPv4 (the shipped profile; shared memory would cross the namespaces). Every
output must reach its subscriber; h2's link is cut for 3 s (``ip link set ... down``) and must heal; the server is
then restarted, the streams must go on, and a late joiner on h4 must still find the latched robot_description.
Printed: discovery time, messages lost, time to heal. The namespaces are deleted whatever happens.
"""
from __future__ import annotations

import contextlib
import json
import os
import pathlib
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from rbot_msgs_py.dds_defaults import shipped_profile

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.full,
              pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None,
                                 reason="needs root and iproute2 (creates network namespaces)")]

HERE = pathlib.Path(__file__).resolve().parent
NET, SERVER, PORT = "10.213.61", "10.213.61.1", 11811  # a /24 of our own, inside the namespaces only
RUN_S, CUT_AT_S, CUT_FOR_S, RESTART_AT_S = 40.0, 12.0, 3.0, 22.0
HEAL_WITHIN_S = 5.0


def _ip(*args: str, check: bool = True) -> None:
    subprocess.run(["ip", *args], check=check, timeout=10, capture_output=True)


@contextlib.contextmanager
def _fleet():
    """{name: namespace}, {host: its veth end in the host}: ds with the bridge, h1..h4 joined to it."""
    tag = f"{os.getpid() % 100000}"
    ns = {n: f"rbot_{n}_{tag}" for n in ("ds", "h1", "h2", "h3", "h4")}
    ends = {}
    try:
        for n in ns.values():
            _ip("netns", "add", n)
            _ip("-n", n, "link", "set", "lo", "up")
        _ip("-n", ns["ds"], "link", "add", "rbbr", "type", "bridge")
        _ip("-n", ns["ds"], "addr", "add", f"{SERVER}/24", "dev", "rbbr")
        _ip("-n", ns["ds"], "link", "set", "rbbr", "up")
        for k, host in enumerate(("h1", "h2", "h3", "h4")):
            inner, outer = f"rbf{k}{tag}"[:15], f"rbb{k}{tag}"[:15]
            _ip("link", "add", inner, "type", "veth", "peer", "name", outer)
            _ip("link", "set", inner, "netns", ns[host])
            _ip("link", "set", outer, "netns", ns["ds"])
            _ip("-n", ns["ds"], "link", "set", outer, "master", "rbbr")
            _ip("-n", ns["ds"], "link", "set", outer, "up")
            _ip("-n", ns[host], "addr", "add", f"{NET}.{10 + k}/24", "dev", inner)
            _ip("-n", ns[host], "link", "set", inner, "up")
            ends[host] = inner
        yield ns, ends
    finally:
        for n in ns.values():
            _ip("netns", "del", n, check=False)


def _env(domain: int) -> dict[str, str]:
    drop = ("RMW_IMPLEMENTATION", "FASTDDS_BUILTIN_TRANSPORTS", "FASTRTPS_DEFAULT_PROFILES_FILE",
            "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    return {**env, "ROS_DOMAIN_ID": str(domain), "ROS_DISCOVERY_SERVER": f"{SERVER}:{PORT}",
            "FASTRTPS_DEFAULT_PROFILES_FILE": str(shipped_profile()), "PYTHONUNBUFFERED": "1"}


def _server_env() -> dict[str, str]:
    """fast-discovery-server from the Jazzy wheels needs their bundled libraries on its path."""
    venv = pathlib.Path(sys.executable).parent.parent
    site = next((venv / "lib").glob("python3*/site-packages"))
    libs = [str(venv / "lib")] + [str(p) for p in site.glob("ros_*.libs")]
    return {**os.environ, "LD_LIBRARY_PATH": ":".join(libs + [os.environ.get("LD_LIBRARY_PATH", "")])}


class _Proc:
    """A process in a namespace, its output in a file, every wait bounded."""

    def __init__(self, ns: str, argv: list[str], env: dict[str, str], log: pathlib.Path) -> None:
        self.log = log
        self._fh = open(log, "w")  # noqa: SIM115 - closed in stop()
        self.p = subprocess.Popen(["ip", "netns", "exec", ns, *argv], stdout=self._fh, stderr=subprocess.STDOUT,
                                  env=env, start_new_session=True)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_for(self, word: str, timeout: float) -> float:
        deadline = time.monotonic() + timeout
        while word not in self.text():
            if self.p.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"no {word!r} in {timeout} s from {self.log.name}:\n{self.text()[-3000:]}")
            time.sleep(0.05)
        return time.monotonic()

    def stop(self, sig: int = 2, timeout: float = 15.0) -> None:
        if self.p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.p.pid, sig)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, 9)
                self.p.wait(5)
        self._fh.close()


def _node(module: str, *ros_args: str) -> list[str]:
    return [sys.executable, "-m", module, "--ros-args", *ros_args]


def test_four_hosts_discover_through_a_discovery_server(tmp_path) -> None:
    domain = 70 + os.getpid() % 10
    env = _env(domain)
    server_argv = [shutil.which("fast-discovery-server", path=str(pathlib.Path(sys.executable).parent)),
                   "-i", "0", "-l", SERVER, "-p", str(PORT)]
    procs: list[_Proc] = []
    with _fleet() as (ns, ends):
        try:
            server = _Proc(ns["ds"], server_argv, _server_env(), tmp_path / "server.log")
            procs.append(server)
            server.wait_for("Server is running", 30.0)
            nodes = [_Proc(ns["h2"], _node("rbot_kinematics.nodes.fk_node"), env, tmp_path / "fk.log"),
                     _Proc(ns["h2"], _node("rbot_registration.nodes.paired_registration_node",
                                           "-r", "~/measured:=/tracker/fiducials",
                                           "-r", "~/model:=/tracker/model_fiducials"), env, tmp_path / "paired.log"),
                     _Proc(ns["h3"], _node("rbot_registration.nodes.icp_node", "-r", "~/scan:=/camera/depth/points"),
                           env, tmp_path / "icp.log")]
            procs += nodes
            for p in nodes:
                p.wait_for("ready", 120.0)
            outputs = _Proc(ns["h4"], [sys.executable, str(HERE / "fleet_peer.py"), "outputs", str(RUN_S + 10),
                                       str(tmp_path / "got.json")], env, tmp_path / "outputs.log")
            inputs = _Proc(ns["h1"], [sys.executable, str(HERE / "fleet_peer.py"), "inputs", str(RUN_S),
                                      str(tmp_path / "sent.json")], env, tmp_path / "inputs.log")
            procs += [outputs, inputs]
            outputs.wait_for("ready", 60.0)
            started = inputs.wait_for("ready", 60.0)
            # the control: without ROS_DISCOVERY_SERVER, nothing crosses the namespaces (no multicast route)
            alone = _Proc(ns["h4"], [sys.executable, str(HERE / "fleet_peer.py"), "late", "8"],
                          {k: v for k, v in env.items() if k != "ROS_DISCOVERY_SERVER"}, tmp_path / "alone.log")
            procs.append(alone)
            events = _timeline(ns, ends, server, server_argv, started, tmp_path)
            late = _Proc(ns["h4"], [sys.executable, str(HERE / "fleet_peer.py"), "late", "20"], env,
                         tmp_path / "late.log")
            procs.append(late)
            assert late.p.wait(40.0) == 0, late.text()
            assert alone.p.wait(30.0) == 1, alone.text()
            inputs.p.wait(RUN_S + 30.0)
            time.sleep(2.0)
            outputs.stop()
            for p in nodes:
                assert p.p.poll() is None and "Traceback" not in p.text(), p.text()[-3000:]
        finally:
            for p in reversed(procs):
                p.stop()
    sent = json.loads((tmp_path / "sent.json").read_text())
    got = json.loads((tmp_path / "got.json").read_text())
    print(late.text().strip(), f"(through the restarted server); without ROS_DISCOVERY_SERVER: {alone.text().strip()}")
    _judge(sent, got, started, events)


def _timeline(ns, ends, server: _Proc, server_argv, started: float, tmp_path) -> dict[str, float]:
    """The cut of h2's link and the server's restart, at their times after the inputs started."""
    time.sleep(max(0.0, started + CUT_AT_S - time.monotonic()))
    _ip("-n", ns["h2"], "link", "set", ends["h2"], "down")
    cut = time.monotonic()
    time.sleep(CUT_FOR_S)
    _ip("-n", ns["h2"], "link", "set", ends["h2"], "up")
    heal = time.monotonic()
    time.sleep(max(0.0, started + RESTART_AT_S - time.monotonic()))
    server.stop(sig=2)
    down = time.monotonic()
    time.sleep(1.0)
    restarted = _Proc(ns["ds"], server_argv, _server_env(), tmp_path / "server2.log")
    restarted.wait_for("Server is running", 30.0)
    server.p, server._fh, server.log = restarted.p, restarted._fh, restarted.log  # stopped with the others
    return {"cut": cut, "heal": heal, "server_down": down, "server_up": time.monotonic()}


PAIRS = {"/fk_node/ee_pose": "/joint_states", "/paired_registration_node/transform": "/tracker/fiducials",
         "/icp_node/transform": "/camera/depth/points"}


def _judge(sent: dict, got: dict, started: float, ev: dict[str, float]) -> None:
    for out, inp in PAIRS.items():
        answers = {s: t for s, t in got[out]}
        sent_at = dict((s, t) for s, t in sent[inp])
        assert answers, f"{out}: nothing reached the subscriber"
        first = min(answers.values()) - started
        on_h2 = out != "/icp_node/transform"
        # lost: inputs sent while every link was up, after the first answer, more than 1 s before the end
        t_first, t_end = min(answers.values()), max(t for _, t in sent[inp]) - 1.0
        cut_window = (ev["cut"] - 1.0, ev["heal"] + HEAL_WITHIN_S) if on_h2 else (0.0, 0.0)
        judged = [s for s, t in sent_at.items() if t_first <= t <= t_end and not cut_window[0] <= t <= cut_window[1]]
        lost = [s for s in judged if s not in answers]
        heal, during = None, ""
        if on_h2:
            in_cut = [s for s, t in sent_at.items() if ev["cut"] <= t <= ev["heal"]]
            during = f"; sent during the cut {len(in_cut)}, never answered {sum(s not in answers for s in in_cut)}"
            after = sorted(t for s, t in answers.items() if sent_at.get(s, 0) > ev["heal"])
            assert after, f"{out}: no answer after the link came back"
            heal = after[0] - ev["heal"]
        after_restart = [s for s, t in answers.items() if sent_at.get(s, 0) > ev["server_up"]]
        print(f"{out}: first answer {first:.2f} s after the inputs started (discovery through the server); "
              f"lost {len(lost)} of {len(judged)} with every link up"
              + (f"; first answer {heal:.2f} s after h2's link came back" if heal is not None else "") + during
              + f"; {len(after_restart)} answers to inputs sent after the server's restart")
        assert after_restart, f"{out}: nothing answered after the server's restart"
        if heal is not None:
            assert heal <= HEAL_WITHIN_S, (out, heal)
        # icp_node registers the newest scan only and skips the rest when busy (README); the others answer each
        assert len(lost) <= (0.5 if out == "/icp_node/transform" else 0.02) * max(1, len(judged)), (out, len(lost))
    assert np.isfinite(ev["server_up"] - ev["server_down"])
