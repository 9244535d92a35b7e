"""``obstacle_tracker``: mocap samples in, obstacle position/velocity/acceleration out.

Stands where vicon_bridge's output meets the controller in Fig. 11 (Section VII-A): each
``geometry_msgs/TransformStamped`` of the ``input_topics`` (one topic per tracked obstacle
point, SENSOR_DATA QoS) goes through the core :class:`ObstacleTracker`, which rejects
implausible samples and differentiates the accepted ones with a causal Savitzky-Golay filter.
After every accepted sample the node publishes ``/obstacle/state``
(``trajectory_msgs/MultiDOFJointTrajectory``, INTERFACES.md): obstacle k's name, position,
velocity and acceleration in slot k of ``points[0]``, stamped with the time the estimate
refers to. Stale obstacles are left out; the estimates of the other obstacles are carried to
that stamp at constant velocity. ``/diagnostics`` reports once a second: OK, or WARN while
samples are being rejected or an obstacle is stale, with the rejection rate.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from functools import partial
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TransformStamped
from trajectory_msgs.msg import MultiDOFJointTrajectory

from cbf_safety.core.delay_predictor import DelayPredictor, DelayPredictorConfig
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.obstacle_tracker import ObstacleTracker
from cbf_safety.nodes.common import (CbfNode, MOCAP_QOS, NodeParameters, ObstacleStates, STATE_QOS,
                                     WORLD_FRAME, diagnostic_status, now_s, obstacle_state_msg,
                                     spin_node, stamp_to_s, validated)
from cbf_safety.parameters import tracker_config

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
        topics = [t for t in self.params['input_topics'] if t]
        if not topics:
            raise ConfigError('input_topics is empty: name at least one TransformStamped topic')
        if len(set(topics)) != len(topics):
            raise ConfigError(f'input_topics lists a topic twice: {topics}')
        self.names = obstacle_names(topics)
        self.tracker = ObstacleTracker(tracker_config(self.params.values), self.names)
        # Aligns the other obstacles' estimates to the stamp of the newest one (horizon 0..
        # stale_timeout, constant velocity as between two mocap frames).
        self._align = DelayPredictor(DelayPredictorConfig(
            delay_s=0.0, max_horizon_s=self.tracker.config.stale_timeout_s), 1)
        self.params.on_change(self._apply)
        self.wrong_frame = 0
        self._reported_rejections: Counter[str] = Counter()
        self._reported_wrong_frame = 0
        self.state_pub = self.create_publisher(MultiDOFJointTrajectory, '/obstacle/state',
                                               STATE_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                                     STATE_QOS)
        for topic, name in zip(topics, self.names):
            self.create_subscription(TransformStamped, topic, partial(self._on_sample, name),
                                     MOCAP_QOS)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self.get_logger().info(f'tracking {", ".join(self.names)} from {", ".join(topics)}')

    def _apply(self, values: dict[str, Any], _changed: set[str]) -> None:
        self.tracker.config = tracker_config(values)
        self._align = DelayPredictor(replace(
            self._align.config, max_horizon_s=self.tracker.config.stale_timeout_s), 1)

    def _on_sample(self, name: str, msg: TransformStamped) -> None:
        if msg.header.frame_id not in ('', WORLD_FRAME):
            self.wrong_frame += 1
            self.get_logger().warn(
                f'{name}: sample in frame {msg.header.frame_id!r}, expected {WORLD_FRAME!r}; '
                'dropped', throttle_duration_sec=5.0)
            return
        t = msg.transform.translation
        now = now_s(self)
        stamp = stamp_to_s(msg.header.stamp)
        reason = self.tracker.add_sample(name, stamp, (t.x, t.y, t.z), now)
        if reason is not None:
            self.get_logger().warn(f'{name}: sample rejected ({reason})',
                                   throttle_duration_sec=2.0)
            return
        newest = self.tracker.estimate(name, now)
        if newest is None:  # no estimate yet, or the accepted sample is already stale
            return
        names, positions, velocities, accelerations = [], [], [], []
        for other, estimate in self.tracker.estimates(now).items():
            if estimate is None:
                continue
            p, v, a = estimate.position, estimate.velocity, estimate.acceleration
            if other != name:
                p, v, _ = self._align.predict_obstacle(estimate.stamp_s, p, v, a,
                                                       newest.stamp_s)
            names.append(other)
            positions.append(p)
            velocities.append(v)
            accelerations.append(a)
        self.state_pub.publish(obstacle_state_msg(ObstacleStates(
            newest.stamp_s, names, np.array(positions), np.array(velocities),
            np.array(accelerations))))

    def _publish_diagnostics(self) -> None:
        now = now_s(self)
        rejected = self.tracker.rejected
        new_rejections = rejected - self._reported_rejections
        new_wrong_frame = self.wrong_frame - self._reported_wrong_frame
        self._reported_rejections = Counter(rejected)
        self._reported_wrong_frame = self.wrong_frame
        stale = [n for n, e in self.tracker.estimates(now).items() if e is None]
        problems = []
        if stale:
            problems.append('stale: ' + ', '.join(stale))
        if new_rejections:
            problems.append('rejecting samples: ' + ', '.join(
                f'{reason} {count}' for reason, count in sorted(new_rejections.items())))
        if new_wrong_frame:
            problems.append(f'{new_wrong_frame} samples in a wrong frame')
        values: dict[str, Any] = {
            'rejection_rate': float(self.tracker.rejection_rate),
            'accepted': self.tracker.accepted,
            'stale': ','.join(stale),
        }
        for reason in sorted(rejected):
            values[f'rejected_{reason}'] = rejected[reason]
        level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
        message = '; '.join(problems) if problems else f'tracking {len(self.names)} obstacle(s)'
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [diagnostic_status(NODE, level, message, values)]
        self.diagnostics_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; exit status 2 on unusable parameters."""
    return spin_node(ObstacleTrackerNode, NODE, args)


if __name__ == '__main__':
    raise SystemExit(main())
