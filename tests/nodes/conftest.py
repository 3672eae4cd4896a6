"""Fixtures of the topic-level node tests; the helpers live in node_probe.py."""
from __future__ import annotations

import pathlib
import sys
from collections.abc import Iterator

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from node_probe import Probe  # noqa: E402


@pytest.fixture(scope="module")
def probe() -> Iterator[Probe]:
    """A test-side node (own context, spun in a thread), one per test module."""
    p = Probe()
    try:
        yield p
    finally:
        p.close()
