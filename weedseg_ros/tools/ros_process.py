"""A command-line tool's rclpy process: its own context and node without rclpy's signal handlers, stopping on
SIGINT/SIGTERM, and a node spun in a background thread (``replay``, ``record``, the demo, the long-day probe)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["stop_on_signals", "ros_node", "spinning"]


@contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """Set ``stop`` on SIGINT/SIGTERM while inside (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum: int, frame: object) -> None:
        stop.set()

    for sig in previous:
        signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@contextmanager
def ros_node(name: str) -> Iterator[Any]:
    """An rclpy context + node without rclpy's own signal handlers (we stop cleanly ourselves)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from weedseg_ros.dds import use_package_dds_profile

    use_package_dds_profile()  # large best-effort clouds survive the shared-memory transport
    context = rclpy.Context()
    # args=[]: without it rclpy hands sys.argv to rcl, which takes the tool's own `--remap a:=b` for a
    # (deprecated) ROS remapping rule of this node's publishers
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node(name, context=context)
        try:
            yield node
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@contextmanager
def spinning(node: Any) -> Iterator[None]:
    """Spin ``node`` in a background thread while inside (its subscriptions' callbacks run there)."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    running = threading.Event()
    running.set()

    def spin() -> None:
        while running.is_set() and node.context.ok():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield
    finally:
        running.clear()
        thread.join(timeout=5)
        executor.shutdown()
