"""rbot_msgs_py.lateness without DDS: the window's arithmetic against numpy (percentiles, counts over the bound, which
events are in the window), the status's level and wording, and the node side (the ``late_after_ms`` parameter's
checks, input ages skipped for a zero stamp or a sim clock that has not started) on an in-process node."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from hypothesis import given, settings
from hypothesis import strategies as st

from rbot_msgs_py.lateness import LatenessWindow, percentile
from rbot_msgs_py.node_utils import OK, WARN

FINITE = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(FINITE, min_size=1, max_size=300), st.floats(min_value=0.0, max_value=100.0))
def test_percentile_is_numpys_linear_percentile(values, q) -> None:
    assert percentile(sorted(values), q) == pytest.approx(np.percentile(values, q), rel=1e-12, abs=1e-9)


def test_percentile_of_nothing_is_nan() -> None:
    assert math.isnan(percentile([], 50))


def _events(rng: np.random.Generator, n: int, span_ns: int) -> tuple[np.ndarray, np.ndarray]:
    return np.sort(rng.integers(1, span_ns, n)), rng.exponential(5.0, n)


@pytest.mark.parametrize("seed", range(5))
def test_each_window_is_the_brute_force_over_its_events(seed) -> None:
    rng = np.random.default_rng(seed)
    w = LatenessWindow(start_ns=0)
    t_out, ms_out = _events(rng, 400, 3 * 10**9)
    t_in, ms_in = _events(rng, 300, 3 * 10**9)
    t_over = np.sort(rng.integers(1, 3 * 10**9, 50))
    for t, ms in zip(t_out, ms_out):
        w.add_processing(int(t), ms)
    for t, ms in zip(t_in, ms_in):
        w.add_age(int(t), ms)
    for t in t_over:
        w.add_overtaken(int(t))
    total_outputs, prev = 0, 0
    for now in (700_000_000, 2_000_000_000, 2_100_000_000, 3 * 10**9):  # a timer, late now and then
        bound = float(rng.uniform(1.0, 10.0))
        s = w.drain(now, bound)
        assert s.window_s == pytest.approx((now - prev) / 1e9)
        out = ms_out[(t_out > prev) & (t_out <= now)]
        age = ms_in[(t_in > prev) & (t_in <= now)]
        assert (s.outputs, s.late_outputs) == (out.size, int((out > bound).sum()))
        assert s.processing_p50_ms == pytest.approx(np.percentile(out, 50))
        assert s.processing_p99_ms == pytest.approx(np.percentile(out, 99))
        assert s.processing_max_ms == pytest.approx(out.max())
        assert (s.inputs_aged, s.late_inputs) == (age.size, int((age > bound).sum()))
        assert s.input_age_p50_ms == pytest.approx(np.percentile(age, 50))
        assert s.input_age_p99_ms == pytest.approx(np.percentile(age, 99))
        assert s.input_age_max_ms == pytest.approx(age.max())
        assert s.overtaken == int(((t_over > prev) & (t_over <= now)).sum())
        total_outputs, prev = total_outputs + s.outputs, now
    assert total_outputs == t_out.size  # every output in exactly one window


def test_an_empty_window_has_nan_figures_and_is_ok() -> None:
    w = LatenessWindow(start_ns=0)
    w.add_processing(5, 100.0)
    assert w.drain(10, 1.0).late_outputs == 1
    s = w.drain(10**9, 1.0)  # the only event was in the first window
    assert s.empty and s.outputs == 0 and s.level == OK
    assert math.isnan(s.processing_p99_ms) and math.isnan(s.input_age_max_ms)


def test_an_event_after_now_waits_for_the_next_window() -> None:
    w = LatenessWindow(start_ns=0)
    w.add_processing(5, 1.0)
    w.add_processing(20, 2.0)
    assert w.drain(10, 1.5).outputs == 1
    assert w.drain(30, 1.5).late_outputs == 1


def test_memory_is_bounded_and_keeps_the_newest() -> None:
    w = LatenessWindow(start_ns=0, max_events=100)
    for k in range(1000):
        w.add_processing(k, float(k))
    s = w.drain(1000, 0.5)
    assert s.outputs == 100 and s.processing_max_ms == 999.0 and s.processing_p50_ms == pytest.approx(949.5)


def test_level_and_wording_say_how_late() -> None:
    def window(*events):
        w = LatenessWindow(start_ns=0)
        for k, ms in enumerate(events):
            w.add_processing(k + 1, ms)
        return w

    late = window(1.0, 2.0, 30.0, 40.0).drain(10**9, 20.0)
    assert late.level == WARN and (late.late_outputs, late.outputs) == (2, 4)
    assert late.message.startswith("late: 2 of 4 outputs over 20 ms in the last window (1 s;"), late.message
    assert f"p99 {np.percentile([1, 2, 30, 40], 99):.3g} ms" in late.message
    ok = window(1.0, 2.0, 30.0, 40.0).drain(10**9, 50.0)
    assert ok.level == OK and ok.message.startswith("on time: 4 outputs within 50 ms"), ok.message
    w = window(1.0)
    w.add_age(5, 2000.0)
    w.add_overtaken(6)
    aged = w.drain(10**9, 50.0)
    assert aged.level == OK  # an old input is reported, not the node's own lateness
    assert "1 of 1 inputs arrived more than 50 ms after their stamp (max 2000 ms)" in aged.message
    assert "1 inputs overtaken by newer ones" in aged.message
    keys = [k for k, _ in aged.values()]
    assert {"late_after_ms", "outputs", "late_outputs", "processing_p99_ms", "input_age_max_ms", "overtaken"} <= set(
        keys)


# ------------------------------------------------------------------------------------------------- the node side
def _node(context, **overrides):
    import rclpy
    from rclpy.parameter import Parameter

    from rbot_msgs_py.lateness import Lateness
    from rbot_msgs_py.node_utils import Parameters

    node = rclpy.create_node("lateness_probe", context=context,
                             parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
    return node, Lateness(node, Parameters(node), default_ms=10.0, bounds="from a test's receipt to its output.")


def test_late_after_ms_is_described_checked_and_settable(context) -> None:
    from rclpy.parameter import Parameter

    node, late = _node(context)
    try:
        d = node.describe_parameter("late_after_ms")
        assert "from a test's receipt to its output" in d.description and node.get_parameter("late_after_ms").value \
            == 10.0
        for bad in (0.0, -1.0, math.nan, math.inf):
            assert not node.set_parameters([Parameter("late_after_ms", value=bad)])[0].successful, bad
        assert node.set_parameters([Parameter("late_after_ms", value=1e-3)])[0].successful
        late.answered(late.received(Time(sec=1)))
        s = late.report()
        assert s is not None and s.late_after_ms == 1e-3 and s.late_outputs == s.outputs == 1
    finally:
        node.destroy_node()


def test_bad_default_from_a_params_file_stops_the_node(context) -> None:
    from rbot_msgs_py.node_utils import NodeConfigError

    with pytest.raises(NodeConfigError, match="late_after_ms"):
        _node(context, late_after_ms=-5.0)


def test_input_age_is_skipped_for_a_zero_stamp_and_a_sim_clock_not_started(context) -> None:
    node, late = _node(context)
    try:
        late.received(Time())  # zero stamp: nothing to measure against
        assert late.window.drain(time.monotonic_ns(), 1.0).inputs_aged == 0
        now_ns = node.get_clock().now().nanoseconds
        sec, nanosec = divmod(now_ns - 2 * 10**9, 10**9)
        late.received(Time(sec=sec, nanosec=nanosec))  # a stamp 2 s in the past
        s = late.report()
        assert s.inputs_aged == 1 and s.input_age_max_ms >= 2000.0
    finally:
        node.destroy_node()
    sim, late = _node(context, use_sim_time=True)  # no /clock: its clock reads zero
    try:
        late.received(Time(sec=100))
        assert late.report() is None  # nothing happened that it could measure
    finally:
        sim.destroy_node()
