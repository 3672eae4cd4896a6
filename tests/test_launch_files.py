"""The launch files and params files name only things that exist, checked statically, without ``launch``, so that
this runs wherever the tests do; tests/launch/test_ros2_launch.py launches each of them for real with ``ros2 launch``
(where the ROS tools are installed).

Each ``src/<pkg>/launch/*.launch.py`` is parsed (ast), never run. Every ``Node(package=..., executable=...)`` must
name a package of this repository and one of its setup.py console_scripts; every key of a parameter dict must be a
parameter that executable's node declares; every ``LaunchConfiguration`` must be declared by a
``DeclareLaunchArgument``; every ``[FindPackageShare(pkg), "config", file]`` must exist. Every params file
(``src/<pkg>/config/*.yaml``) must name known nodes and their declared parameters. A node's declared parameters
are read from its module's source, and that of the rbot modules it imports: the first argument of each
``.declare(...)`` / ``.declare_parameter(...)`` call (string literals only). The checker is shown to fail on a
misspelt executable, package, parameter and launch argument.
"""
from __future__ import annotations

import ast
import functools
import importlib
import pathlib
import re

import pytest
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGES = sorted(p.parent.name for p in SRC.glob("*/package.xml"))


@functools.lru_cache(maxsize=None)
def console_scripts(pkg: str) -> dict[str, str]:
    """executable -> 'module:function' from ``src/<pkg>/setup.py``'s entry_points (ast, not run)."""
    tree = ast.parse((SRC / pkg / "setup.py").read_text())
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for k, v in zip(node.keys, node.values):
                if isinstance(k, ast.Constant) and k.value == "console_scripts" and isinstance(v, ast.List):
                    for e in v.elts:
                        name, target = (s.strip() for s in e.value.split("=", 1))
                        out[name] = target
    return out


def node_module(target: str) -> str:
    """The module a console script ``module:attr`` runs: the one a node's ``NodeEntry`` names (its entry point sits
    beside the node modules, rbot_msgs_py.node_entry), else ``module`` itself. Imports the entry's module only."""
    module, attr = target.split(":")
    return getattr(getattr(importlib.import_module(module), attr), "module", module)


def _module_file(module: str) -> pathlib.Path | None:
    top = module.split(".")[0]
    path = SRC / top / (module.replace(".", "/") + ".py")
    return path if path.is_file() else None


def _declared_in(path: pathlib.Path) -> tuple[set[str], set[str]]:
    """(parameters declared by string literal, node names given to super().__init__) in one module."""
    params, names = set(), set()
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Attribute) or not node.args:
            continue
        first = node.args[0]
        if not (isinstance(first, ast.Constant) and isinstance(first.value, str)):
            continue
        if node.func.attr in ("declare", "declare_parameter"):
            params.add(first.value)
        elif node.func.attr == "__init__" and isinstance(node.func.value, ast.Call):  # super().__init__("name")
            names.add(first.value)
    return params, names


def _rbot_imports(path: pathlib.Path) -> list[pathlib.Path]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("rbot_"):
            f = _module_file(node.module)
            if f is not None:
                out.append(f)
    return out


@functools.lru_cache(maxsize=None)
def node_of(target: str) -> tuple[set[str], set[str]]:
    """(declared parameters, node names) of the module a console script runs, plus the rbot modules it imports."""
    path = _module_file(node_module(target))
    if path is None:
        return set(), set()
    params, names = _declared_in(path)
    for dep in _rbot_imports(path):
        dep_params, _ = _declared_in(dep)
        params |= dep_params
    return params, names


def _node_executables() -> dict[tuple[str, str], set[str]]:
    """(package, executable) -> declared parameters, for the executables that run a ROS node."""
    out = {}
    for pkg in PACKAGES:
        for exe, target in console_scripts(pkg).items():
            params, names = node_of(target)
            if names:
                out[(pkg, exe)] = params
    return out


def _kw(call: ast.Call, name: str):
    return next((k.value for k in call.keywords if k.arg == name), None)


def _call_name(call: ast.Call) -> str:
    f = call.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""


def _str_args(tree: ast.AST, func: str) -> list[str]:
    return [c.args[0].value for c in ast.walk(tree) if isinstance(c, ast.Call) and _call_name(c) == func
            and c.args and isinstance(c.args[0], ast.Constant)]


def launch_problems(path: pathlib.Path) -> list[str]:
    """Everything a launch file names that does not exist (empty when it is sound)."""
    tree = ast.parse(path.read_text())
    problems = []
    if not any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body):
        problems.append("no generate_launch_description()")
    declared_args = set(_str_args(tree, "DeclareLaunchArgument"))
    for name in _str_args(tree, "LaunchConfiguration"):
        if name not in declared_args:
            problems.append(f"launch argument {name!r} is used but not declared")
    for pkg in _str_args(tree, "FindPackageShare"):
        if pkg not in PACKAGES:
            problems.append(f"FindPackageShare names unknown package {pkg!r}")
    for lst in (n for n in ast.walk(tree) if isinstance(n, ast.List) and n.elts):
        head = lst.elts[0]
        if isinstance(head, ast.Call) and _call_name(head) == "FindPackageShare" and head.args:
            parts = [e.value for e in lst.elts[1:] if isinstance(e, ast.Constant)]
            if len(parts) == len(lst.elts) - 1 and not (SRC / head.args[0].value).joinpath(*parts).exists():
                problems.append(f"{head.args[0].value}/{'/'.join(parts)} does not exist in the source tree")
    nodes = _node_executables()
    for call in (n for n in ast.walk(tree) if isinstance(n, ast.Call) and _call_name(n) == "Node"):
        pkg, exe = (getattr(_kw(call, k), "value", None) for k in ("package", "executable"))
        if pkg not in PACKAGES:
            problems.append(f"Node names unknown package {pkg!r}")
            continue
        if exe not in console_scripts(pkg):
            problems.append(f"Node names executable {exe!r}, not a console script of {pkg}")
            continue
        declared = nodes.get((pkg, exe), set())
        params = _kw(call, "parameters")
        for d in (e for e in getattr(params, "elts", []) if isinstance(e, ast.Dict)):
            for k in d.keys:
                if isinstance(k, ast.Constant) and k.value not in declared:
                    problems.append(f"{pkg}/{exe} declares no parameter {k.value!r}")
    return problems


def params_file_problems(path: pathlib.Path) -> list[str]:
    """Node names and parameters of a ROS 2 params file that no rbot node declares."""
    by_name: dict[str, set[str]] = {}
    for pkg in PACKAGES:
        for target in console_scripts(pkg).values():
            params, names = node_of(target)
            for n in names:
                by_name.setdefault(n, set()).update(params)
    doc = yaml.safe_load(path.read_text()) or {}
    problems = []
    for key, body in doc.items():
        node = str(key).strip("/").split("/")[-1]
        if node == "**":
            continue
        if node not in by_name:
            problems.append(f"unknown node {node!r}")
            continue
        for param in (body or {}).get("ros__parameters", {}):
            if param not in by_name[node]:
                problems.append(f"{node} declares no parameter {param!r}")
    return problems


LAUNCH_FILES = sorted(SRC.glob("*/launch/*.launch.py"))
PARAMS_FILES = sorted(SRC.glob("*/config/*.yaml"))


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: f"{p.parents[1].name}/{p.name}")
def test_launch_file_names_only_what_exists(path):
    assert launch_problems(path) == []


@pytest.mark.parametrize("path", PARAMS_FILES, ids=lambda p: f"{p.parents[1].name}/{p.name}")
def test_params_file_names_only_declared_parameters(path):
    assert params_file_problems(path) == []


def test_every_node_executable_has_a_launch_file_in_its_package():
    nodes = _node_executables()
    assert {("rbot_kinematics", "fk_node"), ("rbot_registration", "icp_node"),
            ("rbot_registration", "paired_registration_node"), ("rbot_sim", "rbot-sim")} <= set(nodes)
    launched = set()
    for path in LAUNCH_FILES:
        for call in (n for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Call)
                     and _call_name(n) == "Node"):
            launched.add((path.parents[1].name, getattr(_kw(call, "executable"), "value", None)))
    assert set(nodes) <= launched, sorted(set(nodes) - launched)
    assert any(p.name == "bringup.launch.py" for p in LAUNCH_FILES)  # the composed bringup


def test_parameter_extraction_sees_the_shared_tf_output():
    params, names = node_of(console_scripts("rbot_registration")["icp_node"])
    assert names == {"icp_node"}
    assert {"publish_tf", "invert_tf", "base_frame", "max_correspondence_distance", "model_path"} <= params


def test_launch_files_are_installed_to_share():
    for pkg in {p.parents[1].name for p in LAUNCH_FILES}:
        setup = (SRC / pkg / "setup.py").read_text()
        assert re.search(r'"share/" \+ package_name \+ "/launch", glob\("launch/\*\.launch\.py"\)', setup), pkg
        xml = (SRC / pkg / "package.xml").read_text()
        for dep in ("launch", "launch_ros", "ros2launch"):
            assert f"<exec_depend>{dep}</exec_depend>" in xml, (pkg, dep)


MISSPELT = '''
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("publish_tf", default_value="false"),
        Node(package="rbot_registration", executable="icp_node",
             parameters=[PathJoinSubstitution([FindPackageShare("rbot_registration"), "config", "icp.yaml"]),
                         {"publish_tf": LaunchConfiguration("publish_tff"), "max_corespondence_distance": 0.1}]),
        Node(package="rbot_registration", executable="icp-node"),
        Node(package="rbot_registation", executable="icp_node"),
    ])
'''


def test_the_checker_fails_on_misspelt_names(tmp_path):
    path = tmp_path / "bad.launch.py"
    path.write_text(MISSPELT)
    problems = launch_problems(path)
    expected = ["launch argument 'publish_tff' is used but not declared",
                "rbot_registration/config/icp.yaml does not exist in the source tree",
                "rbot_registration/icp_node declares no parameter 'max_corespondence_distance'",
                "Node names executable 'icp-node', not a console script of rbot_registration",
                "Node names unknown package 'rbot_registation'"]
    assert sorted(problems) == sorted(expected), problems
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("icp_node:\n  ros__parameters:\n    publish_tf: true\n    max_iteration: 3\n"
                        "icp_nod:\n  ros__parameters: {}\n")
    assert sorted(params_file_problems(bad_yaml)) == ["icp_node declares no parameter 'max_iteration'",
                                                      "unknown node 'icp_nod'"]
