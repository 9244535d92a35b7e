"""The obstacle tracker's inputs: which topics, of which kind, each point's name and radius.

A person in a cell reaches the tracker from the sources people use:

- ``transform``: ``geometry_msgs/TransformStamped``, one topic per tracked subject, as
  vicon_bridge publishes (the paper's box corner). One point, named after the topic's last
  segment (``/vicon/box/box`` → ``box``).
- ``pose_array``: ``geometry_msgs/PoseArray``, body keypoints in a fixed order (as on
  ``/poses`` of the SSM peers, a ZED or a mocap suit). Keypoint i is the point
  ``<input>/<i>``; a pose with a non-finite position is an occluded keypoint (no sample);
  an array without poses says "nobody in view".
- ``marker_array``: ``visualization_msgs/MarkerArray`` body tracks (Azure Kinect style: one
  sphere marker per joint, id = body·100 + joint). Marker ``id`` is the point
  ``<input>/<id>`` (``<input>/<ns>/<id>`` when the marker has a namespace); its joint
  index, for the radius, is ``id % 100``; a DELETE or DELETEALL marker is no sample.

Each input has radii (m): one for all its points, or one per keypoint (joint) index, the
largest of them for an index beyond the list (a 34-keypoint tracker on a config written
for 6 keypoints errs on the large side). A point that disappears (a joint occluded, a body
gone) simply gets no more samples: its track goes stale after the tracker's
``stale_timeout_s`` and is left out of the report, and a point that comes back starts a new,
unconfirmed track (no velocity is made up across the gap).

:class:`InputMonitor` keeps when each input was last heard (any message, even an empty
one): the tracker's report is published only while every input has been heard within the
timeout, so one dead input is not hidden by the others (the safety filter then stops on its
obstacle timeout).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from cbf_safety.core.errors import ConfigError

TRANSFORM = 'transform'
POSE_ARRAY = 'pose_array'
MARKER_ARRAY = 'marker_array'
INPUT_KINDS = (TRANSFORM, POSE_ARRAY, MARKER_ARRAY)

MESSAGE_TYPES = {
    TRANSFORM: 'geometry_msgs/msg/TransformStamped',
    POSE_ARRAY: 'geometry_msgs/msg/PoseArray',
    MARKER_ARRAY: 'visualization_msgs/msg/MarkerArray',
}
"""The message type of each input kind (ROS 2 ``pkg/msg/Type``)."""

KINDS_BY_TYPE = {msgtype: kind for kind, msgtype in MESSAGE_TYPES.items()}

DEFAULT_RADII_M = {TRANSFORM: 0.05, POSE_ARRAY: 0.1, MARKER_ARRAY: 0.1}
"""Radius of a point when its input names none, m: a box corner (the paper's marker), and
a body keypoint (a forearm's or a hand's half-width with some room)."""

PERSON_KEYPOINTS = ('head', 'torso', 'left_elbow', 'right_elbow', 'left_hand', 'right_hand')
"""The keypoint order of the bundled person recordings (``bags/person_*``, ``/poses``)."""

PERSON_KEYPOINT_RADII_M = (0.12, 0.20, 0.07, 0.07, 0.08, 0.08)
"""Sphere radius around each of :data:`PERSON_KEYPOINTS`, m: the head (0.2 m wide, with
room); the chest centre (a 0.35 m wide, 0.25 m deep upper torso); the elbow (forearm
half-width 0.05 m with 2 cm); the hand's centre (fingers reach about 0.08 m from it)."""

#: Marker ids of a body tracker: id = body · MARKER_BODY_STRIDE + joint.
MARKER_BODY_STRIDE = 100


def input_names(topics: Sequence[str]) -> list[str]:
    """Name each input after its topic's last segment (``/vicon/box/box`` → ``box``).

    When two topics end alike, their full names (without the leading slash) are used.
    """
    short = [topic.rstrip('/').rsplit('/', 1)[-1] for topic in topics]
    if len(set(short)) == len(short):
        return short
    return [topic.strip('/') for topic in topics]


@dataclass(frozen=True)
class ObstacleInput:
    """One input of the tracker.

    Attributes:
        topic: the topic it is read from.
        kind: ``transform``, ``pose_array`` or ``marker_array``.
        name: the input's name (the points' prefix; see :func:`input_names`).
        radii_m: one radius for all its points, or one per keypoint (joint) index, m.
    """

    topic: str
    kind: str
    name: str
    radii_m: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.kind not in INPUT_KINDS:
            raise ConfigError(f'input {self.topic!r}: kind must be one of '
                              f'{", ".join(INPUT_KINDS)}, got {self.kind!r}')
        if not self.name:
            raise ConfigError(f'input {self.topic!r} needs a name')
        radii = tuple(float(r) for r in self.radii_m) or (DEFAULT_RADII_M[self.kind],)
        for radius in radii:
            if not math.isfinite(radius) or not 0.0 <= radius <= 2.0:
                raise ConfigError(f'input {self.topic!r}: radii must be in [0, 2] m, '
                                  f'got {list(self.radii_m)}')
        object.__setattr__(self, 'radii_m', radii)

    def radius(self, index: int = 0) -> float:
        """Return the radius of keypoint (joint) ``index``, m (the largest beyond the list)."""
        radii = self.radii_m
        return radii[index] if 0 <= index < len(radii) else max(radii)

    def point_name(self, index: int | None = None, namespace: str = '') -> str:
        """Return the name of one of this input's points.

        ``transform``: the input's name; ``pose_array``: ``name/index``;
        ``marker_array``: ``name/id`` or ``name/ns/id``.
        """
        if self.kind == TRANSFORM:
            return self.name
        if namespace:
            return f'{self.name}/{namespace}/{index}'
        return f'{self.name}/{index}'

    def point_radius(self, index: int | None = None) -> float:
        """Return the radius of the point with this pose index or marker id, m."""
        if self.kind == TRANSFORM or index is None:
            return self.radius(0)
        if self.kind == MARKER_ARRAY:
            return self.radius(int(index) % MARKER_BODY_STRIDE)
        return self.radius(int(index))


def make_inputs(topics_by_kind: dict[str, Sequence[str]],
                radii_by_kind: dict[str, Sequence[float]] | None = None) -> list[ObstacleInput]:
    """Build the inputs from topic lists per kind (empty strings ignored) and radii per kind.

    Radii: for TransformStamped inputs one for all or one per input (in order); for the
    arrays one for all or one per keypoint (joint) index, shared by the inputs of a kind.

    Raises:
        ConfigError: no topic at all, a topic listed twice, an unknown kind, a bad radius.
    """
    radii_by_kind = radii_by_kind or {}
    listed: list[tuple[str, str]] = []
    for kind, topics in topics_by_kind.items():
        if kind not in INPUT_KINDS:
            raise ConfigError(f'unknown input kind {kind!r}; known: {", ".join(INPUT_KINDS)}')
        listed.extend((topic, kind) for topic in topics if topic)
    if not listed:
        raise ConfigError('no obstacle input: name at least one TransformStamped, PoseArray '
                          'or MarkerArray topic')
    topics = [topic for topic, _ in listed]
    twice = sorted({t for t in topics if topics.count(t) > 1})
    if twice:
        raise ConfigError(f'input topic(s) listed twice: {", ".join(twice)}')
    names = input_names(topics)
    transforms = [topic for topic, kind in listed if kind == TRANSFORM]
    per_topic = list(radii_by_kind.get(TRANSFORM, ()))
    if len(per_topic) > 1 and len(per_topic) != len(transforms):
        raise ConfigError(f'{len(per_topic)} radii for {len(transforms)} TransformStamped '
                          'inputs: give one radius, or one per input')
    inputs = []
    for (topic, kind), name in zip(listed, names):
        radii = tuple(radii_by_kind.get(kind, ()))
        if kind == TRANSFORM and len(radii) > 1:
            radii = (radii[transforms.index(topic)],)
        inputs.append(ObstacleInput(topic, kind, name, radii))
    return inputs


class InputMonitor:
    """When each input was last heard, by its message stamps (s).

    Any message counts, an empty array too ("nobody in view" is news); a message that is
    dropped (wrong frame, unreadable) does not.
    """

    def __init__(self, names: Sequence[str]) -> None:
        self.heard_s = {name: -math.inf for name in names}

    def heard(self, name: str, stamp_s: float) -> None:
        """Note a message of input ``name`` stamped ``stamp_s`` (the newest stamp is kept)."""
        if stamp_s > self.heard_s[name]:
            self.heard_s[name] = float(stamp_s)

    def silent(self, now_s: float, timeout_s: float) -> list[str]:
        """Return the inputs not heard within ``timeout_s`` before ``now_s`` (never heard too)."""
        return [name for name, stamp in self.heard_s.items() if not now_s - stamp <= timeout_s]
