"""rbot_msgs_py.node_utils without DDS: parameter declaration/validation on an in-process node.

(The batched pose conversion and the fiducial readers moved with their code to tests/msgs.)"""
from __future__ import annotations

import pytest

from rbot_msgs_py.node_utils import NodeConfigError, Parameters


def test_parameters_validate_on_declare_and_on_set() -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node("params_probe", context=ctx,
                                 parameter_overrides=[Parameter("mode", value="fast")])
        p = Parameters(node)
        assert p.declare("mode", "fast", "a mode", choices=("fast", "slow")) == "fast"
        assert p.declare("gain", 1.0, "a gain", floating_range=(0.0, 2.0)) == 1.0
        assert p.declare("fixed", 3, "a restart-only value", read_only=True) == 3
        d = node.describe_parameter("gain")
        assert d.description == "a gain" and d.floating_point_range[0].to_value == 2.0
        assert "one of: fast, slow" in node.describe_parameter("mode").additional_constraints
        assert not node.set_parameters([Parameter("mode", value="medium")])[0].successful
        assert not node.set_parameters([Parameter("gain", value=3.0)])[0].successful
        assert not node.set_parameters([Parameter("fixed", value=4)])[0].successful
        assert node.set_parameters([Parameter("mode", value="slow")])[0].successful
        node2 = rclpy.create_node("params_probe2", context=ctx, parameter_overrides=[Parameter("mode", value="x")])
        with pytest.raises(NodeConfigError, match="mode"):
            Parameters(node2).declare("mode", "fast", "a mode", choices=("fast", "slow"))
        node.destroy_node()
        node2.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
