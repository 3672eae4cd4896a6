"""``colcon test`` runs, for each package, the repository tests of that package (``make test`` runs them all).

How colcon gets there: colcon-ros tests an ament_python package with colcon-core's Python test task, whose pytest
step matches when setup.py names ``pytest`` as a test extra (``extras_require={"test": ["pytest"]}``; without it
colcon fell back to ``setup.py test`` discovery and ran 0 tests). It runs ``python -m pytest`` with no arguments in
``src/<pkg>``, junit XML into the build (or ``--test-result-base``) folder. pytest loads ``src/<pkg>/test/conftest.py``
early (a ``test*`` folder of the invocation directory), and its ``pytest_configure``, made by :func:`redirect`,
swaps that one argument for the package's files under ``tests/``; the rootdir stays the repository's (its
pytest.ini: markers, timeout), so results, markers and the junit file are the real ones. Running pytest on a file
or folder by hand is left alone. :data:`OWNERS` is the one table of which package owns which tests; rbot_bringup, the
package of the whole, owns the rest (the repository-wide checks).
"""
from __future__ import annotations

import pathlib
from typing import Callable

REPO = pathlib.Path(__file__).resolve().parents[1]
TESTS = REPO / "tests"

#: package -> glob patterns under tests/ (rbot_bringup: every test file no other package owns).
OWNERS: dict[str, list[str]] = {
    "rbot_geometry": ["geometry/**/test_*.py"],
    "rbot_msgs_py": ["msgs/**/test_*.py", "nodes/test_node_utils.py"],
    "rbot_kinematics": ["kinematics/**/test_*.py", "nodes/test_fk_*.py", "launch/test_launch_testing_kinematics.py"],
    "rbot_registration": ["registration/**/test_*.py", "nodes/test_icp_*.py", "nodes/test_paired_*.py",
                          "launch/test_launch_testing_registration.py"],
    "rbot_bag": ["bags/**/test_*.py"],
    "rbot_calibration": ["calibration/**/test_*.py", "launch/test_launch_testing_calibration.py"],
    "rbot_sim": ["sim/**/test_*.py"],
    "rbot_testing": ["testkit/**/test_*.py"],
}


def all_test_files() -> list[pathlib.Path]:
    return sorted(p for p in TESTS.glob("**/test_*.py") if "fixtures" not in p.parts)


def package_test_files(package: str) -> list[pathlib.Path]:
    """The test files of ``package`` under tests/, sorted."""
    if package == "rbot_bringup":
        owned = {f for pkg in OWNERS for f in package_test_files(pkg)}
        return [f for f in all_test_files() if f not in owned]
    return sorted({f for pattern in OWNERS[package] for f in TESTS.glob(pattern)})


def redirect(conftest_file: str, package: str) -> Callable:
    """A ``pytest_configure`` for ``src/<package>/test/conftest.py``."""
    package_dir = pathlib.Path(conftest_file).resolve().parents[1]

    def pytest_configure(config) -> None:
        if [pathlib.Path(a).resolve() for a in config.args] == [package_dir]:  # colcon's bare `pytest` there
            config.args[:] = [str(f) for f in package_test_files(package)]

    return pytest_configure
