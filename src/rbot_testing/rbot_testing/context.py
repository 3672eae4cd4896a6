"""An rclpy context of the test's own, so that the kit works whether or not the test called ``rclpy.init()``
and never shares (or shuts down) the test's default context."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any


class OwnNode:
    """A node in a fresh rclpy ``Context`` with a single-threaded executor; :meth:`close` shuts both down."""

    def __init__(self, name: str) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        try:
            self.node = rclpy.create_node(name, context=self.context)
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
        except BaseException:
            rclpy.try_shutdown(context=self.context)
            raise

    def spin_once(self, timeout_sec: float) -> None:
        self.executor.spin_once(timeout_sec=timeout_sec)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


@contextlib.contextmanager
def own_node(name: str) -> Iterator[Any]:
    """``with own_node("probe") as n: n.node...``: an :class:`OwnNode`, closed afterwards."""
    n = OwnNode(name)
    try:
        yield n
    finally:
        n.close()
