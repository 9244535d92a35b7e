"""Run the cbf_safety nodes as real processes over DDS on loopback, and watch them.

:class:`NodeProcesses` starts each node as its console script (``<venv>/bin/<node>
--ros-args --params-file config/experiment.yaml ...``) in its own process group and session,
with discovery limited to localhost and a private ``ROS_DOMAIN_ID``; :meth:`stop_all` (always
called by the test fixtures) sends SIGINT to every group, waits, then SIGKILLs what is left.
:class:`RosProbe` is the test's own rclpy node, in its own context on the same domain, that
subscribes, records and calls the nodes' parameter services.
"""

from __future__ import annotations

import gc
import itertools
import os
import subprocess
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile

from cbf_safety.ros import launcher

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config' / 'experiment.yaml'

_DOMAINS = itertools.count()


def private_domain() -> int:
    """Return a ROS domain id in 1..100 from the pid, different for each call of a run."""
    return 1 + (os.getpid() * 7 + next(_DOMAINS) * 13) % 100


class NodeProcesses(launcher.NodeProcesses):
    """The package's launcher with the experiment's parameter file by default."""

    def __init__(self, domain: int, folder: Path) -> None:
        super().__init__(domain, folder)
        self.folder = Path(folder)

    def start(self, node: str, *overrides: str, params_file: bool = True,
              namespace: str = '', remaps: Sequence[str] = (),
              prefix: Sequence[str] = ()) -> subprocess.Popen:
        """Start ``node`` with config/experiment.yaml and node-scoped overrides.

        With ``namespace`` (``'/arm1'``) the node runs in it and is ``'/arm1/<node>'`` here;
        ``remaps`` and ``prefix`` as in :meth:`launcher.NodeProcesses.start`.
        """
        return super().start(node, *overrides, params_file=CONFIG if params_file else None,
                             namespace=namespace, remaps=remaps, prefix=prefix)


class RosProbe:
    """The test's rclpy node on the nodes' domain, in a context of its own.

    While a probe exists, the test process's automatic garbage collection is off: the probe
    stamps a message with the time its callback runs, and a full collection of the suite's
    heap (some 200k objects by the fault tests: 0.1-0.5 s of CPU, 0.4-1.6 s on a loaded
    2-core machine, measured) holds every callback back, so arrival times would come out
    late by as much. :meth:`close` turns it back on.
    """

    def __init__(self, domain: int, name: str = 'test_probe') -> None:
        self._collecting = gc.isenabled()
        gc.disable()
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received: dict[str, list[tuple[float, Any]]] = {}

    def record(self, topic: str, msg_type: Any, qos: QoSProfile | int = 10) -> list:
        """Subscribe and keep (monotonic receive time, message) in ``received[topic]``."""
        store = self.received.setdefault(topic, [])
        self.node.create_subscription(
            msg_type, topic, lambda msg: store.append((time.monotonic(), msg)), qos)
        return store

    def spin_for(self, seconds: float) -> None:
        """Process callbacks for ``seconds``."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.02, max(0.0, deadline - time.monotonic())))

    def spin_until(self, condition: Callable[[], bool], timeout: float) -> bool:
        """Process callbacks until ``condition()`` holds; False on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return condition()

    def result(self, future: Any, timeout: float = 5.0) -> Any:
        """Spin until a future is done and return its result."""
        assert self.spin_until(future.done, timeout), 'no answer from the service'
        return future.result()

    def parameters(self, node: str, timeout: float = 10.0) -> AsyncParameterClient:
        """Return a parameter client of ``node``, its services available."""
        client = AsyncParameterClient(self.node, node)
        assert self.spin_until(lambda: client.services_are_ready(), timeout), \
            f'parameter services of {node} not available'
        return client

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        if self._collecting:
            gc.enable()


def ros_session(log_folder: Path) -> Iterator[tuple[NodeProcesses, RosProbe]]:
    """Node processes and a probe node on a private domain; both torn down (a fixture body)."""
    domain = private_domain()
    processes = NodeProcesses(domain, log_folder)
    probe = RosProbe(domain)
    try:
        yield processes, probe
    finally:
        processes.stop_all()
        probe.close()
