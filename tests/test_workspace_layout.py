"""The colcon install tree has what `ros2 run <pkg> <exe>` looks for (the import graph: tests/test_package_graph.py).

`ros2 run` finds a package through the ament index (share/ament_index/resource_index/packages/<pkg> under a
prefix on AMENT_PREFIX_PATH) and runs <prefix>/lib/<pkg>/<exe>. tools/setup.sh runs `colcon build
--symlink-install` in ros2_ws/ (whose src/ links to ../src), so these paths are checked in ros2_ws/install.
"""
from __future__ import annotations

import ast
import os
import pathlib

import defusedxml.ElementTree as ET
import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
INSTALL = REPO / "ros2_ws" / "install"
PACKAGES = sorted(p.parent.name for p in (REPO / "src").glob("rbot_*/package.xml"))
# rbot_geometry (the rigid-body maths) and rbot_msgs_py (the conversions) are libraries: they install no executable.
EXECUTABLE_PACKAGES = [p for p in PACKAGES if p not in ("rbot_geometry", "rbot_msgs_py", "rbot_testing")]  # libraries


def console_scripts(pkg: str) -> list[str]:
    """The console_scripts names declared in src/<pkg>/setup.py (read with ast, not by importing it)."""
    tree = ast.parse((REPO / "src" / pkg / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            entry_points = ast.literal_eval(node.value)
            return [spec.split("=")[0].strip() for spec in entry_points.get("console_scripts", [])]
    return []


@pytest.fixture(scope="module")
def install() -> pathlib.Path:
    if not (INSTALL / "setup.bash").is_file():
        pytest.fail(f"{INSTALL} has no colcon install tree; run `make setup` (tools/setup.sh) first")
    return INSTALL


def test_workspace_src_is_the_repo_src():
    assert (REPO / "ros2_ws" / "src").resolve() == (REPO / "src").resolve()


@pytest.mark.parametrize("pkg", EXECUTABLE_PACKAGES)
def test_ros2_run_finds_every_executable(install, pkg):
    scripts = console_scripts(pkg)
    assert scripts, f"{pkg}/setup.py declares no console_scripts"
    for exe in scripts:
        path = install / pkg / "lib" / pkg / exe
        assert path.is_file(), f"ros2 run {pkg} {exe} would not find {path}"
        assert os.access(path, os.X_OK), f"{path} is not executable"
        text = path.read_text()
        shebang = text.splitlines()[0]
        assert shebang.startswith("#!") and pathlib.Path(shebang[2:].split()[0]).exists(), shebang
        assert f"'{exe}'" in text, f"{path} is not the entry-point wrapper for {exe}"


@pytest.mark.parametrize("pkg", PACKAGES)
def test_ament_index_and_package_xml(install, pkg):
    marker = install / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg
    assert marker.exists(), f"{pkg} is not registered in the ament index ({marker})"
    xml_path = install / pkg / "share" / pkg / "package.xml"
    assert xml_path.is_file()
    root = ET.parse(str(xml_path)).getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == pkg
    exec_depends = [e.text for e in root.findall("exec_depend")]
    assert exec_depends and all(exec_depends), f"{pkg}/package.xml lists no exec_depend"
    assert root.find("export/build_type").text == "ament_python"


def _declared_rbot_depends(pkg: str) -> set[str]:
    root = ET.parse(str(REPO / "src" / pkg / "package.xml")).getroot()
    return {e.text.strip() for tag in ("depend", "exec_depend") for e in root.findall(tag)
            if e.text and e.text.strip().startswith("rbot_")}


def test_colcon_built_each_package_after_what_it_declares(install):
    """colcon orders the build by package.xml alone: in setup's build log every package starts only after each
    rbot package it declares has finished (none is left out of package.xml: tests/test_package_graph.py)."""
    log = (REPO / "ros2_ws.build.log").read_text().splitlines()
    started = {ln.split()[2]: i for i, ln in enumerate(log) if ln.startswith("Starting >>> ")}
    finished = {ln.split()[2]: i for i, ln in enumerate(log) if ln.startswith("Finished <<< ")}
    assert set(started) == set(PACKAGES) == set(finished), (sorted(started), PACKAGES)
    early = [f"{pkg} started before {dep} finished" for pkg in PACKAGES for dep in _declared_rbot_depends(pkg)
             if started[pkg] < finished[dep]]
    assert not early, early
