"""Bags for the tests: the bundled ones, and slices of them written on the fly."""

from __future__ import annotations

from pathlib import Path

from cbf_safety.experiment.bag_io import ResultBagWriter, read_obstacle_recording

ROOT = Path(__file__).resolve().parents[2]
BAGS = ROOT / 'bags'


def write_slice(source: Path, folder: Path, start_s: float, stop_s: float,
                topic: str = '/vicon/box/box') -> Path:
    """Copy the obstacle samples of source between start_s and stop_s into a new bag."""
    recording = read_obstacle_recording(source)
    t0 = recording.stamps_s[0]
    keep = (recording.stamps_s >= t0 + start_s) & (recording.stamps_s <= t0 + stop_s)
    with ResultBagWriter(folder) as writer:
        writer.add_topic(topic, 'geometry_msgs/msg/TransformStamped')
        for stamp, log_stamp, p in zip(recording.stamps_s[keep], recording.log_stamps_s[keep],
                                       recording.positions[keep]):
            writer.write_transform(topic, int(log_stamp * 1e9), int(stamp * 1e9), p)
    return folder
