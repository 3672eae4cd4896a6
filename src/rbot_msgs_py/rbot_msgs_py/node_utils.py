"""The plumbing rbot's three nodes share, so that each node file reads like a short story.

- :class:`Parameters` declares a node's parameters, each with a ``ParameterDescriptor`` (description, range,
  ``read_only`` where a change needs a restart, allowed choices), and validates every later change in one
  on-set callback that answers ``SetParametersResult(successful=False, reason=...)``.
- :class:`Diagnostics` publishes one ``DiagnosticStatus`` at a time on ``/diagnostics``, stamped with the input
  message's stamp, and :meth:`Diagnostics.reject` is the one way a callback reports bad input: a throttled
  log line (one per error kind per period, with a count of the ones it held back) plus an ERROR status.
- ``TF_QOS`` / ``TF_STATIC_QOS`` are tf2_ros's QoS for ``/tf`` and ``/tf_static``, for every broadcaster and
  listener here.
- :func:`run_node` is the standard ``main()``: ``rclpy.init()``, spin, Ctrl-C and external shutdown are a clean
  exit, a configuration error is one line and exit code 1, and ``destroy_node()`` + ``rclpy.try_shutdown()``
  always run. A console script answers ``--help`` before this module is imported:
  :class:`rbot_msgs_py.node_entry.NodeEntry`.

Message <-> numpy conversions are not here: they live in :mod:`rbot_msgs_py.geometry`,
:mod:`rbot_msgs_py.pointcloud2` and the other conversion modules. This module imports rclpy; nothing in the cores
imports it.
"""
from __future__ import annotations

import contextlib
import faulthandler
import math
import signal
import sys
import threading
import time
from typing import Any, Callable, Iterable, Mapping, Sequence

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from rbot_msgs_py.node_entry import NodeConfigError, print_help, wants_help

__all__ = [
    "LATCHED_QOS",
    "sensor_qos",
    "OK",
    "WARN",
    "ERROR",
    "STALE",
    "Diagnostics",
    "NodeConfigError",
    "Parameters",
    "describe",
    "describe_use_sim_time",
    "TF_QOS",
    "TF_STATIC_QOS",
    "run_node",
    "ignore_further_interrupts",
    "answer_help",
]

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE

#: Latched models (robot_description, model point sets): the last sample reaches late joiners.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: tf2_ros's broadcaster and listener QoS: /tf reliable, volatile, depth 100; /tf_static transient local.
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
TF_STATIC_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)


def sensor_qos(depth: int) -> QoSProfile:
    """rclpy's ``qos_profile_sensor_data`` (best effort, volatile, keep last) with a queue of ``depth``: a
    best-effort subscription matches reliable and best-effort publishers alike."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=qos_profile_sensor_data.reliability,
                      durability=qos_profile_sensor_data.durability)


# --------------------------------------------------------------------------------------------------- parameters
def describe(
    description: str,
    *,
    read_only: bool = False,
    floating_range: tuple[float, float] | None = None,
    integer_range: tuple[int, int] | None = None,
    constraints: str = "",
) -> ParameterDescriptor:
    """A ``ParameterDescriptor``; ranges are inclusive ``(from, to)`` and may use ``math.inf``."""
    d = ParameterDescriptor(description=description, read_only=read_only, additional_constraints=constraints)
    if floating_range is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(floating_range[0]),
                                                     to_value=float(floating_range[1]), step=0.0)]
    if integer_range is not None:
        d.integer_range = [IntegerRange(from_value=int(integer_range[0]), to_value=int(integer_range[1]), step=0)]
    return d


def describe_use_sim_time(node: Node) -> None:
    """Give rclpy's own ``use_sim_time`` a description, so that ``ros2 param describe`` explains every parameter."""
    node.set_descriptor("use_sim_time", ParameterDescriptor(
        type=Parameter.Type.BOOL.value, description="Stamp with /clock (simulated or bag time) instead of the system "
        "clock (rclpy's own parameter). Output stamps come from the input messages either way."))


Check = Callable[[Any], "str | None"]


class Parameters:
    """Declares parameters on ``node`` and validates every change in one on-set callback.

    Each parameter may have ``choices`` (a closed set of strings) and a ``check(value) -> reason | None``.
    ``cross_check(changes: dict[name, value]) -> reason | None`` sees a whole set request (only after
    :meth:`ready` is called, i.e. once the node is fully built) for rules that involve several parameters
    or need the node's state, such as "this URDF has that tip frame".

    After a change is accepted, ``on_change(names: set[str])`` runs (the node rebuilds what depends on them).
    Defaults that are not valid, or overrides from a params file that are not, raise :class:`NodeConfigError`
    at declaration, so a misconfigured node stops at startup with the reason.
    """

    def __init__(self, node: Node, *,
                 cross_check: Callable[[dict[str, Any]], str | None] | None = None,
                 on_change: Callable[[set[str]], None] | None = None) -> None:
        self._node = node
        self._checks: dict[str, list[Check]] = {}
        self._cross_check = cross_check
        self._on_change = on_change
        self._ready = False
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._changed)
        describe_use_sim_time(node)

    def declare(self, name: str, default: Any, description: str, *, read_only: bool = False,
                floating_range: tuple[float, float] | None = None,
                integer_range: tuple[int, int] | None = None,
                choices: Sequence[str] | None = None,
                check: Check | None = None,
                constraints: str = "") -> Any:
        """Declare ``name`` and return its effective value (override or default).

        ``default`` may be a ``Parameter.Type`` for a parameter with no default (its value is then ``None``).
        """
        checks: list[Check] = []
        if choices is not None:
            allowed = tuple(choices)
            constraints = (constraints + " " if constraints else "") + "one of: " + ", ".join(allowed)
            checks.append(lambda v, allowed=allowed: None if v in allowed
                          else f"must be one of {', '.join(allowed)}; got {v!r}")
        if check is not None:
            checks.append(check)
        self._checks[name] = checks
        descriptor = describe(description, read_only=read_only, floating_range=floating_range,
                              integer_range=integer_range, constraints=constraints)
        try:
            value = self._node.declare_parameter(name, default, descriptor).value
        except InvalidParameterValueException as exc:
            raise NodeConfigError(f"parameter {name!r}: {exc}") from None
        except TypeError as exc:  # a params-file value of the wrong type
            raise NodeConfigError(f"parameter {name!r}: {exc}") from None
        if value is None and isinstance(default, Parameter.Type) and default.name.endswith("_ARRAY"):
            # An array declared by its type alone has no value, and one such parameter makes rclpy's get_parameters
            # service answer nothing for the whole node (`ros2 param dump` prints {}); ROS params files cannot carry
            # an empty list either (rcl drops it). So it gets its empty value, of its type.
            self._node.set_parameters([Parameter(name, default, [])])
            value = []
        return value

    def ready(self) -> None:
        """Enable ``cross_check`` and ``on_change`` (call at the end of the node's constructor)."""
        self._ready = True

    def value(self, name: str) -> Any:
        return self._node.get_parameter(name).value

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            for check in self._checks.get(p.name, ()):
                if p.type_ == Parameter.Type.NOT_SET:
                    continue
                try:
                    reason = check(p.value)
                except Exception as exc:  # a check must never raise into the parameter service
                    reason = f"{type(exc).__name__}: {exc}"
                if reason:
                    return SetParametersResult(successful=False, reason=f"{p.name}: {reason}")
        if self._ready and self._cross_check is not None:
            try:
                reason = self._cross_check({p.name: p.value for p in params})
            except Exception as exc:
                reason = f"{type(exc).__name__}: {exc}"
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _changed(self, params: list[Parameter]) -> None:
        if self._ready and self._on_change is not None:
            try:
                self._on_change({p.name for p in params})
            except Exception as exc:  # validated already; log rather than raise into the service
                self._node.get_logger().error(f"applying parameters {[p.name for p in params]} failed: {exc}")


def finite(v: float) -> str | None:
    """A ``check`` for doubles that must be finite numbers."""
    return None if math.isfinite(v) else f"must be finite; got {v}"


# -------------------------------------------------------------------------------------------------- diagnostics
def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.9g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    try:  # numpy arrays and scalars, without importing numpy here
        return _fmt(value.tolist())
    except AttributeError:
        return str(value)


class Diagnostics:
    """Publishes a node's status on ``/diagnostics`` and logs rejected input, throttled per error kind.

    ``name`` is the status name (``"<node>: <task>"``, as diagnostic_updater names them); ``hardware_id`` is
    left as the node's fully qualified name unless given.
    """

    def __init__(self, node: Node, task: str, *, hardware_id: str | None = None,
                 throttle_sec: float = 5.0) -> None:
        self._node = node
        self.name = f"{node.get_name()}: {task}"
        self.hardware_id = hardware_id if hardware_id is not None else node.get_fully_qualified_name()
        # No QoS event handlers: a mismatched /diagnostics listener is reported on its own side, and each handler
        # is one more entity the executor walks on every wake-up of the node.
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10,
                                          event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
        self._throttle_ns = int(throttle_sec * 1e9)
        self._last_logged: dict[str, int] = {}
        self._held: dict[str, int] = {}
        self._lock = threading.Lock()
        self.rejected = 0

    def publish(self, level: bytes | int, message: str, values: Mapping[str, Any] | Iterable[tuple[str, Any]] = (),
                stamp: Time | None = None) -> None:
        """One status; ``stamp`` is the input message's stamp (the wall clock only when there is no input)."""
        items = values.items() if isinstance(values, Mapping) else values
        status = DiagnosticStatus(
            level=level if isinstance(level, bytes) else bytes([level]),
            name=self.name, message=message, hardware_id=self.hardware_id,
            values=[KeyValue(key=str(k), value=_fmt(v)) for k, v in items])
        array = DiagnosticArray(status=[status])
        array.header.stamp = stamp if stamp is not None else self._node.get_clock().now().to_msg()
        self._pub.publish(array)

    def reject(self, kind: str, exc: BaseException | str, stamp: Time | None = None,
               values: Mapping[str, Any] | None = None) -> None:
        """Report one bad input: an ERROR status with the reason, and a log line at most once per period for each
        kind of input and exception class.

        The log line says what was rejected and why (``exc``'s message names the field, shape or value), and how
        many messages of the same kind were held back since the last line.
        """
        reason = exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"
        key = kind if isinstance(exc, str) else f"{kind} ({type(exc).__name__})"
        self.rejected += 1
        now = time.monotonic_ns()
        with self._lock:
            last = self._last_logged.get(key)
            if last is None or now - last >= self._throttle_ns:
                held = self._held.pop(key, 0)
                self._last_logged[key] = now
                log = True
            else:
                self._held[key] = self._held.get(key, 0) + 1
                log = False
        if log:
            suffix = f" ({held} more like it since the last report)" if held else ""
            self._node.get_logger().error(f"rejected {kind}: {reason}; waiting for the next message{suffix}")
        vals = {"rejected": kind, "reason": reason, "rejected_total": self.rejected}
        if values:
            vals.update(values)
        self.publish(ERROR, f"rejected {kind}: {reason}", vals, stamp)


# ------------------------------------------------------------------------------------------------------- main()
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)


def _set_large_buffer_policy(reuse_up_to: int = 0) -> None:
    """How the C library serves large allocations (glibc's ``mallopt``; no-op elsewhere).

    ``reuse_up_to=0``: every allocation above 128 KiB from its own mapping, so the OS gets it back when it is
    freed. glibc raises that threshold after the first large free, and buffers up to the largest message seen are
    then carved out of the heap, which keeps them after they are freed: one 5 MB cloud left a node ~10-30 MB larger
    (issue 13's fuzz: RSS growth after the huge-array cases). A fixed threshold returns them at once.

    ``reuse_up_to > 0``, for a node whose job is a stream of large messages (icp_node's depth frames, 3.7 MB at
    30 Hz): allocations below it come from the heap, which keeps up to twice that much freed memory, so each
    message reuses the pages of the last instead of mapping fresh ones, which the kernel must fault in and zero
    (a raw take copies each frame twice: benchmarks/bench_buffers.py). The node's memory then stays at its
    high-water mark rather than dropping after each message.
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt(_M_MMAP_THRESHOLD, reuse_up_to or 128 * 1024)
        if reuse_up_to:
            libc.mallopt(_M_TRIM_THRESHOLD, 2 * reuse_up_to)
    except (OSError, AttributeError):
        return


def run_node(factory: Callable[[], "Node | Sequence[Node]"], args: list[str] | None = None,
             executor_factory: Callable[[], Executor] = SingleThreadedExecutor, reuse_buffers_up_to: int = 0) -> int:
    """The standard ``main()``: init, build the node(s), spin, and always clean up. Returns the exit code.

    ``factory`` returns one node or several (a composed process); a :class:`NodeConfigError` while building them
    is one line on stderr and exit code 1. Ctrl-C, SIGTERM and an external shutdown are a clean exit (0).
    ``-h``/``--help`` before any ``--ros-args`` prints the node's usage and docstring and starts nothing.
    SIGUSR1 prints every thread's Python stack to stderr (:mod:`faulthandler`), for a node that does not exit.
    ``reuse_buffers_up_to`` (bytes): large buffers are returned to the OS when freed (0), or kept for reuse below
    this size (:func:`_set_large_buffer_policy`).
    """
    if answer_help(factory, args):
        return 0
    _set_large_buffer_policy(reuse_buffers_up_to)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _on_first_interrupt)  # rclpy.init's handler calls it after its shutdown
        with contextlib.suppress(OSError, ValueError, AttributeError):  # a stderr with no file descriptor
            faulthandler.register(signal.SIGUSR1, all_threads=True)
    rclpy.init(args=args)
    nodes: list[Node] = []
    executor = None
    code = 0
    try:
        # The executor first: a Ctrl-C while the nodes are built (seconds under load) shuts the context down, and
        # an executor built after that fails half-way, which rclpy's Executor.__del__ then reports as a traceback
        # (seen in a stress run: calibration_publisher, interrupted between its publish and its "ready").
        executor = executor_factory()
        built = factory()
        nodes = list(built) if isinstance(built, (list, tuple)) else [built]
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except NodeConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = 1
    except Exception:
        # rclpy's signal handler shuts the context down from another thread; an executor that was building its
        # wait set then raises RCLError instead of ExternalShutdownException, one taking a message from a
        # subscription of the dying context raises pybind11's RuntimeError ("Unable to convert call argument")
        # (seen once in a fresh clone's Ctrl-C of the bringup), and a node being built when it came fails on
        # whatever it creates next. Only a live context makes any of them an error.
        if rclpy.ok():
            raise
    finally:
        ignore_further_interrupts()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def _on_first_interrupt(signum: int, frame: Any) -> None:
    """The first SIGINT: rclpy's own handler has shut the context down, which ends the executor's spin; from here
    on SIGINT is ignored. No KeyboardInterrupt: raised wherever the main thread happens to be, it can land in a
    ``__del__`` (rclpy's ``Future.__del__``: "Exception ignored ... KeyboardInterrupt" on a loaded machine), and
    the second SIGINT (launch's own) can land before the ``finally`` below ignores it."""
    ignore_further_interrupts()


def ignore_further_interrupts() -> None:
    """Ignore SIGINT from here on (call it where shutting down begins, in the main thread).

    A terminal's Ctrl-C reaches every process of its group, and ``ros2 launch`` then sends each child a SIGINT of
    its own: the second one lands in the teardown, as a KeyboardInterrupt inside ``destroy_node`` or a thread
    join (a traceback and exit code -2), or cuts the destruction of DDS entities short so that a native thread is
    destroyed while running (abort, exit code -6). SIGTERM keeps its effect, so launch's escalation still ends a
    teardown that hangs."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def answer_help(factory: Callable[..., Any], args: list[str] | None = None) -> bool:
    """If ``-h``/``--help`` comes before any ``--ros-args`` (``args``, else ``sys.argv``), print the usage and the
    node module's docstring and return True: the caller's ``main()`` then returns 0 without touching rclpy.

    The console scripts answer before this module is imported (:class:`rbot_msgs_py.node_entry.NodeEntry`); this
    serves ``python -m <node module> --help``, with the same text."""
    if not wants_help(args):
        return False
    module = sys.modules.get(getattr(factory, "__module__", ""))
    print_help(getattr(module, "__doc__", None) or getattr(factory, "__doc__", None) or "")
    return True
