"""docker/Dockerfile has what a ROS engineer would ship. Docker is not available here, so the image is never
built by these tests: each property is checked in the Dockerfile's text (and its entrypoint and pip list)."""
from __future__ import annotations

import re
import subprocess

import pytest
from colcon_package_tests import REPO

DOCKER = REPO / "docker"
TEXT = (DOCKER / "Dockerfile").read_text()
LINES = [ln for ln in re.sub(r"\\\n", " ", TEXT).splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
STAGES = [i for i, ln in enumerate(LINES) if ln.startswith("FROM ")]
RUNTIME = LINES[STAGES[-1]:]
ARGS = dict(re.findall(r"^ARG (\w+)=(\S+)$", "\n".join(LINES[:STAGES[0]]), re.M))


def _pins(path) -> dict[str, str]:
    out = {}
    for ln in path.read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.\-]+)==(\S+)$", ln.strip())
        if m:
            out[m.group(1).lower()] = m.group(2)
    return out


def _image(ref: str) -> str:
    m = re.fullmatch(r"\$\{(\w+)\}", ref)
    return ARGS[m.group(1)] if m else ref


def test_a_build_stage_and_a_runtime_stage_from_pinned_bases():
    froms = [LINES[i].split() for i in STAGES]
    assert [f[-1] for f in froms] == ["build", "runtime"] and all(f[-2] == "AS" for f in froms), froms
    for f in froms:
        image = _image(f[1])
        # distribution, variant and Ubuntu release in the tag: never a floating ros:jazzy or :latest
        assert re.fullmatch(r"ros:jazzy-ros-(core|base)-noble(@sha256:[0-9a-f]{64})?", image), image
    assert _image(froms[1][1]).startswith("ros:jazzy-ros-core"), "the runtime stage starts from ros-core"


def test_rosdep_installs_the_declared_dependencies():
    build = " ".join(LINES[STAGES[0]:STAGES[1]])
    assert "rosdep update" in build
    assert re.search(r"rosdep install --from-paths src --ignore-src -y", build)
    assert re.search(r"--dependency-types exec", build), "the runtime gets the exec dependencies only"
    assert "COPY src/ src/" in build and not re.search(r"^COPY \. ", TEXT, re.M), "only the packages are built"
    assert "build_interfaces" not in TEXT and "tools/setup.sh" not in TEXT, "system tf2_msgs, system numpy"


@pytest.mark.parametrize("forbidden", [r"build-essential", r"\bg\+\+", r"\bgcc\b", r"\bclang\b", r"colcon build",
                                       r"rosdep install", r"pip install", r"python3-pip", r"pytest",
                                       r"hypothesis", r"requirements-test"])
def test_the_runtime_stage_has_no_compilers_caches_or_test_peers(forbidden):
    assert not re.search(forbidden, "\n".join(RUNTIME)), forbidden


def test_pip_never_caches_and_never_brings_numpy():
    for ln in LINES:
        if "pip install" in ln:
            assert "--no-cache-dir" in ln, ln
            assert "--constraint" in ln, "numpy pinned to the system's version"
    assert "--system-site-packages" in TEXT, "the venv must see the system numpy"
    assert "import numpy; print('numpy==' + numpy.__version__)" in TEXT
    assert re.search(r"! ls -d /opt/rbot/pip/lib/python3\*/site-packages/numpy", TEXT), "the build checks it"
    pins = _pins(DOCKER / "requirements-pip.txt")
    assert "numpy" not in pins and pins, pins
    runtime_pins = _pins(REPO / "requirements.txt")
    assert {k: v for k, v in pins.items() if runtime_pins.get(k, v) != v} == {}, "same pins as requirements.txt"
    test_only = set(_pins(REPO / "requirements-test.txt")) - set(runtime_pins)
    assert not set(pins) & test_only, "no test peers in the image"


def test_every_pip_only_dependency_of_the_packages_is_in_the_pip_list():
    pins = set(_pins(DOCKER / "requirements-pip.txt"))
    wanted = set()
    for xml in (REPO / "src").glob("*/package.xml"):
        text = xml.read_text()
        wanted |= {m.lower() for m in re.findall(r"<exec_depend>python3-([\w.\-]+?)-pip</exec_depend>", text)}
        for line in re.findall(r"<!-- pip-only \(no rosdep key\): ([^>]*) -->", text):
            wanted |= {w.lower() for w in line.split()}
        wanted |= {m.lower() for m in re.findall(r"<!-- not in rosdep: ([\w.\-]+) \(pip\) -->", text)}
    assert wanted and wanted <= pins, sorted(wanted - pins)


def test_a_non_root_user_runs_the_image():
    users = [ln.split()[1] for ln in RUNTIME if ln.startswith("USER ")]
    assert users and users[-1] not in ("root", "0"), users
    assert any(ln.startswith("RUN useradd") for ln in RUNTIME)


def test_the_entrypoint_sources_ros_and_the_overlay():
    assert re.search(r'^ENTRYPOINT \["/opt/rbot/entrypoint.sh"\]$', "\n".join(RUNTIME), re.M)
    script = (DOCKER / "entrypoint.sh").read_text()
    assert re.search(r'^source "/opt/ros/\$\{ROS_DISTRO:-jazzy\}/setup.bash"$', script, re.M)
    assert re.search(r"^source /opt/rbot/install/setup.bash$", script, re.M)
    assert script.rstrip().endswith('exec "$@"'), "docker run IMAGE ros2 run ... runs the given command"
    assert "bashrc" not in TEXT.replace("never read .bashrc", "")
    assert (DOCKER / "entrypoint.sh").stat().st_mode & 0o111, "executable"
    subprocess.run(["bash", "-n", str(DOCKER / "entrypoint.sh")], check=True)
    assert "--install-base /opt/rbot/install" in TEXT and "COPY --from=build /opt/rbot/install" in TEXT


def test_no_localhost_only_discovery_is_baked_in():
    env = [ln for ln in LINES if ln.startswith(("ENV ", "ARG "))]
    for name in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "ROS_DOMAIN_ID", "ROS_STATIC_PEERS"):
        assert not any(name in ln for ln in env), name
