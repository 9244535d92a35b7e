"""Two hosts, as in the paper's cell (issue 15): mocap and tracker on one, control on the other.

:class:`support.hosts.Hosts` makes two network namespaces joined by a veth pair. On the mocap
host run ``bag_player`` (the held walk_around piece: the box 0.14 m from the line, so the
robot keeps passing close by) and ``obstacle_tracker``; on the control host
``delay_predictor``, ``nominal_trajectory``, ``safety_filter`` and ``robot_driver_sim``. DDS
discovers across the link by multicast (``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``) and sends
over UDPv4 only. A probe process on each host records what arrives there
(:mod:`support.host_probe`): the played mocap on the mocap host (the truth, for clearance),
commands, joint states, /diagnostics and the filter's timing on the control host.

Checked: commands flow across hosts; packet loss (5 %, 30 %), a 2 s cut of the link and
clocks that disagree (±50 ms, ±1 s) never bring a control-point sphere into the box; on a cut,
and on a skew the filter cannot trust, it brakes to rest within the stop-time bound of
test_faults.py and says why in /diagnostics; it resumes when the link or the clock is back.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from support.fault_helpers import (ACCEL_LIMIT, LATENCY_S, OBSTACLE_TOPIC, RATE_HZ, TIMEOUT_S,
                                   assert_brakes_and_holds, assert_within_joint_limits,
                                   clearances, command_arrays, diagnostics_of, stamp_s,
                                   write_pieces)
from support.host_probe import ProbeFile
from support.hosts import Hosts, unavailable
from support.node_harness import NodeProcesses, private_domain
from support.skew_relay import UNSKEWED

from cbf_safety.core.supervisor import STATUSES
from cbf_safety.experiment.closed_loop import ExperimentConfig

_WHY = unavailable()
pytestmark = pytest.mark.skipif(_WHY is not None, reason=_WHY or '')

SUPPORT = Path(__file__).resolve().parents[1] / 'support'
CONTROL = ('robot_driver_sim', 'delay_predictor', 'nominal_trajectory', 'safety_filter')
MOCAP_TOPICS = {OBSTACLE_TOPIC: 'geometry_msgs/msg/TransformStamped@best_effort'}
CONTROL_TOPICS = {'/joint_command': 'sensor_msgs/msg/JointState',
                  '/joint_states': 'sensor_msgs/msg/JointState',
                  '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
                  '/safety_filter/timing': 'sensor_msgs/msg/TimeReference'}


class Cell:
    """The two hosts, their nodes and probes; what the probes recorded so far."""

    def __init__(self, hosts: Hosts, folder: Path) -> None:
        self.hosts = hosts
        self.folder = folder
        self.processes = NodeProcesses(private_domain(), folder / 'logs')
        self.processes.env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
        self.mocap_probe = self._probe(hosts.a, MOCAP_TOPICS)
        self.control_probe = self._probe(hosts.b, CONTROL_TOPICS)

    def _probe(self, host: str, topics: dict[str, str]) -> ProbeFile:
        out = self.folder / f'probe_{host}.lines'
        args = [*self.hosts.prefix(host), sys.executable, str(SUPPORT / 'host_probe.py'),
                str(out), *(f'{t}={kind}' for t, kind in topics.items())]
        self._spawn(f'probe_{host}', args)
        return ProbeFile(out, {t: kind.partition('@')[0] for t, kind in topics.items()})

    def _spawn(self, key: str, args: list[str]) -> None:
        with open(self.processes.log_folder / f'{key}.log', 'w') as log:
            self.processes.processes[key] = subprocess.Popen(
                args, env=self.processes.env, stdout=log, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, cwd=self.processes.log_folder, start_new_session=True)

    def start(self, bag: Path, skew_file: Path | None = None) -> None:
        """Start the control host's nodes, the tracker (and relay), then the player."""
        for node in CONTROL:
            self.processes.start(node, prefix=self.hosts.prefix(self.hosts.b))
        remaps = ()
        if skew_file is not None:
            remaps = (f'obstacle/state:={UNSKEWED}',)
            self._spawn('skew_relay', [*self.hosts.prefix(self.hosts.a), sys.executable,
                                       str(SUPPORT / 'skew_relay.py'), str(skew_file)])
        self.processes.start('obstacle_tracker', remaps=remaps,
                             prefix=self.hosts.prefix(self.hosts.a))
        assert self.wait_until(lambda: len(self.commands) > 50, 60.0), self.logs()
        self.processes.start('bag_player', f'bag:={bag}', prefix=self.hosts.prefix(self.hosts.a))
        assert self.wait_until(lambda: any(r['fallback'] == 'optimal'
                                           for r in self.filter_reports()), 60.0), self.logs()

    def wait_until(self, condition: Callable[[], bool], timeout: float) -> bool:
        """Read the probes until ``condition()`` holds; False on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            self.update()
            if condition():
                return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)

    def wait(self, seconds: float) -> None:
        """Let the cell run for ``seconds`` and read the probes."""
        time.sleep(seconds)
        self.update()

    def update(self) -> None:
        """Read what the probes wrote since the last call."""
        self.mocap_probe.update()
        self.control_probe.update()

    @property
    def commands(self) -> list[tuple[float, Any]]:
        return self.control_probe.received['/joint_command']

    @property
    def states(self) -> list[tuple[float, Any]]:
        return self.control_probe.received['/joint_states']

    @property
    def mocap(self) -> list[tuple[float, Any]]:
        return self.mocap_probe.received[OBSTACLE_TOPIC]

    def filter_reports(self) -> list[dict[str, Any]]:
        return diagnostics_of(self.control_probe.received['/diagnostics'], 'safety_filter')

    def reports_between(self, start: float, end: float) -> list[dict[str, Any]]:
        return [r for r in self.filter_reports() if start < r['received'] < end]

    def latencies_ms(self, start: float, end: float) -> np.ndarray:
        """Mocap sample stamp to command stamp of each command in (start, end), ms.

        On one machine the hosts share a clock, so (without a simulated skew) this is the
        true latency from the motion-capture sample to the command that used it.
        """
        return np.array([(stamp_s(m) - (m.time_ref.sec + m.time_ref.nanosec * 1e-9)) * 1e3
                         for t, m in self.control_probe.received['/safety_filter/timing']
                         if start < t < end and m.source == 'mocap'])

    def moving(self) -> bool:
        """The last command has a joint velocity above 0.1 rad/s."""
        return bool(self.commands) and float(np.abs(self.commands[-1][1].velocity).max()) > 0.1

    def logs(self) -> str:
        return '\n'.join(f'--- {key}\n{self.processes.log(key)[-2000:]}'
                         for key in self.processes.processes)

    def stop(self) -> None:
        self.processes.stop_all()


@pytest.fixture
def cell(tmp_path):
    with Hosts() as hosts:
        cell = Cell(hosts, tmp_path)
        try:
            yield cell
        finally:
            cell.stop()


def _held_bag(folder: Path, seconds: float) -> Path:
    """walk_around from 3.5 s, the box then held 0.14 m from the line for ``seconds``."""
    return write_pieces(folder / 'held', [(3.5, 7.4)], hold=(6.3, 7.4, seconds))


def _flange_travel(states: list[tuple[float, Any]], start: float) -> float:
    """Flange path length (m) from the first state received after ``start`` on."""
    robot = ExperimentConfig().robot()
    flange = np.array([robot.frame_position(np.array(m.position), 'tool0')
                       for t, m in states if t > start])
    return float(np.linalg.norm(np.diff(flange, axis=0), axis=1).sum()) if len(flange) else 0.0


def _share_optimal(reports: list[dict[str, Any]]) -> float:
    """Share of the reported cycles that were optimal (0 with no report)."""
    cycles = {k: sum(int(r.get(f'{k}_cycles', 0)) for r in reports) for k in STATUSES}
    return cycles['optimal'] / max(1, sum(cycles.values()))


def test_a_lossy_and_a_cut_link_between_hosts_end_in_a_safe_stop_never_a_collision(cell, tmp_path):
    """Commands flow across the hosts; 5 % and 30 % loss, then the link cut for 2 s.

    Across hosts the mocap-to-command latency stays that of one host plus a link hop. Under
    loss the filter keeps the box clear (it brakes where estimates come late). On the cut the
    filter sees stale estimates from their stamps: it brakes to rest within
    ``obstacle_timeout + |q̇|/q̈max`` plus the DDS allowance, holds, and /diagnostics say WARN
    "stale: obstacle estimate ... old"; with the link back it is optimal again and the robot
    moves. No control-point sphere touches the box at any time.
    """
    cell.start(_held_bag(tmp_path, 30.0))
    begin = time.monotonic()
    cell.wait(3.0)
    clean = cell.latencies_ms(begin, time.monotonic())
    assert clean.size > 0.25 * RATE_HZ * 3.0, cell.logs()  # commands that used mocap data
    phases: dict[str, tuple[float, float]] = {'clean': (begin, time.monotonic())}
    for percent in (5, 30):
        cell.hosts.drop(percent)
        start = time.monotonic()
        cell.wait(4.0)
        phases[f'loss {percent} %'] = (start, time.monotonic())
    cell.hosts.drop(0)
    assert cell.wait_until(cell.moving, 10.0), 'not moving before the cut'
    cut = time.monotonic()
    cell.hosts.cut()
    cell.wait(2.0)
    back = time.monotonic()
    cell.hosts.restore()
    assert cell.wait_until(lambda: any(r['fallback'] == 'optimal'
                                       for r in cell.reports_between(back, 1e12)), 15.0), \
        cell.logs()
    assert cell.wait_until(cell.moving, 10.0), 'did not resume after the link came back'
    cell.wait(0.5)

    received, stamps, q, v = command_arrays(cell.commands)
    qdd_max = assert_within_joint_limits(v, stamps)
    stop_s, first = assert_brakes_and_holds(received, q, v, cut, back)
    stop_m = _flange_travel([s for s in cell.states if s[0] < received[first] + 0.3], cut)
    stale = cell.reports_between(cut + stop_s + 0.12, back)
    assert len(stale) >= 5, stale
    assert all(r['fallback'] == 'stale' and r['message'].startswith('stale: obstacle estimate')
               for r in stale), stale
    distances = clearances(cell.states, cell.mocap)
    assert distances.size > 1000 and distances.min() > 0.0

    lines = [f'\ncommands across hosts: mocap-to-command latency median '
             f'{np.median(clean):.1f} ms, p99 {np.percentile(clean, 99):.1f} ms']
    for name, (start, end) in phases.items():
        latency = cell.latencies_ms(start, end)
        lines.append(f'{name}: optimal {_share_optimal(cell.reports_between(start, end)):.0%} '
                     f'of cycles, latency median {np.median(latency):.1f} ms, '
                     f'p99 {np.percentile(latency, 99):.1f} ms')
    resumed = received[np.flatnonzero((received > back) & np.any(v != 0, axis=1))[0]]
    lines.append(f'cut 2 s: at rest {stop_s:.3f} s after the cut (bound '
                 f'{TIMEOUT_S + np.abs(v).max() / ACCEL_LIMIT + LATENCY_S:.3f} s), flange '
                 f'{stop_m * 1e3:.0f} mm from the cut to rest, moving {resumed - back:.2f} s '
                 f'after the link came back; max |qdd| {qdd_max:.2f} rad/s², '
                 f'min clearance {distances.min():.3f} m')
    print('\n'.join(lines))


def test_clocks_that_disagree_read_as_age_or_future_and_never_as_fresh_data(cell, tmp_path):
    """The mocap host's clock off by +50 ms, -50 ms, +1 s and -1 s (a relay re-stamps).

    The control host judges the stamps on its own clock. 50 ms either way stays within what
    the filter accepts (``obstacle_timeout`` 0.25 s old, ``max_future`` 0.05 s ahead of
    t + τ): it runs optimal, the predictor extrapolating by the apparent age. 1 s behind reads
    as "stale: obstacle estimate 1.0 s old", 1 s ahead as "stamped ... in the future": the
    filter brakes to rest and holds, and resumes once the clocks agree again. No
    control-point sphere touches the box.
    """
    skew_file = tmp_path / 'skew'
    skew_file.write_text('0')
    cell.start(_held_bag(tmp_path, 30.0), skew_file)
    windows: dict[float, tuple[float, float]] = {}
    stops: dict[float, float] = {}
    for skew in (0.05, -0.05, 1.0, -1.0):
        if abs(skew) > 0.5:
            assert cell.wait_until(cell.moving, 10.0), f'not moving before the {skew} s skew'
        skew_file.write_text(str(skew))
        start = time.monotonic()
        cell.wait(3.0)
        windows[skew] = (start, time.monotonic())
        if abs(skew) > 0.5:
            received, _, q, v = command_arrays(cell.commands)
            stops[skew], _ = assert_brakes_and_holds(received, q, v, start, time.monotonic())
        skew_file.write_text('0')
        back = time.monotonic()
        assert cell.wait_until(lambda: any(r['fallback'] == 'optimal'
                                           for r in cell.reports_between(back, 1e12)), 10.0)

    _, stamps, _, v = command_arrays(cell.commands)
    assert_within_joint_limits(v, stamps)
    lines = ['']
    for skew, (start, end) in windows.items():
        reports = cell.reports_between(start + 0.5, end)
        share = _share_optimal(reports)
        if abs(skew) < 0.5:
            assert share > 0.8, (skew, reports)
            lines.append(f'skew {skew * 1e3:+.0f} ms: optimal {share:.0%} of cycles, apparent '
                         f'latency median {np.median(cell.latencies_ms(start, end)):.1f} ms')
        else:
            why = 'in the future' if skew > 0 else 's old'
            late = [r for r in reports if r['received'] > start + stops[skew] + 0.12]
            assert late and all(r['fallback'] == 'stale' and why in r['message']
                                for r in late), late
            lines.append(f'skew {skew:+.0f} s: at rest {stops[skew]:.3f} s after the skew; '
                         f'"{late[-1]["message"]}"')
    distances = clearances(cell.states, cell.mocap)
    assert distances.size > 1000 and distances.min() > 0.0
    lines.append(f'min clearance {distances.min():.3f} m')
    print('\n'.join(lines))
