"""The process side of ``rbot-bag play``: its own rclpy context, the player node, the ``~/...`` services spun on
a thread of their own, and the keyboard; torn down in reverse order (:class:`PlaySession`)."""

from __future__ import annotations

import threading
from typing import Any

import rclpy
from rclpy.node import Node


class PlaySession:
    """The player's own rclpy context, node, service executor thread and keyboard, torn down in reverse."""

    def __init__(self, args: list[str] | None, keyboard: bool) -> None:
        from rclpy.context import Context

        self.context = Context()
        self.args, self.keyboard = args, keyboard
        self.node: Node | None = None
        self.executor = self.keys = self.spinner = None
        self.spinning = threading.Event()

    def __enter__(self) -> PlaySession:
        rclpy.init(args=self.args, context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        return self

    def make_node(self) -> Node:
        self.node = Node("rbot_bag_player", context=self.context)
        return self.node

    def serve(self, player: Any, services: bool) -> None:
        """Offer the ``~/...`` services (spun on a thread of their own) and read the keyboard if asked."""
        if services:
            from rclpy.executors import SingleThreadedExecutor

            from rbot_bag.controls import create_services

            self.node._rbot_services = create_services(self.node, player.control)  # type: ignore[union-attr]  # noqa: SLF001
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
            self.spinning.set()
            self.spinner = threading.Thread(target=_spin, args=(self.executor, self.spinning), daemon=True)
            self.spinner.start()
        if self.keyboard:
            from rbot_bag.controls import Keyboard

            self.keys = Keyboard(player.control)

    def __exit__(self, *exc: object) -> None:
        if self.keys is not None:
            self.keys.close()
        self.spinning.clear()
        if self.spinner is not None:
            self.spinner.join(timeout=5.0)
        if self.executor is not None:
            self.executor.shutdown(timeout_sec=1.0)
        if self.node is not None:
            self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _spin(executor: Any, spinning: threading.Event) -> None:
    from rclpy.executors import ExternalShutdownException

    try:
        while spinning.is_set():
            executor.spin_once(timeout_sec=0.05)
    except (ExternalShutdownException, RuntimeError, Exception):  # noqa: BLE001 - shutting down under us
        return
