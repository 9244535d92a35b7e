"""``bag_player``: replays a rosbag2 bag (or a single ``.mcap``) with the recording's timing.

Stands in for vicon_bridge when the obstacle motion comes from a recording (Section VII-B
replays "the same recorded VICON data" for every γ). Each message is published at its bag
(log) time relative to the first played one, divided by ``rate_factor``, after skipping
``start_offset`` seconds of the bag; ``loop`` starts again at the end, otherwise the node
exits when the bag is done.

Time: by default every ``std_msgs/Header`` stamp in a message is moved to the current clock,
``stamp + offset`` with the offset taken when playing starts (and divided like the timing,
so the relative timing of stamps and arrivals is kept), so the rest of the pipeline runs on
its ordinary clock. With ``publish_clock`` the stamps are kept and ``/clock`` is published
from the bag time instead (every 2 ms and with every message), for nodes run with
``use_sim_time``.

Messages are read and (for re-stamping) deserialized and serialized with rosbags and
published as CDR bytes on publishers of the matching rclpy type; latched topics (offered
durability transient local in the bag) are re-published latched.

A bad bag ends the node at start with one FATAL line and exit status 2, before anything is
published: missing, cut or corrupted (every message to be played is read once and counted
against the bag's index), empty, or ``start_offset`` past its end. So does a played topic
whose subscriber (e.g. ``obstacle_tracker`` on ``/vicon/box/box``) expects another message
type than the bag holds, found while waiting for the subscribers: such a stream would
never arrive.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path
from typing import Any, Callable

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import QosDurability
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock

from cbf_safety.core.errors import BadInputError, ConfigError
from cbf_safety.core.errors import one_line
from cbf_safety.experiment.bag_io import list_topics
from cbf_safety.ros import interface
from cbf_safety.ros.conversions import message_class, ns_to_stamp
from cbf_safety.ros.interface import CLOCK_QOS, EXIT_BAD_INPUT, LATCHED_QOS
from cbf_safety.ros.node_parameters import NodeParameters
from cbf_safety.ros.spinning import CbfNode, spin_node

NODE = 'bag_player'
CLOCK_PERIOD_S = 0.002
"""Wall-time period of /clock between messages when ``publish_clock`` is set, s."""
SUBSCRIBER_WAIT_S = 3.0
"""Longest wait per required subscriber (``min_subscribers``) before the first message, s."""
SETTLE_S = 0.5
"""Wait after every played topic has a subscriber, for the match to complete both ways, s."""
FINISHED_POLL_S = 0.05
"""How often the executor looks whether playback ended, s."""

PLAYBACK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
"""Played topics: reliable (matches reliable and best-effort readers), keep last 100."""

_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_HEADER = 'std_msgs/msg/Header'
_TIME = _TYPESTORE.types['builtin_interfaces/msg/Time']


def restamp(message: Any, shift: Callable[[int], int]) -> None:
    """Move every non-zero ``std_msgs/Header`` stamp in a rosbags message, in place."""
    for item in dataclasses.fields(message):
        value = getattr(message, item.name)
        if getattr(value, '__msgtype__', None) == _HEADER:
            stamp_ns = value.stamp.sec * 1_000_000_000 + value.stamp.nanosec
            if stamp_ns:
                sec, nanosec = divmod(shift(stamp_ns), 1_000_000_000)
                value.stamp = _TIME(sec=sec, nanosec=nanosec)
        elif dataclasses.is_dataclass(value):
            restamp(value, shift)
        elif isinstance(value, list):
            for element in value:
                if dataclasses.is_dataclass(element):
                    restamp(element, shift)


class _Topic:
    """A played topic: its publisher and whether its stamps can be moved."""

    def __init__(self, publisher: Any, msgtype: str, restampable: bool) -> None:
        self.publisher = publisher
        self.msgtype = msgtype
        self.restampable = restampable


class BagPlayerNode(CbfNode):
    """Publishes a bag's messages with their recorded timing, in a playback thread."""

    def __init__(self) -> None:
        super().__init__(NODE)
        self.params = NodeParameters(self, NODE)
        bag = str(self.params['bag'])
        if not bag:
            raise ConfigError('bag is empty: name a rosbag2 folder or .mcap file to play')
        list_topics(bag)  # one BadInputError line for a missing or unreadable bag
        self.rate_factor = float(self.params['rate_factor'])
        self.loop = bool(self.params['loop'])
        self.publish_clock = bool(self.params['publish_clock'])
        self.min_subscribers = int(self.params['min_subscribers'])
        self.offset_ns = round(float(self.params['start_offset']) * 1e9)
        try:
            self.reader = Reader(Path(bag))
            self.reader.open()
        except Exception as err:  # rosbags raises many types for damaged files
            raise BadInputError(f'cannot read bag {bag}: {one_line(err)}') from None
        self.topics: dict[str, _Topic] = {}
        self.connections = []
        for conn in self.reader.connections:
            if conn.topic in self.topics or (self.publish_clock and conn.topic == interface.CLOCK):
                continue
            cls = message_class(conn.msgtype)
            if cls is None:
                self.get_logger().warn(f'{conn.topic}: message type {conn.msgtype} is not '
                                       'installed; not played')
                continue
            profiles = getattr(conn.ext, 'offered_qos_profiles', None) or []
            latched = any(q.durability == QosDurability.TRANSIENT_LOCAL for q in profiles)
            publisher = self.create_publisher(cls, conn.topic,
                                              LATCHED_QOS if latched else PLAYBACK_QOS)
            self.topics[conn.topic] = _Topic(publisher, conn.msgtype,
                                             conn.msgtype in _TYPESTORE.types)
            self.connections.append(conn)
        for conn in self.reader.connections:  # every connection of a played topic
            if conn.topic in self.topics and conn not in self.connections:
                self.connections.append(conn)
        if not self.topics:
            raise BadInputError(f'bag {bag} has no topic that can be played')
        self._check_messages(bag)
        self.clock_pub = (self.create_publisher(Clock, interface.CLOCK, CLOCK_QOS)
                          if self.publish_clock else None)
        self.played = 0
        self.failure = ''
        self.failure_status = 1
        # The playback thread sets this when it is done; a timer hands the end over to the
        # executor's thread (rclpy's EventsExecutor takes no guard conditions).
        self._finished = threading.Event()
        self.create_timer(FINISHED_POLL_S, self._on_finished)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='bag_player', daemon=True)
        self._thread.start()
        self.get_logger().info(
            f'playing {bag}: {", ".join(sorted(self.topics))} at x{self.rate_factor:g}'
            + (', publishing /clock' if self.publish_clock else ', re-stamped to now'))

    def _check_messages(self, bag: str) -> None:
        """Read every message to be played once: refuse an empty, cut or corrupted bag.

        rosbags writes no chunk checksums, so a damaged chunk can decompress into garbage:
        the messages are counted against the bag's index and the re-stamped ones decoded,
        so a bad file ends the node at start (exit 2) instead of halfway through playing.

        Raises:
            BadInputError: No message to play (also when ``start_offset`` is past the end),
                or a message that cannot be read.
        """
        expected = sum(conn.msgcount for conn in self.connections)
        if not expected:
            raise BadInputError(f'bag {bag} is empty: no message on '
                                f'{", ".join(sorted(self.topics))}')
        length_s = (self.reader.end_time - self.reader.start_time) * 1e-9
        if self.offset_ns and self.reader.start_time + self.offset_ns >= self.reader.end_time:
            raise BadInputError(f'start_offset {self.offset_ns * 1e-9:g} s is past the end of '
                                f'bag {bag} ({length_s:.3f} s long)')
        count = 0
        try:
            for conn, _, raw in self.reader.messages(connections=self.connections):
                if self.topics[conn.topic].restampable:
                    _TYPESTORE.deserialize_cdr(bytes(raw), conn.msgtype)
                count += 1
        except Exception as err:  # bad chunk, bad CDR, ...
            raise BadInputError(f'cannot read bag {bag}: corrupted after {count} messages '
                                f'({one_line(err)})') from None
        if count != expected:
            raise BadInputError(f'cannot read bag {bag}: corrupted (read {count} of the '
                                f'{expected} messages its index lists)')

    def _type_conflict(self) -> str:
        """Return why a played topic cannot reach its subscribers (another type), or ''."""
        for name, topic in self.topics.items():
            for info in self.get_subscriptions_info_by_topic(name):
                if info.topic_type != topic.msgtype:
                    return (f'wrong message type on {name}: the bag holds {topic.msgtype}, '
                            f'but {info.node_name} subscribes {info.topic_type}')
        return ''

    def destroy_node(self) -> None:
        """Stop the playback thread and close the bag, then destroy the node."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self.reader.close()
        super().destroy_node()

    def _run(self) -> None:
        """Play in the playback thread; hand the end over to the executor's thread."""
        try:
            self._wait_for_subscribers()
            conflict = self._type_conflict()
            if conflict:
                self.failure, self.failure_status = conflict, EXIT_BAD_INPUT
                self._stop.set()
            while not self._stop.is_set():
                count = self._play_once()
                if not self.loop or count == 0:
                    break
        except Exception as err:
            if self._stop.is_set() or not self.context.ok():
                return  # the node is shutting down: a publish raced with it
            self.failure = one_line(err)
        if (self.failure or not self._stop.is_set()) and self.context.ok():
            self._finished.set()

    def _on_finished(self) -> None:
        """Run by the executor: once playback ended, report and end the spin in main()."""
        if not self._finished.is_set():
            return
        self._finished.clear()
        if self.failure_status == EXIT_BAD_INPUT:
            self.get_logger().fatal(f'{self.failure}; nothing played')
        elif self.failure:
            self.get_logger().error(f'playback failed: {self.failure}')
        else:
            self.get_logger().info(f'done: {self.played} messages played')
        self.context.try_shutdown()

    def _wait_for_subscribers(self) -> None:
        """Give discovery a moment: wait for ``min_subscribers`` on each played topic.

        (And one on /clock.) A publisher sees a subscription before the subscription has
        matched the publisher in turn; messages sent in between are lost, so playing starts
        ``SETTLE_S`` later.
        A recorder that subscribes once it has seen the player's publisher (to learn the
        type) comes after the tracker: ``min_subscribers`` 2 waits for both.
        """
        publishers = {name: (t.publisher, self.min_subscribers)
                      for name, t in self.topics.items()}
        if self.clock_pub is not None:
            publishers[interface.CLOCK] = (self.clock_pub, 1)
        start = time.monotonic()
        # Per subscriber: the recorder's comes after discovering the player (measured 2.6 s).
        wait_s = SUBSCRIBER_WAIT_S * self.min_subscribers
        while time.monotonic() - start < wait_s and not self._stop.is_set():
            if self._type_conflict():
                return
            if all(p.get_subscription_count() >= count for p, count in publishers.values()):
                self._stop.wait(SETTLE_S)
                self.get_logger().info(
                    f'subscribers matched after {time.monotonic() - start:.2f} s')
                return
            self._stop.wait(0.02)
        missing = [name for name, (p, count) in publishers.items()
                   if p.get_subscription_count() < count]
        self.get_logger().info(f'playing; no subscriber yet on {", ".join(missing)}')

    def _play_once(self) -> int:
        start_ns = self.reader.start_time + self.offset_ns
        wall0 = time.monotonic_ns()
        ros0 = self.get_clock().now().nanoseconds
        factor = self.rate_factor

        def shift(stamp_ns: int) -> int:
            return ros0 + round((stamp_ns - start_ns) / factor)

        count = 0
        for conn, log_ns, raw in self.reader.messages(connections=self.connections,
                                                      start=start_ns):
            due = wall0 + (log_ns - start_ns) / factor
            if not self._wait_until(due, wall0, start_ns):
                return count
            topic = self.topics[conn.topic]
            data = bytes(raw)
            if self.clock_pub is not None:
                self.clock_pub.publish(Clock(clock=ns_to_stamp(log_ns)))
            elif topic.restampable:
                message = _TYPESTORE.deserialize_cdr(data, topic.msgtype)
                restamp(message, shift)
                data = bytes(_TYPESTORE.serialize_cdr(message, topic.msgtype))
            topic.publisher.publish(data)
            count += 1
            self.played += 1
        return count

    def _wait_until(self, due_ns: float, wall0: int, start_ns: int) -> bool:
        """Sleep until ``due_ns`` (monotonic), ticking /clock meanwhile; False when stopped."""
        while True:
            left = (due_ns - time.monotonic_ns()) * 1e-9
            if self._stop.is_set():
                return False
            if left <= 0.0:
                return True
            if self.clock_pub is None:
                self._stop.wait(left)
                continue
            self._stop.wait(min(left, CLOCK_PERIOD_S))
            bag_ns = start_ns + round((time.monotonic_ns() - wall0) * self.rate_factor)
            if time.monotonic_ns() < due_ns:
                self.clock_pub.publish(Clock(clock=ns_to_stamp(bag_ns)))


def main(args: list[str] | None = None) -> int:
    """Play the bag until it ends (or SIGINT/SIGTERM).

    Exit status 0 when done; 2 for a bag that is missing, cut, corrupted or empty, or whose
    topic has a subscriber of another message type; 1 when playback failed.
    """
    return spin_node(BagPlayerNode, NODE, args)


if __name__ == '__main__':
    raise SystemExit(main())
