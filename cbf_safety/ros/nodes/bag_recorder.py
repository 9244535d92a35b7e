"""``bag_recorder``: records topics into a rosbag2 MCAP folder, byte for byte.

Every topic of ``topics`` (all discovered topics when the list is empty), and always
``robot_description``, is subscribed as soon as a publisher of it is discovered (checked
every 0.2 s with ``get_topic_names_and_types``), with a raw subscription: the CDR bytes are
written untouched by :meth:`ResultBagWriter.write_raw`, at the node-clock time they arrived.
The subscription's QoS follows the publishers': best effort if any publisher is, transient
local (latched, e.g. ``/robot_description``) if all are, so it matches every publisher and
receives latched messages; latched topics are recorded as such. The bag goes to ``output``
(default ``rosbag2_<date>-<time>`` in the working directory), which must not exist or be
empty, and is flushed and closed when the node ends (SIGINT or SIGTERM): every message the
recorder received is in the bag. Complete chunks also reach the disk every second, so a
recorder killed outright (SIGKILL) loses at most the last second: ``cbf_safety bag-repair``
makes the rest a readable bag again.

Names resolve as the nodes' own topics do: an absolute name is used as given, a relative one
(and ``robot_description``) is in the recorder's namespace, so in the root namespace
``robot_description`` is ``/robot_description``, and a recorder started with
``-r __ns:=/arm1`` records ``/arm1/robot_description``.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from functools import partial

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from cbf_safety.core.errors import BadInputError
from cbf_safety.core.errors import one_line
from cbf_safety.experiment.bag_io import ResultBagWriter
from cbf_safety.ros import interface
from cbf_safety.ros.conversions import message_class
from cbf_safety.ros.node_parameters import NodeParameters
from cbf_safety.ros.spinning import CbfNode, spin_node

NODE = 'bag_recorder'
DISCOVERY_PERIOD_S = 0.2
FLUSH_PERIOD_S = 1.0
"""Complete chunks reach the disk this often (what a SIGKILL can lose)."""
ALWAYS_RECORDED = (interface.ROBOT_DESCRIPTION,)
"""Relative: the recorder's namespace's (``/robot_description`` in the root namespace)."""
NOT_RECORDED_BY_DEFAULT = ('/rosout', '/parameter_events')
"""Left out when ``topics`` is empty (record everything), as ``ros2 bag record -a`` does."""
QUEUE_DEPTH = 1000
"""Subscription queue of volatile topics: room for bursts while the bag is written."""


def recording_qos(publishers: list) -> tuple[QoSProfile, bool]:
    """Return the subscription QoS that matches every publisher, and whether it is latched."""
    best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                      for p in publishers)
    latched = bool(publishers) and all(
        p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers)
    depth = max([p.qos_profile.depth for p in publishers] + [1]) if latched else QUEUE_DEPTH
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    ), latched


class BagRecorderNode(CbfNode):
    """Subscribes the listed topics raw and writes what arrives to an MCAP bag."""

    def __init__(self) -> None:
        super().__init__(NODE)
        self.params = NodeParameters(self, NODE)
        output = str(self.params['output']) or time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')
        wanted = [t for t in self.params['topics'] if t]
        self.record_all = not wanted
        self.wanted = {self._resolved(t) for t in [*wanted, *ALWAYS_RECORDED]}
        self.writer = ResultBagWriter(output)
        self.received: Counter[str] = Counter()
        self.written: Counter[str] = Counter()
        self.subscribed: dict[str, str] = {}
        self._skipped: set[str] = set()
        try:
            self.create_timer(DISCOVERY_PERIOD_S, self._discover)
            self.create_timer(FLUSH_PERIOD_S, self._flush)
            self._discover()
        except BaseException:
            # Stopped while starting (SIGINT shuts the context down under _discover): the
            # node is never handed back to be destroyed, so the bag is closed here, readable.
            self.writer.close()
            raise
        what = 'all topics' if self.record_all else ', '.join(sorted(self.wanted))
        self.get_logger().info(f'recording {what} to {self.writer.folder}')

    def _resolved(self, topic: str) -> str:
        """Resolve as the nodes' own topics are (discovery reports fully qualified names).

        An absolute name stays as given, a relative one is in the recorder's namespace; a
        name rclpy cannot resolve is kept as it is (it matches nothing, as before).
        """
        try:
            return self.resolve_topic_name(topic)
        except Exception:  # rclpy raises its own types for invalid names
            return topic

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subscribed or topic in self._skipped:
                continue
            if self.record_all:
                if topic in NOT_RECORDED_BY_DEFAULT and topic not in self.wanted:
                    continue
            elif topic not in self.wanted:
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue  # only subscribers so far; no QoS to match yet
            msgtype = types[0]
            cls = message_class(msgtype)
            if cls is None or len(types) > 1:
                self._skipped.add(topic)
                self.get_logger().warn(f'{topic}: cannot record type(s) {", ".join(types)}')
                continue
            qos, latched = recording_qos(publishers)
            try:
                self.writer.add_topic(topic, msgtype, latched=latched)
            except BadInputError as err:
                self._skipped.add(topic)
                self.get_logger().warn(f'{topic}: not recorded ({one_line(err)})')
                continue
            self.create_subscription(cls, topic, partial(self._on_message, topic), qos,
                                     raw=True)
            self.subscribed[topic] = msgtype
            self.get_logger().info(f'recording {topic} [{msgtype}]'
                                   + (' (latched)' if latched else ''))

    def _flush(self) -> None:
        # Complete MCAP chunks on disk every second: a SIGKILLed recorder loses at most the
        # last second, and `cbf_safety bag-repair` recovers the rest.
        if not self.writer.closed and sum(self.written.values()):
            self.writer.flush()

    def _on_message(self, topic: str, data: bytes) -> None:
        self.received[topic] += 1
        self.writer.write_raw(topic, self.get_clock().now().nanoseconds, data)
        self.written[topic] += 1

    def destroy_node(self) -> None:
        """Close the bag (write its summary and metadata.yaml), then destroy the node."""
        if not self.writer.closed:
            self.writer.close()
            total = sum(self.written.values())
            text = f'wrote {total} messages to {self.writer.folder}: ' + ', '.join(
                f'{topic} {self.written[topic]}' for topic in sorted(self.subscribed))
            if self.context.ok():
                self.get_logger().info(text)
            else:  # SIGINT already shut rclpy down: no /rosout, the same line on the console
                print(f'[INFO] [{time.time():.9f}] [{self.get_name()}]: {text}',
                      file=sys.stderr, flush=True)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Record until SIGINT/SIGTERM; exit status 2 when the output cannot be written."""
    return spin_node(BagRecorderNode, NODE, args)


if __name__ == '__main__':
    raise SystemExit(main())
