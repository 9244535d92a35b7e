"""A bag whose writer was SIGKILLed is recovered up to its last flush."""

import struct
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from cbf_safety.cli import main
from cbf_safety.experiment.bag_io import ResultBagWriter, type_description_hash
from cbf_safety.experiment.bag_repair import repair_bag

KILLED_WRITER = '''
import os, signal, sys
from cbf_safety.experiment.bag_io import ResultBagWriter
writer = ResultBagWriter(sys.argv[1])
writer.add_topic('/robot_description', 'std_msgs/msg/String', latched=True)
writer.add_topic('/count', 'std_msgs/msg/Int32')
writer.write('/robot_description', 1, writer.message('std_msgs/msg/String', data='<robot/>'))
for i in range(1, 3001):
    writer.write('/count', 1000 + i, writer.message('std_msgs/msg/Int32', data=i))
    if i % 1000 == 0 and i <= 2000:
        writer.flush()  # a recorder flushes once a second
os.kill(os.getpid(), signal.SIGKILL)  # 1000 messages written after the last flush
'''


def _counts(folder: Path) -> dict[str, list]:
    with AnyReader([folder]) as reader:
        return {c.topic: [reader.deserialize(raw, c.msgtype).data
                          for _, _, raw in reader.messages(connections=[c])]
                for c in reader.connections}


def test_killed_bag_is_recovered_up_to_the_last_flush(tmp_path: Path) -> None:
    """SIGKILL after 3000 messages, flushed at 2000: the repair recovers exactly 1..2000."""
    bag = tmp_path / 'killed'
    result = subprocess.run([sys.executable, '-c', KILLED_WRITER, str(bag)])
    assert result.returncode == -9
    assert not (bag / 'metadata.yaml').exists()
    with pytest.raises(Exception):
        _counts(bag)  # unreadable as it is
    out = tmp_path / 'repaired'
    assert main(['bag-repair', str(bag), '--out', str(out)]) == 0
    counts = _counts(out)
    assert counts['/count'] == list(range(1, 2001))
    assert counts['/robot_description'] == ['<robot/>']
    assert 'transient_local' in (out / 'metadata.yaml').read_text()
    info = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['ros_distro'] == 'jazzy'
    with next(out.glob('*.mcap')).open('rb') as f:  # the repaired .mcap, alone, has it all
        channels = make_reader(f).get_summary().channels.values()
    assert {c.topic: c.metadata['topic_type_hash'] for c in channels} == {
        '/robot_description': type_description_hash('std_msgs/msg/String'),
        '/count': type_description_hash('std_msgs/msg/Int32')}


def test_a_closed_bag_is_copied_whole(tmp_path: Path) -> None:
    """A healthy bag: every message comes through."""
    bag = tmp_path / 'fine'
    with ResultBagWriter(bag) as writer:
        writer.add_topic('/count', 'std_msgs/msg/Int32')
        for i in range(50):
            writer.write('/count', i + 1, writer.message('std_msgs/msg/Int32', data=i))
    assert main(['bag-repair', str(bag), '--out', str(tmp_path / 'copy')]) == 0
    assert _counts(tmp_path / 'copy')['/count'] == list(range(50))


def test_the_repair_stops_at_a_chunk_whose_crc_does_not_match(tmp_path: Path) -> None:
    """A flipped bit in the second of three chunks: chunk one is recovered, nothing wrong."""
    bag = tmp_path / 'flipped'
    with ResultBagWriter(bag, compress=False) as writer:
        writer.add_topic('/count', 'std_msgs/msg/Int32')
        for i in range(1, 3001):
            writer.write('/count', 1000 + i, writer.message('std_msgs/msg/Int32', data=i))
            if i % 1000 == 0:
                writer.flush()
    path = bag / 'flipped.mcap'
    data = bytearray(path.read_bytes())
    at = data.index(b'\x00\x01\x00\x00' + struct.pack('<i', 1500))  # CDR of data=1500
    data[at + 4] ^= 0x01  # 1500 -> 1501: still a valid message, only the CRC can tell
    path.write_bytes(bytes(data))
    report = repair_bag(bag, tmp_path / 'repaired')
    assert report.messages == {'/count': 1000}
    assert 'CRCValidationError' in report.stopped_at
    assert _counts(tmp_path / 'repaired')['/count'] == list(range(1, 1001))


def test_garbage_is_refused_with_one_line(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """A file with no MCAP in it: exit 2, one line."""
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all' * 10)
    assert main(['bag-repair', str(junk), '--out', str(tmp_path / 'x')]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
