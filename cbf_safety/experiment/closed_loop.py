"""The experiment of Section VII in simulated time: tracker → predictor → filter → delayed robot.

The same core classes the nodes wrap are stepped here on one clock, at the control rate, over
a recorded obstacle motion: deterministic and as fast as it computes. Per cycle at time t:

1. every mocap sample received by t goes through the :class:`ObstacleTracker`;
2. the robot reports q_cur(t) = q_cmd(t − τ) (:class:`DelayLineRobot`);
3. the :class:`DelayPredictor` predicts the robot and the obstacle at t + τ, when a command
   sent now takes effect (without it, the measured robot and the newest estimate are used);
4. the :class:`LineTask` gives u_des at that state and the :class:`ArmSafetyFilter` the
   command, or the strongest stop when the obstacle estimate is older than the timeout;
5. the command goes to the robot and the predictor's command history.

Distances for the report use the robot's *actual* (delayed) joint positions and the obstacle
positions *as recorded* (linearly interpolated across occluded frames), not the estimates.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from cbf_safety.core.arm_safety_filter import ArmSafetyFilter, ArmSafetyFilterConfig
from cbf_safety.core.capsule_barrier import (Capsule, CapsuleBarrier, capsule_end_indices,
                                             segment_point_distance)
from cbf_safety.core.delay_predictor import DelayPredictor, pipeline_config
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.inverse_kinematics import solve_pose
from cbf_safety.core.limb_barrier import LimbBarrier
from cbf_safety.core.nominal_task import FLANGE_DOWN, LineTask, LineTaskConfig
from cbf_safety.core.obstacle_inputs import (DEFAULT_RADII_M, MARKER_ARRAY,
                                             PERSON_KEYPOINT_RADII_M, POSE_ARRAY, TRANSFORM,
                                             InputMonitor)
from cbf_safety.core.obstacle_states import ObstacleStates
from cbf_safety.core.obstacle_tracker import ObstacleTracker, ObstacleTrackerConfig
from cbf_safety.core.person_limbs import (Limb, arm_limb_distances, checked_limbs,
                                          limb_segments)
from cbf_safety.core.robot_model import ControlPoint, RobotModel, bundled_urdf_path
from cbf_safety.core.savitzky_golay import KinematicEstimate
from cbf_safety.core.separation_monitor import SeparationMonitor, SeparationMonitorConfig
from cbf_safety.core.simulated_robot import DelayLineRobot
from cbf_safety.core.supervisor import STATUS_CODES, CycleSupervisor, SupervisorConfig
from cbf_safety.core.validation import fields_nonnegative
from cbf_safety.experiment.obstacle_samples import MAX_GAP_S, ObstacleSamples
from cbf_safety.experiment.statistics import spread

#: Control points covering the CR-15iA-like arm's links: (name, frame, radius m).
DEFAULT_CONTROL_POINTS = (('upper_arm_mid', 0.12), ('elbow', 0.12), ('forearm_mid', 0.10),
                          ('wrist', 0.10), ('flange', 0.08))

#: Capsules over the links between those points: (start point, end point, radius m): the
#: upper arm's outer half, the forearm in two (it bends at J4), the wrist to the flange. Each
#: radius is the smaller end sphere's, so a capsule is the hull of its two end spheres.
DEFAULT_CAPSULES = (('upper_arm_mid', 'elbow', 0.12), ('elbow', 'forearm_mid', 0.10),
                    ('forearm_mid', 'wrist', 0.10), ('wrist', 'flange', 0.08))

STALE_CODE = STATUS_CODES['stale']
METHODS = ('cbf', 'ssm')
"""The safety layers the experiment compares (see :class:`ExperimentConfig`)."""
AT_REST_RAD_S = 1e-3
"""Every joint slower than this: the robot counts as at rest, rad/s."""


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything the experiment needs besides the recording.

    Attributes:
        robot_description: URDF path; empty for the bundled CR-15iA-like arm.
        control_points: control-point spheres on the links.
        task_frame: frame that tracks the line (flange side).
        start_guess: (n,) joint guess from which the start pose on line_start is solved, rad.
        filter: the eq. (18) filter's parameters.
        task: the line task's parameters.
        tracker: the obstacle tracker's parameters.
        delay_s: command delay τ of the robot, s.
        use_predictor: compensate the delay (Section VII-B); False is the ablation.
        predict_acceleration: extrapolate the obstacle with ½aτ² too (else constant velocity).
        obstacle_timeout_s: older obstacle estimates stop the robot, s.
        method: the safety layer: ``cbf``, the filter of eq. (18) with the obstacle rows of
            eq. (17); or ``ssm``, ISO/TS 15066 speed and separation monitoring: the same
            filter without obstacle rows (joint limits, the supervisor's stale, unconfirmed
            and conflict rules kept), the line task's speed scaled by the supervisor's
            :meth:`~cbf_safety.core.supervisor.CycleSupervisor.speed_scale` on the measured
            robot and the newest tracker estimate, and its protective stop at s = 0.
        ssm: the SSM parameters; None for :meth:`ssm_config`'s, from this robot's limits.
        capsules: link capsules between control points (a barrier row per capsule and
            obstacle point, and in the report's distances); empty: spheres only.
        inputs: the bag topics that are obstacle inputs; None: every TransformStamped,
            PoseArray and MarkerArray topic of the bag.
        input_radii: the obstacle points' radii by input kind (the tracker's
            ``input_radii``, ``pose_array_radii``, ``marker_array_radii``), m.
        limbs: a person's limbs as capsules between keypoints
            (:class:`~cbf_safety.core.person_limbs.Limb`, or (start joint, end joint,
            radius_m)): the supervisor attaches their segments to the obstacles, the filter
            gets a :class:`~cbf_safety.core.limb_barrier.LimbBarrier` (eq. (17) of every
            sphere and link capsule against every limb), SSM measures to them too, and the
            report's distances include them (on the recorded keypoints); none by default.
    """

    robot_description: str = ''
    control_points: tuple[ControlPoint, ...] = field(default_factory=lambda: tuple(
        ControlPoint(name, name, np.zeros(3), radius) for name, radius in DEFAULT_CONTROL_POINTS))
    task_frame: str = 'tool0'
    start_guess: tuple[float, ...] = (-0.46, 0.3, -0.3, 0.0, -1.3, 0.0)
    filter: ArmSafetyFilterConfig = field(default_factory=ArmSafetyFilterConfig)
    task: LineTaskConfig = field(default_factory=LineTaskConfig)
    tracker: ObstacleTrackerConfig = field(default_factory=ObstacleTrackerConfig)
    delay_s: float = 0.1
    use_predictor: bool = True
    predict_acceleration: bool = True
    obstacle_timeout_s: float = 0.25
    method: str = 'cbf'
    ssm: SeparationMonitorConfig | None = None
    capsules: tuple[Capsule, ...] = field(default_factory=lambda: tuple(
        Capsule(f'{a}-{b}', a, b, r) for a, b, r in DEFAULT_CAPSULES))
    inputs: tuple[str, ...] | None = None
    input_radii: dict[str, tuple[float, ...]] = field(default_factory=lambda: {
        TRANSFORM: (DEFAULT_RADII_M[TRANSFORM],), POSE_ARRAY: PERSON_KEYPOINT_RADII_M,
        MARKER_ARRAY: (DEFAULT_RADII_M[MARKER_ARRAY],)})
    limbs: Sequence[Limb | tuple[int, int, float]] = ()

    def __post_init__(self) -> None:
        fields_nonnegative(self, ('delay_s', 'obstacle_timeout_s'))
        object.__setattr__(self, 'limbs', checked_limbs(self.limbs))
        if self.method not in METHODS:
            raise ConfigError(f'method must be one of {", ".join(METHODS)}, '
                              f'got {self.method!r}')

    def ssm_config(self) -> SeparationMonitorConfig:
        """Return the SSM parameters: ``ssm``, else from the limits (ISO/TS 15066, README).

        T_r = one mocap period (the tracker's ``period_s``) + one control period + τ;
        T_s = q̇_max / q̈_max of the slowest-braking joint; C = 0 (the tracked point is
        the body part, its sphere the obstacle radius); Z_d 2 cm, Z_r 1 cm.
        """
        if self.ssm is not None:
            return self.ssm
        v_max = float(np.min(self.filter.max_joint_velocity))
        a_max = float(np.min(self.filter.max_joint_acceleration))
        return SeparationMonitorConfig.from_limits(
            self.delay_s, self.filter.period_s, self.tracker.period_s, v_max, a_max)

    def supervisor(self) -> SupervisorConfig:
        """Return the per-cycle supervisor's configuration.

        Without the predictor the filter does not know of the delay: its inputs refer to
        now (τ = 0 for it), while the robot still lags its commands by τ.
        """
        return SupervisorConfig(delay_s=self.delay_s if self.use_predictor else 0.0,
                                obstacle_timeout_s=self.obstacle_timeout_s,
                                robot_delay_s=self.delay_s,
                                obstacle_rows=self.method == 'cbf', limbs=self.limbs)

    def barriers(self) -> tuple[CapsuleBarrier | LimbBarrier, ...]:
        """Return the filter's extra barriers: the link capsules and the limbs, if any."""
        return filter_barriers(self.capsules, self.limbs)

    def robot(self) -> RobotModel:
        """Load the robot model with the control points and the task frame."""
        path = self.robot_description or bundled_urdf_path('fanuc_cr15ia_like')
        return RobotModel(path, self.control_points, self.task_frame)


def filter_barriers(capsules: Sequence[Capsule], limbs: Sequence[Limb]
                    ) -> tuple[CapsuleBarrier | LimbBarrier, ...]:
    """Return the filter's extra barriers: the link capsules, and the limbs against them.

    The :class:`LimbBarrier` (eq. (17) of every control-point sphere and every link capsule
    against every limb) is sized for two sets of the limbs (one person, held and moved on,
    :meth:`~cbf_safety.core.supervisor.CycleSupervisor.obstacles_at`). The offline loop and
    the ``safety_filter`` node build the same barriers with this.
    """
    barriers: list[CapsuleBarrier | LimbBarrier] = []
    if capsules:
        barriers.append(CapsuleBarrier(tuple(capsules)))
    if limbs:
        barriers.append(LimbBarrier(tuple(capsules), max_limbs=2 * len(limbs)))
    return tuple(barriers)


@dataclass(frozen=True)
class LoopFaults:
    """Faults injected into the offline loop's input timeline (deterministic fault tests).

    Times are seconds from the recording's first sample.

    Attributes:
        joint_state_gaps: (start, end) windows of a dead driver: no measured or predicted
            joint state and so no nominal acceleration reaches the supervisor, and no
            command reaches the robot, which holds.
        robot_restarts: (time, offset) pairs: at that time the robot stands ``offset`` (n,)
            rad from where it was, at rest, and follows new commands from there (a
            restarted, re-homed controller).
        command_publishers: (start, end, count): another node publishes on the command
            topic; the supervisor is told ``count`` publishers in that window.
        cycle_times_s: the control cycles' times, instead of the nominal grid (jitter).
    """

    joint_state_gaps: tuple[tuple[float, float], ...] = ()
    robot_restarts: tuple[tuple[float, tuple[float, ...]], ...] = ()
    command_publishers: tuple[tuple[float, float, int], ...] = ()
    cycle_times_s: tuple[float, ...] | None = None


def _inside(windows: tuple[tuple[float, float], ...], t: float) -> bool:
    return any(start <= t < end for start, end in windows)


@dataclass
class ClosedLoopLog:
    """Per-cycle record of a closed-loop run (k control points, n joints, SI units)."""

    t: np.ndarray                 # (c,) cycle times, s (recording clock)
    q_cmd: np.ndarray             # (c, n) commands sent at t
    v_cmd: np.ndarray             # (c, n)
    q_actual: np.ndarray          # (c, n) robot position at t, q_cmd(t − τ)
    v_actual: np.ndarray          # (c, n) robot velocity at t
    barrier: np.ndarray           # (c, k) h per control point (filter's view, margin included)
    distance_actual: np.ndarray   # (c, k) surface distance, actual robot vs recorded obstacle
    status: np.ndarray            # (c,) supervisor.STATUS_CODES of each cycle's decision
    solve_us: np.ndarray          # (c,) QP solve time, µs (NaN when no QP ran)
    step_us: np.ndarray           # (c,) whole filter step, µs
    flange_cmd: np.ndarray        # (c, 3) task-frame position of the command, m
    flange_actual: np.ndarray     # (c, 3) task-frame position of the robot, m
    reference: np.ndarray         # (c, 3) the line task's reference point, m
    u_des: np.ndarray             # (c, 6) desired task acceleration
    obstacle_recorded: np.ndarray  # (c, 3) recorded obstacle position at t, m
    obstacle_estimate: np.ndarray  # (c, 3) tracker estimate used (NaN when stale), m
    obstacle_velocity: np.ndarray  # (c, 3) its velocity, m/s
    obstacle_acceleration: np.ndarray  # (c, 3) its acceleration, m/s²
    obstacle_predicted: np.ndarray  # (c, 3) the position the filter used, m
    estimate_stamp: np.ndarray    # (c,) stamp of the estimate used (NaN when stale), s
    progress_m: float = 0.0       # path length the line task covered, m
    nominal_path_m: float = 0.0   # path length it would have covered unhindered, m
    line_deviation: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (c,) m
    joint_names: list[str] = field(default_factory=list)
    control_point_names: list[str] = field(default_factory=list)
    rejected_samples: dict[str, int] = field(default_factory=dict)
    reanchored: int = 0           # re-anchorings of the command chain to the robot
    speed_scale: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (c,) SSM's s
    capsule_distance: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (c, L) m
    capsule_names: list[str] = field(default_factory=list)
    # (c, k + L) each sphere's then each capsule's surface distance to the nearest limb on
    # the recorded keypoints, m; (c, 0) without limbs. limb_pairs: the (M, 2) point indices.
    limb_distance: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    limb_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=int))
    # Several points: every report (t, tracker report, prediction to t + τ) given the filter.
    reports: list[tuple[float, ObstacleStates, ObstacleStates]] = field(default_factory=list)

    @property
    def cycles(self) -> int:
        """Number of control cycles."""
        return int(self.t.shape[0])


def _nearest_estimate(report: ObstacleStates, arm_points: np.ndarray | None
                      ) -> tuple[KinematicEstimate | None, int]:
    """Return the reported point nearest to the arm's points (k, 3) as an estimate, its index."""
    if not report.names:
        return None, 0
    j = 0
    if arm_points is not None and len(report.names) > 1:
        offsets = report.positions[:, None, :] - arm_points[None, :, :]
        j = int(np.einsum('pki,pki->pk', offsets, offsets).min(axis=1).argmin())
    return KinematicEstimate(report.stamp_s, report.positions[j], report.velocities[j],
                             report.accelerations[j]), j


def run_closed_loop(config: ExperimentConfig, stamps_s: np.ndarray, log_stamps_s: np.ndarray,
                    positions: np.ndarray, obstacle_name: str = 'obstacle',
                    progress: Callable[[int, int], None] | None = None,
                    faults: LoopFaults | None = None) -> ClosedLoopLog:
    """Run the experiment over one recorded obstacle point (the paper's box corner).

    Args:
        config: the experiment's parameters.
        stamps_s: (N,) header stamps of the mocap samples, s.
        log_stamps_s: (N,) times the samples were received, s.
        positions: (N, 3) recorded obstacle positions, m.
        obstacle_name: name of the obstacle (for the tracker).
        progress: called as progress(cycle, cycles) every 250 cycles.
        faults: faults to inject (see :class:`LoopFaults`); none by default.
    """
    stamps_s = np.asarray(stamps_s, dtype=float)
    if stamps_s.shape[0] < 2:
        raise ConfigError('the recording needs at least two obstacle samples')
    return run_closed_loop_samples(
        config, ObstacleSamples.single(obstacle_name, stamps_s, log_stamps_s, positions),
        progress, faults)


def run_closed_loop_samples(config: ExperimentConfig, samples: ObstacleSamples,
                            progress: Callable[[int, int], None] | None = None,
                            faults: LoopFaults | None = None) -> ClosedLoopLog:
    """Run the experiment over recorded obstacle messages of any inputs and points.

    The tracker takes each message's samples as the node does; a report goes to the
    predictor and the supervisor at the cycle after new messages, unless an input has been
    silent for the tracker's ``stale_timeout_s``. Every point keeps its radius (the config's
    ``obstacle_radius`` the floor). With one point the log's ``obstacle_*`` arrays are its
    estimate; with several, the reported point nearest to the arm (``reports`` has them all).

    Args:
        config: the experiment's parameters.
        samples: the recorded messages (:func:`~cbf_safety.experiment.bag_io.
            read_obstacle_samples`).
        progress: called as progress(cycle, cycles) every 250 cycles.
        faults: faults to inject (see :class:`LoopFaults`); none by default.
    """
    samples.check()
    fcfg = config.filter
    period = fcfg.period_s
    robot = config.robot()
    q0 = solve_pose(robot, config.task.line_start, FLANGE_DOWN, np.array(config.start_guess))
    safety = ArmSafetyFilter(robot, fcfg, q0, barriers=config.barriers())
    supervisor = CycleSupervisor(safety, config.supervisor(), separation=(
        SeparationMonitor.for_robot(config.ssm_config(), robot, config.capsules)
        if config.method == 'ssm' else None))
    ssm = supervisor.separation is not None
    lookahead = supervisor.config.delay_s
    estimate = None
    u_des = np.zeros(6)
    task = LineTask(config.task, FLANGE_DOWN)
    names = list(samples.point_names)
    tracker = ObstacleTracker(config.tracker, names, samples.point_radii_m.tolist())
    single = len(names) == 1 and samples.inputs[0].kind == TRANSFORM
    input_names = [spec.name for spec in samples.inputs]
    monitor = InputMonitor(input_names)
    delay = float(config.delay_s)
    t0, t_end = samples.first_s, samples.last_s
    faults = faults or LoopFaults()
    if faults.cycle_times_s is not None:
        times = t0 + np.asarray(faults.cycle_times_s, dtype=float)
        if times.ndim != 1 or times.size < 1 or np.any(np.diff(times) <= 0.0):
            raise ConfigError('cycle_times_s must be increasing')
    else:
        times = t0 + period * np.arange(int(np.floor((t_end - t0) / period)) + 1)
    restarts = sorted(faults.robot_restarts)
    # The command histories must hold every command of the delay: the shortest cycle counts.
    max_rate_hz = 1.0 / min(period, float(np.min(np.diff(times), initial=period)))
    predictor = DelayPredictor(pipeline_config(delay, config.predict_acceleration), robot.n,
                               max_rate_hz=max_rate_hz)
    plant = DelayLineRobot(delay, q0, max_rate_hz=max_rate_hz)

    c, n, k = times.shape[0], robot.n, len(robot.control_points)
    # Each point's recorded position at every cycle (one point: across any gap, as the
    # paper's box is carried on while occluded).
    truth = samples.ground_truth(times, np.inf if single else MAX_GAP_S)
    nan3 = np.full((c, 3), np.nan)
    log = ClosedLoopLog(
        t=times, q_cmd=np.zeros((c, n)), v_cmd=np.zeros((c, n)), q_actual=np.zeros((c, n)),
        v_actual=np.zeros((c, n)), barrier=np.full((c, k), np.nan),
        distance_actual=np.zeros((c, k)),
        status=np.zeros(c, dtype=np.int8), solve_us=np.full(c, np.nan), step_us=np.zeros(c),
        flange_cmd=np.zeros((c, 3)), flange_actual=np.zeros((c, 3)),
        reference=np.zeros((c, 3)), u_des=np.zeros((c, 6)),
        obstacle_recorded=truth[:, 0].copy(),
        obstacle_estimate=nan3.copy(), obstacle_velocity=nan3.copy(),
        obstacle_acceleration=nan3.copy(), obstacle_predicted=nan3.copy(),
        estimate_stamp=np.full(c, np.nan), line_deviation=np.zeros(c),
        joint_names=list(robot.joint_names),
        control_point_names=[p.name for p in robot.control_points])
    point_radii = np.array([p.radius for p in robot.control_points])
    obstacle_radii = np.maximum(samples.point_radii_m, fcfg.obstacle_radius)
    # The capsules' end points (indices of control points) and radii, m.
    capsule_ends = capsule_end_indices('capsules', config.capsules, robot)
    capsule_radii = np.array([cap.radius_m for cap in config.capsules])

    # The messages and samples in the order they are received, as Python values (no numpy
    # scalars per cycle); the cycle times likewise (the same doubles).
    message_log_s = samples.message_log_s.tolist()
    message_stamp_s = samples.message_stamps_s.tolist()
    message_input = samples.message_input.tolist()
    message_start = samples.message_start.tolist()
    says_nobody = [spec.kind != TRANSFORM for spec in samples.inputs]
    sample_point = [names[j] for j in samples.point.tolist()]
    sample_stamp_s = samples.stamps_s.tolist()
    sample_position = samples.positions
    messages = len(message_log_s)
    stale_timeout = config.tracker.stale_timeout_s
    reports = log.reports = []
    nearest = 0  # the reported point the log's obstacle_* arrays follow (several points)
    gaps = faults.joint_state_gaps
    publishers = faults.command_publishers
    told_publishers = None  # the count last told the supervisor
    use_predictor = config.use_predictor
    # The report's kinematics at the robot's positions: a measured q is (bit for bit) a
    # command of τ before, so positions(q) of the commands are kept for a few delays.
    kept: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
    keep = int(np.ceil(delay * max_rate_hz)) + 16
    points_actual = np.zeros((c, k, 3))
    (q_cmd_log, v_cmd_log, q_actual_log, v_actual_log, u_des_log, reference_log, status_log,
     flange_cmd_log, flange_actual_log) = (log.q_cmd, log.v_cmd, log.q_actual, log.v_actual,
                                           log.u_des, log.reference, log.status, log.flange_cmd,
                                           log.flange_actual)
    filtered = (STATUS_CODES['optimal'], STATUS_CODES['relaxed'], STATUS_CODES['stop'])
    scale = 1.0
    speed_scale_log = log.speed_scale = np.ones(c)

    next_message = 0
    published = -np.inf  # newest sample stamp the tracker has reported
    for i, t in enumerate(times.tolist()):
        first = next_message
        nobody = False
        while next_message < messages and message_log_s[next_message] <= t + 1e-9:
            m = next_message
            monitor.heard(input_names[message_input[m]], message_stamp_s[m])
            start, end = message_start[m], message_start[m + 1]
            for j in range(start, end):
                tracker.add_sample(sample_point[j], sample_stamp_s[j], sample_position[j],
                                   now_s=t)
            nobody |= end == start and says_nobody[message_input[m]]
            next_message += 1
        # The tracker node publishes after each message it takes in, the predictor node
        # predicts it to now + τ: here both at the cycle's t. Without a new message the
        # report's newest stamp cannot advance: nothing to publish. A silent input: nothing.
        report = None
        if next_message > first and not monitor.silent(t, stale_timeout):
            report = tracker.report(t)
        if report is not None and (report.names and report.stamp_s > published
                                   or nobody and not report.names):
            published = report.stamp_s
            prediction = report
            if use_predictor:
                p, v, a = predictor.predict_obstacle(report.stamp_s, report.positions,
                                                     report.velocities, report.accelerations,
                                                     t + delay)
                prediction = ObstacleStates(t + delay, report.names, p, v, a, report.stamp_s,
                                            report.radii)
            supervisor.on_obstacles(prediction)
            if ssm:  # SSM measures to the report itself, as the node to /obstacle/state
                supervisor.on_persons(report)
            if single:
                estimate = tracker.estimate(names[0], t)
            else:
                reports.append((t, report, prediction))
                estimate, nearest = _nearest_estimate(report, points_actual[i - 1] if i else
                                                      None)

        while restarts and restarts[0][0] <= t - t0:
            _, offset = restarts.pop(0)
            q_now = plant.state(t)[0]
            plant = DelayLineRobot(delay, q_now + np.asarray(offset, dtype=float),
                                   max_rate_hz=max_rate_hz)
        count = 1
        for start, end, many in publishers:
            if start <= t - t0 < end:
                count = many
                break
        if count != told_publishers:  # the supervisor keeps the count until told another
            supervisor.on_command_publishers(count)
            told_publishers = count

        q_meas, v_meas = plant.state(t)
        driver_dead = bool(gaps) and _inside(gaps, t - t0)
        if not driver_dead:
            supervisor.on_measured(t, q_meas, v_meas)
            if use_predictor:
                q_plan, v_plan = predictor.predict_robot(t, q_meas, v_meas)
            else:
                q_plan, v_plan = q_meas, v_meas
            plan_stamp = t + lookahead
            supervisor.on_plan(plan_stamp, q_plan, v_plan)
            if ssm:  # the speed override; at 0 the supervisor brakes too (protective stop)
                scale = speed_scale_log[i] = supervisor.speed_scale(t)
            snap = robot.snapshot_reused(q_plan, v_plan)
            twist = snap.task_jacobian.dot(v_plan)
            u_des = task.update(t, snap.task_position, snap.task_rotation, twist[:3],
                                twist[3:], scale)
            supervisor.on_nominal(plan_stamp, u_des)
        reference_log[i] = task.reference()[0]
        u_des_log[i] = u_des

        decision = supervisor.cycle(t)
        assert decision is not None and decision.command is not None
        command = decision.command
        code = status_log[i] = STATUS_CODES[decision.status]
        log.reanchored += decision.reanchored
        if code in filtered:
            log.solve_us[i] = command.result.solve_time_s * 1e6
            log.barrier[i] = command.barrier
            if estimate is not None:
                log.obstacle_estimate[i] = estimate.position
                log.obstacle_velocity[i] = estimate.velocity
                log.obstacle_acceleration[i] = estimate.acceleration
                log.estimate_stamp[i] = estimate.stamp_s
            if decision.obstacles.count > nearest:
                log.obstacle_predicted[i] = decision.obstacles.positions[nearest]
        log.step_us[i] = command.step_time_s * 1e6
        q_cmd = command.q
        predictor.record_command(t, q_cmd, command.v)
        if not driver_dead:  # a dead driver hears nothing
            plant.command(t, q_cmd, command.v)
        q_cmd_log[i], v_cmd_log[i], q_actual_log[i] = q_cmd, command.v, q_meas
        v_actual_log[i] = v_meas

        # Positions only (no Jacobians) for the report: the command's flange, the measured arm.
        key = q_cmd.tobytes()
        kinematics = kept[key] = kept.get(key) or robot.positions(q_cmd)
        flange_cmd_log[i] = kinematics[1]
        kinematics = kept.get(q_meas.tobytes()) or robot.positions(q_meas)
        points_actual[i], flange_actual_log[i] = kinematics
        if len(kept) > keep:
            del kept[next(iter(kept))]  # the oldest command's
        if progress is not None and (i % 250 == 0 or i == c - 1):
            progress(i + 1, c)

    # The report's distances, for all cycles at once (the same rounding as per cycle).
    log.line_deviation[:] = task.line_distances(flange_actual_log)
    segments, limb_radii = limb_segments(names, config.limbs)
    distances = arm_distances(points_actual, truth, point_radii, obstacle_radii, capsule_ends,
                              capsule_radii, segments,
                              np.maximum(limb_radii, fcfg.obstacle_radius))
    log.distance_actual[:] = distances.spheres
    log.capsule_distance = distances.capsules
    log.capsule_names = [cap.name for cap in config.capsules]
    log.limb_distance = distances.limbs
    if segments.size:
        log.limb_pairs = segments
    nearest_point = distances.per_point
    if not single:  # the recorded point nearest to the arm, for the plots and markers
        closest = nearest_point.argmin(axis=1)
        log.obstacle_recorded[:] = truth[np.arange(c), closest]
    log.progress_m = task.progress_m
    log.nominal_path_m = config.task.speed * float(times[-1] - times[0])
    log.rejected_samples = dict(tracker.rejected)
    return log


@dataclass(frozen=True)
class ArmDistances:
    """The arm's surface distances to the recorded obstacle at c instants (m; +inf: none).

    Attributes:
        spheres: (c, k) each control-point sphere to its nearest obstacle point's sphere.
        capsules: (c, L) each link capsule to its nearest obstacle point's sphere.
        limbs: (c, k + L) each sphere, then capsule, to its nearest limb; (c, 0) without.
        per_point: (c, P) each obstacle point to the nearest sphere or capsule.
    """

    spheres: np.ndarray
    capsules: np.ndarray
    limbs: np.ndarray
    per_point: np.ndarray

    def nearest(self) -> np.ndarray:
        """(c,) the smallest of them all: the arm's clearance."""
        nearest = self.spheres.min(axis=1)
        for more in (self.capsules, self.limbs):
            if more.shape[1]:
                nearest = np.minimum(nearest, more.min(axis=1))
        return nearest


def arm_distances(points: np.ndarray, truth: np.ndarray, point_radii: np.ndarray,
                  obstacle_radii: np.ndarray, capsule_ends: np.ndarray,
                  capsule_radii: np.ndarray, segments: np.ndarray | None = None,
                  limb_radii: np.ndarray | None = None) -> ArmDistances:
    """Return the arm's distances to the obstacle points (and limbs), as a replay reports.

    Args:
        points: (c, k, 3) the control points (the measured arm), m.
        truth: (c, P, 3) the obstacle points' recorded positions, NaN where absent, m.
        point_radii: (k,) the control points' radii; obstacle_radii: (P,) the points', m.
        capsule_ends: (L, 2) control-point indices; capsule_radii: (L,) m.
        segments: (M, 2) limbs between points; limb_radii: (M,) m; None or empty: no limbs.
    """
    c = points.shape[0]
    # (c, k, P) surface distances; an absent point (NaN) is no nearer than +inf.
    pairs = np.linalg.norm(points[:, :, None, :] - truth[:, None, :, :], axis=3) \
        - point_radii[None, :, None] - obstacle_radii[None, None, :]
    pairs = np.where(np.isnan(pairs), np.inf, pairs)
    spheres = pairs.min(axis=2) if pairs.shape[2] else np.full(pairs.shape[:2], np.inf)
    per_point = pairs.min(axis=1)                                     # (c, P)
    capsules = np.zeros((c, 0))
    if capsule_ends.size:
        present = np.isfinite(truth[:, :, 0])                          # (c, P)
        somewhere = np.where(present[:, :, None], truth, 0.0)
        rho = segment_point_distance(points[:, capsule_ends[:, 0], None, :],
                                     points[:, capsule_ends[:, 1], None, :],
                                     somewhere[:, None, :, :]).distance   # (c, L, P)
        capsule_pairs = rho - capsule_radii[None, :, None] - obstacle_radii[None, None, :]
        capsule_pairs = np.where(present[:, None, :], capsule_pairs, np.inf)
        capsules = (capsule_pairs.min(axis=2) if capsule_pairs.shape[2]
                    else np.full(capsule_pairs.shape[:2], np.inf))
        per_point = np.minimum(per_point, capsule_pairs.min(axis=1))
    limbs = np.zeros((c, 0))
    if segments is not None and np.size(segments):  # the arm against the limbs
        limb_pairs = arm_limb_distances(points, point_radii, capsule_ends, capsule_radii,
                                        truth, segments, limb_radii)   # (c, k + L, M)
        limbs = limb_pairs.min(axis=2)
    return ArmDistances(spheres, capsules, limbs, per_point)


def at_rest(log: ClosedLoopLog) -> np.ndarray:
    """(c,) True where every joint of the robot moved slower than ``AT_REST_RAD_S``."""
    return np.abs(log.v_actual).max(axis=1) < AT_REST_RAD_S


def clearance(log: ClosedLoopLog) -> np.ndarray:
    """(c,) the arm's smallest surface distance to the obstacle, m.

    Spheres and link capsules against the obstacle points' spheres and, with limbs
    configured, against the limbs' capsules (all on the recorded positions).
    """
    nearest = log.distance_actual.min(axis=1)
    if log.capsule_distance.size:
        nearest = np.minimum(nearest, log.capsule_distance.min(axis=1))
    if log.limb_distance.size:
        nearest = np.minimum(nearest, log.limb_distance.min(axis=1))
    return nearest


def collisions_at_rest(log: ClosedLoopLog) -> int:
    """Cycles in contact while the robot was :func:`at_rest`, of ``collision_samples``.

    The obstacle walked into a robot that had stopped: what SSM's protective stop allows,
    and the only kind of contact it leaves.
    """
    contact = clearance(log) < 0.0
    return int(np.count_nonzero(contact & at_rest(log)))


def summarize(log: ClosedLoopLog, gamma: float) -> dict:
    """Return the summary.json content of docs/INTERFACES.md for one run (SI units)."""
    min_distance = clearance(log)
    finite_barrier = log.barrier[np.isfinite(log.barrier)]
    infeasible = np.isin(log.status, (STATUS_CODES['relaxed'], STATUS_CODES['stop']))
    return {
        'gamma': float(gamma),
        'duration_s': float(log.t[-1] - log.t[0]) if log.cycles else 0.0,
        'cycles': log.cycles,
        'min_distance_m': float(min_distance.min()),
        'min_barrier': float(finite_barrier.min()) if finite_barrier.size else None,
        'collision_samples': int(np.count_nonzero(min_distance < 0.0)),
        'infeasible_cycles': int(np.count_nonzero(infeasible)),
        'fallback_cycles': int(np.count_nonzero(log.status != 0)),
        'path_progress': float(min(1.0, log.progress_m / log.nominal_path_m))
        if log.nominal_path_m > 0 else 0.0,
        'tracking_rmse_m': float(np.sqrt(np.mean(log.line_deviation ** 2))),
        'qp_solve_us': spread(log.solve_us),
        'filter_step_us': spread(log.step_us),
    }
