"""Fault injection on the live ``obstacle_tracker``: a fast mover and a second source.

Only the tracker runs (as its console script, :mod:`node_harness`); the test's probe publishes
mocap samples stamped now at 100 Hz on ``/vicon/box/box`` and records ``/obstacle/state`` and
``/diagnostics``, as ``test_faults.py::test_bad_mocap_samples...`` does. The tracker's rules
themselves are unit-tested in ``test_obstacle_tracker.py``; here: that the node publishes a
report after every sample its gate refuses too (a fast mover is never silence for the
filter), and that it counts the publishers of its input.
"""

from __future__ import annotations


import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import TransformStamped
from rclpy.qos import qos_profile_sensor_data
from trajectory_msgs.msg import MultiDOFJointTrajectory

from support.fault_helpers import OBSTACLE_TOPIC, diagnostics_of, start_tracker_with_publisher
from support.node_harness import RosProbe

WARN = int.from_bytes(DiagnosticStatus.WARN, 'little')
ERROR = int.from_bytes(DiagnosticStatus.ERROR, 'little')
START = np.array([1.0, -1.0, 0.5])


def _sample(stamp_ns: int, p: np.ndarray) -> TransformStamped:
    msg = TransformStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.header.frame_id = 'world'
    msg.child_frame_id = 'vicon/box/box'
    t = msg.transform.translation
    t.x, t.y, t.z = (float(v) for v in p)
    msg.transform.rotation.w = 1.0
    return msg


def _points(msg: MultiDOFJointTrajectory) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, position, velocity) of each point of an /obstacle/state message."""
    point = msg.points[0]
    return [(name, np.array([tf.translation.x, tf.translation.y, tf.translation.z]),
             np.array([tw.linear.x, tw.linear.y, tw.linear.z]))
            for name, tf, tw in zip(msg.joint_names, point.transforms, point.velocities)]


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def test_a_fast_mover_is_reported_unconfirmed_at_once_and_confirmed_within_a_few_samples(ros):
    """A box standing 0.5 s, then moving at 5 m/s (the gate allows 3 m/s) for 0.4 s.

    Every sample the tracker receives gets an ``/obstacle/state`` (never silence): first the
    two refused samples as ``box#unconfirmed`` points where they are, then the re-acquired
    track, unconfirmed, then confirmed ``box`` with the velocity within 0.3 m/s from the 10th
    received sample of the move on. The old tracker refused every sample of the move.
    """
    processes, probe = ros
    publisher, states, diagnostics = start_tracker_with_publisher(processes, probe)
    clock = probe.node.get_clock()
    velocity = np.array([0.0, 5.0, 0.0])
    sent: list[int] = []
    move_ns = None
    for i in range(90):
        now = clock.now().nanoseconds
        if i == 50:
            move_ns = now
        moved = 0.0 if move_ns is None else (now - move_ns) * 1e-9 + 0.01
        publisher.publish(_sample(now, START + velocity * moved))
        sent.append(now)
        probe.spin_for(0.01)
    probe.spin_for(1.3)  # the last states and the next once-a-second report

    def truth(ns: int) -> np.ndarray:
        return START + velocity * (max(0, ns - move_ns) * 1e-9 + (0.01 if ns >= move_ns else 0))

    moving = [msg for _, msg in states if _stamp_ns(msg) >= move_ns]
    sent_moving = [ns for ns in sent if ns >= move_ns]
    reports = diagnostics_of(diagnostics, 'obstacle_tracker')
    final = reports[-1]
    received = int(final['accepted']) + sum(int(v) for k, v in final.items()
                                            if k.startswith('rejected_'))
    # One report for every sample the tracker received (a loaded machine may drop a few
    # from its best-effort queue), accepted or refused by the gate: never silence.
    assert len(states) == received, (len(states), final)
    assert len(moving) >= 0.75 * len(sent_moving)
    sent_s = np.array(sent_moving) * 1e-9
    for msg in moving:  # each at the stamp of a sample sent (within the float's 1 µs)
        assert np.abs(sent_s - _stamp_ns(msg) * 1e-9).min() < 1e-6
    gaps = np.diff([_stamp_ns(m) for m in moving]) * 1e-9
    confirmed_at = None
    for k, msg in enumerate(moving):
        points = _points(msg)
        here = truth(_stamp_ns(msg))
        names = [name for name, _, _ in points]
        if 'box' in names and all(np.linalg.norm(p - here) < 0.01 for _, p, _ in points):
            confirmed_at = k if confirmed_at is None else confirmed_at
        if confirmed_at is None:
            assert 'box#unconfirmed' in names, (k, names)
            nearest = min(np.linalg.norm(p - here) for name, p, _ in points
                          if name == 'box#unconfirmed')
            assert nearest < 0.005, (k, nearest)
        else:
            assert names == ['box'], (k, names)
            _, p, v = points[0]
            assert np.linalg.norm(p - here) < 0.01 and np.linalg.norm(v - velocity) < 0.3, k
    assert confirmed_at is not None and confirmed_at < 12, confirmed_at

    assert int(final['reacquisitions']) == 1 and int(final['rejected_jump']) == 2, final
    assert [k for k in final if k.startswith('rejected_')] == ['rejected_jump'], final
    assert any(r['level'] == WARN and 're-acquired' in r['message'] for r in reports)
    assert all(r['level'] != ERROR for r in reports)
    print(f'\nfast mover: confirmed at the {confirmed_at + 1}th report of the move, '
          f'{len(moving)} reports for {len(sent_moving)} samples, largest gap '
          f'{gaps.max() * 1e3:.0f} ms')


def test_a_second_publisher_on_the_input_is_a_conflict(ros):
    """A second node publishes a box 0.6 m away on the same topic for 1.5 s.

    While it does, every point is ``#conflict`` and ``/diagnostics`` is ERROR naming the topic
    and the publishers (and the second stream its samples make); the second source's
    position is among the points; after it is gone the points are the confirmed ``box``
    again and the diagnostics are no longer ERROR.
    """
    processes, probe = ros
    publisher, states, diagnostics = start_tracker_with_publisher(processes, probe)
    clock = probe.node.get_clock()
    spoofer = RosProbe(processes.domain, 'spoofer')
    try:
        here, there = START, START + np.array([0.0, 0.6, 0.0])
        for i in range(30):
            publisher.publish(_sample(clock.now().nanoseconds, here))
            probe.spin_for(0.01)
        second = spoofer.node.create_publisher(TransformStamped, OBSTACLE_TOPIC,
                                               qos_profile_sensor_data)
        assert probe.spin_until(lambda: second.get_subscription_count() > 0, 10.0)
        conflict_from = clock.now().nanoseconds
        for i in range(150):
            publisher.publish(_sample(clock.now().nanoseconds, here))
            probe.spin_for(0.005)
            second.publish(_sample(clock.now().nanoseconds, there))
            probe.spin_for(0.005)
        conflict_to = clock.now().nanoseconds
        spoofer.node.destroy_publisher(second)
        probe.spin_for(0.5)
        after_from = clock.now().nanoseconds
        for i in range(100):
            publisher.publish(_sample(clock.now().nanoseconds, here))
            probe.spin_for(0.01)
        probe.spin_for(1.3)
    finally:
        spoofer.close()

    during = [msg for _, msg in states if conflict_from + 50_000_000 <= _stamp_ns(msg)
              <= conflict_to]
    assert len(during) > 100
    for msg in during:
        assert all(name == 'box#conflict' for name in msg.joint_names), msg.joint_names
    seen = [p for msg in during for _, p, _ in _points(msg)]
    assert any(np.linalg.norm(p - there) < 0.005 for p in seen)
    assert any(np.linalg.norm(p - here) < 0.005 for p in seen)
    after = [msg for _, msg in states if _stamp_ns(msg) >= after_from + 300_000_000]
    assert after and all(msg.joint_names == ['box'] for msg in after)

    reports = diagnostics_of(diagnostics, 'obstacle_tracker')
    errors = [r for r in reports if r['level'] == ERROR]
    assert errors, [r['message'] for r in reports]
    messages = [r['message'] for r in errors]
    assert all(f' on {OBSTACLE_TOPIC}' in m for m in messages), messages
    # The publishers are named as DDS discovery knows them by then (on a loaded machine a
    # node's name may still read _NODE_NAME_UNKNOWN_).
    assert any(f'2 publishers on {OBSTACLE_TOPIC} (' in m for m in messages), messages
    # The spoofer's samples also make a second stream the track does not explain.
    assert any(f'two inconsistent streams on {OBSTACLE_TOPIC}' in m for m in messages)
    assert int(reports[-1]['conflicts']) >= 1
    assert int(reports[-1]['publisher_conflicts']) >= 1
    assert reports[-1]['level'] != ERROR and reports[-1]['publishers_box'] == '1', reports[-1]
    print(f'\nsecond publisher: {len(during)} reports all #conflict, {len(errors)} ERROR '
          f'diagnostics: {errors[0]["message"]!r}')
