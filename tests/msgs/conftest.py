"""Fixtures of the message-layer tests."""
from __future__ import annotations

import pytest


@pytest.fixture()
def context():
    """An rclpy context of the test's own (no signal handlers: pytest keeps Ctrl-C), shut down after it."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    yield ctx
    rclpy.try_shutdown(context=ctx)
