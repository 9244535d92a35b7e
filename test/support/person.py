"""A person on ``/poses`` (PoseArray: head, torso, elbows, hands) for the tests, made on the fly.

13.5 seconds at 100 Hz: nobody (empty arrays) for 3 s (long enough for a loaded machine's
pipeline to start moving the arm); then a person walks up to 1.4 m from the base, reaches
a hand onto the arm's line, holds it there, takes it back and leaves; nobody again from
12 s. 1.5 mm noise, seeded.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cbf_safety.experiment.bag_io import ResultBagWriter, stamp_fields

T0_NS = 1_700_000_000_000_000_000
PA = 'geometry_msgs/msg/PoseArray'
TOPIC = '/poses'
ENTERS_S, LEAVES_S = 3.0, 12.0
"""The first and the last frame with the person in view, s from the start."""


def pose_array(bag, topic, stamp_ns, points, frame='world'):
    """Write one PoseArray of ``points`` (m) stamped ``stamp_ns``, received 4 ms later."""
    poses = [{'position': dict(zip('xyz', map(float, p))),
              'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}} for p in points]
    bag.write(topic, stamp_ns + 4_000_000, bag.message(
        PA, header={'stamp': stamp_fields(stamp_ns), 'frame_id': frame}, poses=poses))


def person_bag(folder: Path) -> Path:
    """13.5 s of a person at 100 Hz on /poses: nobody for 3 s, walks up, reaches a hand onto
    the arm's line and holds it there, leaves; nobody again from 12 s."""
    rate, duration = 100, LEAVES_S + 1.5
    rng = np.random.default_rng(11)
    with ResultBagWriter(folder) as bag:
        bag.add_topic('/poses', PA)
        for k in range(int(duration * rate)):
            t = k / rate
            u = t - (ENTERS_S - 1.5)  # the person's own clock: in view from u = 1.5 s
            stamp = T0_NS + k * 10_000_000
            if t < ENTERS_S or t >= LEAVES_S:
                pose_array(bag, '/poses', stamp, [])
                continue
            walk = np.clip((u - 1.5) / 2.0, 0.0, 1.0) - np.clip((u - 8.5) / 2.0, 0.0, 1.0)
            torso = np.array([3.0 - 1.6 * walk, 0.1, 1.3])     # 0.8 m/s, stops at x = 1.4
            reach = np.clip((u - 4.0) / 1.0, 0.0, 1.0) - np.clip((u - 7.0) / 1.0, 0.0, 1.0)
            rest = torso + [-0.25, -0.2, -0.45]
            hand = rest + reach * (np.array([0.8, 0.0, 0.5]) - rest)   # onto the line
            points = [torso + [0.0, 0.0, 0.35], torso, rest + [0.1, 0.0, 0.25],
                      torso + [-0.1, 0.2, -0.2], hand, torso + [-0.2, 0.25, -0.45]]
            noisy = np.array(points) + rng.normal(0.0, 0.0015, (6, 3))
            pose_array(bag, '/poses', stamp, noisy)
    return folder
