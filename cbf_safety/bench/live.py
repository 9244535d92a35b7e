"""Part 4 of ``cbf_safety bench``: the live pipeline over DDS, latency and deadlines.

The nodes of Fig. 11 run as in ``cbf_safety demo`` (every node its own process, a private
``ROS_DOMAIN_ID``, localhost discovery; :class:`cbf_safety.ros.launcher.NodeProcesses`), with
``safety_filter`` (and ``robot_driver_sim``, see :func:`bench_live`) at the rate under test,
while ``bag_player`` plays ``walk_around`` in real time; nothing is recorded to disk. The
bench's own rclpy node subscribes to ``/safety_filter/timing`` (one
``sensor_msgs/TimeReference`` per command: the command's stamp and the stamp of the
motion-capture sample behind the obstacle estimate it used) and ``/joint_command``, and
keeps what arrives for the measured seconds, once commands use obstacle data. Then every
process is stopped, whatever happened.

The bag is played from a copy whose messages are sent at their stamps (the bag's log time
set to the header stamp): in ``walk_around`` each stamp lags its log time by a recorded
2–9 ms receive latency of the (synthetic) mocap system, which is no part of this software.
So a sample's stamp is the moment ``bag_player`` sends it into the pipeline, and the
latencies below are the pipeline's own (tracker, predictor, two DDS hops, the wait for the
filter's next tick), plus whatever the player is late. What :func:`live_statistics`
computes, all from stamps and receive times on the system clock:

- **latency** of a sample (issue 5's definition): from its stamp to the stamp of the first
  command that used it (the start of that command's cycle), from the timing topic alone.
  ``received_latency``: from its stamp to the moment the bench received that command (over
  DDS, as the robot driver does; the timing message's arrival where the command itself was
  not received): adds the filter step, the publish, one more hop, and whatever the bench
  process is late itself, which on a loaded machine can be tens of ms. The sample used by
  the first command of the window that used one is left out (its first use may lie before
  the window).
- **command period**: the intervals between consecutive command stamps (the row's
  ``median_us``, ``p99_us``, ``max_us``); ``jitter_p99_us``: the 99th percentile of how far
  a command's stamp lies from the regular grid of the timer's period through the commands'
  mean phase (circular mean of the stamps modulo the period; at most half a period by
  construction, and near it once so many ticks are skipped that the phase is lost).
- **missed deadlines**: the timer periods of the window in which no command was published:
  the ticks of that grid from the first command to the last, minus the commands. rclpy's
  timer (rcl) calls at fixed ticks and skips the ticks it is more than a period late for,
  so it never sends two commands for one tick, and a late but not skipped cycle costs
  nothing here (only the first and the last command must lie within half a period of
  the grid).
- **CPU**: each node's CPU time (all threads) over the window per second of it
  (``cpu_cores``: what it got, which on a loaded machine may be less than it needs), the
  bench's own (``bench_cpu_cores``), and the filter's CPU time per command
  (``filter_cpu_us_per_command``: the cycle plus its share of the subscriptions);
  ``load_average_before`` and ``load_average``: the machine's 1/5/15-minute load averages
  when the run started and ended (the latter includes the pipeline's own load).

Targets (issue 5): no missed deadline at 125 Hz and 500 Hz over 30 s, and a latency p99 of
at most one control period plus 2 ms; 1 kHz is measured without a target. These are
measurements on a shared machine, never unit-test assertions.
"""

from __future__ import annotations

import math
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from cbf_safety.bench.timing_probe import LiveSamples, TimingSubscriber
from cbf_safety.experiment.paths import bundled_bag
from cbf_safety.experiment.statistics import spread
from cbf_safety.ros.launcher import NodeProcesses

RATES_HZ = (125.0, 500.0, 1000.0)
"""Filter rates of the full run, Hz."""
FULL_SECONDS = 30.0
"""Measured seconds per rate of the full run."""
QUICK = ((125.0, 4.0),)
"""(rate Hz, seconds) of ``--quick``."""
SINGLE_EXECUTOR_RATES_HZ = (125.0, 500.0)
"""Rates of a full run at which five processes on ``SingleThreadedExecutor`` are measured
too (1 kHz is out of its reach: 450 µs of CPU per timer tick, measured)."""
TARGET_RATES_HZ = (125.0, 500.0)
"""Rates with a target (issue 5); the others are reported without one."""
LATENCY_MARGIN_MS = 2.0
"""The latency target: p99 ≤ one control period plus this, ms."""

BAG = 'walk_around'
CONTROL_POINTS = 5
"""The experiment's control points (``safety_filter``'s default ``control_points``)."""
START_TIMEOUT_S = 60.0
"""Longest wait for the nodes' start lines, s."""
FLOW_TIMEOUT_S = 30.0
"""Longest wait, after the player started, for a command that used obstacle data, s."""
BAG_MARGIN_S = 15.0
"""Bag seconds played beyond the measured ones (discovery, the tracker's first window)."""


def timer_period_ns(rate_hz: float) -> int:
    """Return the period rclpy gives a timer of ``1 / rate_hz`` s, ns (as ``create_timer``)."""
    return int(float(1.0 / rate_hz) * 1e9)


def live_statistics(rate_hz: float, samples: LiveSamples) -> dict[str, Any]:
    """Return the latency, command period and missed-deadline figures of one live run.

    Args:
        rate_hz: The filter's rate, Hz (its timer period is :func:`timer_period_ns`).
        samples: What the bench received in the measured window.

    Returns:
        ``commands``, ``achieved_rate_hz``, ``median_us``/``p99_us``/``max_us`` (command
        period, µs), ``jitter_p99_us``, ``missed_deadlines``, ``latency_{median,p99,max}_ms``,
        ``received_latency_{median,p99,max}_ms``, ``samples`` (mocap samples measured),
        ``stale_cycles`` (commands that used no obstacle estimate: the filter's stale-data
        stop), ``unknown_samples`` (see :class:`LiveSamples`), ``messages_lost``
        (commands seen on one of the two topics only). The definitions are in the module
        docstring; every figure is None when there are fewer than two commands.
    """
    period = timer_period_ns(rate_hz)
    stamps = np.array(sorted({s for s, _, _ in samples.timing}
                             | {s for s, _ in samples.commands}), dtype=np.int64)
    result: dict[str, Any] = {'commands': int(stamps.size)}
    lost = (len(stamps) - len({s for s, _, _ in samples.timing})) + (
        len(stamps) - len({s for s, _ in samples.commands}))
    result['messages_lost'] = int(lost)
    result['stale_cycles'] = sum(1 for _, ref, _ in samples.timing if not ref) - samples.unknown
    result['unknown_samples'] = samples.unknown
    if stamps.size < 2:
        result.update(achieved_rate_hz=None, jitter_p99_us=None, missed_deadlines=None,
                      samples=0, **spread((), unit='us'), **spread((), 'latency_', 'ms'),
                      **spread((), 'received_latency_', 'ms'))
        return result
    relative = (stamps - stamps[0]).astype(float)  # ns since the first command (exact)
    angle = 2.0 * math.pi * np.mod(relative, period) / period
    phase = (math.atan2(np.sin(angle).mean(), np.cos(angle).mean()) % (2.0 * math.pi)
             ) / (2.0 * math.pi) * period
    ticks = np.round((relative - phase) / period)
    deviation = relative - phase - ticks * period
    result['missed_deadlines'] = max(0, int(ticks[-1] - ticks[0]) + 1 - int(stamps.size))
    result['jitter_p99_us'] = float(np.percentile(np.abs(deviation), 99)) / 1e3
    result['achieved_rate_hz'] = float((stamps.size - 1) / (relative[-1] * 1e-9))
    result.update(spread(np.diff(relative) / 1e3, unit='us'))

    received = dict(samples.commands)
    first: dict[int, tuple[int, int]] = {}  # sample stamp -> (command stamp, receive time)
    for stamp, ref, arrival in sorted(samples.timing):
        if ref and ref not in first:
            first[ref] = (stamp, received.get(stamp, arrival))
    opening = next((ref for _, ref, _ in sorted(samples.timing) if ref), 0)
    measured = {ref: used for ref, used in first.items() if ref > opening}
    result['samples'] = len(measured)
    result.update(spread(((stamp - ref) / 1e6 for ref, (stamp, _) in measured.items()),
                         'latency_', 'ms'))
    result.update(spread(((arrival - ref) / 1e6 for ref, (_, arrival) in measured.items()),
                         'received_latency_', 'ms'))
    return result


def latency_target_ms(rate_hz: float) -> float:
    """Return the latency p99 target at ``rate_hz``: one control period plus 2 ms, ms."""
    return 1000.0 / rate_hz + LATENCY_MARGIN_MS


# --------------------------------------------------------------------------- running


def sent_at_stamps_bag(source: Path, folder: Path, seconds: float) -> tuple[Path, str]:
    """Copy the first ``seconds`` of the obstacle topic, each message logged at its stamp.

    ``bag_player`` sends a message at its log time (stamps moved to now by the same
    offset), so in the copy a sample's stamp is the moment it enters the pipeline. The CDR
    bytes are copied untouched. Returns the copy's folder and the topic.
    """
    from rosbags.highlevel import AnyReader

    from cbf_safety.experiment.bag_io import ResultBagWriter, read_obstacle_recording
    topic = read_obstacle_recording(source).topic
    with AnyReader([source]) as reader, ResultBagWriter(folder) as writer:
        connections = [c for c in reader.connections if c.topic == topic]
        writer.add_topic(topic, connections[0].msgtype)
        first = None
        for connection, _, raw in reader.messages(connections=connections):
            stamp = reader.deserialize(raw, connection.msgtype).header.stamp
            stamp_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
            first = stamp_ns if first is None else first
            if stamp_ns - first > seconds * 1e9:
                break
            writer.write_raw(topic, stamp_ns, raw)
    return folder, topic


def _domain(rate_hz: float) -> int:
    return 1 + (os.getpid() * 7 + int(time.time()) + int(rate_hz)) % 100


LAYOUTS = ('separate', 'pipeline')
"""The layouts measured, in this order (:data:`cbf_safety.ros.experiment_run.LAYOUTS`):
each node its own process, or all in one ``pipeline`` process."""


def bench_live(rate_hz: float, seconds: float, out: Path | None = None,
               state_rate_hz: float | None = None, layout: str = LAYOUTS[0],
               executor: str | None = None) -> dict[str, Any]:
    """Run the pipeline over DDS with the filter at ``rate_hz``; return the bench row.

    Args:
        rate_hz: ``safety_filter``'s ``rate``, Hz.
        seconds: how long to measure, once commands use obstacle data, s.
        out: folder for the parameter file and the nodes' logs (default: a temporary one,
            removed afterwards). The bag copy is written to a temporary folder in it.
        state_rate_hz: ``robot_driver_sim``'s ``rate`` (its ``/joint_states``, hence the
            predicted states and the nominal acceleration); default ``rate_hz``, a robot
            interface reporting as often as it is commanded.
        layout: one of :data:`LAYOUTS`.
        executor: the nodes' executor (``events`` or ``single``, set for them as
            ``CBF_SAFETY_EXECUTOR``); default the caller's ``CBF_SAFETY_EXECUTOR``
            (:func:`cbf_safety.ros.spinning.executor_choice`). Reported in the row.

    Returns:
        The ``live`` row (docs/INTERFACES.md): ``rate_hz``, ``missed_deadlines``,
        ``latency_p99_ms``, the command period as ``median_us``/``p99_us``/``max_us``, and
        the rest of :func:`live_statistics`.

    Raises:
        RuntimeError: A node did not start or exited, or no command used obstacle data.
        KeyboardInterrupt: SIGINT, SIGTERM or SIGHUP; every node was stopped first.
    """
    if out is None:
        with tempfile.TemporaryDirectory(prefix='cbf_safety_live_') as scratch:
            return bench_live(rate_hz, seconds, Path(scratch), state_rate_hz, layout,
                              executor)
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix='bag_', dir=out) as scratch:
        bag, topic = sent_at_stamps_bag(bundled_bag(BAG), Path(scratch) / BAG,
                                        seconds + BAG_MARGIN_S)
        return _measure(rate_hz, seconds, out, bag, state_rate_hz, layout, executor)


def _measure(rate_hz: float, seconds: float, out: Path, bag: Path,
             state_rate_hz: float | None, layout: str, executor: str | None
             ) -> dict[str, Any]:
    from cbf_safety.experiment.parameters import write_parameter_file
    from cbf_safety.ros.experiment_run import layout_executables, run_parameters
    from cbf_safety.ros.live import StopSignals, wait_until_started
    from cbf_safety.ros.spinning import executor_choice
    processes_run = layout_executables(layout)
    load_before = [round(x, 2) for x in os.getloadavg()]
    values, _ = run_parameters(bag, None)
    values['safety_filter']['rate'] = float(rate_hz)
    values['robot_driver_sim']['rate'] = float(state_rate_hz or rate_hz)
    param_file = out / 'parameters.yaml'
    write_parameter_file(param_file, values)
    domain = _domain(rate_hz)
    processes = NodeProcesses(domain, out / 'logs')
    if executor is not None:
        processes.env['CBF_SAFETY_EXECUTOR'] = executor
    executor = processes.env.get('CBF_SAFETY_EXECUTOR', '').strip() or executor_choice()
    subscriber: TimingSubscriber | None = None
    with StopSignals() as stop:
        try:
            for node in processes_run:
                processes.start(node, params_file=param_file)
            subscriber = TimingSubscriber(domain)
            wait_until_started(processes, processes_run, stop)
            subscriber.spin_for(1.0)  # discovery
            _check_running(processes)
            if not stop.requested:
                processes.start('bag_player', params_file=param_file)
                if not subscriber.spin_for(FLOW_TIMEOUT_S,
                                           lambda: subscriber.flowing or bool(stop.requested)):
                    _check_running(processes)
                    raise RuntimeError(f'no command used obstacle data within '
                                       f'{FLOW_TIMEOUT_S:.0f} s of the player starting; see '
                                       f'{processes.log_folder}/')
            if not stop.requested:
                before = _cpu_seconds(processes), time.process_time(), time.monotonic()
                subscriber.recording = True
                subscriber.spin_for(seconds, lambda: bool(stop.requested))
                subscriber.recording = False
                after = _cpu_seconds(processes), time.process_time(), time.monotonic()
                _check_running(processes)
        finally:
            if subscriber is not None:
                subscriber.close()
            processes.stop_all()
    if stop.requested:
        raise KeyboardInterrupt(stop.requested)
    assert subscriber is not None
    stats = live_statistics(rate_hz, subscriber.samples)
    # The solver that ran, as the filter's start line names it (the parameter asked for it).
    filter_log = processes.log('safety_filter' if layout == 'separate' else 'pipeline')
    ran = re.search(r'filtering at \S+ Hz with (\w+)', filter_log)
    solver = ran.group(1) if ran else 'unknown'
    points = len(values['safety_filter']['control_points'])
    row: dict[str, Any] = {
        'part': 'live', 'solver': solver, 'm': points, 'points': points, 'obstacles': 1,
        'median_us': stats.pop('median_us'), 'p99_us': stats.pop('p99_us'),
        'max_us': stats.pop('max_us'), 'max_error': None,
        'status': 'ok' if stats['commands'] >= 2 else 'no data',
        'rate_hz': float(rate_hz), 'missed_deadlines': stats.pop('missed_deadlines'),
        'latency_p99_ms': stats.pop('latency_p99_ms'), 'seconds': float(seconds),
        'state_rate_hz': float(values['robot_driver_sim']['rate']), 'bag': BAG,
        'layout': layout, 'executor': executor,
        'load_average_before': load_before,
        'load_average': [round(x, 2) for x in os.getloadavg()],
    }
    row.update(stats)
    wall = after[2] - before[2]
    cores = {node: (after[0][node] - before[0][node]) / wall for node in processes_run
             if node in before[0] and node in after[0]}
    row['cpu_cores'] = {node: round(value, 3) for node, value in cores.items()}
    row['pipeline_cpu_cores'] = round(sum(cores.values()), 3)
    row['bench_cpu_cores'] = round((after[1] - before[1]) / wall, 3)
    if stats['commands']:
        per_command = {node: value * wall / stats['commands'] * 1e6
                       for node, value in cores.items()}
        row['cpu_us_per_command'] = {node: round(v, 1) for node, v in per_command.items()}
        if 'safety_filter' in per_command:
            row['filter_cpu_us_per_command'] = per_command['safety_filter']
    return row


def _cpu_seconds(processes: NodeProcesses) -> dict[str, float]:
    """Return the CPU time (user + system, all threads) of each running node so far, s.

    From ``/proc/<pid>/stat`` (Linux); a node whose file cannot be read is left out.
    """
    tick = os.sysconf('SC_CLK_TCK')
    seconds = {}
    for node, process in processes.processes.items():
        try:
            with open(f'/proc/{process.pid}/stat') as stat:
                fields = stat.read().rsplit(')', 1)[1].split()
        except OSError:
            continue
        seconds[node] = (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    return seconds


def _check_running(processes: NodeProcesses) -> None:
    for node, process in processes.processes.items():
        if process.poll() is not None:
            lines = processes.log(node).strip().splitlines()
            raise RuntimeError(f'{node} exited (code {process.returncode}): '
                               f'{lines[-1] if lines else "no output"}')


def failed_row(rate_hz: float, error: str) -> dict[str, Any]:
    """Return the ``live`` row of a run that could not be measured (status ``failed``)."""
    from cbf_safety.experiment.parameters import default_parameters
    solver = default_parameters()['safety_filter']['qp_solver']
    return {'part': 'live', 'solver': solver, 'm': CONTROL_POINTS, 'points': CONTROL_POINTS,
            'obstacles': 1, 'median_us': None, 'p99_us': None, 'max_us': None,
            'max_error': None, 'status': 'failed', 'rate_hz': float(rate_hz),
            'missed_deadlines': None, 'latency_p99_ms': None, 'error': error}


def run_live_part(quick: bool, out: Path | None = None,
                  runs: tuple[tuple[float, float], ...] | None = None,
                  layouts: tuple[str, ...] = LAYOUTS) -> list[dict[str, Any]]:
    """Part 4: one :func:`bench_live` per rate and layout; one that fails is a ``failed`` row.

    A full run (not ``quick``, no ``runs``) also measures five processes on rclpy's
    ``SingleThreadedExecutor`` at :data:`SINGLE_EXECUTOR_RATES_HZ`, beside the default
    ``EventsExecutor``: the executors side by side.

    Args:
        quick: :data:`QUICK` instead of :data:`RATES_HZ` × :data:`FULL_SECONDS`.
        out: folder for each run's logs (``live_<rate>hz_<layout>[_<executor>]/``); default
            temporary ones.
        runs: (rate Hz, seconds) pairs overriding both.
        layouts: the layouts to measure at each rate (default both, separate first).

    Returns:
        One row per rate. A run that raises (no rclpy, a node that does not start) is a
        ``failed`` row with the reason, printed too, so the other parts' results stand.
    """
    full = runs is None and not quick
    plan = runs or (QUICK if quick else tuple((r, FULL_SECONDS) for r in RATES_HZ))
    rows = []
    for rate, seconds in plan:
        cases: list[tuple[str, str | None]] = [(layout, None) for layout in layouts]
        if full and rate in SINGLE_EXECUTOR_RATES_HZ:
            cases.append(('separate', 'single'))
        for layout, executor in cases:
            name = layout + (f', {executor} executor' if executor else '')
            print(f'bench: live pipeline at {rate:g} Hz for {seconds:g} s, {name}', flush=True)
            try:
                folder = None if out is None else Path(out) / (
                    f'live_{rate:g}hz_{layout}' + (f'_{executor}' if executor else ''))
                rows.append(bench_live(rate, seconds, folder, layout=layout,
                                       executor=executor))
            except Exception as err:  # part 4 failing must not cost the other parts' results
                reason = f'{type(err).__name__}: ' + ' '.join(str(err).split())
                print(f'bench: live part at {rate:g} Hz ({name}) failed: {reason}',
                      file=sys.stderr, flush=True)
                rows.append(dict(failed_row(rate, reason), layout=layout,
                                 **({'executor': executor} if executor else {})))
    return rows
