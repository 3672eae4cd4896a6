"""The short fuzz run of ``make test``: a few hundred drawn messages per node, live over DDS against fk_node,
paired_registration_node and icp_node running as processes (the harness and its judging are in harness.py;
``make fuzz`` runs the same with >= 10,000 messages).

Targets, asserted per node: 0 crashes, 0 good messages unanswered or wrong, 0 bad ones published as good, and
RSS growth < 5 MB over the hostile URDFs, TF traffic and huge-array cases.
"""
from __future__ import annotations

import pytest
from harness import FuzzPlan, live_nodes, print_reports, run

pytestmark = [pytest.mark.live, pytest.mark.slow]


def test_short_fuzz_run_meets_the_targets(probe, data_dir, capsys) -> None:
    with live_nodes(data_dir, probe) as nodes:
        reports = run(nodes, FuzzPlan(per_node=200, urdfs=40, tfs=60, seed=1), log=lambda s: None)
    with capsys.disabled():
        print_reports(reports)
    for node, r in reports.items():
        assert r.sent >= 200, (node, r.summary())
        assert (r.crashes, r.good_unanswered, r.good_wrong, r.bad_as_good) == (0, 0, 0, 0), (node, r.summary())
        assert r.rss_growth_mb < 5.0, (node, r.summary())
