"""icp_node's depth-camera path (``association: projective``, rbot_registration.projective) against the simulator's
truth: the same simulated depth bag, model, start (3° and 3 cm off) and checks as tests/nodes/test_icp_truth.py
(its tests run here again against a node with projective association: every frame tracked, inside 3σ of the
reported covariance, the covariance honest), and the skipped-scan counters on /diagnostics. The bag's frames
are organized 160x120 pinhole images, so every one takes the projective path."""
from __future__ import annotations

import pytest
from node_probe import diag_status, diag_values, node_argv, node_running
from test_icp_truth import (  # noqa: F401  (fixtures and tests, collected here against this module's node)
    NODE,
    SCAN,
    _start,
    model_pcd,
    replay,
    sim,
    test_each_frame_error_is_inside_3_sigma_of_the_reported_covariance,
    test_every_frame_is_tracked_from_a_start_off_by_3_degrees_and_3_cm,
    test_the_covariance_is_honest,
)

pytestmark = [pytest.mark.live, pytest.mark.slow]


@pytest.fixture(scope="module")
def icp_proc(sim, model_pcd):  # noqa: F811
    start = _start(sim["first"])
    argv = node_argv("rbot_registration.nodes.icp_node", "-r", f"~/scan:={SCAN}",
                     "-p", f"model_path:={model_pcd}", "-p", "method:=point_to_plane",
                     "-p", "association:=projective",
                     "-p", "initial_guess:=[" + ", ".join(f"{v:.12e}" for v in start.ravel()) + "]")
    with node_running(argv) as proc:
        proc.wait_for_output(r"model prepared", 60)
        yield proc


def test_diagnostics_count_skipped_scans_by_reason(replay) -> None:  # noqa: F811
    got, rows = replay
    values = diag_values([st for st in diag_status(got["/diagnostics"], NODE, rows[-1][0])][-1])
    skipped = {k: int(values[k]) for k in ("skipped_superseded", "skipped_no_model", "skipped_rejected")}
    assert int(values["dropped_scans"]) == sum(skipped.values()), values
    assert skipped["skipped_rejected"] == 0 and skipped["skipped_no_model"] == 0, values
    assert all(diag_values(st).get("association") == "projective" for s, *_ in rows
               for st in diag_status(got["/diagnostics"], NODE, s) if "covariance" in diag_values(st))
