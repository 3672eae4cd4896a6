"""Fixtures of the fuzz tests: the node helpers of tests/nodes (node_probe.py) and this directory's harness are
imported from here."""
from __future__ import annotations

import pathlib
import sys
from collections.abc import Iterator

import pytest

_TESTS = pathlib.Path(__file__).resolve().parents[1]
for _p in (_TESTS / "nodes", _TESTS / "fuzz"):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))
from node_probe import Probe  # noqa: E402


@pytest.fixture(scope="module")
def probe() -> Iterator[Probe]:
    """A test-side node (own context, spun in a thread), one per test module."""
    p = Probe("rbot_fuzz_probe")
    try:
        yield p
    finally:
        p.close()
