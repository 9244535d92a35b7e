"""Result bags as rosbag2 Jazzy writes them: the .mcap alone has QoS, type hashes and CRCs."""

import json
import os
import shutil
import struct
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
import yaml
import zstandard
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import CRCValidationError, StreamReader
from rosbags.highlevel import AnyReader

from cbf_safety.core.errors import BadInputError
from cbf_safety.experiment import bag_io
from cbf_safety.experiment.bag_io import (ResultBagWriter, installed_type_hash,
                                          read_obstacle_recording, stamp_fields,
                                          type_description_hash)
from cbf_safety.experiment.replay import TOPICS

T0_NS = 1_700_000_000_000_000_000
N = 30
TS = 'geometry_msgs/msg/TransformStamped'
JS = 'sensor_msgs/msg/JointState'
STR = 'std_msgs/msg/String'
CHAR = 'std_msgs/msg/Char'
URDF = '<robot name="r"><link name="base_link"/></robot>'
INFINITE = {'sec': 9223372036, 'nsec': 854775807}
DATA_END_SIZE = 1 + 8 + 4  # opcode, record length, data_section_crc
FOOTER_SIZE = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
MAGIC_SIZE = 8


def hash_from_installed_package(msgtype: str) -> str:
    """Read the type hash from the interface package's share/<pkg>/msg/<Type>.json."""
    package, kind, name = msgtype.split('/')
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for prefix in [*prefixes, sys.prefix]:
        path = Path(prefix) / 'share' / package / kind / f'{name}.json'
        if path.is_file():
            entries = json.loads(path.read_text())['type_hashes']
            return next(e['hash_string'] for e in entries if e['type_name'] == msgtype)
    raise AssertionError(f'{msgtype}: no type description installed')


def write_bag(folder: Path, compress: bool = True) -> Path:
    """Latched String, TransformStamped, two JointState topics and a Char topic."""
    with ResultBagWriter(folder, compress=compress) as bag:
        bag.add_topic('/robot_description', STR, latched=True)
        bag.add_topic('/vicon/box/box', TS)
        bag.add_topic('/joint_states', JS)
        bag.add_topic('/joint_command', JS)
        bag.add_topic('/grade', CHAR)
        bag.write('/robot_description', T0_NS, bag.message(STR, data=URDF))
        for k in range(N):
            stamp = T0_NS + k * 10_000_000
            bag.write_transform('/vicon/box/box', stamp + 3_000_000, stamp,
                                (1.0 + 0.01 * k, -0.5, 0.25 * k))
            for topic, sign in (('/joint_states', 1.0), ('/joint_command', -1.0)):
                bag.write(topic, stamp, bag.message(
                    JS, header={'stamp': stamp_fields(stamp)}, name=['joint_1', 'joint_2'],
                    position=[sign * 0.1 * k, 0.2 * k]))
        bag.write('/grade', T0_NS + N * 10_000_000, bag.message(CHAR, data=65))
    return folder


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The test bag, written once."""
    return write_bag(tmp_path_factory.mktemp('bags') / 'result')


@pytest.fixture(scope='module')
def lone_mcap(bag: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bag's .mcap copied away from its metadata.yaml."""
    target = tmp_path_factory.mktemp('alone') / 'result.mcap'
    shutil.copy(bag / 'result.mcap', target)
    return target


def channels_of(path: Path) -> dict:
    """Topic -> MCAP channel, from the file's summary."""
    with path.open('rb') as f:
        return {c.topic: c for c in make_reader(f).get_summary().channels.values()}


def bag_information(bag: Path) -> dict:
    """metadata.yaml's rosbag2_bagfile_information."""
    return yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


def test_the_lone_mcap_has_the_ros2_profile_and_names_its_writer(lone_mcap: Path) -> None:
    """Header: profile ros2 (what ros2 bag and Foxglove look for) and the writing library."""
    with lone_mcap.open('rb') as f:
        header = make_reader(f).get_header()
    assert header.profile == 'ros2'
    assert header.library.startswith('cbf_safety/') and 'mcap-python/' in header.library


def test_every_channel_carries_the_qos_it_was_written_with(lone_mcap: Path) -> None:
    """offered_qos_profiles is YAML: one profile, transient_local depth 1 only if latched."""
    channels = channels_of(lone_mcap)
    assert len(channels) == 5
    for topic, channel in channels.items():
        profiles = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        latched = topic == '/robot_description'
        assert profiles == [{
            'history': 'keep_last', 'depth': 1 if latched else 10,
            'reliability': 'reliable',
            'durability': 'transient_local' if latched else 'volatile',
            'deadline': INFINITE, 'lifespan': INFINITE, 'liveliness': 'automatic',
            'liveliness_lease_duration': INFINITE,
            'avoid_ros_namespace_conventions': False}], topic


def test_every_channel_carries_the_installed_type_hash(lone_mcap: Path) -> None:
    """topic_type_hash is RIHS01 of the installed type; one type, one hash; two, two."""
    channels = channels_of(lone_mcap)
    with lone_mcap.open('rb') as f:
        schemas = make_reader(f).get_summary().schemas
    hashes = {}
    for topic, channel in channels.items():
        msgtype = schemas[channel.schema_id].name
        value = channel.metadata['topic_type_hash']
        assert value == hash_from_installed_package(msgtype), topic
        assert value.startswith('RIHS01_') and len(value) == 7 + 64
        int(value[7:], 16)
        hashes[topic] = value
    assert hashes['/joint_states'] == hashes['/joint_command']
    assert len({hashes[t] for t in ('/robot_description', '/vicon/box/box', '/joint_states',
                                    '/grade')}) == 4


@pytest.mark.parametrize('msgtype', sorted({STR, TS, CHAR, 'std_msgs/msg/Int32',
                                            *TOPICS.values()}))
def test_result_bag_types_are_hashed_as_installed(msgtype: str) -> None:
    """Every type a result bag (or the tests) records gets the installed package's hash."""
    assert installed_type_hash(msgtype) == hash_from_installed_package(msgtype)
    assert type_description_hash(msgtype) == hash_from_installed_package(msgtype)


def installed_message_types() -> list[str]:
    """Every message type that has an installed type description and a typestore class."""
    found = set()
    for path in Path(sys.prefix).glob('share/*/msg/*.json'):
        msgtype = f'{path.parents[1].name}/msg/{path.stem}'
        if msgtype in bag_io._TYPESTORE.types:
            found.add(msgtype)
    return sorted(found)


def test_a_topic_of_every_installed_type_is_hashed_as_installed(tmp_path: Path) -> None:
    """All ~150 installed types: the installed hash, which rosbags' AnyReader recomputes.

    AnyReader checks each metadata.yaml type_description_hash against the REP-2011 hash of
    the schema in the file, so the schema must describe the type as rosidl does (a
    ``char`` field is a uint8 there).
    """
    types = installed_message_types()
    assert len(types) > 100 and CHAR in types and 'rmw_dds_common/msg/Gid' in types
    with ResultBagWriter(tmp_path / 'every') as bag:
        for k, msgtype in enumerate(types):
            bag.add_topic(f'/t{k}', msgtype)
            bag.write(f'/t{k}', T0_NS + k, bag.message(msgtype))
    with AnyReader([tmp_path / 'every']) as reader:
        assert len(reader.connections) == len(types)
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
    with (tmp_path / 'every' / 'every.mcap').open('rb') as f:
        summary = make_reader(f).get_summary()
    for channel in summary.channels.values():
        msgtype = summary.schemas[channel.schema_id].name
        assert channel.metadata['topic_type_hash'] == hash_from_installed_package(msgtype)


def test_without_an_installed_description_the_hash_is_computed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """No share/<pkg>/msg/<Type>.json: the schema's REP-2011 hash; a prefix's JSON is read."""
    expected = {t: hash_from_installed_package(t) for t in (JS, CHAR, TS)}
    bag_io.installed_type_hash.cache_clear()
    monkeypatch.setattr(sys, 'prefix', str(tmp_path / 'nothing'))
    monkeypatch.setenv('AMENT_PREFIX_PATH', '')
    try:
        for msgtype, value in expected.items():
            assert installed_type_hash(msgtype) is None
            assert type_description_hash(msgtype) == value  # REP-2011, as rosidl computes
        fake = 'RIHS01_' + 'ab' * 32
        share = tmp_path / 'prefix' / 'share' / 'sensor_msgs' / 'msg'
        share.mkdir(parents=True)
        (share / 'JointState.json').write_text(json.dumps(
            {'type_hashes': [{'type_name': JS, 'hash_string': fake}]}))
        (share / 'Imu.json').write_text('{not json')
        monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path / 'prefix'))
        bag_io.installed_type_hash.cache_clear()
        assert type_description_hash(JS) == fake
        assert installed_type_hash('sensor_msgs/msg/Imu') is None  # unreadable: ignored
    finally:
        bag_io.installed_type_hash.cache_clear()


def test_every_chunk_crc_is_the_crc32_of_its_records(bag: Path, tmp_path: Path) -> None:
    """Chunk CRCs (zstd and uncompressed bags) are zlib.crc32 of the uncompressed records."""
    plain = write_bag(tmp_path / 'plain', compress=False)
    for path, compression in ((bag / 'result.mcap', 'zstd'), (plain / 'plain.mcap', '')):
        with path.open('rb') as f:
            chunks = [r for r in StreamReader(f, emit_chunks=True).records
                      if isinstance(r, Chunk)]
        assert chunks
        for chunk in chunks:
            assert chunk.compression == compression
            records = (zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=chunk.uncompressed_size)
                if compression else chunk.data)
            assert len(records) == chunk.uncompressed_size
            assert chunk.uncompressed_crc != 0
            assert chunk.uncompressed_crc == zlib.crc32(records)


def test_data_section_and_summary_crcs_are_written(bag: Path) -> None:
    """DataEnd holds the crc32 of the data section; the footer that of the summary."""
    data = (bag / 'result.mcap').read_bytes()
    footer = len(data) - MAGIC_SIZE - FOOTER_SIZE
    assert data[footer] == 0x02
    summary_start, _, summary_crc = struct.unpack_from('<QQI', data, footer + 9)
    assert summary_crc != 0
    assert summary_crc == zlib.crc32(data[summary_start:footer + FOOTER_SIZE - 4])
    data_end = summary_start - DATA_END_SIZE
    assert data[data_end] == 0x0F
    (data_crc,) = struct.unpack_from('<I', data, data_end + 9)
    assert data_crc != 0
    assert data_crc == zlib.crc32(data[:data_end])
    with (bag / 'result.mcap').open('rb') as f:  # the mcap reader checks them too
        assert sum(1 for _ in StreamReader(f, validate_crcs=True).records) > 0


def test_metadata_yaml_is_rosbag2_jazzy_version_9(bag: Path) -> None:
    """ros_distro jazzy, every key rosbag2 0.26 writes, each topic's type_description_hash."""
    info = bag_information(bag)
    assert list(info) == ['version', 'storage_identifier', 'duration', 'starting_time',
                          'message_count', 'topics_with_message_count', 'compression_format',
                          'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                          'ros_distro']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['custom_data'] is None
    assert info['relative_file_paths'] == ['result.mcap']
    count = 1 + 3 * N + 1
    assert info['message_count'] == count
    assert info['starting_time'] == {'nanoseconds_since_epoch': T0_NS}
    assert info['duration'] == {'nanoseconds': N * 10_000_000}
    assert info['files'] == [{'path': 'result.mcap', 'starting_time': info['starting_time'],
                              'duration': info['duration'], 'message_count': count}]
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert {name: t['message_count'] for name, t in topics.items()} == {
        '/robot_description': 1, '/vicon/box/box': N, '/joint_states': N,
        '/joint_command': N, '/grade': 1}
    channels = channels_of(bag / 'result.mcap')
    for name, entry in topics.items():
        meta = entry['topic_metadata']
        assert meta['serialization_format'] == 'cdr'
        assert meta['type_description_hash'] == hash_from_installed_package(meta['type'])
        assert meta['type_description_hash'] == channels[name].metadata['topic_type_hash']
        assert meta['offered_qos_profiles'] == yaml.safe_load(
            channels[name].metadata['offered_qos_profiles'])


def test_the_mcap_holds_the_same_bag_metadata(lone_mcap: Path, bag: Path) -> None:
    """A 'rosbag2' metadata record with serialized_metadata, as rosbag2 Jazzy writes it."""
    with lone_mcap.open('rb') as f:
        records = [m for m in make_reader(f).iter_metadata() if m.name == 'rosbag2']
    assert len(records) == 1
    assert yaml.safe_load(records[0].metadata['serialized_metadata']) == bag_information(bag)


@pytest.mark.parametrize('where', ['folder', 'lone mcap'])
def test_rosbags_reads_the_messages_back(bag: Path, lone_mcap: Path, where: str) -> None:
    """AnyReader, on the folder or the .mcap alone: types, counts and contents round-trip."""
    with AnyReader([bag if where == 'folder' else lone_mcap]) as reader:
        assert {c.topic: (c.msgtype, c.msgcount) for c in reader.connections} == {
            '/robot_description': (STR, 1), '/vicon/box/box': (TS, N),
            '/joint_states': (JS, N), '/joint_command': (JS, N), '/grade': (CHAR, 1)}
        got: dict[str, list] = {}
        for conn, log_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            got.setdefault(conn.topic, []).append((log_ns, msg))
    assert got['/robot_description'][0][1].data == URDF
    assert got['/grade'][0][1].data == 65
    command = np.array([m.position for _, m in got['/joint_command']])
    np.testing.assert_allclose(command[:, 0], -0.1 * np.arange(N))
    np.testing.assert_allclose(command[:, 1], 0.2 * np.arange(N))
    assert [list(m.name) for _, m in got['/joint_states']] == [['joint_1', 'joint_2']] * N
    boxes = got['/vicon/box/box']
    assert [log for log, _ in boxes] == [T0_NS + k * 10_000_000 + 3_000_000 for k in range(N)]
    np.testing.assert_allclose([m.transform.translation.z for _, m in boxes],
                               0.25 * np.arange(N))


def test_a_flipped_byte_in_a_chunk_is_caught_by_its_crc(tmp_path: Path) -> None:
    """Uncompressed chunk, one bit of a position flipped: a read error, never a wrong track."""
    folder = write_bag(tmp_path / 'flip', compress=False)
    path = folder / 'flip.mcap'
    data = bytearray(path.read_bytes())
    at = data.index(struct.pack('<d', 0.25 * 7))  # z of the 8th box sample, in its message
    data[at] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(BadInputError, match='corrupted'):
        read_obstacle_recording(folder)
    with path.open('rb') as f, pytest.raises(CRCValidationError):
        list(make_reader(f, validate_crcs=True).iter_messages())
