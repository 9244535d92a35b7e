"""Start the cbf_safety nodes as processes, as ``ros2 launch`` would, and stop them all.

Each node runs as its executable (:func:`node_executable`: ``lib/cbf_safety/<node>`` of a
colcon install, or the console script ``<prefix>/bin/<node>``) with ``--ros-args ...`` in its own
process group and session, with DDS discovery limited to this machine and a chosen
``ROS_DOMAIN_ID``. :meth:`NodeProcesses.stop_all` sends SIGINT to every group, waits, and
SIGKILLs whatever is left, so no process outlives the run (use it in a ``finally``).

``start(node, ..., namespace='/arm1')`` runs a node in a namespace (``-r __ns:=/arm1``): its
pipeline topics move under ``/arm1`` (see :mod:`cbf_safety.ros.interface`), so two arms run on
one domain; it is known here by its fully qualified name, ``'/arm1/safety_filter'``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import yaml

from cbf_safety.core.errors import BadInputError

BIN = Path(sys.prefix) / 'bin'
"""Where pip puts the console scripts."""
PACKAGE = 'cbf_safety'


def node_executable(node: str) -> Path:
    """Return the executable of ``node``, found as ``ros2 run`` finds it.

    First ``lib/cbf_safety/<node>`` under each prefix of ``AMENT_PREFIX_PATH`` that the
    ament index knows the package in (a colcon install), then the console script in
    ``<sys.prefix>/bin`` (pip), then ``PATH``.

    Raises:
        BadInputError: Nowhere; the message says where it looked, in one line.
    """
    places = []
    for prefix in filter(None, os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        marker = Path(prefix) / 'share' / 'ament_index' / 'resource_index' / 'packages'
        if (marker / PACKAGE).is_file():
            places.append(Path(prefix) / 'lib' / PACKAGE / node)
    places.append(BIN / node)
    for place in places:
        if os.access(place, os.X_OK):
            return place
    found = shutil.which(node)
    if found:
        return Path(found)
    raise BadInputError(f'executable {node!r} not found (looked in '
                        f'{", ".join(str(p.parent) for p in places)} and PATH): install '
                        f'the package (pip install -e . or colcon build and source it)')


def ros_environment(domain: int) -> dict[str, str]:
    """Return the environment of a child node: localhost discovery on ``domain``."""
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain),
               PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
    prefixes = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        prefixes.insert(0, sys.prefix)  # the PyPI wheels install their ament index here
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes)
    env.pop('ROS_LOCALHOST_ONLY', None)
    return env


def process_key(node: str, namespace: str = '') -> str:
    """Return how :class:`NodeProcesses` names a node: ``node``, or ``/arm1/node``."""
    namespace = namespace.strip('/')
    return f'/{namespace}/{node}' if namespace else node


def namespaced_parameters(params_file: Path, node: str, namespace: str) -> dict[str, Any]:
    """Return a parameter file for ``node`` in ``namespace``: what the plain node gets.

    rcl matches a file's node section against the fully qualified name, so the section
    ``safety_filter:`` does not apply to ``/arm1/safety_filter``. This merges the sections
    that apply to the node as if it ran without a namespace (``/**``, ``node``, ``/node``),
    and those naming it in the namespace (``/**/node``, ``/arm1/node``), the more specific
    last, under ``/**``: the file is the node's own, and a plain ``-p name:=value`` takes
    precedence over ``/**`` values.
    """
    content = yaml.safe_load(Path(params_file).read_text()) or {}
    fqn = process_key(node, namespace)
    merged: dict[str, Any] = {}
    for section in ('/**', '/**/' + node, node, '/' + node, fqn.lstrip('/'), fqn):
        merged.update((content.get(section) or {}).get('ros__parameters') or {})
    return {'/**': {'ros__parameters': merged}}


def _signal_group(process: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(process.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


class NodeProcesses:
    """The node processes of one run; call :meth:`stop_all` when done, also on errors."""

    def __init__(self, domain: int, log_folder: Path) -> None:
        self.domain = domain
        self.log_folder = Path(log_folder)
        self.log_folder.mkdir(parents=True, exist_ok=True)
        self.env = ros_environment(domain)
        self.processes: dict[str, subprocess.Popen] = {}

    def start(self, node: str, *overrides: str, params_file: Path | None = None,
              namespace: str = '', remaps: Sequence[str] = (),
              prefix: Sequence[str] = ()) -> subprocess.Popen:
        """Start ``node`` with a parameter file and ``name:=value`` overrides.

        Overrides go in as ``-p <node>:<name>:=<value>``, a rule scoped to the node: a plain
        ``-p name:=value`` does not override the parameter file's node section.

        With ``namespace`` (e.g. ``'/arm1'``) the node runs with ``-r __ns:=/arm1`` and is
        known by :func:`process_key` (``'/arm1/<node>'``) in :attr:`processes`, :meth:`log`
        and :meth:`stop`; its log is ``arm1.<node>.log``. A ``-p`` rule cannot name a
        namespaced node and the file's node section does not reach it, so it gets its own
        file (:func:`namespaced_parameters`, written to the log folder) and plain
        ``-p <name>:=<value>`` overrides: the same parameters as without a namespace.

        ``remaps`` are ``from:=to`` rules (``-r``); ``prefix`` is a command the node runs
        under, e.g. ``('ip', 'netns', 'exec', 'host_b')`` or ``('taskset', '-c', '1')``; it
        must exec the node, so that signals to the group reach it.
        """
        key = process_key(node, namespace)
        args = [*prefix, str(node_executable(node)), '--ros-args']
        if namespace:
            args += ['-r', f'__ns:=/{namespace.strip("/")}']
        for remap in remaps:
            args += ['-r', remap]
        if params_file is not None and namespace:
            own = self.log_folder / f'{self._log_name(key)}.params.yaml'
            own.write_text(yaml.safe_dump(namespaced_parameters(params_file, node, namespace)))
            params_file = own
        if params_file is not None:  # absolute: the node runs in the log folder
            args += ['--params-file', str(Path(params_file).resolve())]
        for override in overrides:
            args += ['-p', override if namespace else f'{node}:{override}']
        with open(self.log_folder / f'{self._log_name(key)}.log', 'w') as log:
            process = subprocess.Popen(args, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, cwd=self.log_folder,
                                       start_new_session=True)
        self.processes[key] = process
        return process

    @staticmethod
    def _log_name(key: str) -> str:
        return key.strip('/').replace('/', '.')

    def log(self, node: str) -> str:
        """Return what the node (or ``'/arm1/<node>'``) printed so far."""
        path = self.log_folder / f'{self._log_name(node)}.log'
        return path.read_text() if path.exists() else ''

    def stop(self, node: str, sig: int = signal.SIGINT, timeout: float = 10.0) -> int | None:
        """Signal one node's group, wait, SIGKILL on timeout; return its exit code."""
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

    def stop_all(self, timeout: float = 10.0) -> dict[str, int | None]:
        """Stop every node: SIGINT to all groups at once, wait, SIGKILL what is left."""
        for process in self.processes.values():
            if process.poll() is None:
                _signal_group(process, signal.SIGINT)
        deadline = time.monotonic() + timeout
        codes: dict[str, int | None] = {}
        for node, process in self.processes.items():
            try:
                process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(process, signal.SIGKILL)
                process.wait(5.0)
            _signal_group(process, signal.SIGKILL)
            codes[node] = process.returncode
        return codes
