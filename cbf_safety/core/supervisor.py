"""One control cycle's decision: which inputs to trust, and what the robot is commanded.

The ``safety_filter`` node and the offline closed loop (:func:`~cbf_safety.experiment.closed_loop.
run_closed_loop`, behind ``replay``, ``sweep`` and the bench) both run this object, so the
loop every γ sweep validates is the loop that is deployed. The runner hands it its inputs as
they arrive (each with the stamp it refers to) and calls :meth:`CycleSupervisor.cycle` on the
control grid; the decision says what to send and why.

Per cycle at time t (all inputs refer to t + τ, the time a command sent now takes effect,
Section VII-B), in this order:

1. **No robot state yet**: no command (``waiting``). The command chain (the integrator of
   eq. (18)'s accelerations) starts at the first predicted joint state.
2. **Age of the inputs**, judged from their stamps against t + τ: a predicted joint state, a
   nominal (acceleration or joint target) or an obstacle prediction older than
   ``obstacle_timeout_s`` (or none yet) means no QP is trusted: brake (``stale``). A fresh
   report without points is the tracker's word that every input was heard and none sees
   anybody (a body tracker's empty array: the person left): the QP runs without obstacle
   rows. (A dead input is silence, not an empty report: the tracker then publishes
   nothing, :class:`~cbf_safety.core.obstacle_inputs.InputMonitor`.) A stamp in
   the future (beyond ``max_future_s``) is not fresh data either. An obstacle prediction is
   also judged by the stamp of the estimate it was made from (``measured_s``), against t:
   older than ``obstacle_timeout_s`` or ahead by more than ``max_future_s`` is ``stale``,
   however fresh the prediction (a steady stream of old or future stamps: a lagging
   upstream, a mocap host whose clock is off).
3. **Another publisher on the command topic** (the node counts them; offline there is
   none): brake and report ``conflict``.
4. **Obstacle points that are not confirmed estimates** (see :mod:`.obstacle_states`): a
   plausible position of unknown motion (``#unconfirmed``: an obstacle faster than the
   tracker's jump test, one reappearing from an occlusion, a track restarted with too few
   samples) brakes and reports ``uncertain``. A person whose velocity is unknown may be
   closing at any speed, and eq. (17)'s h needs that velocity: braking for the samples the
   tracker needs to re-acquire and confirm a track (10 at 100 Hz, measured: its velocity
   within 0.11 m/s then) costs little, an "optimal" command at task speed toward a person
   the filter cannot see moving is the failure this rule exists for (a 4-10 m/s lunge
   reached the flange, -9 mm, before this rule and the tracker's re-acquisition). A
   second, inconsistent source (``#conflict``: two streams on one input, or an input with
   several publishers) reports ``conflict`` (ERROR) for as long as it lasts,
   and the QP keeps clear of every plausible position (all points, each with its own
   motion) instead of choosing one: braking alone would leave the arm standing in the way
   of a person the wrong stream hides.
5. **Re-anchoring** of the command chain to the robot: when the chain lies farther from the
   last *measured* position than the velocity limit allows,
   ``|q_chain − q_meas| > q̇_max (t − t_meas + τ) + tolerance`` before this cycle's step
   (a restarted or re-homed robot, a controller that refused commands), the chain restarts
   at the predicted state, or at the measured one when the prediction itself is that far.
   On a stale cycle (braking) a fresh measurement that far restarts the chain at rest
   there. The chain also restarts, at rest at the measured position, when the robot does
   not follow the commands: a measurement at t_m farther than ``follow_tolerance_rad``
   (5 cm) from the command the supervisor sent at t_m − τ (a controller in a protective
   stop holds still, and would refuse a chain that stayed 0.06 rad off for ever). This
   uses the supervisor's own commands, not the delay predictor's state, so a restarted
   predictor (its history lost) re-anchors nothing. A chain within both rules is kept,
   also after the joint state was lost and is back (a robot that did not move):
   restarting it at a prediction would step the velocity. So no command ever lies farther
   from the last measured position than the velocity limit allows over one period plus
   the delay (plus the measurement's age).
6. **SSM's protective stop** (with a :class:`~cbf_safety.core.separation_monitor.
   SeparationMonitor`, the ``ssm`` baseline): the monitor's speed scale s
   (:meth:`CycleSupervisor.speed_scale`) from the measured robot (position and velocity,
   :meth:`CycleSupervisor.on_measured`) and the tracker's newest estimate of the persons
   (:meth:`CycleSupervisor.on_persons`: SSM measures the separation now, not at t + τ).
   s = 0 brakes (``protective_stop``): a person closer than the protective separation
   distance of a robot at rest, or no fresh estimate or measured joint state (older than
   ``obstacle_timeout_s`` at t, or stamped beyond ``max_future_s`` ahead of it). The
   speed scale itself is the task's to obey (a speed override); the stop is not: a task
   that ignores the override still stops here.
7. Otherwise the QP of eq. (18) (:meth:`ArmSafetyFilter.step`, or
   :meth:`ArmSafetyFilter.step_joint` when the nominal is a streamed joint target, see
   :meth:`CycleSupervisor.on_joint_target`) on the obstacles at
   t + τ: a fresh prediction (at most ``carry_limit_s`` old) carried with its velocity and
   acceleration; an older one (the mocap stream paused) held where it was, at rest, and
   moved on at its last velocity: both kept clear of, not extrapolated along a guessed path.

The integration step Δt is the time since the previous command (its stamp), at most
``max_step_periods`` periods, not the nominal period: a driver that interpolates between
commands by their stamps then sees velocities within the limits even when a loaded machine
makes the cycles jitter (a cycle 1 ms after a late one used to carry a full period's motion:
2.43 rad/s measured against a 2 rad/s limit).
"""

from __future__ import annotations

import math
import bisect
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from cbf_safety.core.arm_safety_filter import ArmCommand, ArmSafetyFilter, ObstacleSet
from cbf_safety.core.delay_predictor import DelayPredictor, DelayPredictorConfig
from cbf_safety.core.joint_nominal import JointTargetTracker, JointTargetTrackerConfig
from cbf_safety.core.obstacle_states import CONFLICT, UNCONFIRMED, ObstacleStates
from cbf_safety.core.person_limbs import Limb, checked_limbs, limb_segments
from cbf_safety.core.separation_monitor import SeparationMonitor
from cbf_safety.core.validation import fields_nonnegative, fields_positive

#: What a cycle decided, from best to worst (the order /diagnostics reports the worst in).
STATUSES = ('optimal', 'relaxed', 'protective_stop', 'stale', 'uncertain', 'stop',
            'conflict')
#: Codes of the offline log (ClosedLoopLog.status) and the result bag's diagnostics.
STATUS_CODES = {name: code for code, name in enumerate(
    ('optimal', 'relaxed', 'stop', 'stale', 'uncertain', 'conflict', 'protective_stop'))}
#: /diagnostics level of each status: 0 OK, 1 WARN, 2 ERROR.
STATUS_LEVELS = {'optimal': 0, 'relaxed': 1, 'protective_stop': 1, 'stale': 1,
                 'uncertain': 1, 'stop': 2, 'conflict': 2, 'waiting': 1}


@dataclass(frozen=True)
class SupervisorConfig:
    """What the supervisor needs besides the filter's own parameters.

    Attributes:
        delay_s: command delay τ of the robot, s (inputs refer to t + τ).
        obstacle_timeout_s: older inputs bring the robot to a stop, s.
        carry_limit_s: an obstacle prediction up to this old is carried on with its
            velocity and acceleration; older ones are held and moved on at constant
            velocity, s (three 100 Hz mocap periods).
        max_future_s: an input stamped later than t + τ by more than this is not fresh, s.
        max_step_periods: longest integration step, in control periods.
        reanchor_tolerance_rad: allowance beyond the velocity bound before the chain is
            re-anchored to the measured robot, rad (tracking error of a real controller).
        robot_delay_s: the robot's own command delay for the bound of rule 5, s; None for
            ``delay_s`` (they differ only in the no-predictor ablation, where the filter's
            inputs refer to now but the robot still lags its commands by τ).
        follow_tolerance_rad: a measured position farther than this from the command the
            supervisor sent τ before it means the robot does not follow the commands, rad.
        obstacle_rows: False: the obstacles are judged (age, confirmation, conflict) as
            always, but the QP gets no rows for them; another safety layer keeps the
            separation (the SSM baseline, :mod:`cbf_safety.core.separation_monitor`).
        limbs: a person's limbs between keypoints (:class:`~cbf_safety.core.person_limbs.
            Limb`, or (start joint, end joint, radius_m) tuples): every obstacle set the
            filter gets carries their segments (:func:`~cbf_safety.core.person_limbs.
            limb_segments` of the report's point names) for a
            :class:`~cbf_safety.core.limb_barrier.LimbBarrier`; none by default.
    """

    delay_s: float = 0.1
    obstacle_timeout_s: float = 0.25
    carry_limit_s: float = 0.03
    max_future_s: float = 0.05
    max_step_periods: float = 2.0
    reanchor_tolerance_rad: float = 0.02
    robot_delay_s: float | None = None
    follow_tolerance_rad: float = 0.05
    obstacle_rows: bool = True
    limbs: Sequence[Limb | tuple[int, int, float]] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, 'limbs', checked_limbs(self.limbs))
        fields_positive(self, ('obstacle_timeout_s', 'max_step_periods'))
        fields_nonnegative(self, ('delay_s', 'carry_limit_s', 'max_future_s',
                                  'reanchor_tolerance_rad', 'follow_tolerance_rad'))
        if self.robot_delay_s is not None:
            fields_nonnegative(self, ('robot_delay_s',))

    @property
    def robot_lag_s(self) -> float:
        """The robot's own command delay: ``robot_delay_s``, else ``delay_s``, s."""
        return self.delay_s if self.robot_delay_s is None else self.robot_delay_s


@dataclass(slots=True)
class Decision:
    """What one cycle decided.

    Attributes:
        stamp_s: the cycle's time t (the command's stamp), s.
        status: one of :data:`STATUSES`, or ``'waiting'`` (no command).
        reason: why, when not optimal ('' otherwise).
        command: the command to send; None while waiting.
        obstacles: the obstacle points the cycle kept clear of (or that made it brake).
        reanchored: the command chain was restarted at the robot's state this cycle.
        step_s: the integration step Δt used, s.
    """

    stamp_s: float
    status: str
    reason: str
    command: ArmCommand | None
    obstacles: ObstacleSet
    reanchored: bool = False
    step_s: float = 0.0


@dataclass(slots=True)
class _Joint:
    stamp_s: float
    q: np.ndarray
    v: np.ndarray


#: The velocity of a measured joint state (only positions are measured).
_NO_VELOCITY = np.zeros(0)
_NO_VELOCITY.setflags(write=False)


def _history_length(safety: ArmSafetyFilter, config: SupervisorConfig) -> int:
    """Commands to keep for the robot-follows check: the delay and a margin, at 4× the rate."""
    return int((config.robot_lag_s + config.obstacle_timeout_s)
               / (0.25 * safety.config.period_s)) + 8


class CycleSupervisor:
    """The per-cycle decision of the module docstring around one :class:`ArmSafetyFilter`."""

    def __init__(self, safety: ArmSafetyFilter, config: SupervisorConfig,
                 journal: Callable[[dict[str, Any]], None] | None = None,
                 joint_target: JointTargetTrackerConfig | None = None,
                 separation: SeparationMonitor | None = None) -> None:
        """Supervise ``safety``; ``journal`` (if given) receives every input and cycle call.

        The journal's records (plain floats and lists, JSON-ready) fed back through
        :func:`replay_journal` into a fresh supervisor reproduce its decisions exactly.
        ``joint_target`` holds the gains of the PD law for joint targets
        (:meth:`on_joint_target`; default :class:`JointTargetTrackerConfig`'s).
        ``separation``: SSM's monitor, for rule 6 and :meth:`speed_scale` (the ``ssm``
        baseline, with ``obstacle_rows`` False); None: no such rule, s = 1.
        """
        self.journal = journal
        self.joint_target_config = joint_target
        self.filter = safety
        self.config = config
        self.plan: _Joint | None = None
        self.measured: _Joint | None = None
        self.obstacles: ObstacleStates | None = None
        self.nominal: tuple[float, np.ndarray] | None = None
        # A joint-space nominal (on_joint_target): the PD law to the newest target, used
        # while the newest nominal input is a joint target.
        self.joint_target: JointTargetTracker | None = None
        self._joint_nominal = False
        self.command_publishers = 1
        self.started = False
        self.last_stamp = -math.inf
        # The commands sent, (stamp, q), for the robot-follows check of rule 5.
        self._sent_t: deque[float] = deque(maxlen=_history_length(safety, config))
        self._sent_q: deque[np.ndarray] = deque(maxlen=self._sent_t.maxlen)
        self._checked_s = -math.inf  # stamp of the measurement last checked against them
        self._carry = self._carrier(config)
        # The names of self.obstacles by status (unconfirmed, conflicting), for that object.
        self._classified: tuple[ObstacleStates | None, list[str], list[str]] = (None, [], [])
        # The limbs' segments: of the names last seen, and of the report last used.
        self._limb_names: list[str] | None = None
        self._limb_segments: tuple[np.ndarray, np.ndarray] | None = None
        self._limb_report: ObstacleStates | None = None
        self._doubled: tuple[np.ndarray, np.ndarray] | None = None
        # SSM (rule 6): the persons now, the limbs of the names last seen, s of a cycle.
        self.separation = separation
        self.persons: ObstacleStates | None = None
        self._person_limbs: tuple[list[str] | None, np.ndarray, np.ndarray] = (
            None, np.zeros((0, 2), dtype=np.intp), np.zeros(0))
        self._scale: tuple[float, float, str] | None = None  # (now_s, s, why s = 0)

    @staticmethod
    def _carrier(config: SupervisorConfig) -> DelayPredictor:
        # p + v h + a h²/2 from the prediction's stamp to this cycle's t + τ (a few ms).
        return DelayPredictor(DelayPredictorConfig(
            delay_s=0.0, use_acceleration=True,
            max_horizon_s=max(config.obstacle_timeout_s, config.carry_limit_s)), 1)

    def configure(self, config: SupervisorConfig) -> None:
        """Apply new timeouts (the state is kept)."""
        self.config = config
        self._carry = self._carrier(config)
        self._limb_names = self._limb_segments = self._limb_report = self._doubled = None
        length = _history_length(self.filter, config)
        self._sent_t = deque(self._sent_t, maxlen=length)
        self._sent_q = deque(self._sent_q, maxlen=length)

    # -- inputs

    def on_plan(self, stamp_s: float, q: ArrayLike, v: ArrayLike) -> None:
        """Take the predicted joint state at ``stamp_s`` (= its measurement's stamp + τ)."""
        if self.journal is not None:
            self.journal({'kind': 'plan', 'stamp': float(stamp_s), 'q': _floats(q),
                          'v': _floats(v)})
        q = np.array(q, dtype=float)
        v = np.array(v, dtype=float)
        self.plan = _Joint(float(stamp_s), q, v)
        if not self.started:
            self.filter.reset(q, v)
            self.started = True

    def on_measured(self, stamp_s: float, q: ArrayLike, v: ArrayLike | None = None) -> None:
        """Take the robot's measured joint positions (rad) and velocities (rad/s, for SSM).

        Without velocities (a driver that publishes positions only) they are the difference
        of this measurement and the one before, when that is newer than
        ``obstacle_timeout_s`` and older than 0.1 ms; else unknown (SSM then stops: a robot
        of unknown speed is not one at rest).
        """
        if self.journal is not None:
            record = {'kind': 'measured', 'stamp': float(stamp_s), 'q': _floats(q)}
            if v is not None:
                record['v'] = _floats(v)
            self.journal(record)
        stamp, q = float(stamp_s), np.array(q, dtype=float)
        if v is not None:
            velocity = np.array(v, dtype=float)
        else:
            velocity, before = _NO_VELOCITY, self.measured
            if before is not None and 1e-4 < stamp - before.stamp_s <= (
                    self.config.obstacle_timeout_s) and before.q.shape == q.shape:
                velocity = (q - before.q) / (stamp - before.stamp_s)
        self.measured = _Joint(stamp, q, velocity)
        self._scale = None

    def on_obstacles(self, states: ObstacleStates) -> None:
        """Take the obstacle points predicted to ``states.stamp_s``."""
        if self.journal is not None:
            self.journal(_states_record('obstacles', states))
        self.obstacles = states

    def on_persons(self, states: ObstacleStates) -> None:
        """Take the tracker's newest estimate of the persons (not predicted), for SSM.

        Without a ``separation`` monitor it is kept and not used.
        """
        if self.journal is not None:
            self.journal(_states_record('persons', states))
        self.persons = states
        self._scale = None

    def on_nominal(self, stamp_s: float, u_des: ArrayLike) -> None:
        """Take the nominal task's desired task-frame acceleration (6,)."""
        if self.journal is not None:
            self.journal({'kind': 'nominal', 'stamp': float(stamp_s), 'u': _floats(u_des)})
        self.nominal = (float(stamp_s), np.array(u_des, dtype=float))
        self._joint_nominal = False

    def on_joint_target(self, stamp_s: float, positions: ArrayLike,
                        velocities: ArrayLike | None = None) -> None:
        """Take a streamed joint target (MoveIt Servo, a trajectory controller) as the nominal.

        From now on the cycle filters q̈_des = K_p (q_t − q) + K_d (q̇_t − q̇) of
        :class:`~cbf_safety.core.joint_nominal.JointTargetTracker` at the planning state with
        :meth:`ArmSafetyFilter.step_joint` (eq. (18) with J = I), until a task-space nominal
        (:meth:`on_nominal`) comes again. Its age counts as the nominal's.

        Args:
            stamp_s: the time the target refers to, s.
            positions: (n,) target joint positions, rad (URDF order).
            velocities: (n,) target joint velocities, rad/s; None: zero.

        Raises:
            BadInputError: a value of the wrong size or not finite; nothing is changed.
        """
        if self.joint_target is None:
            self.joint_target = JointTargetTracker.for_robot(self.filter.robot,
                                                             self.joint_target_config)
        self.joint_target.set_target(positions, velocities)
        if self.journal is not None:
            self.journal({'kind': 'joint_target', 'stamp': float(stamp_s),
                          'q': _floats(positions),
                          'v': None if velocities is None else _floats(velocities)})
        self.nominal = (float(stamp_s), np.zeros(0))
        self._joint_nominal = True

    def on_command_publishers(self, count: int) -> None:
        """Take how many publishers the command topic has (this runner's included)."""
        if self.journal is not None:
            self.journal({'kind': 'publishers', 'count': int(count)})
        self.command_publishers = int(count)

    # -- the cycle

    def cycle(self, now_s: float) -> Decision | None:
        """Decide cycle ``now_s``; None when the clock has not advanced (sim time paused)."""
        if self.journal is not None:
            self.journal({'kind': 'cycle', 'now': float(now_s)})
        if not self.started or self.plan is None:
            return Decision(now_s, 'waiting', 'waiting for the predicted joint state', None,
                            ObstacleSet.empty())
        if now_s <= self.last_stamp:
            return None
        cfg = self.config
        period = self.filter.config.period_s
        dt = period if not math.isfinite(self.last_stamp) else min(
            now_s - self.last_stamp, cfg.max_step_periods * period)
        self.last_stamp = now_s
        target = now_s + cfg.delay_s

        reason = self._stale(target)
        if reason is not None:
            # Even braking, the chain may not hold a position the measured robot is far
            # from (a restarted robot whose state arrives before its prediction does).
            reanchored = self._reanchor_at_rest(now_s)
            return self._brake(now_s, dt, 'stale', reason, ObstacleSet.empty(), reanchored)
        reanchored = self._reanchor(now_s)
        obstacles = self.obstacles
        assert obstacles is not None and self.nominal is not None
        if self.command_publishers > 1:
            return self._brake(now_s, dt, 'conflict',
                               f'{self.command_publishers} publishers on the command topic',
                               self._points(obstacles), reanchored)
        unconfirmed, conflicting = self._by_status(obstacles)
        if unconfirmed:
            return self._brake(now_s, dt, 'uncertain', f'{", ".join(unconfirmed)}: position '
                               'known, motion not confirmed', self._points(obstacles),
                               reanchored)
        if self.separation is not None:
            scale, why = self._separation(now_s)
            if scale <= 0.0:
                return self._brake(now_s, dt, 'protective_stop', why,
                                   self._points(obstacles), reanchored)
        used = self.obstacles_at(target) if self.config.obstacle_rows else ObstacleSet.empty()
        assert self.plan is not None
        if self._joint_nominal:
            assert self.joint_target is not None
            qdd_des = self.joint_target.acceleration(self.plan.q, self.plan.v)
            command = self.filter.step_joint(self.plan.q, self.plan.v, used, qdd_des, dt)
        else:
            command = self.filter.step(self.plan.q, self.plan.v, used, self.nominal[1], dt)
        status, reason = command.result.status.value, command.result.reason or ''
        if conflicting:
            detail = f'{status}: {reason}' if reason else status
            reason = (f'{", ".join(conflicting)}: conflicting sources, kept clear of all '
                      f'{len(obstacles.names)} points ({detail})')
            status = 'conflict'
        self._sent(now_s, command)
        return Decision(now_s, status, reason, command, used, reanchored, dt)

    def speed_scale(self, now_s: float) -> float:
        """Return SSM's speed scale s in [0, 1] at ``now_s`` (rule 6); 1 without a monitor.

        The largest share of the robot's current speed that keeps every (robot element,
        person point or limb) pair at least the protective separation distance apart
        (:meth:`SeparationMonitor.scale`); 0 also without a fresh person estimate and
        measured joint state; 1 with nobody in view. The task obeys it (a speed
        override); :meth:`cycle` brakes at 0 whatever the task does.
        """
        return self._separation(now_s)[0]

    def _separation(self, now_s: float) -> tuple[float, str]:
        """Return (s, why s = 0 or ''), computed once per cycle and inputs."""
        if self.separation is None:
            return 1.0, ''
        cached = self._scale
        if cached is None or cached[0] != now_s:
            cached = self._scale = (now_s, *self._measure_separation(now_s))
        return cached[1], cached[2]

    def _measure_separation(self, now_s: float) -> tuple[float, str]:
        assert self.separation is not None
        persons, measured = self.persons, self.measured
        if persons is None:
            return 0.0, 'SSM: no person estimate yet'
        if measured is None or measured.v.shape != measured.q.shape:
            return 0.0, 'SSM: no measured joint velocities yet'
        for what, stamp in (('person estimate', persons.stamp_s),
                            ('measured joint state', measured.stamp_s)):
            problem = self._age(what, stamp, now_s)
            if problem:
                return 0.0, f'SSM: {problem}'
        if not persons.names:
            return 1.0, ''
        snap = self.filter.robot.snapshot(measured.q, measured.v)
        floor = self.filter.config.obstacle_radius
        radii = (np.full(len(persons.names), floor) if persons.radii is None
                 else np.maximum(persons.radii, floor))
        segments, segment_radii = self._person_segments(persons)
        scale = self.separation.scale(
            snap.positions, snap.point_velocities(), persons.positions, radii, segments,
            None if segment_radii is None else np.maximum(segment_radii, floor))
        if scale > 0.0:
            return scale, ''
        return 0.0, ('SSM: a person within the protective separation distance of the robot '
                     'at rest')

    def _person_segments(self, persons: ObstacleStates
                         ) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
        """Return the limbs' segments and radii among the persons' names (once per names)."""
        if not self.config.limbs:
            return None, None
        names, segments, radii = self._person_limbs
        if names != persons.names:
            segments, radii = limb_segments(persons.names, self.config.limbs)
            self._person_limbs = (list(persons.names), segments, radii)
        return (segments, radii) if segments.size else (None, None)

    def _by_status(self, obstacles: ObstacleStates) -> tuple[list[str], list[str]]:
        """Names of the unconfirmed and of the conflicting points (once per report)."""
        classified, unconfirmed, conflicting = self._classified
        if classified is not obstacles:
            statuses = obstacles.statuses()
            unconfirmed = [n for n, s in zip(obstacles.names, statuses) if s == UNCONFIRMED]
            conflicting = [n for n, s in zip(obstacles.names, statuses) if s == CONFLICT]
            self._classified = (obstacles, unconfirmed, conflicting)
        return unconfirmed, conflicting

    def _brake(self, now_s: float, dt: float, status: str, reason: str,
               obstacles: ObstacleSet, reanchored: bool = False) -> Decision:
        command = self.filter.brake(dt, reason)
        self._sent(now_s, command)
        return Decision(now_s, status, reason, command, obstacles, reanchored, dt)

    def _sent(self, now_s: float, command: ArmCommand) -> None:
        self._sent_t.append(now_s)
        self._sent_q.append(command.q)

    def _reset(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Restart the chain; the commands sent before say nothing about the new one."""
        self.filter.reset(q, v)
        self._sent_t.clear()
        self._sent_q.clear()

    def _not_following(self) -> bool:
        """Tell whether the robot does not follow: its newest measurement is off the command.

        Off: farther than ``follow_tolerance_rad`` from the command sent τ before the
        measurement's stamp; checked once per measurement.
        """
        measured = self.measured
        if measured is None or measured.stamp_s == self._checked_s:
            return False
        self._checked_s = measured.stamp_s
        t = measured.stamp_s - self.config.robot_lag_s
        stamps = self._sent_t
        if len(stamps) < 2 or not stamps[0] <= t <= stamps[-1]:
            return False  # not commanded that long yet (a new chain): nothing to compare
        k = max(bisect.bisect_left(stamps, t), 1)
        t0, t1 = stamps[k - 1], stamps[k]
        q0, q1 = self._sent_q[k - 1], self._sent_q[k]
        expected = q0 + (q1 - q0) * ((t - t0) / (t1 - t0)) if t1 > t0 else q1
        return bool(np.logical_or.reduce(np.abs(measured.q - expected)
                                         > self.config.follow_tolerance_rad))

    def _stale(self, target: float) -> str | None:
        """Why the inputs cannot be trusted at t + τ = ``target``, or None."""
        assert self.plan is not None
        problem = self._age('joint state', self.plan.stamp_s, target)
        if problem:
            return problem
        if self.nominal is None:
            return 'no nominal yet'
        problem = self._age('joint target' if self._joint_nominal else 'nominal acceleration',
                            self.nominal[0], target)
        if problem:
            return problem
        if self.obstacles is None:
            return 'no obstacle estimate yet'
        problem = self._age('obstacle estimate', self.obstacles.stamp_s, target)
        if problem or self.obstacles.measured_s is None:
            return problem
        # The measurement behind the prediction, on this host's clock at t = target - τ.
        return self._age('obstacle estimate', self.obstacles.measured_s + self.config.delay_s,
                         target)

    def _age(self, what: str, stamp: float, target: float) -> str | None:
        """Why an input stamped ``stamp`` is not fresh at ``target``, or None."""
        if target - stamp > self.config.obstacle_timeout_s:
            return f'{what} {target - stamp:.3f} s old'
        if stamp - target > self.config.max_future_s:
            return f'{what} stamped {stamp - target:.3f} s in the future'
        return None

    def _reanchor(self, now_s: float) -> bool:
        """Restart the chain at the robot's state when it lost touch with it (rule 5)."""
        plan, measured, safety = self.plan, self.measured, self.filter
        assert plan is not None
        if measured is None:
            return False
        if not self._far(safety.q, now_s):
            if not self._not_following():
                return False
            # A robot that does not follow the commands (a controller in a protective stop
            # holds still): its measurement is the only truth; start at rest there.
            self._reset(measured.q)
        elif self._far(plan.q, now_s):
            self._reset(measured.q)  # the prediction is off as well: start at rest there
        else:  # the robot's own motion, within the limit (a prediction can overshoot it)
            self._reset(plan.q, np.clip(plan.v, -safety.max_velocity, safety.max_velocity))
        return True

    def _reanchor_at_rest(self, now_s: float) -> bool:
        """On a stale cycle: restart the chain at rest at a fresh measurement it is far from."""
        measured = self.measured
        if measured is None or now_s - measured.stamp_s > self.config.obstacle_timeout_s:
            return False
        if not (self._far(self.filter.q, now_s) or self._not_following()):
            return False
        self._reset(measured.q)
        return True

    def _far(self, q: np.ndarray, now_s: float) -> bool:
        """Tell whether ``q`` lies farther from the measured position than the robot can.

        The bound is ``q̇_max (t − t_meas + τ) + reanchor_tolerance_rad`` per joint: checked
        on the chain before this cycle's step of at most q̇_max Δt, so the command then lies
        within it with Δt.
        """
        measured = self.measured
        assert measured is not None
        horizon = max(now_s - measured.stamp_s, 0.0) + self.config.robot_lag_s
        bound = self.filter.max_velocity * horizon + self.config.reanchor_tolerance_rad
        return bool(np.logical_or.reduce(np.abs(q - measured.q) > bound))

    def obstacles_at(self, target: float) -> ObstacleSet:
        """Return the obstacle points the QP keeps clear of at t + τ = ``target``.

        A fresh prediction (at most ``carry_limit_s`` old) is carried to ``target`` with
        its velocity and acceleration. An older one (the mocap stream paused: occlusion, a
        dead tracker) is not extrapolated along a guessed path until ``obstacle_timeout``
        stops the robot: the acceleration of a person coming to a halt, carried for a
        quarter of a second, would move the obstacle 5-10 cm back out of the robot's way.
        The QP then keeps clear of two points per obstacle: held where it was last
        predicted, at rest, and moved on from there at its last velocity, which covers the
        obstacle that stopped and the one that kept going.

        With ``limbs`` configured, the set carries the limbs' segments; for the two points
        per obstacle, a limb between the held points and one between the moved-on points.
        """
        obstacles = self.obstacles
        assert obstacles is not None
        segments, segment_radii = self._segments(obstacles)
        age = target - obstacles.stamp_s
        if age <= self.config.carry_limit_s:
            return ObstacleSet(*self._carry.predict_obstacle(
                obstacles.stamp_s, obstacles.positions, obstacles.velocities,
                obstacles.accelerations, target), obstacles.radii, segments, segment_radii)
        held, velocity = obstacles.positions, obstacles.velocities
        rest = np.zeros_like(held)
        radii = obstacles.radii
        if segments is not None:
            if self._doubled is None:
                doubled = (np.vstack([segments, segments + held.shape[0]]),
                           np.concatenate([segment_radii, segment_radii]))
                for array in doubled:
                    array.setflags(write=False)
                self._doubled = doubled
            segments, segment_radii = self._doubled
        return ObstacleSet(np.vstack([held, held + velocity * age]),
                           np.vstack([rest, velocity]), np.vstack([rest, rest]),
                           None if radii is None else np.concatenate([radii, radii]),
                           segments, segment_radii)

    def _segments(self, obstacles: ObstacleStates
                  ) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
        """Return the limbs' segments and radii of this report, or (None, None) for none.

        Computed once per list of names (a body tracker reports the same names report after
        report), looked up once per report: nothing per cycle.
        """
        if not self.config.limbs:
            return None, None
        if obstacles is not self._limb_report:
            self._limb_report = obstacles
            if obstacles.names != self._limb_names:
                self._limb_names = list(obstacles.names)
                segments, radii = limb_segments(obstacles.names, self.config.limbs)
                self._limb_segments = (segments, radii) if segments.size else None
                self._doubled = None
        if self._limb_segments is None:
            return None, None
        return self._limb_segments

    def _points(self, obstacles: ObstacleStates) -> ObstacleSet:
        return ObstacleSet(obstacles.positions, obstacles.velocities, obstacles.accelerations,
                           obstacles.radii, *self._segments(obstacles))


@dataclass
class DecisionSummary:
    """What the cycles since the last report had (the ``safety_filter``'s /diagnostics).

    Attributes:
        cycles: cycles counted.
        worst: the worst status (see :data:`STATUSES`; 'waiting' ranks with 'stale').
        message: the reason of the worst one.
        min_h: smallest finite barrier value h, m.
        solve_us: largest QP solve time, µs.
        step_us: largest whole filter step, µs.
        late: cycles more than 1.5 periods after the previous one.
        reanchored: re-anchorings of the command chain.
        counts: cycles per status.
        started: time of the first cycle, s.
    """

    cycles: int = 0
    worst: str = 'optimal'
    message: str = ''
    min_h: float = math.inf
    solve_us: float = 0.0
    step_us: float = 0.0
    late: int = 0
    reanchored: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    started: float | None = None

    def add(self, decision: Decision) -> None:
        """Count one cycle's decision."""
        self.cycles += 1
        status = decision.status
        self.counts[status] = self.counts.get(status, 0) + 1
        rank = STATUSES.index('stale') if status == 'waiting' else STATUSES.index(status)
        worst = STATUSES.index('stale') if self.worst == 'waiting' else STATUSES.index(
            self.worst)
        if rank >= worst:
            self.worst, self.message = status, decision.reason
        self.reanchored += decision.reanchored
        command = decision.command
        if command is not None:
            finite = command.barrier[np.isfinite(command.barrier)]
            if finite.size:
                self.min_h = min(self.min_h, float(finite.min()))
            self.solve_us = max(self.solve_us, command.result.solve_time_s * 1e6)
            self.step_us = max(self.step_us, command.step_time_s * 1e6)


def _floats(values: ArrayLike) -> list[float]:
    return [float(x) for x in np.asarray(values, dtype=float).ravel()]


def _states_record(kind: str, states: ObstacleStates) -> dict[str, Any]:
    """Return the journal record of an obstacle report (``obstacles`` or ``persons``)."""
    return {'kind': kind, 'stamp': float(states.stamp_s), 'measured': states.measured_s,
            'names': list(states.names),
            'p': np.asarray(states.positions, dtype=float).tolist(),
            'v': np.asarray(states.velocities, dtype=float).tolist(),
            'a': np.asarray(states.accelerations, dtype=float).tolist(),
            'r': None if states.radii is None else _floats(states.radii)}


def _states(record: dict[str, Any]) -> ObstacleStates:
    """Return the obstacle report of a journal record (:func:`_states_record`)."""
    k = len(record['names'])
    radii = record.get('r')
    return ObstacleStates(record['stamp'], list(record['names']),
                          *(np.array(record[key], dtype=float).reshape(k, 3) for key in 'pva'),
                          record.get('measured'),
                          None if radii is None else np.array(radii, dtype=float))


def replay_journal(records: Iterable[dict[str, Any]], supervisor: CycleSupervisor
                   ) -> list[Decision]:
    """Feed a journal's records to ``supervisor``; return the decisions that sent a command.

    Records of the kinds a :class:`CycleSupervisor`'s journal writes ('plan', 'measured',
    'obstacles', 'persons', 'nominal', 'joint_target', 'publishers', 'cycle'), in order.
    Unknown kinds raise ValueError.
    """
    decisions = []
    for record in records:
        kind = record.get('kind')
        if kind == 'plan':
            supervisor.on_plan(record['stamp'], record['q'], record['v'])
        elif kind == 'measured':
            supervisor.on_measured(record['stamp'], record['q'], record.get('v'))
        elif kind == 'obstacles':
            supervisor.on_obstacles(_states(record))
        elif kind == 'persons':
            supervisor.on_persons(_states(record))
        elif kind == 'nominal':
            supervisor.on_nominal(record['stamp'], record['u'])
        elif kind == 'joint_target':
            supervisor.on_joint_target(record['stamp'], record['q'], record['v'])
        elif kind == 'publishers':
            supervisor.on_command_publishers(record['count'])
        elif kind == 'cycle':
            decision = supervisor.cycle(record['now'])
            if decision is not None and decision.command is not None:
                decisions.append(decision)
        else:
            raise ValueError(f'unknown journal record kind {kind!r}')
    return decisions
