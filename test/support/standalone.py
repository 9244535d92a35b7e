"""Run one rclpy node as a test tool's own process until SIGINT or SIGTERM.

For the helper scripts that run on another host (a network namespace): like the package's
nodes, the node keeps Fast DDS off shared memory (:func:`cbf_safety.ros.spinning.udp_transport`)
and ends cleanly on a signal.
"""

from __future__ import annotations

import signal
from typing import Any, Callable


def run_node(name: str, setup: Callable[[Any], Any]) -> int:
    """Create node ``name``, call ``setup(node)``, spin until a signal; return 0.

    Whatever ``setup`` returns is kept alive (e.g. an open file) until the node is destroyed.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from cbf_safety.ros.spinning import udp_transport

    stop: list[int] = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    with udp_transport():
        rclpy.init(args=None, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(name)
    kept = setup(node)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
    except ExternalShutdownException:
        pass
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    del kept
    return 0
