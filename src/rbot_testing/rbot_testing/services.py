"""Ask a node's services from the test, in an rclpy context of the test's own, every wait bounded."""

from __future__ import annotations

from typing import Any

from rbot_testing.context import own_node


def call_trigger(service: str, timeout: float = 60.0, offer_timeout: float = 20.0) -> Any:
    """Call a std_srvs/Trigger service; returns the response (None if no answer came within ``timeout``).
    Raises TimeoutError naming the service when it is not offered within ``offer_timeout`` s."""
    from std_srvs.srv import Trigger

    with own_node("rbot_trigger_client") as n:
        client = n.node.create_client(Trigger, service)
        if not client.wait_for_service(timeout_sec=offer_timeout):
            raise TimeoutError(f"{service} is not offered (waited {offer_timeout} s)")
        future = client.call_async(Trigger.Request())
        n.executor.spin_until_future_complete(future, timeout_sec=timeout)
        return future.result()
