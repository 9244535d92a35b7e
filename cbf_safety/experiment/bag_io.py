"""Read recorded obstacle tracks from rosbag2/MCAP bags and write result bags.

Reading: a VICON track as published by vicon_bridge (paper Sec. VII-A: the top corner of
a box tracked at 100 Hz), i.e. ``geometry_msgs/msg/TransformStamped`` messages, becomes
an :class:`ObstacleRecording` of numpy arrays (seconds, metres). Every problem with the
file is reported as one :class:`~cbf_safety.core.errors.BadInputError` line; no library
traceback escapes.

Writing: :class:`ResultBagWriter` writes a rosbag2 folder: ``metadata.yaml`` (version 9,
``ros_distro: jazzy``, laid out as rosbag2 0.26 writes it) and one zstd chunk-compressed
``.mcap`` written with the ``mcap`` library the way rosbag2 Jazzy's MCAP storage plugin
writes it: profile ``ros2``; per channel the metadata ``offered_qos_profiles`` (the QoS as
YAML) and ``topic_type_hash`` (the RIHS01 type hash); a ``rosbag2`` metadata record with
the serialized bag metadata; the summary CRC. Beyond rosbag2's defaults (its chunk and
data-section CRCs are 0), every chunk carries the CRC of its records and the data section
one of its bytes. So the ``.mcap`` alone tells ``ros2 bag``, the ``mcap`` CLI and Foxglove
everything.

Neither part imports rclpy; messages are ``rosbags`` typestore objects (ROS 2 Jazzy store).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import os
import re
import sys
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from types import TracebackType
from typing import Any, Sequence

import numpy as np
import yaml
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from cbf_safety.core.errors import BadInputError, ConfigError, one_line
from cbf_safety.core.obstacle_inputs import (KINDS_BY_TYPE, MARKER_ARRAY, TRANSFORM,
                                             ObstacleInput, make_inputs)
from cbf_safety.experiment.obstacle_samples import ObstacleSamples

TRANSFORM_STAMPED = 'geometry_msgs/msg/TransformStamped'
"""The obstacle message type (what vicon_bridge publishes)."""

DEFAULT_OBSTACLE_TOPIC = '/vicon/box/box'
"""The preferred obstacle topic when a bag holds several TransformStamped topics."""

ROSBAG2_VERSION = 9
"""rosbag2 metadata version written (the one ROS 2 Jazzy's rosbag2 0.26 writes)."""

ROS_DISTRO = 'jazzy'
"""``ros_distro`` written in the metadata (the distribution of the message definitions)."""

MCAP_PROFILE = 'ros2'
"""The MCAP header profile of rosbag2 files."""

CHUNK_SIZE = 1 << 20
"""Uncompressed bytes after which an MCAP chunk is closed."""

_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

# rmw's "infinite" duration as rosbag2 (Jazzy) stores it in offered_qos_profiles.
_INFINITE = {'sec': 9223372036, 'nsec': 854775807}
_RIHS01 = re.compile(r'RIHS01_[0-9a-f]{64}')
# rosidl maps a .msg ``char`` to IDL ``uint8``: the type description (and its hash) has a
# uint8 there. The schema spells it so; then its REP-2011 hash is the one rosidl computes.
_CHAR_FIELD = re.compile(r'^char(?=[\s\[])', re.MULTILINE)
_IDL_HEADER = '=' * 80 + '\nIDL: '
_NO_MESSAGE_TIME = 2**63 - 1  # rosbag2's starting_time of a bag without messages


def offered_qos(latched: bool) -> dict[str, Any]:
    """Return the offered QoS recorded for a topic, as rosbag2 Jazzy serializes a profile.

    Keys in rosbag2's order; reliable, keep_last 10, volatile, or, when latched,
    transient_local with depth 1 (what ``ros2 bag play`` needs to re-publish it latched).
    """
    return {
        'history': 'keep_last',
        'depth': 1 if latched else 10,
        'reliability': 'reliable',
        'durability': 'transient_local' if latched else 'volatile',
        'deadline': dict(_INFINITE),
        'lifespan': dict(_INFINITE),
        'liveliness': 'automatic',
        'liveliness_lease_duration': dict(_INFINITE),
        'avoid_ros_namespace_conventions': False,
    }


class _Rosbag2Dumper(yaml.SafeDumper):
    """yaml-cpp's block layout (sequences indented under their key), never aliases."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        """Indent block sequences inside mappings, as yaml-cpp does."""
        super().increase_indent(flow, False)

    def ignore_aliases(self, data: Any) -> bool:
        """Write repeated values out (rosbag2 readers expect no anchors)."""
        return True


def _yaml(data: Any) -> str:
    """Dump as rosbag2 (yaml-cpp) does: block style, keys in the given order, no wrapping."""
    return yaml.dump(data, Dumper=_Rosbag2Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=2**31 - 1)


def _share_prefixes() -> list[Path]:
    """Install prefixes whose ``share/`` may hold ROS interface files: ament's, then ours."""
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
                if p]
    return [*prefixes, Path(sys.prefix)]


@functools.lru_cache(maxsize=None)
def installed_type_hash(msgtype: str) -> str | None:
    """Return the RIHS01 type hash the installed interface package declares, if any.

    Every ROS 2 interface package (since Iron) installs ``share/<pkg>/msg/<Type>.json``,
    the type description that rosidl generated together with its REP-2011 hash: the hash
    rmw advertises for the type on the graph and rosbag2 records. The AMENT_PREFIX_PATH
    prefixes are searched, then this interpreter's (where the ROS wheels install).

    Args:
        msgtype: Full type name, e.g. ``'sensor_msgs/msg/JointState'``.

    Returns:
        ``'RIHS01_<64 hex>'``, or None if no installed package describes the type.
    """
    parts = msgtype.split('/')
    if len(parts) != 3 or not all(parts):
        return None
    package, kind, name = parts
    for prefix in _share_prefixes():
        path = prefix / 'share' / package / kind / f'{name}.json'
        try:
            hashes = json.loads(path.read_text(encoding='utf-8'))['type_hashes']
        except (OSError, ValueError, KeyError, TypeError):
            continue
        for entry in hashes if isinstance(hashes, list) else []:
            if not isinstance(entry, dict) or entry.get('type_name') != msgtype:
                continue
            value = entry.get('hash_string')
            if isinstance(value, str) and _RIHS01.fullmatch(value):
                return value
    return None


@functools.lru_cache(maxsize=None)
def _schema(msgtype: str) -> tuple[str, str, str]:
    """Return a type's MCAP schema encoding and text, and the REP-2011 hash of that text.

    The text is the ROS 2 Jazzy definition with its dependencies (the concatenated .msg
    text ``ros2 bag record`` stores), except that a ``char`` field is spelled ``uint8``, the
    type rosidl maps it to; so the hash, which rosbags' AnyReader recomputes from the
    schema to check the bag's ``type_description_hash``, is the one rosidl computes.
    """
    text, _ = _TYPESTORE.generate_msgdef(msgtype, ros_version=2)
    if text.startswith(_IDL_HEADER):
        return 'ros2idl', text, _TYPESTORE.hash_rihs01(msgtype)
    text = _CHAR_FIELD.sub('uint8', text)
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, msgtype))
    return 'ros2msg', text, store.hash_rihs01(msgtype)


def type_description_hash(msgtype: str) -> str:
    """Return the RIHS01 hash recorded for a message type (``topic_type_hash``).

    The installed package's hash (:func:`installed_type_hash`) when there is one, as
    rosbag2 records it; else the REP-2011 hash of the definition written as the schema
    (the same value for every ROS 2 Jazzy type installed here; a unit test checks it).
    """
    return installed_type_hash(msgtype) or _schema(msgtype)[2]


def _library() -> str:
    """Return the MCAP header's library string: this package and its mcap writer."""
    try:
        ours = version('cbf_safety')
    except PackageNotFoundError:
        ours = 'unknown'
    return f'cbf_safety/{ours} {LIBRARY_IDENTIFIER}'


@dataclass(frozen=True)
class ObstacleRecording:
    """A recorded obstacle track: one position per received TransformStamped message.

    Occluded frames are simply absent (the stamps have gaps). Samples are sorted by header
    stamp; messages with a non-finite translation are dropped.

    Attributes:
        topic: The topic the track was read from.
        frame_id: ``header.frame_id`` of the messages (the frame of ``positions``).
        stamps_s: (N,) header stamps, s (the time each position was measured).
        log_stamps_s: (N,) times the bag recorder received the messages, s.
        positions: (N, 3) translations, m.
    """

    topic: str
    frame_id: str
    stamps_s: np.ndarray
    log_stamps_s: np.ndarray
    positions: np.ndarray

    @property
    def duration_s(self) -> float:
        """Time from the first to the last header stamp, s."""
        return float(self.stamps_s[-1] - self.stamps_s[0])

    @property
    def obstacle_name(self) -> str:
        """The tracked obstacle's name: the topic's last part (``/vicon/box/box``: ``box``)."""
        return self.topic.strip('/').split('/')[-1] or 'obstacle'

    def __len__(self) -> int:
        return int(self.stamps_s.shape[0])


def _open_reader(path: str | Path) -> Reader:
    """Open a rosbag2 folder or a single .mcap file; raise BadInputError on any failure."""
    path = Path(path)
    if not path.exists():
        raise BadInputError(f'bag not found: {path} does not exist')
    if path.is_dir():
        if not (path / 'metadata.yaml').is_file():
            mcaps = sorted(p.name for p in path.glob('*.mcap'))
            hint = f' (pass the .mcap file itself: {mcaps[0]})' if mcaps else ''
            raise BadInputError(f'not a rosbag2 bag: {path} has no metadata.yaml{hint}')
    elif path.suffix != '.mcap':
        raise BadInputError(
            f'not a bag: {path} is neither a rosbag2 folder nor a .mcap file')
    try:
        reader = Reader(path)
        reader.open()
    except Exception as err:  # rosbags raises many types for damaged files
        raise BadInputError(
            f'cannot read bag {path}: unreadable, truncated or corrupted '
            f'({one_line(err)})') from None
    return reader


def _close_quietly(reader: Reader) -> None:
    """Close a reader, ignoring errors from a damaged file (already reported)."""
    with contextlib.suppress(Exception):
        reader.close()


def _topics_text(topics: dict[str, str]) -> str:
    """Format a topic -> type mapping for an error message."""
    if not topics:
        return 'the bag has no topics'
    return 'topics in the bag: ' + ', '.join(f'{t} [{m}]' for t, m in sorted(topics.items()))


def list_topics(path: str | Path) -> dict[str, str]:
    """List a bag's topics.

    Args:
        path: A rosbag2 folder or a single ``.mcap`` file.

    Returns:
        topic name -> message type (e.g. ``'geometry_msgs/msg/TransformStamped'``).

    Raises:
        BadInputError: The path is missing or not a readable bag.
    """
    reader = _open_reader(path)
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        _close_quietly(reader)


def _choose_topic(topics: dict[str, str], topic: str | None, path: Path) -> str:
    """Pick the obstacle topic (see read_obstacle_recording); raise BadInputError."""
    if topic is not None:
        if topic not in topics:
            raise BadInputError(
                f'topic {topic} not in bag {path}; {_topics_text(topics)}')
        if topics[topic] != TRANSFORM_STAMPED:
            raise BadInputError(
                f'topic {topic} in bag {path} has type {topics[topic]}, '
                f'expected {TRANSFORM_STAMPED}')
        return topic
    candidates = sorted(t for t, m in topics.items() if m == TRANSFORM_STAMPED)
    if not candidates:
        raise BadInputError(
            f'no {TRANSFORM_STAMPED} topic in bag {path}; {_topics_text(topics)}')
    if len(candidates) == 1:
        return candidates[0]
    if DEFAULT_OBSTACLE_TOPIC in candidates:
        return DEFAULT_OBSTACLE_TOPIC
    raise BadInputError(
        f'bag {path} has several {TRANSFORM_STAMPED} topics ({", ".join(candidates)}); '
        'name the obstacle topic')


def read_obstacle_recording(path: str | Path, topic: str | None = None) -> ObstacleRecording:
    """Read an obstacle track (TransformStamped translations) from a bag.

    Args:
        path: A rosbag2 folder (``metadata.yaml`` + storage file) or a single ``.mcap``.
        topic: The obstacle topic. ``None``: the bag's only TransformStamped topic, or
            ``/vicon/box/box`` if there are several.

    Returns:
        The track, sorted by header stamp. If every header stamp is zero (a publisher
        that does not stamp), the receive times are used as stamps.

    Raises:
        BadInputError: One line naming the problem: missing path; not a bag (no
            metadata.yaml, not an .mcap, unreadable, truncated or corrupted); no
            TransformStamped topic or the asked topic absent (the message lists the
            topics present); the asked topic of another type; no usable message; the
            messages use more than one ``header.frame_id``.
    """
    path = Path(path)
    reader = _open_reader(path)
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        chosen = _choose_topic(topics, topic, path)
        connections = [c for c in reader.connections if c.topic == chosen]
        stamps: list[int] = []
        logs: list[int] = []
        xyz: list[tuple[float, float, float]] = []
        frames: set[str] = set()
        try:
            for _, log_ns, raw in reader.messages(connections=connections):
                msg: Any = _TYPESTORE.deserialize_cdr(raw, TRANSFORM_STAMPED)
                t = msg.transform.translation
                stamps.append(int(msg.header.stamp.sec) * 1_000_000_000
                              + int(msg.header.stamp.nanosec))
                logs.append(int(log_ns))
                xyz.append((float(t.x), float(t.y), float(t.z)))
                frames.add(str(msg.header.frame_id))
        except Exception as err:  # truncated chunks, bad CDR, ...
            raise BadInputError(
                f'cannot read topic {chosen} from bag {path}: truncated or corrupted '
                f'({one_line(err)})') from None
    finally:
        _close_quietly(reader)

    expected = sum(c.msgcount for c in connections)
    if expected and len(stamps) != expected:  # older bags have no chunk CRCs: count
        raise BadInputError(
            f'cannot read topic {chosen} from bag {path}: corrupted (read {len(stamps)} of '
            f'{expected} indexed messages)')
    if not stamps:
        raise BadInputError(f'topic {chosen} in bag {path} has no messages')
    if len(frames) > 1:
        raise BadInputError(
            f'topic {chosen} in bag {path} mixes frames {sorted(frames)}; '
            'expected one header.frame_id')
    stamps_ns = np.asarray(stamps, dtype=np.int64)
    logs_ns = np.asarray(logs, dtype=np.int64)
    positions = np.asarray(xyz, dtype=float).reshape(-1, 3)
    if not stamps_ns.any():
        stamps_ns = logs_ns.copy()
    keep = np.isfinite(positions).all(axis=1)
    if not keep.any():
        raise BadInputError(f'topic {chosen} in bag {path} has no finite positions')
    order = np.argsort(stamps_ns[keep], kind='stable')
    stamps_ns = stamps_ns[keep][order]
    logs_ns = logs_ns[keep][order]
    positions = positions[keep][order]
    # float64 seconds since 1970 resolve ~0.2 us, ample for 100 Hz tracking.
    return ObstacleRecording(
        topic=chosen,
        frame_id=frames.pop(),
        stamps_s=stamps_ns.astype(np.float64) * 1e-9,
        log_stamps_s=logs_ns.astype(np.float64) * 1e-9,
        positions=positions,
    )


def obstacle_topics(topics: dict[str, str]) -> dict[str, str]:
    """Return the bag's obstacle inputs as topic → kind (:mod:`~cbf_safety.core.obstacle_inputs`).

    Every TransformStamped, PoseArray and MarkerArray topic.
    """
    return {topic: KINDS_BY_TYPE[msgtype] for topic, msgtype in sorted(topics.items())
            if msgtype in KINDS_BY_TYPE}


def read_obstacle_samples(path: str | Path, inputs: Sequence[str] | None = None,
                          radii_by_kind: dict[str, Sequence[float]] | None = None
                          ) -> ObstacleSamples:
    """Read every obstacle input of a bag (or those of ``inputs``) as the tracker takes them.

    Args:
        path: A rosbag2 folder or a single ``.mcap``.
        inputs: The topics to use; None: every TransformStamped, PoseArray and MarkerArray
            topic of the bag (a bag from someone else's body tracker works as it is).
        radii_by_kind: The points' radii per input kind (the tracker's parameters); None:
            :data:`~cbf_safety.core.obstacle_inputs.DEFAULT_RADII_M`.

    Returns:
        The messages in receive order with their samples (occluded keypoints, non-joint
        and DELETE markers skipped). Stamps of a publisher that does not stamp (all zero)
        are replaced by the receive times, as :func:`read_obstacle_recording` does.

    Raises:
        BadInputError: One line: not a readable bag; no obstacle topic, an asked topic
            absent or of another type (the message lists the topics present); a truncated
            or corrupted topic; a topic mixing frames; no finite sample at all.
    """
    path = Path(path)
    reader = _open_reader(path)
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        usable = obstacle_topics(topics)
        if inputs is None:
            chosen = usable
            if not chosen:
                raise BadInputError(f'no obstacle topic (TransformStamped, PoseArray, '
                                    f'MarkerArray) in bag {path}; {_topics_text(topics)}')
        else:
            chosen = {}
            for topic in inputs:
                if topic not in topics:
                    raise BadInputError(f'topic {topic} not in bag {path}; '
                                        f'{_topics_text(topics)}')
                if topic not in usable:
                    raise BadInputError(
                        f'topic {topic} in bag {path} has type {topics[topic]}, expected '
                        f'one of {", ".join(sorted(KINDS_BY_TYPE))}')
                chosen[topic] = usable[topic]
        by_kind: dict[str, list[str]] = {}
        for topic, kind in chosen.items():
            by_kind.setdefault(kind, []).append(topic)
        try:
            specs = make_inputs(by_kind, radii_by_kind or {})
        except ConfigError as err:
            raise BadInputError(f'bag {path}: {err}') from None
        spec_of = {spec.topic: i for i, spec in enumerate(specs)}
        connections = [c for c in reader.connections if c.topic in spec_of]
        rows = _SampleRows()
        try:
            for connection, log_ns, raw in reader.messages(connections=connections):
                index = spec_of[connection.topic]
                msg: Any = _TYPESTORE.deserialize_cdr(raw, connection.msgtype)
                rows.add(index, specs[index], msg, int(log_ns))
        except Exception as err:  # truncated chunks, bad CDR, ...
            raise BadInputError(
                f'cannot read bag {path}: truncated or corrupted ({one_line(err)})') from None
    finally:
        _close_quietly(reader)
    expected = sum(c.msgcount for c in connections)
    if expected and rows.messages != expected:
        raise BadInputError(f'cannot read bag {path}: corrupted (read {rows.messages} of '
                            f'{expected} indexed messages)')
    for index, frames in rows.frames.items():
        if len(frames) > 1:
            raise BadInputError(f'topic {specs[index].topic} in bag {path} mixes frames '
                                f'{sorted(frames)}; expected one header.frame_id')
    if not rows.point:
        raise BadInputError(f'bag {path} has no finite obstacle sample on '
                            f'{", ".join(chosen)}')
    return rows.samples(tuple(specs))


def read_obstacles(path: str | Path, inputs: Sequence[str] | None = None,
                   radii_by_kind: dict[str, Sequence[float]] | None = None
                   ) -> tuple[ObstacleSamples, ObstacleRecording | None]:
    """Read a bag's obstacle inputs for a replay: the samples, and the recording if one point.

    One TransformStamped input (the paper's box; ``inputs`` naming one, or the bag's only
    obstacle topic) is read by :func:`read_obstacle_recording` (sorted by stamp, as the
    experiment has always read it); anything else by :func:`read_obstacle_samples`.

    Raises:
        BadInputError: as the two readers do.
    """
    topics = obstacle_topics(list_topics(path))
    chosen = list(inputs) if inputs else list(topics)
    if len(chosen) == 1 and topics.get(chosen[0]) == TRANSFORM:
        recording = read_obstacle_recording(path, chosen[0])
        spec = make_inputs({TRANSFORM: chosen}, radii_by_kind or {})[0]
        return ObstacleSamples.single(recording.obstacle_name, recording.stamps_s,
                                      recording.log_stamps_s, recording.positions,
                                      spec.radius(), recording.topic), recording
    return read_obstacle_samples(path, inputs, radii_by_kind), None


def copy_messages(path: str | Path, topics: Sequence[str], writer: ResultBagWriter) -> int:
    """Copy the messages of ``topics`` from the bag at ``path`` into ``writer``, untouched.

    Returns:
        The number of messages copied.
    """
    reader = _open_reader(path)
    copied = 0
    try:
        connections = [c for c in reader.connections if c.topic in set(topics)]
        for connection in connections:
            if connection.topic not in writer.topics:
                writer.add_topic(connection.topic, connection.msgtype)
        for connection, log_ns, raw in reader.messages(connections=connections):
            writer.write_raw(connection.topic, int(log_ns), raw)
            copied += 1
    finally:
        _close_quietly(reader)
    return copied


class _SampleRows:
    """The rows :func:`read_obstacle_samples` collects, message by message."""

    def __init__(self) -> None:
        self.messages = 0
        self.message_input: list[int] = []
        self.message_stamp: list[int] = []
        self.message_log: list[int] = []
        self.message_start: list[int] = []
        self.point: list[int] = []
        self.stamp: list[int] = []
        self.xyz: list[tuple[float, float, float]] = []
        self.names: dict[str, int] = {}
        self.radii: list[float] = []
        self.frames: dict[int, set[str]] = {}

    def add(self, index: int, spec: ObstacleInput, msg: Any, log_ns: int) -> None:
        """Take one message of input ``index``."""
        self.messages += 1
        samples: list[tuple[Any, str, int, tuple[float, float, float]]] = []
        if spec.kind == MARKER_ARRAY:
            stamp = 0
            for marker in msg.markers:
                if marker.action != 0 or marker.type not in (1, 2, 3):  # ADD; cube/sphere/cyl.
                    continue
                marker_stamp = _ns(marker.header.stamp)
                p = marker.pose.position
                self.frames.setdefault(index, set()).add(str(marker.header.frame_id))
                samples.append((int(marker.id), str(marker.ns), marker_stamp,
                                (float(p.x), float(p.y), float(p.z))))
                stamp = max(stamp, marker_stamp)
        else:
            stamp = _ns(msg.header.stamp)
            self.frames.setdefault(index, set()).add(str(msg.header.frame_id))
            if spec.kind == TRANSFORM:
                t = msg.transform.translation
                samples.append((None, '', stamp, (float(t.x), float(t.y), float(t.z))))
            else:
                for i, pose in enumerate(msg.poses):
                    p = pose.position
                    samples.append((i, '', stamp, (float(p.x), float(p.y), float(p.z))))
        self.message_input.append(index)
        self.message_stamp.append(stamp)
        self.message_log.append(log_ns)
        self.message_start.append(len(self.point))
        for key, namespace, sample_stamp, xyz in samples:
            if not all(np.isfinite(xyz)):
                continue  # an occluded keypoint; a NaN translation
            name = spec.point_name(key, namespace)
            if name not in self.names:
                self.names[name] = len(self.radii)
                self.radii.append(spec.point_radius(key))
            self.point.append(self.names[name])
            self.stamp.append(sample_stamp)
            self.xyz.append(xyz)

    def samples(self, specs: tuple[ObstacleInput, ...]) -> ObstacleSamples:
        """Return the rows as arrays, in receive order (the bag's log time)."""
        log = np.asarray(self.message_log, dtype=np.int64)
        stamps = np.asarray(self.message_stamp, dtype=np.int64)
        sample_stamps = np.asarray(self.stamp, dtype=np.int64)
        starts = np.asarray(self.message_start + [len(self.point)], dtype=np.int64)
        if not sample_stamps.any():  # a publisher that does not stamp: the receive times
            counts = np.diff(starts)
            sample_stamps = np.repeat(log, counts)
            stamps = log.copy()
        else:
            stamps = np.where(stamps == 0, log, stamps)
        order = np.argsort(log, kind='stable')
        counts = np.diff(starts)[order]
        picks = np.concatenate([np.arange(starts[m], starts[m + 1]) for m in order]) \
            if len(order) else np.zeros(0, dtype=np.int64)
        return ObstacleSamples(
            inputs=specs, point_names=tuple(self.names), point_radii_m=np.array(self.radii),
            message_input=np.asarray(self.message_input, dtype=int)[order],
            message_stamps_s=stamps[order].astype(np.float64) * 1e-9,
            message_log_s=log[order].astype(np.float64) * 1e-9,
            message_start=np.concatenate([[0], np.cumsum(counts)]).astype(int),
            point=np.asarray(self.point, dtype=int)[picks],
            stamps_s=sample_stamps[picks].astype(np.float64) * 1e-9,
            positions=np.asarray(self.xyz, dtype=float).reshape(-1, 3)[picks])


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


@dataclass
class _Topic:
    """A topic of the bag being written: its MCAP channel and what metadata.yaml says."""

    name: str
    msgtype: str
    channel_id: int
    qos: list[dict[str, Any]]
    type_hash: str
    count: int = 0


class ResultBagWriter:
    """Write a rosbag2 MCAP folder: metadata.yaml (version 9) + one zstd-chunked .mcap.

    Messages are CDR-serialized ``rosbags`` typestore objects (ROS 2 Jazzy definitions,
    whose message definitions go into the file as ``ros2msg`` schemas, so ``ros2 bag``, the
    ``mcap`` CLI and Foxglove decode them). Each channel carries, as rosbag2 Jazzy writes
    them, ``offered_qos_profiles`` and ``topic_type_hash`` (:func:`type_description_hash`).
    A latched topic is recorded with offered QoS durability ``transient_local`` (depth 1),
    so ``ros2 bag play`` re-publishes it latched, as ``/robot_description`` must be.

    Use as a context manager; the bag is closed (metadata written) on exit, also when the
    block raises, so what was written stays readable.

    Example:
        >>> with ResultBagWriter(out / 'result') as bag:          # doctest: +SKIP
        ...     bag.add_topic('/robot_description', 'std_msgs/msg/String', latched=True)
        ...     bag.write('/robot_description', t0_ns, bag.message(
        ...         'std_msgs/msg/String', data=urdf_text))
    """

    def __init__(self, folder: str | Path, compress: bool = True) -> None:
        folder = Path(folder)
        if folder.exists():
            if not folder.is_dir() or any(folder.iterdir()):
                raise BadInputError(
                    f'refusing to write a bag into {folder}: it exists and is not an '
                    'empty folder')
        self._folder = folder
        self._path = folder / f'{folder.name}.mcap'
        try:
            folder.mkdir(mode=0o755, parents=True, exist_ok=True)
            self._stream = self._path.open('xb')
        except OSError as err:
            raise BadInputError(f'cannot create bag {folder}: {one_line(err)}') from None
        self._mcap = McapWriter(
            self._stream, chunk_size=CHUNK_SIZE,
            compression=CompressionType.ZSTD if compress else CompressionType.NONE,
            enable_crcs=True, enable_data_crcs=True)
        self._mcap.start(profile=MCAP_PROFILE, library=_library())
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._first_ns = _NO_MESSAGE_TIME
        self._last_ns = 0
        self._closed = False

    @property
    def folder(self) -> Path:
        """The bag folder being written."""
        return self._folder

    @property
    def typestore(self) -> Any:
        """The rosbags type store, ROS 2 Jazzy, whose message classes this bag writes."""
        return _TYPESTORE

    @property
    def closed(self) -> bool:
        """True once the bag is closed."""
        return self._closed

    @property
    def topics(self) -> dict[str, str]:
        """The topics registered so far: name → message type."""
        return {name: entry.msgtype for name, entry in self._topics.items()}

    def add_topic(self, topic: str, msgtype: str, latched: bool = False) -> None:
        """Register a topic before writing to it.

        Args:
            topic: Topic name, e.g. ``'/joint_states'``.
            msgtype: Full message type, e.g. ``'sensor_msgs/msg/JointState'``.
            latched: Record offered QoS durability ``transient_local`` (depth 1).

        Raises:
            BadInputError: The bag is closed, the topic already exists, or the message
                type is unknown to the typestore.
        """
        self._check_open()
        if topic in self._topics:
            raise BadInputError(f'topic {topic} was already added to bag {self._folder}')
        if msgtype not in _TYPESTORE.types:
            raise BadInputError(f'unknown message type {msgtype!r} for topic {topic}')
        schema_id = self._schemas.get(msgtype)
        if schema_id is None:
            encoding, text, _ = _schema(msgtype)
            schema_id = self._mcap.register_schema(msgtype, encoding, text.encode())
            self._schemas[msgtype] = schema_id
        qos = [offered_qos(latched)]
        type_hash = type_description_hash(msgtype)
        channel_id = self._mcap.register_channel(
            topic, 'cdr', schema_id, metadata={
                'offered_qos_profiles': _yaml(qos).rstrip('\n'),
                'topic_type_hash': type_hash})
        self._topics[topic] = _Topic(topic, msgtype, channel_id, qos, type_hash)

    def write(self, topic: str, stamp_ns: int, message: Any) -> None:
        """Serialize (CDR) and write one message.

        Args:
            topic: A topic registered with :meth:`add_topic`.
            stamp_ns: Bag (log) time of the message, ns since the epoch.
            message: A typestore message object of the topic's type.

        Raises:
            BadInputError: The bag is closed, the topic unknown, or the message of
                another type.
        """
        entry = self._topic(topic)
        msgtype = getattr(message, '__msgtype__', type(message).__name__)
        if msgtype != entry.msgtype:
            raise BadInputError(
                f'message of type {msgtype} written to topic {topic} of type {entry.msgtype}')
        self._add(entry, int(stamp_ns), bytes(_TYPESTORE.serialize_cdr(message, entry.msgtype)))

    def write_raw(self, topic: str, stamp_ns: int, data: bytes) -> None:
        """Write one message that is already CDR-serialized, untouched.

        For a recorder that receives serialized messages (an rclpy subscription with
        ``raw=True``): the bytes, encapsulation header included, go into the bag as they
        came.

        Args:
            topic: A topic registered with :meth:`add_topic`.
            stamp_ns: Bag (log) time of the message, ns since the epoch.
            data: The CDR bytes of one message of the topic's type.

        Raises:
            BadInputError: The bag is closed or the topic unknown.
        """
        self._add(self._topic(topic), int(stamp_ns), bytes(data))

    def message(self, msgtype: str, **fields: Any) -> Any:
        """Construct a typestore message; omitted fields take ROS defaults (0, '', []).

        Nested messages may be given as dicts (and sequences of messages as lists of
        dicts); numeric arrays as any sequence (converted to numpy of the field's dtype).

        Args:
            msgtype: Full message type, e.g. ``'geometry_msgs/msg/TransformStamped'``.
            **fields: Field values by name.

        Returns:
            The message object.

        Raises:
            BadInputError: Unknown type or field name.
        """
        return build_message(msgtype, fields)

    def write_transform(self, topic: str, log_ns: int, stamp_ns: int, translation: Any,
                        rotation: Any = (0.0, 0.0, 0.0, 1.0), frame_id: str = 'world',
                        child_frame_id: str = 'vicon/box/box') -> None:
        """Write one ``geometry_msgs/TransformStamped`` (a mocap sample, vicon_bridge style).

        Args:
            topic: A topic added with that type.
            log_ns: Bag (receive) time, ns.
            stamp_ns: Header stamp, ns.
            translation: (x, y, z) in m.
            rotation: Quaternion (x, y, z, w).
            frame_id: Header frame.
            child_frame_id: The tracked body's frame.
        """
        x, y, z = (float(c) for c in translation)
        qx, qy, qz, qw = (float(c) for c in rotation)
        self.write(topic, int(log_ns), self.message(
            TRANSFORM_STAMPED, header={'stamp': stamp_fields(int(stamp_ns)), 'frame_id': frame_id},
            child_frame_id=child_frame_id,
            transform={'translation': {'x': x, 'y': y, 'z': z},
                       'rotation': {'x': qx, 'y': qy, 'z': qz, 'w': qw}}))

    def flush(self) -> None:
        """Put every message written so far on disk as complete MCAP chunks.

        A recorder calls this about once a second: if it is then killed (SIGKILL, power
        loss) before :meth:`close`, the file lacks only its summary and metadata.yaml, and
        ``cbf_safety bag-repair`` recovers every flushed message.
        """
        self._check_open()
        self._mcap.flush()
        self._stream.flush()
        os.fsync(self._stream.fileno())

    def close(self) -> None:
        """Finish the bag (write the MCAP summary and metadata.yaml); idempotent."""
        if self._closed:
            return
        self._closed = True
        info = self._bag_information()
        try:
            self._mcap.flush()  # the last chunk, then (as rosbag2 Jazzy's MCAP plugin
            # does) the bag metadata in the file itself, so the .mcap alone has it.
            self._mcap.add_metadata('rosbag2', {'serialized_metadata': _yaml(info)})
            self._mcap.finish()
        finally:
            self._stream.close()
        text = _yaml({'rosbag2_bagfile_information': info})
        tmp = self._folder / 'metadata.yaml.tmp'
        tmp.write_text(text, encoding='utf-8')
        tmp.replace(self._folder / 'metadata.yaml')

    def _bag_information(self) -> dict[str, Any]:
        """Return rosbag2's BagMetadata (version 9), keys in rosbag2 Jazzy's order."""
        count = sum(t.count for t in self._topics.values())
        duration = {'nanoseconds': max(0, self._last_ns - self._first_ns) if count else 0}
        start = {'nanoseconds_since_epoch': self._first_ns}
        return {
            'version': ROSBAG2_VERSION,
            'storage_identifier': 'mcap',
            'duration': duration,
            'starting_time': start,
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': t.name, 'type': t.msgtype,
                                    'serialization_format': 'cdr',
                                    'offered_qos_profiles': t.qos,
                                    'type_description_hash': t.type_hash},
                 'message_count': t.count}
                for t in self._topics.values()],
            'compression_format': '',  # chunk compression lives inside the MCAP file
            'compression_mode': '',
            'relative_file_paths': [self._path.name],
            'files': [{'path': self._path.name, 'starting_time': dict(start),
                       'duration': dict(duration), 'message_count': count}],
            'custom_data': None,
            'ros_distro': ROS_DISTRO,
        }

    def _topic(self, topic: str) -> _Topic:
        """Return the open bag's registered topic; raise BadInputError otherwise."""
        self._check_open()
        entry = self._topics.get(topic)
        if entry is None:
            raise BadInputError(
                f'topic {topic} not added to bag {self._folder} (call add_topic first)')
        return entry

    def _add(self, entry: _Topic, stamp_ns: int, data: bytes) -> None:
        """Append one serialized message (log and publish time both the bag time)."""
        self._mcap.add_message(entry.channel_id, log_time=stamp_ns, data=data,
                               publish_time=stamp_ns, sequence=0)
        entry.count += 1
        self._first_ns = min(self._first_ns, stamp_ns)
        self._last_ns = max(self._last_ns, stamp_ns)

    def _check_open(self) -> None:
        if self._closed:
            raise BadInputError(f'bag {self._folder} is already closed')

    def __enter__(self) -> ResultBagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


_NUMPY_DTYPES = {
    'bool': np.bool_, 'byte': np.uint8, 'char': np.uint8, 'octet': np.uint8,
    'int8': np.int8, 'uint8': np.uint8, 'int16': np.int16, 'uint16': np.uint16,
    'int32': np.int32, 'uint32': np.uint32, 'int64': np.int64, 'uint64': np.uint64,
    'float32': np.float32, 'float64': np.float64,
}
_NODE_BASE, _NODE_NAME, _NODE_ARRAY, _NODE_SEQUENCE = 1, 2, 3, 4  # rosbags Nodetype values


def _default_value(desc: tuple[Any, Any]) -> Any:
    """Return the ROS default of a field described by a rosbags field descriptor."""
    kind, rest = desc
    kind = int(kind)
    if kind == _NODE_BASE:
        base = rest[0]
        if base == 'string' or base == 'wstring':
            return ''
        if base == 'bool':
            return False
        return 0.0 if base.startswith('float') else 0
    if kind == _NODE_NAME:
        return build_message(rest, {})
    sub, length = rest
    count = length if kind == _NODE_ARRAY else 0
    return _sequence_value(sub, [_default_value(sub) for _ in range(count)])


def _sequence_value(sub: tuple[Any, Any], items: Any) -> Any:
    """Convert items for an array/sequence field: numpy for numbers, list otherwise."""
    kind, rest = sub
    if int(kind) == _NODE_BASE and rest[0] in _NUMPY_DTYPES:
        return np.asarray(items, dtype=_NUMPY_DTYPES[rest[0]]).reshape(-1)
    if int(kind) == _NODE_NAME:
        return [build_message(rest, x) if isinstance(x, dict) else x for x in items]
    return list(items)


def build_message(msgtype: str, fields: dict[str, Any]) -> Any:
    """Construct a typestore message, filling omitted fields with ROS defaults.

    Args:
        msgtype: Full message type.
        fields: Field values; nested messages may be dicts.

    Returns:
        The message object (ROS 2 Jazzy typestore class).

    Raises:
        BadInputError: Unknown type or field name.
    """
    try:
        cls = _TYPESTORE.types[msgtype]
        _, fielddefs = _TYPESTORE.fielddefs[msgtype]
    except KeyError:
        raise BadInputError(f'unknown message type {msgtype!r}') from None
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(fields) - known)
    if unknown:
        raise BadInputError(f'{msgtype} has no field(s) {", ".join(unknown)}')
    values: dict[str, Any] = {}
    for name, desc in fielddefs:
        if name not in fields:
            values[name] = _default_value(desc)
            continue
        value = fields[name]
        kind = int(desc[0])
        if kind == _NODE_NAME and isinstance(value, dict):
            value = build_message(desc[1], value)
        elif kind in (_NODE_ARRAY, _NODE_SEQUENCE):
            value = _sequence_value(desc[1][0], value)
        values[name] = value
    return cls(**values)


def stamp_fields(stamp_ns: int) -> dict[str, int]:
    """Split ns since the epoch into ``builtin_interfaces/Time`` fields (sec, nanosec)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {'sec': sec, 'nanosec': nanosec}
