"""rbot-bringup: every rbot node composed in one process, spun by one executor.

    rbot-bringup PARAMS.yaml [--nodes fk_node,icp_node] [--executor single|multi [--threads N]]
                 [--ros-args -r NODE:FROM:=TO ...]

PARAMS.yaml is the standard ROS 2 params file (``node_name: ros__parameters: {...}``, ``/**`` wildcards and
namespaced keys allowed); it is handed to rclpy as ``--params-file``, so each node gets exactly the parameters a
standalone run with the same file would. The nodes started are those given by ``--nodes``, else those the file
names, else all three.

The nodes' inputs are wired to the conventional names (:data:`CONVENTIONAL_INPUTS`), those rbot-sim publishes
and a tracker or camera driver would: ``/tracker/fiducials`` and the latched ``/tracker/model_fiducials``,
``/camera/depth/points`` and the latched ``/camera/depth/model_points`` (icp_node's model when no ``model_path``
is set), ``/joint_states`` and the latched ``/robot_description``. A remap of your own wins over these (rcl takes
the first rule that matches, and yours come first); it uses rcl's node-prefixed form, e.g.
``--ros-args -r paired_registration_node:~/measured:=/my_tracker/markers``.

The default executor is rclpy's SingleThreadedExecutor: every callback here is short (icp_node registers in its
own worker thread and never holds the executor), and rclpy's MultiThreadedExecutor costs more per callback than
these callbacks do. Measured by replaying the tracker bag (267 PoseArrays at 54 Hz, best-effort sensor QoS) into
paired_registration_node composed alone: single-threaded answered 266 and 267 of 267 in two runs,
``--executor multi`` 63 and 106 (its subscriptions' 5-deep queues overflow while it schedules). With
``--executor multi`` each node keeps its default (mutually exclusive) callback group, so the nodes run in
parallel while each node's callbacks stay serial.
"""
from __future__ import annotations

import argparse
import faulthandler
import pathlib
import signal
import sys
from typing import TYPE_CHECKING

import yaml

from rbot_msgs_py.dds_defaults import apply_shipped_dds
from rbot_msgs_py.node_entry import NodeConfigError

if TYPE_CHECKING:
    from rclpy.node import Node

__all__ = ["NODES", "CONVENTIONAL_INPUTS", "default_remaps", "nodes_in_params_file", "main"]

#: The nodes rbot-bringup composes, in start order.
NODES = ("fk_node", "paired_registration_node", "icp_node")

#: node -> {its input: the conventional topic}: fk_node's ``joint_states`` and ``robot_description`` are already
#: these names (relative, resolved in the root namespace).
CONVENTIONAL_INPUTS = {
    "paired_registration_node": {"~/measured": "/tracker/fiducials", "~/model": "/tracker/model_fiducials"},
    "icp_node": {"~/scan": "/camera/depth/points", "~/model": "/camera/depth/model_points"},
}


def default_remaps() -> list[str]:
    """``--ros-args -r NODE:FROM:=TO ...`` for :data:`CONVENTIONAL_INPUTS`, to follow the user's own rules."""
    out = ["--ros-args"]
    for node, topics in CONVENTIONAL_INPUTS.items():
        for src, dst in topics.items():
            out += ["-r", f"{node}:{src}:={dst}"]
    return out


def nodes_in_params_file(path: pathlib.Path) -> list[str]:
    """The rbot nodes a params file configures by name (``fk_node``, ``/ns/icp_node``), in NODES order."""
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise NodeConfigError(f"cannot read params file {str(path)!r}: {exc}") from None
    if not isinstance(doc, dict):
        raise NodeConfigError(f"params file {str(path)!r} must map node names to 'ros__parameters'")
    named = {str(k).strip("/").split("/")[-1] for k in doc}
    unknown = sorted(n for n in named if n not in NODES and n != "**")
    if unknown:
        raise NodeConfigError(f"params file {str(path)!r} names unknown nodes {unknown}; known: {list(NODES)}")
    return [n for n in NODES if n in named]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rbot-bringup", description=__doc__.split("\n\n")[0])
    ap.add_argument("params", nargs="?", type=pathlib.Path, help="ROS 2 params file (node_name: ros__parameters)")
    ap.add_argument("--nodes", help=f"comma-separated subset of {','.join(NODES)}")
    ap.add_argument("--executor", choices=["single", "multi"], default="single",
                    help="how callbacks are spun (default: single, see the module docstring)")
    ap.add_argument("--threads", type=int, default=None, help="threads of --executor multi (default: CPU count)")
    return ap


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # Ctrl-C while rclpy and the nodes are imported, before run_node handles it
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # launch's own SIGINT follows a terminal's
        return 0


def _main(argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros_args = argv[:i], argv[i:]
    args = _parser().parse_args(argv)
    # A crash in native code (rcl, Fast DDS, a compiled loop) prints every thread's Python stack on stderr, where
    # whoever started us (tools/demo.py, the tests) shows it beside the exit code: a segfault names its place.
    faulthandler.enable()
    apply_shipped_dds()  # rbot's Fast DDS profile unless the user chose theirs (docs/dds.md)
    try:
        if args.nodes:
            names = [n.strip() for n in args.nodes.split(",") if n.strip()]
            bad = [n for n in names if n not in NODES]
            if bad:
                raise NodeConfigError(f"--nodes: unknown {bad}; known: {list(NODES)}")
        elif args.params is not None:
            names = nodes_in_params_file(args.params) or list(NODES)
        else:
            names = list(NODES)
    except NodeConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    rcl_args = ["rbot-bringup", "--ros-args"] + (["--params-file", str(args.params)] if args.params is not None else [])
    rcl_args += ros_args[1:] + default_remaps()
    return _compose(names, rcl_args, args.executor, args.threads)


def _compose(names: list[str], rcl_args: list[str], executor: str, threads: int | None) -> int:
    """Build the named nodes in one process and spin them. rclpy and the nodes are imported here, once the command
    line is good, so that ``--help`` and a usage error pay for neither."""
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

    from rbot_kinematics.nodes.fk_node import FkNode
    from rbot_msgs_py.node_utils import run_node
    from rbot_registration.nodes.icp_node import SCAN_BUFFERS, IcpNode
    from rbot_registration.nodes.paired_registration_node import PairedRegistrationNode

    classes = {"fk_node": FkNode, "paired_registration_node": PairedRegistrationNode, "icp_node": IcpNode}

    def build() -> list[Node]:
        nodes: list[Node] = []
        try:
            for name in names:
                nodes.append(classes[name]())
        except BaseException:
            for node in nodes:
                node.destroy_node()
            raise
        nodes[0].get_logger().info(f"rbot-bringup: {', '.join(names)} composed in one process")
        return nodes

    def make_executor():
        return MultiThreadedExecutor(num_threads=threads) if executor == "multi" else SingleThreadedExecutor()

    return run_node(build, rcl_args, make_executor, reuse_buffers_up_to=SCAN_BUFFERS if "icp_node" in names else 0)


if __name__ == "__main__":
    raise SystemExit(main())
