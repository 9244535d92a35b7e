"""Run the cbf_safety nodes as real processes over DDS on loopback, and watch them.

:class:`NodeProcesses` starts each node as its console script (``<venv>/bin/<node>
--ros-args --params-file config/experiment.yaml ...``) in its own process group and session,
with discovery limited to localhost and a private ``ROS_DOMAIN_ID``; :meth:`stop_all` (always
called by the test fixtures) sends SIGINT to every group, waits, then SIGKILLs what is left.
:class:`RosProbe` is the test's own rclpy node, in its own context on the same domain, that
subscribes, records and calls the nodes' parameter services.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.prefix) / 'bin'
CONFIG = ROOT / 'config' / 'experiment.yaml'

_DOMAINS = itertools.count()


def private_domain() -> int:
    """Return a ROS domain id in 1..100 from the pid, different for each call of a run."""
    return 1 + (os.getpid() * 7 + next(_DOMAINS) * 13) % 100


def ros_environment(domain: int) -> dict[str, str]:
    """Return the environment of a child node: localhost discovery on ``domain``."""
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain),
               AMENT_PREFIX_PATH=sys.prefix, PYTHONUNBUFFERED='1',
               RCUTILS_COLORIZED_OUTPUT='0')
    env.pop('ROS_LOCALHOST_ONLY', None)
    return env


class NodeProcesses:
    """Node processes of one test; :meth:`stop_all` must run in the test's teardown."""

    def __init__(self, domain: int, folder: Path) -> None:
        self.domain = domain
        self.folder = Path(folder)
        self.env = ros_environment(domain)
        self.processes: dict[str, subprocess.Popen] = {}

    def start(self, node: str, *overrides: str, params_file: bool = True) -> subprocess.Popen:
        """Start ``node`` with the experiment's parameter file and ``name:=value`` overrides.

        Overrides are given as ``-p <node>:<name>:=<value>``: a rule scoped to the node, since
        a plain ``-p name:=value`` does not override the file's node section.
        """
        args = [str(BIN / node), '--ros-args']
        if params_file:
            args += ['--params-file', str(CONFIG)]
        for override in overrides:
            args += ['-p', f'{node}:{override}']
        log = open(self.folder / f'{node}.log', 'w')
        try:
            process = subprocess.Popen(args, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, cwd=self.folder,
                                       start_new_session=True)
        finally:
            log.close()
        self.processes[node] = process
        return process

    def log(self, node: str) -> str:
        """Return what the node printed so far."""
        path = self.folder / f'{node}.log'
        return path.read_text() if path.exists() else ''

    def stop(self, node: str, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Signal the node's process group, wait, SIGKILL on timeout; return the exit code."""
        process = self.processes[node]
        if process.poll() is None:
            _signal_group(process, sig)
            try:
                process.wait(timeout)
            except subprocess.TimeoutExpired:
                _signal_group(process, signal.SIGKILL)
                process.wait(5.0)
        _signal_group(process, signal.SIGKILL)  # anything the node left in its group
        return process.returncode

    def stop_all(self, timeout: float = 10.0) -> dict[str, int]:
        """Stop every node: SIGINT to all groups at once, wait, SIGKILL what is left."""
        for process in self.processes.values():
            if process.poll() is None:
                _signal_group(process, signal.SIGINT)
        deadline = time.monotonic() + timeout
        codes = {}
        for node, process in self.processes.items():
            try:
                process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(process, signal.SIGKILL)
                process.wait(5.0)
            _signal_group(process, signal.SIGKILL)
            codes[node] = process.returncode
        return codes


def _signal_group(process: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(process.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


class RosProbe:
    """The test's rclpy node on the nodes' domain, in a context of its own."""

    def __init__(self, domain: int, name: str = 'test_probe') -> None:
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
