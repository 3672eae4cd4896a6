"""``colcon test`` of rbot_testing runs the repository's tests of this package
(tests/colcon_package_tests.py says which and how); ``make test`` runs every test."""
import pathlib
import runpy

_HELPER = pathlib.Path(__file__).resolve().parents[3] / "tests" / "colcon_package_tests.py"
pytest_configure = runpy.run_path(str(_HELPER))["redirect"](__file__, "rbot_testing")
