"""experiment.bag_io: result bags other tools can read, obstacle tracks, clear bad-input errors."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from cbf_safety.core.errors import BadInputError
from cbf_safety.experiment.bag_io import (ResultBagWriter, build_message, list_topics,
                                          read_obstacle_recording, stamp_fields)

ROOT = Path(__file__).resolve().parents[2]
BUNDLED = ROOT / 'bags' / 'static_block'
T0_NS = 1_700_000_000_000_000_000
N = 20
TS = 'geometry_msgs/msg/TransformStamped'
JS = 'sensor_msgs/msg/JointState'
STR = 'std_msgs/msg/String'
URDF = '<robot name="r"><link name="base_link"/></robot>'


def _tf(bag, topic, k, frame='world'):
    """Write the k-th TransformStamped of a test track on topic."""
    stamp = T0_NS + k * 10_000_000
    bag.write_transform(topic, stamp + 3_000_000, stamp, (1.0 + 0.01 * k, -0.5, 0.25 * k),
                        frame_id=frame)


def write_small_bag(folder: Path) -> Path:
    """A bag like a result bag: latched String, TransformStamped and JointState topics."""
    with ResultBagWriter(folder) as bag:
        bag.add_topic('/robot_description', STR, latched=True)
        bag.add_topic('/vicon/box/box', TS)
        bag.add_topic('/joint_states', JS)
        bag.write('/robot_description', T0_NS, bag.message(STR, data=URDF))
        for k in range(N):
            _tf(bag, '/vicon/box/box', k)
            bag.write('/joint_states', T0_NS + k * 10_000_000, bag.message(
                JS, header={'stamp': stamp_fields(T0_NS + k * 10_000_000)},
                name=['joint_1', 'joint_2'], position=[0.1 * k, -0.2 * k]))
    return folder


@pytest.fixture(scope='module')
def small_bag(tmp_path_factory) -> Path:
    """The small result-like bag, written once."""
    return write_small_bag(tmp_path_factory.mktemp('bags') / 'small')


def test_rosbags_reads_every_topic_and_message_back(small_bag):
    """rosbags sees the three topics with their types, counts and exact contents."""
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(small_bag) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            '/robot_description': STR, '/vicon/box/box': TS, '/joint_states': JS}
        assert {c.topic: c.msgcount for c in reader.connections} == {
            '/robot_description': 1, '/vicon/box/box': N, '/joint_states': N}
        joints, text = [], None
        for conn, _, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == '/joint_states':
                assert list(msg.name) == ['joint_1', 'joint_2']
                joints.append(np.asarray(msg.position))
            elif conn.topic == '/robot_description':
                text = msg.data
    assert text == URDF
    np.testing.assert_allclose(np.array(joints)[:, 1], -0.2 * np.arange(N))


def test_mcap_library_reads_schemas_channels_and_counts(small_bag):
    """The mcap reference reader (what the mcap CLI and Foxglove use) indexes the file."""
    files = list(small_bag.glob('*.mcap'))
    assert len(files) == 1
    with files[0].open('rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        assert {s.name for s in schemas.values()} == {STR, TS, JS}
        assert all(s.encoding == 'ros2msg' and s.data for s in schemas.values())
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {'/robot_description', '/vicon/box/box', '/joint_states'}
        assert all(c.message_encoding == 'cdr' for c in channels.values())
        assert schemas[channels['/joint_states'].schema_id].name == JS
        counts = summary.statistics.channel_message_counts
        assert {c.topic: counts[c.id] for c in channels.values()} == {
            '/robot_description': 1, '/vicon/box/box': N, '/joint_states': N}
        assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
        assert sum(1 for _ in reader.iter_messages()) == 2 * N + 1
        assert 'transient_local' in channels['/robot_description'].metadata[
            'offered_qos_profiles']


def test_metadata_marks_only_the_latched_topic_transient_local(small_bag):
    """metadata.yaml (rosbag2 v9, mcap) offers transient_local QoS for the latched topic."""
    info = yaml.safe_load((small_bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['message_count'] == 2 * N + 1
    qos = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
           for t in info['topics_with_message_count']}
    assert qos['/robot_description'][0]['durability'] == 'transient_local'
    assert qos['/robot_description'][0]['depth'] == 1
    assert qos['/joint_states'][0]['durability'] == 'volatile'
    assert qos['/vicon/box/box'][0]['durability'] == 'volatile'


def test_read_obstacle_recording_from_folder_and_bare_mcap(small_bag):
    """The same track, stamps and receive times come out of the folder and the .mcap."""
    rec = read_obstacle_recording(small_bag)
    bare = read_obstacle_recording(next(small_bag.glob('*.mcap')))
    assert rec.topic == '/vicon/box/box' and rec.frame_id == 'world' and len(rec) == N
    np.testing.assert_allclose(rec.positions[:, 0], 1.0 + 0.01 * np.arange(N))
    np.testing.assert_allclose(rec.positions[:, 2], 0.25 * np.arange(N))
    np.testing.assert_allclose(rec.stamps_s - 1.7e9, 0.01 * np.arange(N), atol=1e-6)
    np.testing.assert_allclose(rec.log_stamps_s - rec.stamps_s, 0.003, atol=1e-6)
    for field in ('stamps_s', 'log_stamps_s', 'positions'):
        np.testing.assert_array_equal(getattr(rec, field), getattr(bare, field))
    assert list_topics(small_bag) == list_topics(next(small_bag.glob('*.mcap')))


def test_default_topic_preferred_among_several_transform_topics(tmp_path):
    """With several TransformStamped topics, /vicon/box/box is chosen; without it, none."""
    with ResultBagWriter(tmp_path / 'two') as bag:
        bag.add_topic('/vicon/hand/hand', TS)
        bag.add_topic('/vicon/box/box', TS)
        for k in range(3):
            _tf(bag, '/vicon/hand/hand', k)
            _tf(bag, '/vicon/box/box', k)
    assert read_obstacle_recording(tmp_path / 'two').topic == '/vicon/box/box'
    assert read_obstacle_recording(tmp_path / 'two', '/vicon/hand/hand').topic == \
        '/vicon/hand/hand'
    with ResultBagWriter(tmp_path / 'ambiguous') as bag:
        bag.add_topic('/vicon/a/a', TS)
        bag.add_topic('/vicon/b/b', TS)
        _tf(bag, '/vicon/a/a', 0)
        _tf(bag, '/vicon/b/b', 0)
    with pytest.raises(BadInputError, match='several.*/vicon/a/a, /vicon/b/b'):
        read_obstacle_recording(tmp_path / 'ambiguous')


def test_writer_refuses_a_non_empty_folder_but_takes_an_empty_one(tmp_path):
    """An existing bag (or any non-empty folder) is never overwritten."""
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'keep.txt').write_text('precious')
    with pytest.raises(BadInputError, match='exists'):
        ResultBagWriter(tmp_path / 'full')
    assert (tmp_path / 'full' / 'keep.txt').read_text() == 'precious'
    (tmp_path / 'empty').mkdir()
    with ResultBagWriter(tmp_path / 'empty') as bag:
        bag.add_topic('/x', STR)
        bag.write('/x', T0_NS, bag.message(STR, data='a'))
    assert list_topics(tmp_path / 'empty') == {'/x': STR}


def test_writer_closes_a_readable_bag_when_the_block_raises(tmp_path):
    """What was written before an exception is still a complete, readable bag."""
    with pytest.raises(RuntimeError, match='boom'):
        with ResultBagWriter(tmp_path / 'crash') as bag:
            bag.add_topic('/vicon/box/box', TS)
            for k in range(5):
                _tf(bag, '/vicon/box/box', k)
            raise RuntimeError('boom')
    assert bag.closed
    assert len(read_obstacle_recording(tmp_path / 'crash')) == 5


def test_writer_rejects_misuse_with_clear_errors(tmp_path):
    """Unknown topic, type mismatch, duplicate topic, unknown type or field."""
    with ResultBagWriter(tmp_path / 'misuse') as bag:
        bag.add_topic('/s', STR)
        with pytest.raises(BadInputError, match='/nope not added'):
            bag.write('/nope', T0_NS, bag.message(STR))
        with pytest.raises(BadInputError, match='JointState.*/s of type std_msgs/msg/String'):
            bag.write('/s', T0_NS, bag.message(JS))
        with pytest.raises(BadInputError, match='already added'):
            bag.add_topic('/s', STR)
        with pytest.raises(BadInputError, match='unknown message type'):
            bag.add_topic('/t', 'std_msgs/msg/Nope')
        with pytest.raises(BadInputError, match='no field.*colour'):
            bag.message(STR, colour='red')
    with pytest.raises(BadInputError, match='closed'):
        bag.write('/s', T0_NS, bag.message(STR))


def test_message_fills_ros_defaults_and_converts_arrays():
    """message() builds nested messages from dicts and numpy arrays of the field dtype."""
    store = get_typestore(Stores.ROS2_JAZZY)
    js = build_message(JS, {'position': [1, 2]})
    assert js.position.dtype == np.float64 and list(js.position) == [1.0, 2.0]
    assert js.velocity.shape == (0,) and js.name == [] and js.header.frame_id == ''
    arr = build_message('std_msgs/msg/Float64MultiArray', {
        'layout': {'dim': [{'label': 'a,b', 'size': 2, 'stride': 2}]}, 'data': [0.5, -1.0]})
    again = store.deserialize_cdr(store.serialize_cdr(arr, arr.__msgtype__), arr.__msgtype__)
    assert again.layout.dim[0].label == 'a,b' and list(again.data) == [0.5, -1.0]
    assert stamp_fields(T0_NS + 123) == {'sec': 1_700_000_000, 'nanosec': 123}


# --- bad inputs: each one raises BadInputError with ONE line naming the problem ---------

def _error(path, topic=None) -> str:
    """Return the BadInputError message of read_obstacle_recording (must raise)."""
    with pytest.raises(BadInputError) as info:
        read_obstacle_recording(path, topic)
    text = str(info.value)
    assert '\n' not in text and 'Traceback' not in text
    return text


def test_missing_path(tmp_path):
    """A path that does not exist."""
    assert 'does not exist' in _error(tmp_path / 'nowhere')
    with pytest.raises(BadInputError, match='does not exist'):
        list_topics(tmp_path / 'nowhere')


def test_folder_without_metadata(tmp_path):
    """A folder that is not a rosbag2 bag; the hint names a .mcap inside it."""
    shutil.copy(next(BUNDLED.glob('*.mcap')), tmp_path / 'x.mcap')
    text = _error(tmp_path)
    assert 'no metadata.yaml' in text and 'x.mcap' in text


def test_not_a_bag_file(tmp_path):
    """A file that is neither a folder nor .mcap; a text file renamed .mcap."""
    (tmp_path / 'notes.txt').write_text('hello')
    assert 'not a bag' in _error(tmp_path / 'notes.txt')
    (tmp_path / 'fake.mcap').write_text('this is text, not MCAP\n')
    assert 'corrupted' in _error(tmp_path / 'fake.mcap')


def test_truncated_bundled_mcap(tmp_path):
    """A bundled bag cut short (as a crashed recorder leaves it), bare and in a folder."""
    data = next(BUNDLED.glob('*.mcap')).read_bytes()
    (tmp_path / 'cut.mcap').write_bytes(data[:len(data) // 2])
    assert 'truncated' in _error(tmp_path / 'cut.mcap')
    shutil.copytree(BUNDLED, tmp_path / 'bag')
    mcap = next((tmp_path / 'bag').glob('*.mcap'))
    mcap.write_bytes(data[:-64])
    assert 'truncated' in _error(tmp_path / 'bag')


def test_corrupted_bytes_inside_a_chunk(tmp_path):
    """A bundled bag with garbage in the middle of its (compressed) data."""
    data = bytearray(next(BUNDLED.glob('*.mcap')).read_bytes())
    mid = len(data) // 3
    data[mid:mid + 200] = bytes(200)
    (tmp_path / 'bad.mcap').write_bytes(bytes(data))
    assert 'corrupted' in _error(tmp_path / 'bad.mcap')


def test_garbage_metadata_yaml(tmp_path):
    """A folder whose metadata.yaml is not rosbag2 metadata."""
    shutil.copytree(BUNDLED, tmp_path / 'bag')
    (tmp_path / 'bag' / 'metadata.yaml').write_text('{not: [valid')
    assert 'cannot read bag' in _error(tmp_path / 'bag')


def test_no_transform_topic_lists_what_is_there(tmp_path):
    """A bag without TransformStamped topics: the error names the topics and types."""
    with ResultBagWriter(tmp_path / 'joints') as bag:
        bag.add_topic('/joint_states', JS)
        bag.add_topic('/robot_description', STR, latched=True)
        bag.write('/joint_states', T0_NS, bag.message(JS))
    text = _error(tmp_path / 'joints')
    assert 'no geometry_msgs/msg/TransformStamped topic' in text
    assert '/joint_states [sensor_msgs/msg/JointState]' in text
    assert '/robot_description [std_msgs/msg/String]' in text


def test_asked_topic_absent_lists_topics(small_bag):
    """An obstacle topic that the bag does not have."""
    text = _error(small_bag, '/vicon/hand/hand')
    assert 'topic /vicon/hand/hand not in bag' in text
    assert '/vicon/box/box [geometry_msgs/msg/TransformStamped]' in text


def test_asked_topic_of_the_wrong_type(small_bag):
    """An obstacle topic that holds another message type."""
    text = _error(small_bag, '/joint_states')
    assert 'sensor_msgs/msg/JointState' in text and 'expected geometry_msgs' in text


def test_empty_topic(tmp_path):
    """A TransformStamped topic with no messages."""
    with ResultBagWriter(tmp_path / 'empty') as bag:
        bag.add_topic('/vicon/box/box', TS)
        bag.add_topic('/s', STR)
        bag.write('/s', T0_NS, bag.message(STR))
    assert 'no messages' in _error(tmp_path / 'empty')


def test_mixed_frames(tmp_path):
    """Positions in two different frames cannot form one track."""
    with ResultBagWriter(tmp_path / 'mixed') as bag:
        bag.add_topic('/vicon/box/box', TS)
        _tf(bag, '/vicon/box/box', 0, 'world')
        _tf(bag, '/vicon/box/box', 1, 'map')
    assert 'mixes frames' in _error(tmp_path / 'mixed')
