"""The package graph: imports point one way, and every import a package makes is declared.

Read from the source with ``ast`` (nothing is imported), so a lazy import inside a function counts as much as one at
the top of a module. The graph is drawn between *units*: a core package splits into its core (every module outside
``nodes/`` and ``cli.py``) and its app side (``nodes/``, ``cli.py``); rbot_msgs_py's ROS-free file readers
(``files``, ``csv_points``, ``data``) are a unit of their own; every other package is one unit. The allowed arrows,
written once:

    nodes -> cores -> numpy
    rbot_geometry, rbot_msgs_py:files                 import no other rbot unit (the bottom)
    rbot_kinematics:core                              -> rbot_geometry
    rbot_registration:core, rbot_calibration:core     -> rbot_geometry (+ rbot_msgs_py:files, to read scans)
    rbot_msgs_py (the message conversions)            -> rbot_geometry (the one rigid-body verb set)
    <pkg>:app (nodes, CLIs)                           -> its own core, rbot_geometry, rbot_msgs_py
    rbot_calibration:app                              -> also rbot_registration:core, rbot_kinematics:core,
                                                         rbot_bag (samples and robot models in bags)
    rbot_bag                                          -> rbot_msgs_py
    rbot_sim                                          -> rbot_msgs_py, rbot_geometry, rbot_kinematics:core
    rbot_bringup                                      -> everything

A core imports no ROS package (rclpy, messages, interfaces), and only rbot_bringup imports another package's nodes.

Declared: each ``rbot_*`` package a package imports is an ``exec_depend`` in its package.xml and in its setup.py
``install_requires``; each ROS package it imports is an ``exec_depend``; each other third-party import is in
``install_requires`` (by its distribution name) and in package.xml as its rosdep key, or, when rosdep has none,
named in a package.xml comment ``<!-- pip-only (no rosdep key): NAME ... -->``, with no exception. The declared
package graph has no cycle, because colcon refuses to order one ("Unable to order packages topologically").

Inside a package the modules import one way too: the graph of which module imports which (relative imports
resolved, lazy ones included) has no cycle, in ``src/`` and in ``benchmarks/`` and ``tools/``.
"""
from __future__ import annotations

import ast
import importlib.metadata
import pathlib
import re
import sys
from dataclasses import dataclass

import defusedxml.ElementTree as ET
import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent
SRC = REPO / "src"

#: Packages that split into a core and an app side.
CORE_PACKAGES = {"rbot_kinematics", "rbot_registration", "rbot_calibration"}
#: App-side modules of a core package besides nodes/ and cli.py, each with its reason.
APP_MODULES = {
    "rbot_calibration.bag_samples": "decodes the samples' ROS messages out of a bag for rbot-handeye",
}
#: rbot_msgs_py's file <-> numpy readers: no ROS import (checked), so a core may read scans through them.
ROS_FREE_CONVERSIONS = {"rbot_msgs_py.files", "rbot_msgs_py.file_checks", "rbot_msgs_py.csv_points",
                        "rbot_msgs_py.data"}
_APP = {"rbot_geometry", "rbot_msgs_py", "rbot_msgs_py:files"}
#: unit -> the other units it may import (a unit may always import itself).
ALLOWED = {
    "rbot_geometry": set(),
    "rbot_msgs_py:files": set(),
    "rbot_msgs_py": {"rbot_msgs_py:files", "rbot_geometry"},
    "rbot_kinematics:core": {"rbot_geometry"},
    "rbot_kinematics:app": {"rbot_kinematics:core"} | _APP,
    "rbot_registration:core": {"rbot_geometry", "rbot_msgs_py:files"},
    "rbot_registration:app": {"rbot_registration:core"} | _APP,
    "rbot_calibration:core": {"rbot_geometry", "rbot_msgs_py:files"},
    "rbot_calibration:app": {"rbot_calibration:core", "rbot_registration:core", "rbot_kinematics:core",
                             "rbot_bag"} | _APP,
    "rbot_bag": {"rbot_msgs_py", "rbot_msgs_py:files"},
    "rbot_sim": {"rbot_msgs_py", "rbot_msgs_py:files", "rbot_kinematics:core", "rbot_geometry"},
}
ALLOWED["rbot_bringup"] = set(ALLOWED)
#: The test kit, for tests and examples only: no package imports it (rbot_bringup's "everything" was taken before).
ALLOWED["rbot_testing"] = {"rbot_bag", "rbot_msgs_py", "rbot_msgs_py:files", "rbot_geometry"}
#: ROS Python packages that are not named *_msgs / *_srvs / *_interfaces.
ROS_MODULES = {"rclpy", "rosidl_runtime_py", "tf2_ros", "tf2_py", "message_filters", "launch", "launch_ros",
               "ament_index_python", "rosbag2_py", "rpyutils"}
#: Third-party imports with a rosdep key (ros/rosdistro rosdep/python.yaml); "*-pip" keys install with pip.
ROSDEP_KEYS = {
    "numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml", "defusedxml": "python3-defusedxml",
    "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm", "numba": "python3-numba",
    "ruamel": "python3-ruamel.yaml", "trimesh": "python3-trimesh-pip", "plyfile": "python3-plyfile-pip",
    "rosbags": "python3-rosbags-pip",
    "pytest": "python3-pytest",
}
#: Imports that are standard library on a newer Python than the oldest we run on (guarded by a fallback).
NEWER_STDLIB = {"compression"}  # Python 3.14's compression.zstd; older ones import backports.zstd instead


def is_ros(module: str) -> bool:
    top = module.split(".")[0]
    return top in ROS_MODULES or top.endswith(("_msgs", "_srvs", "_interfaces"))


@dataclass(frozen=True)
class Import:
    path: pathlib.Path  # the importing file
    module: str  # the full dotted name imported (for `from a.b import c`: a.b, and a.b.c when that is a module)
    line: int


def imports_of(path: pathlib.Path) -> list[Import]:
    """Every absolute import in ``path``, module level or not, plus ``import_module("x")`` / ``__import__("x")``.
    ``from a import b`` gives ``a.b`` (which :func:`unit_of` reads as module ``a.b`` if there is one, else ``a``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [Import(path, a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out += [Import(path, node.module if a.name == "*" else f"{node.module}.{a.name}", node.lineno)
                    for a in node.names]
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", ""))
              in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant)):
            out.append(Import(path, str(node.args[0].value), node.lineno))
    return out


def packages(src: pathlib.Path) -> list[str]:
    return sorted(p.name for p in src.glob("rbot_*") if (p / "package.xml").is_file())


def modules(src: pathlib.Path, pkg: str) -> list[pathlib.Path]:
    return sorted((src / pkg / pkg).rglob("*.py"))


def dotted(src: pathlib.Path, path: pathlib.Path) -> str:
    """``src/rbot_x/rbot_x/a/b.py`` -> ``rbot_x.a.b`` (a package's ``__init__.py`` is the package)."""
    rel = path.relative_to(src).with_suffix("")
    parts = rel.parts[1:-1] if rel.name == "__init__" else rel.parts[1:]
    return ".".join(parts)


def _module_name(src: pathlib.Path, name: str) -> str:
    """The longest prefix of the dotted ``name`` that is a module or package in ``src``."""
    parts = name.split(".")
    for n in range(len(parts), 1, -1):
        base = src.joinpath(parts[0], *parts[:n])
        if base.with_suffix(".py").is_file() or (base / "__init__.py").is_file():
            return ".".join(parts[:n])
    return parts[0]


def _within(module: str, prefixes) -> bool:
    return any(module == m or module.startswith(m + ".") for m in prefixes)


def unit_of(src: pathlib.Path, name: str) -> str | None:
    """The unit of module ``name`` (None outside our packages)."""
    top = name.split(".")[0]
    if not top.startswith("rbot_"):
        return None
    module = _module_name(src, name)
    if top in CORE_PACKAGES:
        app = module.split(".")[1:2] in (["nodes"], ["cli"]) or _within(module, APP_MODULES)
        return f"{top}:{'app' if app else 'core'}"
    if _within(module, ROS_FREE_CONVERSIONS):
        return "rbot_msgs_py:files"
    return top


def arrow_violations(src: pathlib.Path, allowed: dict[str, set[str]]) -> list[str]:
    """Every import in ``src/rbot_*/rbot_*`` that the allowed graph forbids, one readable line per place and rule."""
    bad: dict[tuple[str, str], str] = {}
    for pkg in packages(src):
        for path in modules(src, pkg):
            unit = unit_of(src, dotted(src, path))
            if unit not in allowed:
                bad[(unit, "graph")] = (f"{unit} ({path.relative_to(src)}) is not in the allowed graph "
                                        "(tests/test_package_graph.py ALLOWED): say what it may import")
                continue
            ros_free = unit.endswith(":core") or unit in ("rbot_msgs_py:files", "rbot_geometry")
            for imp in imports_of(path):
                where, target = f"{path.relative_to(src)}:{imp.line}", unit_of(src, imp.module)
                if target is not None and target != unit and target not in allowed[unit]:
                    may = ", ".join(sorted(allowed[unit])) or "no other rbot unit"
                    bad.setdefault((where, "arrow"), f"{where}: {unit} imports {_module_name(src, imp.module)} "
                                                     f"({target}); {unit} may import: {may}")
                if ros_free and is_ros(imp.module):
                    bad.setdefault((where, "ros"), f"{where}: {unit} imports {imp.module}; it must stay free of ROS "
                                                   "(numpy/scipy only)")
    return list(bad.values())


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The cycles of a directed graph (each found once from its first node, depth first)."""
    found, state = [], {}

    def visit(node: str, stack: list[str]) -> None:
        state[node] = "open"
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                found.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    return found


def imported_packages(src: pathlib.Path, pkg: str) -> dict[str, Import]:
    """Top-level module -> one place that imports it, for every import of package ``pkg`` (its own excluded)."""
    out: dict[str, Import] = {}
    for path in modules(src, pkg):
        for imp in imports_of(path):
            top = imp.module.split(".")[0]
            if top != pkg and top not in sys.stdlib_module_names and top not in NEWER_STDLIB and top != "setuptools":
                out.setdefault(top, imp)
    return out


def _longest_known(name: str, known: set[str]) -> str | None:
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in known:
            return ".".join(parts[:n])
    return None


def module_edges(path: pathlib.Path, name: str, known: set[str]) -> set[str]:
    """The modules in ``known`` that module ``name`` (file ``path``) imports: absolute and relative imports, at the
    top or inside a function. ``from a import b`` is an edge to module ``a.b`` when that is a module, else to ``a``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[:len(package.split(".")) - node.level + 1] if package else []
                base = ".".join(up + ([base] if base else []))
            targets = [f"{base}.{a.name}" if base else a.name for a in node.names]
        else:
            continue
        out |= {m for m in (_longest_known(x, known) for x in targets) if m is not None and m != name}
    return out


def module_graph(files: dict[str, pathlib.Path]) -> dict[str, set[str]]:
    """module name -> the modules of the same set it imports."""
    return {name: module_edges(path, name, set(files)) for name, path in files.items()}


def package_modules(src: pathlib.Path, pkg: str) -> dict[str, pathlib.Path]:
    return {dotted(src, path): path for path in modules(src, pkg)}


def folder_modules(folder: pathlib.Path) -> dict[str, pathlib.Path]:
    """A folder of scripts that import each other by bare name (``benchmarks/``, ``tools/``)."""
    return {path.stem: path for path in sorted(folder.glob("*.py"))}


# --- the arrows --------------------------------------------------------------------------------------------------

def test_the_allowed_graph_is_acyclic():
    graph = {unit: targets - {unit} for unit, targets in ALLOWED.items()}
    assert not cycles(graph), f"the allowed graph has cycles {cycles(graph)}"


def test_no_back_pointing_import():
    bad = arrow_violations(SRC, ALLOWED)
    assert not bad, "imports against the package graph:\n" + "\n".join(bad)


def _plant(src: pathlib.Path, pkg: str, rel: str, code: str) -> None:
    path = src / pkg / pkg / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    (src / pkg / "package.xml").write_text("<package format='3'/>")
    path.write_text(code)


@pytest.mark.parametrize("pkg,rel,code,expect", [
    ("rbot_geometry", "so3.py", "def f():\n    from rbot_msgs_py import geometry\n", "rbot_geometry imports"),
    ("rbot_geometry", "so3.py", "import rclpy\n", "free of ROS"),
    ("rbot_geometry", "se3.py", "from rbot_kinematics.poe import fk_all\n", "rbot_geometry imports"),
    ("rbot_kinematics", "poe.py", "from rbot_msgs_py import geometry\n", "rbot_kinematics:core imports"),
    ("rbot_kinematics", "model.py", "from sensor_msgs.msg import JointState\n", "free of ROS"),
    ("rbot_registration", "icp.py", "from rbot_msgs_py.geometry import pose_to_matrix\n",
     "imports rbot_msgs_py.geometry (rbot_msgs_py)"),
    ("rbot_registration", "nodes/bringup.py", "import importlib\nimportlib.import_module('rbot_kinematics.nodes')\n",
     "(rbot_kinematics:app)"),
    ("rbot_msgs_py", "files.py", "import rbot_msgs_py.geometry\n", "rbot_msgs_py:files imports"),
    ("rbot_bag", "player.py", "from rbot_sim import sim_node\n", "rbot_bag may import: rbot_msgs_py,"),
])
def test_a_planted_back_pointing_import_is_caught(tmp_path, pkg, rel, code, expect):
    """The checker on a small tree of our own: clean, it passes; with one bad import, it names the file and line."""
    _plant(tmp_path, "rbot_kinematics", "nodes/__init__.py", "")
    _plant(tmp_path, "rbot_kinematics", "nodes/fk_node.py", "from rbot_msgs_py.joint_state import x\n")
    _plant(tmp_path, "rbot_msgs_py", "files.py", "import numpy\n")
    _plant(tmp_path, "rbot_msgs_py", "geometry.py", "from rbot_geometry import so3\nfrom rbot_msgs_py import files\n")
    _plant(tmp_path, "rbot_registration", "models.py", "def f():\n    from rbot_msgs_py.files import read_points\n")
    _plant(tmp_path, "rbot_geometry", "so3.py", "import numpy as np\n")
    _plant(tmp_path, "rbot_kinematics", "poe.py", "from rbot_geometry import so3\n")
    assert arrow_violations(tmp_path, ALLOWED) == []
    _plant(tmp_path, pkg, rel, code)
    bad = arrow_violations(tmp_path, ALLOWED)
    assert len(bad) == 1 and f"{pkg}/{pkg}/{rel}:" in bad[0] and expect in bad[0], bad


def test_a_cycle_is_found():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


# --- what each package declares ----------------------------------------------------------------------------------

def _package_xml(pkg: str) -> tuple[set[str], set[str]]:
    """(exec_depend and depend keys, the names in comments that say ``pip-only``) of src/<pkg>/package.xml."""
    text = (SRC / pkg / "package.xml").read_text()
    root = ET.fromstring(text)
    deps = {e.text.strip() for tag in ("exec_depend", "depend") for e in root.findall(tag) if e.text}
    pip_only = {_norm(w) for c in re.findall(r"<!--(.*?)-->", text, flags=re.S) if "pip-only" in c
                for w in re.findall(r"[A-Za-z0-9_.-]+", c.split("pip-only", 1)[1])}
    return deps, pip_only


def _install_requires(pkg: str) -> set[str]:
    tree = ast.parse((SRC / pkg / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "install_requires":
            return {_norm(r) for r in ast.literal_eval(node.value)}
    return set()


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", re.split(r"[<>=!~; \[]", name, maxsplit=1)[0]).lower()


_DISTRIBUTIONS = importlib.metadata.packages_distributions()


def _distribution(module: str) -> str:
    """The pip distribution that provides ``module`` in this environment (its first, normalised)."""
    dists = _DISTRIBUTIONS.get(module)
    if not dists:
        pytest.fail(f"no installed distribution provides {module!r}; install it (requirements.txt)")
    return _norm(dists[0])


@pytest.mark.parametrize("pkg", packages(SRC))
def test_every_import_is_declared(pkg):
    deps, pip_only = _package_xml(pkg)
    requires = _install_requires(pkg)
    missing = []
    for top, imp in sorted(imported_packages(SRC, pkg).items()):
        at = f"{imp.path.relative_to(REPO)}:{imp.line}"
        if top.startswith("rbot_"):
            if top not in deps:
                missing.append(f"package.xml: <exec_depend>{top}</exec_depend> ({at})")
            if _norm(top) not in requires:
                missing.append(f"setup.py install_requires: {top!r} ({at})")
        elif is_ros(top):
            if top not in deps:
                missing.append(f"package.xml: <exec_depend>{top}</exec_depend> ({at})")
        else:
            dist = _distribution(top)
            if dist not in requires:
                missing.append(f"setup.py install_requires: {dist!r} ({at})")
            key = ROSDEP_KEYS.get(top)
            if key is not None and key not in deps:
                missing.append(f"package.xml: <exec_depend>{key}</exec_depend> ({at})")
            if key is None and dist not in pip_only:
                missing.append(f"package.xml: {dist} in a comment '<!-- pip-only (no rosdep key): ... -->' ({at})")
    assert not missing, f"{pkg} imports what it does not declare:\n" + "\n".join(missing)


def _declared_graph() -> dict[str, set[str]]:
    return {pkg: {d for d in _package_xml(pkg)[0] if d.startswith("rbot_")} for pkg in packages(SRC)}


def test_the_declared_package_graph_is_acyclic():
    """colcon orders the packages by their package.xml: a cycle there stops ``colcon build``."""
    graph = _declared_graph()
    assert not cycles(graph), f"package.xml dependencies form cycles {cycles(graph)}"


# --- modules inside a package ------------------------------------------------------------------------------------

@pytest.mark.parametrize("pkg", packages(SRC))
def test_no_module_circle_inside_a_package(pkg):
    graph = module_graph(package_modules(SRC, pkg))
    assert not cycles(graph), f"{pkg}: modules import each other in a circle: {cycles(graph)}; split or merge them"


@pytest.mark.parametrize("folder", ["benchmarks", "tools", "tests"])
def test_no_module_circle_among_scripts(folder):
    graph = module_graph(folder_modules(REPO / folder))
    assert not cycles(graph), f"{folder}/: scripts import each other in a circle: {cycles(graph)}"


@pytest.mark.parametrize("a_code,b_code", [
    ("from rbot_x import b\n", "def f():\n    from rbot_x.a import g\n"),  # absolute, one lazy
    ("from . import b\n", "from .a import g\n"),                           # relative
    ("from .sub.c import h\n", "x = 1\n"),                                 # a -> sub.c -> b -> a
])
def test_a_planted_module_circle_is_caught(tmp_path, a_code, b_code):
    pkg = tmp_path / "rbot_x" / "rbot_x"
    (pkg / "sub").mkdir(parents=True)
    (tmp_path / "rbot_x" / "package.xml").write_text("<package format='3'/>")
    for rel, code in {"__init__.py": "", "sub/__init__.py": "", "a.py": "import numpy\n", "b.py": "x = 1\n",
                      "sub/c.py": "from ..b import x\n"}.items():
        (pkg / rel).write_text(code)
    assert cycles(module_graph(package_modules(tmp_path, "rbot_x"))) == []
    (pkg / "a.py").write_text(a_code)
    (pkg / "b.py").write_text(b_code if "sub" not in a_code else "from rbot_x.a import g\n")
    found = cycles(module_graph(package_modules(tmp_path, "rbot_x")))
    assert found and "rbot_x.a" in found[0] and "rbot_x.b" in found[0], found
