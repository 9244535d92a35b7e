"""``obstacle_tracker``: mocap samples in, every obstacle point to keep clear of out.

Stands where vicon_bridge's output meets the controller in Fig. 11 (Section VII-A): each
``geometry_msgs/TransformStamped`` of the ``input_topics`` (one topic per tracked obstacle
point, SENSOR_DATA QoS) goes through the core :class:`ObstacleTracker`, which rejects
implausible samples, differentiates the accepted ones with a causal Savitzky-Golay filter,
keeps the samples its gate refuses as candidates (re-acquiring a fast or reappearing obstacle
from them, or reporting a second source) and marks tracks too young for a velocity. After
every sample that was accepted or became a candidate the node publishes ``/obstacle/state``
(``trajectory_msgs/MultiDOFJointTrajectory``, docs/INTERFACES.md) from
:meth:`ObstacleTracker.report`: every point the filter must keep clear of, name, position,
velocity and acceleration in slot k of ``points[0]``, all at the newest sample's stamp; names
``box``, ``box#unconfirmed``, ``box#conflict`` (:mod:`cbf_safety.core.obstacle_states`). So a
stream the gate refuses reaches the filter as unconfirmed points from its first sample, never
as silence. Stale points are left out.

Before each sample the node counts the publishers of its topic (``count_publishers``: 7.5 µs
measured, 7 % of the 110 µs the whole sample callback takes, so no timer is needed) and tells
the tracker: with two, all points of that input are ``#conflict``. ``/diagnostics`` reports
once a second: ERROR while an input is in conflict (or was since the last report), naming
the input and why (``2 publishers on /vicon/box/box (bag_player, spoofer)``, ``two
inconsistent streams on /vicon/box/box``); WARN while a point is unconfirmed, a track was
re-acquired, samples are being rejected or an obstacle is stale; OK otherwise; counts as
key-values.
"""

from __future__ import annotations

from collections import Counter
from functools import partial
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TransformStamped
from trajectory_msgs.msg import MultiDOFJointTrajectory

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.obstacle_states import UNCONFIRMED, point_status
from cbf_safety.core.obstacle_tracker import ObstacleTracker
from cbf_safety.experiment.parameters import tracker_config
from cbf_safety.ros import interface
from cbf_safety.ros.conversions import diagnostic_array, now_s, obstacle_state_msg, stamp_to_s
from cbf_safety.ros.interface import MOCAP_QOS, STATE_QOS, WORLD_FRAME
from cbf_safety.ros.node_parameters import NodeParameters, validated
from cbf_safety.ros.spinning import CbfNode, spin_node

NODE = 'obstacle_tracker'
DIAGNOSTICS_PERIOD_S = 1.0


def obstacle_names(topics: list[str]) -> list[str]:
    """Name each obstacle after its topic's last segment (``/vicon/box/box`` → ``box``).

    When two topics end alike, their full names (without the leading slash) are used.
    """
    short = [topic.rstrip('/').rsplit('/', 1)[-1] for topic in topics]
    if len(set(short)) == len(short):
        return short
    return [topic.strip('/') for topic in topics]


class ObstacleTrackerNode(CbfNode):
    """Validates and differentiates mocap samples; publishes ``/obstacle/state``."""

    def __init__(self) -> None:
        super().__init__(NODE)
        self.params = NodeParameters(self, NODE)
        self.params.validator = validated(tracker_config)
        inputs = [t for t in self.params['input_topics'] if t]
        if not inputs:
            raise ConfigError('input_topics is empty: name at least one TransformStamped topic')
        if len(set(inputs)) != len(inputs):
            raise ConfigError(f'input_topics lists a topic twice: {inputs}')
        self.names = obstacle_names(inputs)
        self.topics = dict(zip(self.names, inputs))
        self.tracker = ObstacleTracker(tracker_config(self.params.values), self.names)
        self.params.on_change(self._apply)
        self.wrong_frame = 0
        self._reported_rejections: Counter[str] = Counter()
        self._reported_wrong_frame = 0
        self._reported_counts = self._counts()
        self._publisher_counts = {name: 0 for name in self.names}
        self._publisher_nodes = {name: '' for name in self.names}
        # Conflict messages since the last diagnostics (a dict as an ordered set).
        self._conflicted: dict[str, None] = {}
        self.state_pub = self.create_publisher(MultiDOFJointTrajectory, interface.OBSTACLE_STATE,
                                               STATE_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, interface.DIAGNOSTICS,
                                                     STATE_QOS)
        for topic, name in zip(inputs, self.names):
            subscription = self.create_subscription(
                TransformStamped, topic, partial(self._on_sample, name), MOCAP_QOS)
            # Resolved (an absolute name as given; a relative one in the node's namespace;
            # remaps applied): the name whose publishers are counted.
            self.topics[name] = subscription.topic_name
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self.get_logger().info(f'tracking {", ".join(self.names)} '
                               f'from {", ".join(self.topics.values())}')

    def _apply(self, values: dict[str, Any], _changed: set[str]) -> None:
        self.tracker.config = tracker_config(values)

    def _count_publishers(self, name: str) -> int:
        """Count the publishers of ``name``'s topic and tell the tracker (a change is logged)."""
        topic = self.topics[name]
        count = self.count_publishers(topic)
        if count != self._publisher_counts[name]:
            self._publisher_counts[name] = count
            # Who they are, looked up on a change only (90 µs).
            nodes = sorted(info.node_name for info in self.get_publishers_info_by_topic(topic))
            self._publisher_nodes[name] = ', '.join(nodes)
            if count > 1:
                self.get_logger().error(f'{count} publishers on {topic} ({", ".join(nodes)}): '
                                        f'points of {name} are reported as conflict')
        self.tracker.set_publishers(name, count)
        return count

    def _note_conflicts(self, name: str, now: float) -> None:
        """Keep the input's conflicts for the next diagnostics (it reports what it missed)."""
        for why in self.tracker.conflict_reasons(name, now):
            text = f'{why} on {self.topics[name]}'
            if why.endswith('publishers') and self._publisher_nodes[name]:
                text += f' ({self._publisher_nodes[name]})'
            self._conflicted[text] = None

    def _on_sample(self, name: str, msg: TransformStamped) -> None:
        if msg.header.frame_id not in ('', WORLD_FRAME):
            self.wrong_frame += 1
            self.get_logger().warn(
                f'{name}: sample in frame {msg.header.frame_id!r}, expected {WORLD_FRAME!r}; '
                'dropped', throttle_duration_sec=5.0)
            return
        self._count_publishers(name)
        t = msg.transform.translation
        now = now_s(self)
        stamp = stamp_to_s(msg.header.stamp)
        reason = self.tracker.add_sample(name, stamp, (t.x, t.y, t.z), now)
        if reason is not None:
            what = 'kept as a candidate' if self.tracker.reported else 'rejected'
            self.get_logger().warn(f'{name}: sample {what} ({reason})',
                                   throttle_duration_sec=2.0)
        self._note_conflicts(name, now)
        if not self.tracker.reported:
            return
        report = self.tracker.report(now)
        if report.names:  # else the sample itself was already stale
            self.state_pub.publish(obstacle_state_msg(report))

    def _counts(self) -> dict[str, int]:
        tracker = self.tracker
        return {'reacquisitions': tracker.reacquisitions, 'conflicts': tracker.conflicts,
                'publisher_conflicts': tracker.publisher_conflicts,
                'dismissed': tracker.dismissed}

    def _publish_diagnostics(self) -> None:
        now = now_s(self)
        tracker = self.tracker
        for name in self.names:
            self._count_publishers(name)
            self._note_conflicts(name, now)
        errors, self._conflicted = list(self._conflicted), {}
        rejected = tracker.rejected
        new_rejections = rejected - self._reported_rejections
        new_wrong_frame = self.wrong_frame - self._reported_wrong_frame
        counts = self._counts()
        new = {key: counts[key] - self._reported_counts[key] for key in counts}
        self._reported_rejections = Counter(rejected)
        self._reported_wrong_frame = self.wrong_frame
        self._reported_counts = counts
        report = tracker.report(now)
        unconfirmed = sorted({point_status(point)[0] for point, status
                              in zip(report.names, report.statuses()) if status == UNCONFIRMED})
        stale = [n for n, e in tracker.estimates(now).items() if e is None]
        problems = []
        if unconfirmed:
            problems.append('unconfirmed: ' + ', '.join(unconfirmed))
        if new['reacquisitions']:
            problems.append(f're-acquired {new["reacquisitions"]} time(s)')
        if stale:
            problems.append('stale: ' + ', '.join(stale))
        if new_rejections:
            problems.append('rejecting samples: ' + ', '.join(
                f'{reason} {count}' for reason, count in sorted(new_rejections.items())))
        if new_wrong_frame:
            problems.append(f'{new_wrong_frame} samples in a wrong frame')
        values: dict[str, Any] = {
            'rejection_rate': float(tracker.rejection_rate),
            'accepted': tracker.accepted,
            'stale': ','.join(stale),
            'unconfirmed': ','.join(unconfirmed),
            'conflict': ','.join(n for n in self.names if tracker.conflict(n, now)),
            **counts,
        }
        for reason in sorted(rejected):
            values[f'rejected_{reason}'] = rejected[reason]
        for name in self.names:
            values[f'publishers_{name}'] = self._publisher_counts[name]
        if errors:
            level = DiagnosticStatus.ERROR
        else:
            level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
        message = '; '.join(errors + problems) if errors or problems else \
            f'tracking {len(self.names)} obstacle(s)'
        self.diagnostics_pub.publish(diagnostic_array(self, NODE, level, message, values))


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; exit status 2 on unusable parameters."""
    return spin_node(ObstacleTrackerNode, NODE, args)


if __name__ == '__main__':
    raise SystemExit(main())
