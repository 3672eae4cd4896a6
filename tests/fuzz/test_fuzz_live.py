"""The short fuzz run of ``make test``: a few hundred drawn messages per node, live over DDS against fk_node,
paired_registration_node and icp_node running as processes (the harness and its judging are in harness.py;
``make fuzz`` runs the same with >= 10,000 messages).

The harness runs as its own process, so that every participant (its probe and the three nodes) uses the
large-data Fast DDS profile the huge-array cases need, whatever this pytest process set up before.

Targets, asserted per node: 0 crashes, 0 good messages unanswered or wrong, 0 bad ones published as good, and
RSS growth < 5 MB over the hostile URDFs, TF traffic and huge-array cases.
"""
from __future__ import annotations

import json
import pathlib
import sys

import pytest

from rbot_testing.processes import NodeProcess

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.full]

HARNESS = pathlib.Path(__file__).with_name("harness.py")


def test_short_fuzz_run_meets_the_targets(tmp_path) -> None:
    out = tmp_path / "fuzz.json"
    proc = NodeProcess([sys.executable, str(HARNESS), "--messages", "780", "--urdfs", "40", "--tfs", "60",
                        "--seed", "1", "--json", str(out)]).start()
    try:
        proc.wait(280.0)
    finally:
        proc.stop(10.0)
    print(proc.stdout_text()[-3000:])
    assert out.exists(), proc.describe()
    reports = json.loads(out.read_text())
    for node, r in reports.items():
        assert r["sent"] >= 200, (node, r)
        assert (r["crashes"], r["good_unanswered"], r["good_wrong"], r["bad_as_good"]) == (0, 0, 0, 0), (node, r)
        assert r["rss_growth_mb"] < 5.0, (node, r)
