"""``obstacle_tracker``: mocap and body-tracker samples in, every point to keep clear of out.

Stands where vicon_bridge's output meets the controller in Fig. 11 (Section VII-A). Its
inputs (:mod:`cbf_safety.core.obstacle_inputs`, SENSOR_DATA QoS, any number at once):
``geometry_msgs/TransformStamped`` topics (``input_topics``, one point each, as vicon_bridge
publishes), ``geometry_msgs/PoseArray`` body keypoints (``pose_array_topics``: pose i is the
point ``<input>/i``; a NaN pose is an occluded keypoint; an empty array: nobody in view) and
``visualization_msgs/MarkerArray`` body tracks (``marker_array_topics``: marker id
body·100 + joint is the point ``<input>/<id>``). Each point has its radius (``input_radii``,
``pose_array_radii``, ``marker_array_radii``) and goes through the core
:class:`ObstacleTracker`, which rejects implausible samples, differentiates the accepted ones
with a causal Savitzky-Golay filter, keeps the samples its gate refuses as candidates
(re-acquiring a fast or reappearing point from them, or reporting a second source) and marks
tracks too young for a velocity. A point that vanishes gets no samples and goes stale; one
that comes back starts an unconfirmed track.

After every message that brought a sample the tracker took in (accepted or a candidate), or
that said "nobody" (an array without a usable point), the node publishes ``/obstacle/state``
(``trajectory_msgs/MultiDOFJointTrajectory``, docs/INTERFACES.md) from
:meth:`ObstacleTracker.report`: every point the filter must keep clear of, name, position,
velocity, acceleration and radius in slot k of ``points[0]``, all at the newest sample's
stamp; names ``box``, ``box#unconfirmed``, ``box#conflict``, ``poses/4``
(:mod:`cbf_safety.core.obstacle_states`). A report without points says every input was heard
and none sees anybody. Stale points are left out. While an input has been silent for
``stale_timeout`` (never heard, or its publisher died) nothing is published: one dead input
is not hidden by the others, and the filter stops on its obstacle timeout.

Before each message the node counts the publishers of its topic (``count_publishers``: 7.5 µs
measured) and tells the tracker: with two, all points of that input are ``#conflict``.
``/diagnostics`` reports once a second: ERROR while an input is in conflict (or was since the
last report), naming the input and why (``2 publishers on /vicon/box/box (bag_player,
spoofer)``, ``two inconsistent streams on /vicon/box/box``); WARN while an input is silent, a
point is unconfirmed, a track was re-acquired, samples are being rejected or an obstacle is stale;
OK otherwise; counts as key-values.
"""

from __future__ import annotations

import math
from collections import Counter
from functools import partial
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray, TransformStamped
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from cbf_safety.core.obstacle_inputs import (MARKER_ARRAY, POSE_ARRAY, TRANSFORM, InputMonitor,
                                             ObstacleInput)
from cbf_safety.core.obstacle_states import UNCONFIRMED, point_status
from cbf_safety.core.obstacle_tracker import ObstacleTracker
from cbf_safety.experiment.parameters import obstacle_inputs, tracker_config
from cbf_safety.ros import interface
from cbf_safety.ros.conversions import diagnostic_array, now_s, obstacle_state_msg, stamp_to_s
from cbf_safety.ros.interface import MOCAP_QOS, STATE_QOS, WORLD_FRAME
from cbf_safety.ros.node_parameters import NodeParameters, validated
from cbf_safety.ros.spinning import CbfNode, spin_node

NODE = 'obstacle_tracker'
DIAGNOSTICS_PERIOD_S = 1.0
#: A point nothing came of for this long is no longer tracked at all (a body long gone), s.
FORGET_AFTER_S = 5.0
#: The marker types that stand for a body joint (sphere, cube, cylinder); others are ignored.
JOINT_MARKER_TYPES = (Marker.SPHERE, Marker.CUBE, Marker.CYLINDER)
MESSAGE_CLASSES = {TRANSFORM: TransformStamped, POSE_ARRAY: PoseArray,
                   MARKER_ARRAY: MarkerArray}

#: One sample of a message: (key: pose index or marker id, marker namespace, stamp s, xyz m).
Sample = tuple[Any, str, float, tuple[float, float, float]]


def _in_world(frame_id: str) -> bool:
    return frame_id in ('', WORLD_FRAME)


class ObstacleTrackerNode(CbfNode):
    """Validates and differentiates obstacle samples; publishes ``/obstacle/state``."""

    def __init__(self) -> None:
        super().__init__(NODE)
        self.params = NodeParameters(self, NODE)
        self.params.validator = validated(tracker_config)
        self.inputs = obstacle_inputs(self.params.values)
        self.input_names = [spec.name for spec in self.inputs]
        self.tracker = ObstacleTracker(tracker_config(self.params.values))
        self.monitor = InputMonitor(self.input_names)
        # The points each input has brought so far (a dict as an ordered set).
        self._points: dict[str, dict[str, None]] = {spec.name: {} for spec in self.inputs}
        self._publisher_counts = {name: 0 for name in self.input_names}
        self._publisher_nodes = {name: '' for name in self.input_names}
        for spec in self.inputs:
            if spec.kind == TRANSFORM:
                self._ensure(spec, None, '')
        self.params.on_change(self._apply)
        self.wrong_frame = 0
        self.occluded = 0
        self.ignored_markers = 0
        self.silent_skips = 0
        self._reported_rejections: Counter[str] = Counter()
        self._reported_wrong_frame = 0
        self._reported_counts = self._counts()
        self.topics = {spec.name: spec.topic for spec in self.inputs}
        # Conflict messages since the last diagnostics (a dict as an ordered set).
        self._conflicted: dict[str, None] = {}
        self.state_pub = self.create_publisher(MultiDOFJointTrajectory, interface.OBSTACLE_STATE,
                                               STATE_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, interface.DIAGNOSTICS,
                                                     STATE_QOS)
        for spec in self.inputs:
            subscription = self.create_subscription(
                MESSAGE_CLASSES[spec.kind], spec.topic, partial(self._on_message, spec),
                MOCAP_QOS)
            # Resolved (an absolute name as given; a relative one in the node's namespace;
            # remaps applied): the name whose publishers are counted.
            self.topics[spec.name] = subscription.topic_name
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        described = ', '.join(f'{self.topics[spec.name]} [{MESSAGE_CLASSES[spec.kind].__name__}]'
                              for spec in self.inputs)
        self.get_logger().info(f'tracking {len(self.inputs)} input(s): {described}')

    @property
    def names(self) -> list[str]:
        """The obstacle points tracked now."""
        return list(self.tracker.names)

    def _apply(self, values: dict[str, Any], _changed: set[str]) -> None:
        self.tracker.config = tracker_config(values)

    def _ensure(self, spec: ObstacleInput, key: Any, namespace: str) -> str:
        """Return the point's name, tracking it (with its radius) from its first sample on."""
        name = spec.point_name(key, namespace)
        points = self._points[spec.name]
        if name not in points or name not in self.tracker.names:
            self.tracker.add_point(name, spec.point_radius(key))
            self.tracker.set_publishers(name, self._publisher_counts[spec.name])
            points[name] = None
        return name

    def _count_publishers(self, spec: ObstacleInput) -> int:
        """Count the publishers of the input's topic, tell the tracker (a change is logged)."""
        topic = self.topics[spec.name]
        count = self.count_publishers(topic)
        if count != self._publisher_counts[spec.name]:
            self._publisher_counts[spec.name] = count
            # Who they are, looked up on a change only (90 µs).
            nodes = sorted(info.node_name for info in self.get_publishers_info_by_topic(topic))
            self._publisher_nodes[spec.name] = ', '.join(nodes)
            if count > 1:
                self.get_logger().error(f'{count} publishers on {topic} ({", ".join(nodes)}): '
                                        f'points of {spec.name} are reported as conflict')
        for point in self._points[spec.name]:
            if point in self.tracker.names:
                self.tracker.set_publishers(point, count)
        return count

    def _note_conflicts(self, spec: ObstacleInput, now: float) -> None:
        """Keep the input's conflicts for the next diagnostics (it reports what it missed)."""
        reasons: dict[str, None] = {}
        for point in self._points[spec.name]:
            if point in self.tracker.names:
                for why in self.tracker.conflict_reasons(point, now):
                    reasons[why] = None
        for why in reasons:
            text = f'{why} on {self.topics[spec.name]}'
            if why.endswith('publishers') and self._publisher_nodes[spec.name]:
                text += f' ({self._publisher_nodes[spec.name]})'
            self._conflicted[text] = None

    def _samples(self, spec: ObstacleInput, msg: Any, now: float
                 ) -> tuple[float, list[Sample]]:
        """Return the message's stamp (s) and samples (key, namespace, stamp, xyz).

        Samples outside the world frame are dropped (counted); occluded keypoints (a pose
        that is not finite) and non-joint markers are skipped (counted).
        """
        if spec.kind == TRANSFORM:
            stamp = stamp_to_s(msg.header.stamp)
            if not _in_world(msg.header.frame_id):
                return self._wrong_frame(spec, msg.header.frame_id)
            t = msg.transform.translation
            return stamp, [(None, '', stamp, (t.x, t.y, t.z))]
        if spec.kind == POSE_ARRAY:
            stamp = stamp_to_s(msg.header.stamp)
            if not _in_world(msg.header.frame_id):
                return self._wrong_frame(spec, msg.header.frame_id)
            samples = []
            for i, pose in enumerate(msg.poses):
                p = pose.position
                xyz = (p.x, p.y, p.z)
                if all(math.isfinite(c) for c in xyz):
                    samples.append((i, '', stamp, xyz))
                else:
                    self.occluded += 1
            return stamp, samples
        samples = []
        stamp = -math.inf
        for marker in msg.markers:
            if marker.action != Marker.ADD or marker.type not in JOINT_MARKER_TYPES:
                self.ignored_markers += 1
                continue
            if not _in_world(marker.header.frame_id):
                self._wrong_frame(spec, marker.header.frame_id)
                continue
            p = marker.pose.position
            marker_stamp = stamp_to_s(marker.header.stamp)
            samples.append((marker.id, marker.ns, marker_stamp, (p.x, p.y, p.z)))
            stamp = max(stamp, marker_stamp)
        return (stamp if math.isfinite(stamp) else now), samples

    def _wrong_frame(self, spec: ObstacleInput, frame: str) -> tuple[float, list[Sample]]:
        self.wrong_frame += 1
        self.log_throttled(5.0, 'warn', f'{spec.name}: sample in frame {frame!r}, expected '
                                        f'{WORLD_FRAME!r}; dropped')
        return math.nan, []

    def _on_message(self, spec: ObstacleInput, msg: Any) -> None:
        now = now_s(self)
        stamp, samples = self._samples(spec, msg, now)
        if math.isnan(stamp):
            return  # dropped: not heard
        self.monitor.heard(spec.name, stamp)
        self._count_publishers(spec)
        reported = False
        for key, namespace, sample_stamp, xyz in samples:
            name = self._ensure(spec, key, namespace)
            reason = self.tracker.add_sample(name, sample_stamp, xyz, now)
            reported |= self.tracker.reported
            if reason is not None:
                what = 'kept as a candidate' if self.tracker.reported else 'rejected'
                self.log_throttled(2.0, 'warn', f'{name}: sample {what} ({reason})')
        self._note_conflicts(spec, now)
        nobody = spec.kind != TRANSFORM and not samples
        if not (reported or nobody):
            return
        silent = self.monitor.silent(now, self.tracker.config.stale_timeout_s)
        if silent:
            self.silent_skips += 1
            self.log_throttled(2.0, 'warn', f'not publishing: no message from '
                                            f'{", ".join(self.topics[n] for n in silent)} for '
                                            f'{self.tracker.config.stale_timeout_s:g} s')
            return
        report = self.tracker.report(now)
        if report.names or nobody:  # else the sample itself was already stale
            self.state_pub.publish(obstacle_state_msg(report))

    def _counts(self) -> dict[str, int]:
        tracker = self.tracker
        return {'reacquisitions': tracker.reacquisitions, 'conflicts': tracker.conflicts,
                'publisher_conflicts': tracker.publisher_conflicts,
                'dismissed': tracker.dismissed}

    def _publish_diagnostics(self) -> None:
        now = now_s(self)
        tracker = self.tracker
        for spec in self.inputs:
            self._count_publishers(spec)
            self._note_conflicts(spec, now)
        for gone in tracker.forget(now, FORGET_AFTER_S):
            for points in self._points.values():
                points.pop(gone, None)
        silent = self.monitor.silent(now, tracker.config.stale_timeout_s)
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
        if silent:
            problems.append('silent, not publishing: ' + ', '.join(
                self.topics[name] for name in silent))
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
            'conflict': ','.join(n for n in tracker.names if tracker.conflict(n, now)),
            'silent': ','.join(silent),
            'points': len(tracker.names),
            'occluded': self.occluded,
            'ignored_markers': self.ignored_markers,
            **counts,
        }
        for reason in sorted(rejected):
            values[f'rejected_{reason}'] = rejected[reason]
        for name in self.input_names:
            values[f'publishers_{name}'] = self._publisher_counts[name]
        if errors:
            level = DiagnosticStatus.ERROR
        else:
            level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
        message = '; '.join(errors + problems) if errors or problems else \
            f'tracking {len(tracker.names)} point(s) from {len(self.inputs)} input(s)'
        self.diagnostics_pub.publish(diagnostic_array(self, NODE, level, message, values))


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; exit status 2 on unusable parameters."""
    return spin_node(ObstacleTrackerNode, NODE, args)


if __name__ == '__main__':
    raise SystemExit(main())
