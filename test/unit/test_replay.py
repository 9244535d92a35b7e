"""`cbf_safety replay` and `sweep` on short slices of the bundled bags (Section VII)."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from cbf_safety.cli import main
from cbf_safety.experiment.bag_io import ResultBagWriter, read_obstacle_recording
from cbf_safety.experiment.replay import MARKER_EVERY, TOPICS
from support.bags import BAGS, write_slice

SUMMARY_KEYS = {'gamma', 'duration_s', 'cycles', 'min_distance_m', 'min_barrier',
                'collision_samples', 'infeasible_cycles', 'fallback_cycles', 'path_progress',
                'tracking_rmse_m', 'qp_solve_us', 'filter_step_us'}


@pytest.fixture(scope='module')
def static_slice(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The part of static_block where the box comes onto the line and sits there (7 s)."""
    return write_slice(BAGS / 'static_block', tmp_path_factory.mktemp('bags') / 'static', 5.0,
                       12.0)


@pytest.fixture(scope='module')
def replayed(static_slice: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One offline replay of the slice at γ = 5."""
    out = tmp_path_factory.mktemp('replay') / 'out'
    assert main(['replay', str(static_slice), '--gamma', '5', '--out', str(out)]) == 0
    return out


def test_replay_keeps_the_robot_off_the_box(replayed: Path) -> None:
    """summary.json has every key; no collision; the distance stays positive."""
    summary = json.loads((replayed / 'summary.json').read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary['gamma'] == 5.0
    assert summary['collision_samples'] == 0
    assert summary['min_distance_m'] > 0.0
    assert summary['cycles'] == pytest.approx(7.0 / 0.008, abs=2)
    for key in ('qp_solve_us', 'filter_step_us'):
        assert set(summary[key]) == {'median', 'p99', 'max'}
    assert (replayed / 'barrier.png').stat().st_size > 10_000
    assert (replayed / 'trajectory.png').stat().st_size > 10_000


def test_result_bag_reads_back_with_declared_types_and_counts(replayed: Path,
                                                              static_slice: Path) -> None:
    """Every topic of docs/INTERFACES.md with its type; one message a cycle where it should be."""
    summary = json.loads((replayed / 'summary.json').read_text())
    cycles = summary['cycles']
    samples = len(read_obstacle_recording(static_slice))
    with AnyReader([replayed / 'result']) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
        for topic, msgtype in TOPICS.items():
            assert types[topic] == msgtype
        assert types['/robot_description'] == 'std_msgs/msg/String'
        assert types['/vicon/box/box'] == 'geometry_msgs/msg/TransformStamped'
        for topic in ('/joint_states', '/joint_command', '/safety_filter/barrier',
                      '/nominal/accel', '/diagnostics'):
            assert counts[topic] == cycles, topic
        assert counts['/robot_description'] == 1
        assert counts['/vicon/box/box'] == samples
        assert counts['/safety_filter/markers'] == -(-cycles // MARKER_EVERY)
        barrier = next(c for c in reader.connections if c.topic == '/safety_filter/barrier')
        _, _, raw = next(reader.messages(connections=[barrier]))
        message = reader.deserialize(raw, barrier.msgtype)
        assert message.layout.dim[0].label.split(',') == [
            'upper_arm_mid', 'elbow', 'forearm_mid', 'wrist', 'flange']
        markers = next(c for c in reader.connections if c.topic == '/safety_filter/markers')
        _, _, raw = next(reader.messages(connections=[markers]))
        drawn = reader.deserialize(raw, markers.msgtype).markers
        capsules = [m for m in drawn if m.ns == 'link_capsules']
        assert [m.type for m in capsules] == [3, 2, 2] * 4  # a cylinder and two ends, each
        assert {m.ns for m in drawn} >= {'control_points', 'obstacle', 'link_capsules'}
        states = next(c for c in reader.connections if c.topic == '/joint_states')
        _, _, raw = next(reader.messages(connections=[states]))
        assert list(reader.deserialize(raw, states.msgtype).name) == [
            f'joint_{i}' for i in range(1, 7)]
    latched = (replayed / 'result' / 'metadata.yaml').read_text()
    assert 'transient_local' in latched


def test_sweep_writes_one_run_per_gamma_and_the_figures(static_slice: Path,
                                                        tmp_path: Path) -> None:
    """summary.csv has a row per γ; lower γ keeps at least as much distance here."""
    out = tmp_path / 'sweep'
    assert main(['sweep', str(static_slice), '--gamma', '1', '10', '--out', str(out)]) == 0
    rows = list(csv.DictReader((out / 'summary.csv').open()))
    assert [float(r['gamma']) for r in rows] == [1.0, 10.0]
    for gamma in ('1', '10'):
        assert (out / f'gamma_{gamma}' / 'summary.json').is_file()
        assert (out / f'gamma_{gamma}' / 'result' / 'metadata.yaml').is_file()
    assert all(int(r['collision_samples']) == 0 for r in rows)
    assert float(rows[0]['min_barrier']) > float(rows[1]['min_barrier'])
    assert (out / 'barrier.png').is_file() and (out / 'trajectory.png').is_file()


def test_the_predictor_keeps_more_distance_than_the_ablation(tmp_path: Path) -> None:
    """approach_retreat (the box pushed at the arm at up to 1 m/s): without the predictor
    (τ = 0.1 s uncompensated) the robot gets measurably closer than with it (measured: 49 mm
    with, 7 mm without at γ = 5; the full sweep collides without it at γ ≥ 2)."""
    bag = BAGS / 'approach_retreat'
    distances = {}
    for flag in ([], ['--no-predictor']):
        out = tmp_path / ('ablation' if flag else 'predictor')
        assert main(['replay', str(bag), '--gamma', '5', '--out', str(out), *flag]) == 0
        distances[bool(flag)] = json.loads((out / 'summary.json').read_text())['min_distance_m']
    assert distances[False] > 0.0
    assert distances[True] < distances[False] - 0.02


@pytest.mark.parametrize('make, message', [
    (lambda d: d / 'missing', 'bag not found'),
    (lambda d: (d / 'notes.txt').write_text('hello') and d / 'notes.txt', 'not a bag'),
])
def test_bad_bags_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                       make, message: str) -> None:
    """A missing file or a text file: exit 2 and one line naming the problem."""
    path = make(tmp_path)
    assert main(['replay', str(path), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_bag_without_transform_topic_names_the_topics_there(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """No TransformStamped topic: exit 2, and the line lists the topics that are there."""
    folder = tmp_path / 'strings'
    with ResultBagWriter(folder) as writer:
        writer.add_topic('/chatter', 'std_msgs/msg/String')
        writer.write('/chatter', 1, writer.message('std_msgs/msg/String', data='hi'))
    assert main(['replay', str(folder), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '/chatter' in err[0] and 'TransformStamped' in err[0]


def test_unknown_parameter_exits_2(tmp_path: Path, static_slice: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    """A parameter file with a misspelt name: exit 2, naming it."""
    params = tmp_path / 'p.yaml'
    params.write_text('safety_filter:\n  ros__parameters:\n    gama: 3.0\n')
    assert main(['replay', str(static_slice), '--params', str(params)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'gama'" in err[0]


def test_replay_is_deterministic(static_slice: Path, tmp_path: Path) -> None:
    """Two replays of the same bag and γ give the same commands."""
    values = []
    for k in range(2):
        out = tmp_path / f'run{k}'
        assert main(['replay', str(static_slice), '--gamma', '2', '--out', str(out)]) == 0
        with AnyReader([out / 'result']) as reader:
            conn = [c for c in reader.connections if c.topic == '/joint_command']
            values.append(np.array([reader.deserialize(raw, conn[0].msgtype).position
                                    for _, _, raw in reader.messages(connections=conn)]))
    np.testing.assert_array_equal(values[0], values[1])


def test_replay_method_ssm_runs_the_baseline_offline(tmp_path, capsys):
    """``--method ssm``: the summary says so; a contact only where the robot was at rest.

    (Live, ``method: ssm`` is the filter node's parameter: test/ros/test_person_live.py.)
    """
    bag = BAGS / 'static_block'
    assert main(['replay', str(bag), '--method', 'ssm', '--out', str(tmp_path / 'ssm')]) == 0
    summary = json.loads((tmp_path / 'ssm' / 'summary.json').read_text())
    assert summary['method'] == 'ssm'
    assert summary['collision_samples'] == summary['collision_samples_at_rest']
    assert 'SSM (ISO/TS 15066)' in capsys.readouterr().out
