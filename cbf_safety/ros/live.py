"""The live system: every node its own process over DDS, a bag played in real time, recorded.

``cbf_safety demo`` and ``cbf_safety replay BAG --realtime`` start the nodes of Fig. 11 as
``ros2 launch`` would (``robot_driver_sim``, ``obstacle_tracker``, ``delay_predictor``,
``nominal_trajectory``, ``safety_filter``, ``bag_recorder``), play the bag with
``bag_player``, stop everything, and compute ``summary.json`` from the recorded bag: the
same keys, and the same definitions, as the offline replay.

Interrupting a live run (Ctrl-C = SIGINT, SIGTERM, SIGHUP) stops every node the way the end
of the bag does: the recorder closes its bag, so ``OUT/result/`` stays readable with what
was recorded so far, and no node process is left behind (they run in sessions of their own,
which a terminal's Ctrl-C does not reach). The run then ends with ``KeyboardInterrupt``
(``cbf_safety`` exits 1); no summary is written.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any, Sequence

import numpy as np
from rosbags.highlevel import AnyReader

from cbf_safety.core.capsule_barrier import capsule_end_indices
from cbf_safety.core.errors import BadInputError
from cbf_safety.core.nominal_task import FLANGE_DOWN, LineTask
from cbf_safety.core.obstacle_inputs import TRANSFORM
from cbf_safety.core.person_limbs import limb_segments
from cbf_safety.core.supervisor import STATUSES
from cbf_safety.experiment.bag_io import read_obstacle_recording, read_obstacles
from cbf_safety.experiment.closed_loop import ExperimentConfig, arm_distances
from cbf_safety.experiment.obstacle_samples import MAX_GAP_S
from cbf_safety.experiment.parameters import experiment_config, write_parameter_file
from cbf_safety.experiment.paths import bundled_bag, default_out
from cbf_safety.experiment.statistics import spread
from cbf_safety.ros.experiment_run import (DEFAULT_LAYOUT, PIPELINE, layout_executables,
                                           run_parameters)
from cbf_safety.ros.launcher import NodeProcesses

START_TIMEOUT_S = 60.0
"""Longest wait for the nodes' start lines, s."""


MAX_DOMAIN_ID = 232
"""Largest ROS_DOMAIN_ID DDS allows (ports 7400 + 250 × id stay below 65535)."""


def caller_domain() -> int:
    """Return the caller's ``ROS_DOMAIN_ID`` (0 when unset): the live run's nodes use it.

    So a second terminal on the same domain (RViz, Foxglove's bridge, ``ros2 topic``) sees
    the run. Isolation is the caller's business: set ``ROS_DOMAIN_ID`` (the tests do).

    Raises:
        BadInputError: Not an integer in 0..232.
    """
    text = os.environ.get('ROS_DOMAIN_ID', '').strip() or '0'
    try:
        domain = int(text)
    except ValueError:
        domain = -1
    if not 0 <= domain <= MAX_DOMAIN_ID:
        raise BadInputError(f'ROS_DOMAIN_ID must be an integer in 0..{MAX_DOMAIN_ID}, '
                            f'got {text!r}')
    return domain


class StopSignals:
    """While entered (main thread only): SIGINT, SIGTERM and SIGHUP ask the run to stop.

    The handler only records the request; the run polls :attr:`requested` (or waits with
    :meth:`wait`) between steps, so a signal never lands halfway through starting or
    stopping a node process, and a second Ctrl-C cannot cut the clean-up short. The previous
    handlers are restored on exit. Outside the main thread nothing is installed (Python
    allows signal handlers there only), and :attr:`requested` stays None.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.requested: str | None = None
        self._event = threading.Event()
        self._previous: dict[int, Any] = {}

    def _note(self, signum: int, _frame: FrameType | None) -> None:
        self.requested = signal.Signals(signum).name
        self._event.set()

    def wait(self, seconds: float) -> bool:
        """Sleep up to ``seconds``; True as soon as a stop was asked for."""
        return self._event.wait(max(0.0, seconds))

    def __enter__(self) -> 'StopSignals':
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._note) for s in self.SIGNALS}
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def run_live(bag: Path, out: Path, params: Path | None, gamma: float | None,
             delay: float | None, use_predictor: bool, startup_s: float = 1.0,
             layout: str = DEFAULT_LAYOUT, method: str | None = None) -> dict[str, Any]:
    """Run the nodes over DDS on ``bag`` in real time; write OUT/result/ and summary.json.

    ``layout``: the five nodes in the one ``pipeline`` process, or ``separate`` processes
    (:data:`cbf_safety.ros.experiment_run.LAYOUTS`); ``method``: the filter's safety
    layer, ``cbf`` or ``ssm`` (default: the parameters').

    The player starts once every other node has logged its start line (they load Pinocchio
    and the URDF, which takes seconds on a loaded machine) and ``startup_s`` more have
    passed, for discovery.

    Raises:
        BadInputError: The bag or the parameters are unusable (before any node starts).
        RuntimeError: A node exited at start, or the player did not finish in time.
        KeyboardInterrupt: SIGINT, SIGTERM or SIGHUP; every node was stopped first.
    """
    out = Path(out).resolve()  # the nodes run in their log folder: every path absolute
    result = out / 'result'
    executables = layout_executables(layout)
    values, samples = run_parameters(bag, result, params, gamma, delay, use_predictor,
                                     method)
    out.mkdir(parents=True, exist_ok=True)
    param_file = out / 'parameters.yaml'
    write_parameter_file(param_file, values)

    domain = caller_domain()
    processes = NodeProcesses(domain, out / 'logs')
    print(f'cbf_safety: nodes on ROS_DOMAIN_ID {domain} (localhost discovery, {layout} '
          f'layout); logs in {out / "logs"}/', flush=True)
    with StopSignals() as stop:
        try:
            _run_nodes(processes, executables, param_file, samples.duration_s + 60.0,
                       startup_s, stop)
        finally:
            processes.stop_all()
    if stop.requested:
        where = (f'the run so far is in {result}/' if (result / 'metadata.yaml').is_file()
                 else 'no result bag was written (the recorder had not started)')
        print(f'cbf_safety: interrupted ({stop.requested}); every node stopped, {where}',
              file=sys.stderr, flush=True)
        raise KeyboardInterrupt(stop.requested)
    config = experiment_config(values)
    summary = summary_from_result_bag(result, config, [i.topic for i in samples.inputs])
    summary.update({'bag': str(Path(bag).resolve()), 'delay_s': config.delay_s,
                    'predictor': use_predictor, 'method': config.method,
                    'replay': 'realtime', 'layout': layout})
    if not (len(samples.inputs) == 1 and samples.inputs[0].kind == TRANSFORM):
        summary['obstacle_points'] = len(samples.point_names)  # as the offline replay's
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    return summary


def _started(processes: NodeProcesses, node: str) -> bool:
    """Return True once ``node`` has logged its start line (the last step of its set-up).

    The ``pipeline`` process has started once each of its nodes has.
    """
    if processes.processes[node].poll() is not None:
        return True
    lines = processes.log(node).splitlines()
    names = PIPELINE if node == 'pipeline' else (node,)
    return all(any(line.startswith('[INFO]') and f'[{name}]:' in line for line in lines)
               for name in names)


def wait_until_started(processes: NodeProcesses, nodes: tuple[str, ...] | list[str],
                       stop: StopSignals) -> bool:
    """Wait until every node has logged its start line; False if a stop was asked for first.

    Raises:
        RuntimeError: Some node did not start within ``START_TIMEOUT_S`` (names them).
    """
    deadline = time.monotonic() + START_TIMEOUT_S
    while not all(_started(processes, node) for node in nodes):
        if stop.wait(0.1):
            return False
        if time.monotonic() > deadline:
            late = [node for node in nodes if not _started(processes, node)]
            raise RuntimeError(f'{", ".join(late)} did not start within '
                               f'{START_TIMEOUT_S:.0f} s; see {processes.log_folder}/')
    return True


def _run_nodes(processes: NodeProcesses, executables: tuple[str, ...], param_file: Path,
               play_timeout_s: float, startup_s: float, stop: StopSignals) -> None:
    """Start the pipeline and the recorder, then the player; return when it is done or stopped.

    Raises:
        RuntimeError: A node exited at start, or the player did not finish in time.
    """
    nodes = (*executables, 'bag_recorder')
    for node in nodes:
        if stop.requested:
            return
        processes.start(node, params_file=param_file)
    if not wait_until_started(processes, nodes, stop):
        return
    if stop.wait(startup_s):  # discovery
        return
    for node, process in processes.processes.items():
        if process.poll() is not None:
            raise RuntimeError(f'{node} exited at start (code {process.returncode}): '
                               f'{processes.log(node).strip().splitlines()[-1:]}')
    player = processes.start('bag_player', params_file=param_file)
    deadline = time.monotonic() + play_timeout_s
    while player.poll() is None:
        if stop.wait(0.05):
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f'bag_player did not finish within {play_timeout_s:.0f} s')
    stop.wait(1.0)  # the last commands reach the recorder


def _stamp(header: Any) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def summary_from_result_bag(folder: Path, config: ExperimentConfig,
                            obstacle_topics: Sequence[str]) -> dict[str, Any]:
    """Compute the summary.json keys from a recorded live run (as the replay defines them).

    Distances use ``/joint_states`` (the robot's actual, delayed position: its spheres and
    link capsules) against the obstacle inputs as played (every point with its radius,
    interpolated as the replay's ground truth, and the limbs when configured: the replay's
    :func:`~cbf_safety.experiment.closed_loop.arm_distances`); path progress re-runs the
    line task on the ``/predicted/joint_states`` the nominal node saw. Solve and step times
    are the maxima of the filter's 10 Hz ``/diagnostics`` windows, which is all a live run
    reports.
    """
    joints, predicted, diagnostics = [], [], []
    barriers, commands, estimates = [], [], []
    with AnyReader([folder]) as reader:
        for connection, log_ns, raw in reader.messages():
            topic = connection.topic
            if topic not in ('/joint_states', '/predicted/joint_states',
                             '/safety_filter/barrier', '/joint_command', '/diagnostics',
                             '/obstacle/state'):
                continue
            msg = reader.deserialize(raw, connection.msgtype)
            if topic == '/joint_states':
                joints.append((_stamp(msg.header), np.array(msg.position, dtype=float)))
            elif topic == '/predicted/joint_states':
                predicted.append((_stamp(msg.header), np.array(msg.position, dtype=float),
                                  np.array(msg.velocity, dtype=float)))
            elif topic == '/safety_filter/barrier':
                barriers.append((log_ns * 1e-9, np.asarray(msg.data, dtype=float)))
            elif topic == '/joint_command':
                commands.append(_stamp(msg.header))
            elif topic == '/obstacle/state':
                estimates.append(_stamp(msg.header))
            else:
                diagnostics.extend((_stamp(msg.header), {v.key: v.value for v in s.values})
                                   for s in msg.status if s.name == 'safety_filter')
    try:
        samples, _ = read_obstacles(folder, list(obstacle_topics), config.input_radii)
    except BadInputError:
        samples = None
    if not joints or samples is None or not commands or not estimates:
        raise BadInputError(f'{folder}: the live run recorded no joint states, obstacle, '
                            f'estimates or commands; see the logs next to it')
    # The run is the time the bag played: from the first obstacle estimate to the last
    # sample (before, the filter holds the robot, waiting for obstacle data).
    start, end = estimates[0], samples.last_s
    in_run = [kv for t, kv in diagnostics if start < t <= end + 0.1]
    counts = {name: sum(int(kv.get(f'{name}_cycles', 0)) for kv in in_run)
              for name in STATUSES}
    solve = [float(kv.get('solve_time_us', 'nan')) for kv in in_run]
    step = [float(kv.get('step_time_us', 'nan')) for kv in in_run]
    finite = [h[np.isfinite(h)] for t, h in barriers if start <= t <= end]
    finite = np.concatenate(finite) if finite else np.zeros(0)
    barrier_min = float(finite.min()) if finite.size else np.inf
    robot = config.robot()
    capsule_ends = capsule_end_indices('capsules', config.capsules, robot)
    # While the bag played: before, there is no obstacle position; after, none either.
    during = [(t, q) for t, q in joints if samples.first_s <= t <= samples.last_s]
    task = LineTask(config.task, FLANGE_DOWN)
    distances_a, deviation = np.array([np.inf]), []
    if during:
        kinematics = [robot.positions(q) for _, q in during]
        single = len(samples.point_names) == 1 and samples.inputs[0].kind == TRANSFORM
        truth = samples.ground_truth(np.array([t for t, _ in during]),
                                     np.inf if single else MAX_GAP_S)
        segments, limb_radii = limb_segments(list(samples.point_names), config.limbs)
        floor = config.filter.obstacle_radius
        distances_a = arm_distances(
            np.array([points for points, _ in kinematics]), truth,
            np.array([p.radius for p in robot.control_points]),
            np.maximum(samples.point_radii_m, floor), capsule_ends,
            np.array([c.radius_m for c in config.capsules]), segments,
            np.maximum(limb_radii, floor)).nearest()
        deviation = [task.line_distance(flange) for _, flange in kinematics]
    zero = np.zeros(robot.n)
    started = [p for p in predicted if start <= p[0] <= end + config.delay_s]
    for t, q, v in started:
        snap = robot.snapshot(q, v if v.shape == q.shape else zero)
        twist = snap.task_jacobian @ (v if v.shape == q.shape else zero)
        task.update(t, snap.task_position, snap.task_rotation, twist[:3], twist[3:])
    duration = float(end - start)
    return {
        'gamma': float(config.filter.gamma),
        'duration_s': duration,
        'cycles': sum(1 for t in commands if start <= t <= end),
        'min_distance_m': float(distances_a.min()),
        'min_barrier': float(barrier_min) if np.isfinite(barrier_min) else None,
        'collision_samples': int(np.count_nonzero(distances_a < 0.0)),
        'infeasible_cycles': counts['relaxed'] + counts['stop'],
        'fallback_cycles': sum(n for name, n in counts.items() if name != 'optimal'),
        'path_progress': float(min(1.0, task.progress_m / (config.task.speed * duration)))
        if duration > 0 else 0.0,
        'tracking_rmse_m': float(np.sqrt(np.mean(np.square(deviation)))) if deviation else 0.0,
        'qp_solve_us': spread(solve),
        'filter_step_us': spread(step),
    }


def run_demo(out: Path | None, layout: str = DEFAULT_LAYOUT) -> int:
    """``cbf_safety demo``: the bundled walk_around bag through the live nodes, reported."""
    from cbf_safety.experiment.plots import plot_barrier, plot_trajectory
    from cbf_safety.experiment.replay import build_config, run_replay
    bag = bundled_bag('walk_around')
    out = out or default_out('demo', bag.name)
    print(f'cbf_safety demo: starting the nodes over DDS and playing {bag.name} '
          f'(about {read_obstacle_recording(bag).duration_s:.0f} s in real time)', flush=True)
    live = run_live(bag, out, None, None, None, True, layout=layout)
    print('cbf_safety demo: the same bag offline, for comparison', flush=True)
    offline, log, _ = run_replay(bag, out / 'offline', build_config(None, None, None, True))
    config = build_config(None, None, None, True)
    runs = [(config.filter.gamma, log)]
    plot_barrier(runs, out / 'barrier.png', f'Barrier — {bag.name} (offline replay)')
    plot_trajectory(runs, (config.task.line_start, config.task.line_end),
                    out / 'trajectory.png', f'Flange trajectory — {bag.name} (offline replay)')
    print(f"live   : min distance {live['min_distance_m'] * 1000:.1f} mm, collisions "
          f"{live['collision_samples']}, path progress {live['path_progress']:.2f}, "
          f"fallback cycles {live['fallback_cycles']}, {live['cycles']} commands")
    print(f"offline: min distance {offline['min_distance_m'] * 1000:.1f} mm, collisions "
          f"{offline['collision_samples']}, path progress {offline['path_progress']:.2f}, "
          f"fallback cycles {offline['fallback_cycles']}")
    print(f'results in {out}/ (summary.json, result/, offline/, barrier.png, trajectory.png, '
          f'logs/)')
    return 0 if live['collision_samples'] == 0 else 1
