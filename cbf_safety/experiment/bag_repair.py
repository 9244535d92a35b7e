"""``cbf_safety bag-repair``: recover a rosbag2 MCAP bag whose writer was killed.

A recorder killed before it closed its bag leaves an MCAP file without its summary section
and often without ``metadata.yaml``; rosbags and ``ros2 bag`` refuse it. The data section is
still a sequence of complete records up to the last flush (the recorder flushes every
second), so this reads it front to back with the ``mcap`` stream reader, stops at the first
incomplete record or the first chunk whose CRC does not match its records (bags written by
:class:`~cbf_safety.experiment.bag_io.ResultBagWriter` carry chunk CRCs; a chunk with CRC 0
is not checked), and writes the schemas, channels and messages it found into a new, closed
rosbag2 folder. Message bytes are copied untouched.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from cbf_safety.core.errors import BadInputError
from cbf_safety.experiment.bag_io import ResultBagWriter


@dataclass
class RepairReport:
    """What the repair found: messages per topic, and where the data stopped."""

    messages: dict[str, int] = field(default_factory=dict)
    stopped_at: str = 'end of file'
    last_stamp_ns: int = 0

    @property
    def total(self) -> int:
        """All messages recovered."""
        return sum(self.messages.values())


def _mcap_file(path: Path) -> Path:
    if path.is_file() and path.suffix == '.mcap':
        return path
    if path.is_dir():
        files = sorted(path.glob('*.mcap'))
        if len(files) == 1:
            return files[0]
        raise BadInputError(f'{path}: expected one .mcap file in the folder, found {len(files)}')
    raise BadInputError(f'bag not found: {path}' if not path.exists()
                        else f'not a bag: {path} is neither a rosbag2 folder nor a .mcap file')


def repair_bag(source: Path, target: Path) -> RepairReport:
    """Copy every complete message of ``source`` (folder or .mcap) into a new bag ``target``."""
    mcap_path = _mcap_file(Path(source))
    report = RepairReport()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(mcap_path, 'rb') as stream, ResultBagWriter(target) as writer:
        try:
            for record in StreamReader(stream, record_size_limit=1 << 30,
                                       validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    channel = channels[record.channel_id]
                    if channel.topic not in report.messages:
                        qos = channel.metadata.get('offered_qos_profiles', '')
                        writer.add_topic(channel.topic, schemas[channel.schema_id].name,
                                         latched='transient_local' in qos)
                        report.messages[channel.topic] = 0
                    writer.write_raw(channel.topic, record.log_time, record.data)
                    report.messages[channel.topic] += 1
                    report.last_stamp_ns = max(report.last_stamp_ns, record.log_time)
        except Exception as error:  # the first incomplete or corrupted record ends the data
            report.stopped_at = f'{type(error).__name__} at byte {stream.tell()}'
    if not report.total:
        raise BadInputError(f'{mcap_path}: no complete message found ({report.stopped_at})')
    return report
