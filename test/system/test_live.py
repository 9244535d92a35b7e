"""The live system (every node a process, over DDS) agrees with the offline replay.

Tolerances: the live pipeline runs on the wall clock, so obstacle samples land at other
phases of the 8 ms control cycle than offline, DDS adds 1-5 ms per hop, and on a loaded
2-core machine the filter's cycle rate drops (≈100 Hz instead of 125 Hz measured while other
tests ran); the predictor absorbs most of it. Measured on the 7 s static_block slice: min
distance 53.3 mm live vs 51.3 mm offline, path progress 0.132 vs 0.12. The test allows 20 mm
and 0.1 — a tenth of the control-point radii, far below a collision, but a real disagreement
(e.g. a command lost or the delay doubled) moves them by more.
"""

import json
import subprocess
from pathlib import Path

import pytest

from cbf_safety.cli import main
from cbf_safety.ros.live import run_live
from support.bags import BAGS, write_slice
from support.node_harness import private_domain


@pytest.fixture(scope='module')
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict, Path]:
    """The same 7 s slice (box coming onto the line and sitting there), live and offline."""
    folder = tmp_path_factory.mktemp('live')
    bag = write_slice(BAGS / 'static_block', folder / 'slice', 5.0, 12.0)
    with pytest.MonkeyPatch.context() as patch:  # the live run uses the caller's domain
        patch.setenv('ROS_DOMAIN_ID', str(private_domain()))
        live = run_live(bag, folder / 'live', None, 5.0, None, True)
    assert main(['replay', str(bag), '--gamma', '5', '--out', str(folder / 'offline')]) == 0
    offline = json.loads((folder / 'offline' / 'summary.json').read_text())
    return live, offline, folder


def test_live_run_keeps_the_robot_off_the_box(runs: tuple[dict, dict, Path]) -> None:
    """Live: no collision, commands at roughly the control rate, summary.json written."""
    live, _, folder = runs
    assert live['collision_samples'] == 0 and live['min_distance_m'] > 0.0
    assert live['cycles'] / live['duration_s'] > 60.0  # 125 Hz nominal; > half under load
    written = json.loads((folder / 'live' / 'summary.json').read_text())
    assert written['replay'] == 'realtime' and written['gamma'] == 5.0


def test_live_and_offline_agree(runs: tuple[dict, dict, Path]) -> None:
    """Min distance within 20 mm and path progress within 0.1 (see the module docstring)."""
    live, offline, _ = runs
    assert abs(live['min_distance_m'] - offline['min_distance_m']) <= 0.020
    assert abs(live['path_progress'] - offline['path_progress']) <= 0.1


def test_no_process_outlives_the_run(runs: tuple[dict, dict, Path]) -> None:
    """Every node was stopped: none still runs with this run's parameter file."""
    _, _, folder = runs
    param_file = folder / 'live' / 'parameters.yaml'
    assert param_file.is_file()
    found = subprocess.run(['pgrep', '-f', str(param_file)], capture_output=True, text=True)
    assert found.stdout.strip() == ''


def test_the_result_bag_holds_every_played_mocap_sample(runs: tuple[dict, dict, Path]) -> None:
    """The player waits for the tracker and the recorder: no sample is missing at the start.

    (Before, the recorder's subscription came after playing had begun: up to 1 s was lost.)
    """
    from rosbags.highlevel import AnyReader
    _, _, folder = runs

    def mocap_count(bag: Path) -> int:
        with AnyReader([bag]) as reader:
            return sum(c.msgcount for c in reader.connections if c.topic == '/vicon/box/box')

    played = mocap_count(folder / 'slice')
    assert played > 600 and mocap_count(folder / 'live' / 'result') == played


def test_the_live_run_uses_the_callers_domain_and_refuses_a_bad_one(monkeypatch) -> None:
    """ROS_DOMAIN_ID is the caller's (0 when unset), so another terminal sees the run; a
    value DDS cannot use is refused with one line, before any node starts."""
    from cbf_safety.core.errors import BadInputError
    from cbf_safety.ros.live import caller_domain
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    assert caller_domain() == 0
    monkeypatch.setenv('ROS_DOMAIN_ID', '42')
    assert caller_domain() == 42
    for bad in ('233', '-1', 'seven'):
        monkeypatch.setenv('ROS_DOMAIN_ID', bad)
        with pytest.raises(BadInputError, match='ROS_DOMAIN_ID must be an integer in 0..232'):
            caller_domain()


def test_a_body_trackers_bag_runs_live_as_it_does_offline(tmp_path, monkeypatch, capsys
                                                          ) -> None:
    """``replay --realtime`` on a PoseArray bag (a person's six keypoints on /poses, no Vicon
    topic): the tracker takes /poses by itself, the person is kept clear of, and the live
    summary agrees with the offline replay of the same bag (same tolerances as above)."""
    from support.person import person_bag
    bag = person_bag(tmp_path / 'person')
    monkeypatch.setenv('ROS_DOMAIN_ID', str(private_domain()))
    assert main(['replay', str(bag), '--realtime', '--out', str(tmp_path / 'live')]) == 0
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    assert printed.endswith('(summary.json, result/)'), printed  # what the live run wrote
    assert main(['replay', str(bag), '--out', str(tmp_path / 'offline')]) == 0
    live, offline = (json.loads((tmp_path / run / 'summary.json').read_text())
                     for run in ('live', 'offline'))
    assert live['obstacle_points'] == offline['obstacle_points'] == 6
    assert live['collision_samples'] == 0 and 0.0 < live['min_distance_m'] < 0.2
    said = {key: (live[key], offline[key]) for key in
            ('min_distance_m', 'path_progress', 'fallback_cycles', 'cycles', 'duration_s')}
    assert abs(live['min_distance_m'] - offline['min_distance_m']) <= 0.020, said
    assert abs(live['path_progress'] - offline['path_progress']) <= 0.1, said
