"""``colcon test`` runs each package's tests: every test file belongs to exactly one package, every package opts
into colcon's pytest step and redirects it to its tests (tests/colcon_package_tests.py), and the redirect is checked
by running pytest the way colcon does (no arguments, in src/<pkg>) with ``--collect-only``."""
from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
from colcon_package_tests import OWNERS, REPO, all_test_files, package_test_files

PACKAGES = sorted(p.parent.name for p in (REPO / "src").glob("*/package.xml"))


def test_every_test_file_has_exactly_one_package():
    owners: dict = {}
    for pkg in PACKAGES:
        for f in package_test_files(pkg):
            owners.setdefault(f, []).append(pkg)
    assert {f: o for f, o in owners.items() if len(o) != 1} == {}
    assert sorted(owners) == all_test_files()
    assert set(OWNERS) | {"rbot_bringup"} == set(PACKAGES)
    for pkg in OWNERS:
        assert package_test_files(pkg), f"{pkg} owns no test file"


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_opts_into_colcons_pytest_step(pkg):
    setup = (REPO / "src" / pkg / "setup.py").read_text()
    assert re.search(r'extras_require=\{"test": \["pytest"\]\}', setup), pkg
    conftest = (REPO / "src" / pkg / "test" / "conftest.py").read_text()
    assert f'["redirect"](__file__, "{pkg}")' in conftest


@pytest.mark.slow
def test_pytest_in_the_package_folder_collects_that_packages_tests():
    pkg = "rbot_sim"
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"}
    done = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider"],
                          cwd=REPO / "src" / pkg, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    collected = {line.split("::")[0] for line in done.stdout.splitlines() if "::" in line}
    assert collected == {str(f.relative_to(REPO)) for f in package_test_files(pkg)}, done.stdout
