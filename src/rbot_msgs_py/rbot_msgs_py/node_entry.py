"""A node's console-script entry point, cheap to import: ``-h``/``--help`` is answered from the node module's
docstring, read from its source file, so the help costs the interpreter's start and not rclpy, numpy or a core.

Each package names its nodes' entry points beside the node modules (``rbot_registration/nodes/__init__.py``)::

    icp_node_main = NodeEntry("rbot_registration.nodes.icp_node")   # any other command line runs icp_node.main()

and its setup.py points the console script at that object (``"icp_node = rbot_registration.nodes:icp_node_main"``),
which ``ros2 run`` starts too. The object is not named like the module: once ``rbot_registration.nodes.icp_node`` is
imported, the package's attribute of that name is the module, whatever was there before. A node module run with
``python -m`` answers ``--help`` in :func:`rbot_msgs_py.node_utils.run_node`, through the same :func:`print_help`.

This module imports the standard library only; :class:`NodeConfigError` lives here so that a command line can be
checked (``rbot-bringup``) before rclpy is imported.
"""
from __future__ import annotations

import ast
import importlib
import importlib.util
import os
import signal
import sys
from typing import Sequence

__all__ = ["NodeEntry", "NodeConfigError", "wants_help", "print_help", "module_docstring"]


class NodeConfigError(ValueError):
    """A node cannot start with the parameters it was given (the message names the parameter and value)."""


class NodeEntry:
    """The console script of the node in ``module``: ``--help`` from the module's docstring without importing it,
    else ``module.<function>(args)`` (``args`` None: the process's own ``sys.argv``)."""

    def __init__(self, module: str, function: str = "main") -> None:
        self.module = module
        self.function = function

    def __call__(self, args: list[str] | None = None) -> int:
        if wants_help(args):
            print_help(module_docstring(self.module))
            return 0
        try:
            return getattr(importlib.import_module(self.module), self.function)(args)
        except KeyboardInterrupt:
            # Ctrl-C before the node's own main() handles it (while rclpy, numpy or a core is imported): a clean
            # stop as later, with no traceback, and deaf to the second SIGINT ros2 launch sends after a terminal's.
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            return 0

    def __repr__(self) -> str:
        return f"NodeEntry({self.module!r}, {self.function!r})"


def wants_help(args: Sequence[str] | None = None) -> bool:
    """``-h`` or ``--help`` in ``args`` (else ``sys.argv[1:]``) before any ``--ros-args``: after it, it asks for
    rcl's own help."""
    argv = list(sys.argv[1:] if args is None else args)
    own = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    return "-h" in own or "--help" in own


def module_docstring(module: str) -> str:
    """The docstring of ``module``, parsed from its source without running it (imported only when the installed
    module has no ``.py`` source)."""
    spec = importlib.util.find_spec(module)
    if spec is None:
        raise ModuleNotFoundError(f"no module named {module!r}")
    if spec.origin is None or not spec.origin.endswith(".py"):
        return importlib.import_module(module).__doc__ or ""
    with open(spec.origin, encoding="utf-8") as f:
        return ast.get_docstring(ast.parse(f.read(), spec.origin), clean=False) or ""


def print_help(doc: str) -> None:
    """A node's help on stdout: the usage, the module docstring (topics, parameters), and where the parameters'
    ranges are described."""
    prog = os.path.basename(sys.argv[0]) or "node"
    print(f"usage: {prog} [-h] [--ros-args [-p NAME:=VALUE] [--params-file FILE] [-r FROM:=TO] ...]\n\n"
          f"{doc.strip()}\n\n"
          "Each parameter's description and range: `ros2 param describe <node> <name>` on the running node.")
