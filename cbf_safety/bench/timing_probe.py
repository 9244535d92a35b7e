"""The live bench's probe: an rclpy node that keeps the filter's timing messages and commands.

It subscribes in the root namespace to ``safety_filter/timing`` and ``joint_command``
(:mod:`cbf_safety.ros.interface`), stamps every arrival on the system clock, and keeps
everything: :func:`cbf_safety.bench.live.live_statistics` turns it into the live rows.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any

from cbf_safety.ros import interface

QUEUE_DEPTH = 20000
"""History depth of the bench's subscriptions: nothing is dropped while it is busy."""


@dataclass
class LiveSamples:
    """What the bench's subscriber received, integer ns on the system clock.

    Attributes:
        timing: ``(command stamp, sample stamp or 0, receive time)`` per timing message.
        commands: ``(command stamp, receive time)`` per ``/joint_command``.
        unknown: timing messages of commands that used an estimate whose sample the
            filter had not found yet (``source`` ``'unknown'``, ``time_ref`` 0).
    """

    timing: list[tuple[int, int, int]] = field(default_factory=list)
    commands: list[tuple[int, int]] = field(default_factory=list)
    unknown: int = 0


class TimingSubscriber:
    """The bench's rclpy node on the run's domain: keeps timing messages and commands.

    Its own context (the process may hold others); rclpy's EventsExecutor where there is
    one (about 10× less work per message than the SingleThreadedExecutor, so the bench
    takes less of the CPU it measures). Receive times are taken in the callbacks.
    """

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState, TimeReference
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        self.samples = LiveSamples()
        self.recording = False
        self.flowing = False  # a command used obstacle data
        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        try:
            self.node = rclpy.create_node('cbf_safety_bench', context=self.context)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=QUEUE_DEPTH,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
            self.node.create_subscription(TimeReference, interface.TIMING,
                                          self._on_timing, qos)
            self.node.create_subscription(JointState, interface.JOINT_COMMAND,
                                          self._on_command, qos)
            try:
                from rclpy.experimental import EventsExecutor
                self.executor = EventsExecutor(context=self.context)
            except ImportError:
                from rclpy.executors import SingleThreadedExecutor
                self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
        except BaseException:
            rclpy.try_shutdown(context=self.context)
            raise

    def _on_timing(self, msg: Any) -> None:
        arrival = time.time_ns()
        ref = msg.time_ref.sec * 1_000_000_000 + msg.time_ref.nanosec
        self.flowing = self.flowing or bool(ref)
        if self.recording:
            self.samples.timing.append(
                (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, ref, arrival))
            self.samples.unknown += msg.source == 'unknown'

    def _on_command(self, msg: Any) -> None:
        arrival = time.time_ns()
        if self.recording:
            self.samples.commands.append(
                (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, arrival))

    def spin_for(self, seconds: float, until: Any = None) -> bool:
        """Process messages for ``seconds`` or until ``until()``; the last value of it."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if until is not None and until():
                return True
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))
        return bool(until()) if until is not None else True

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        try:
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.context)
