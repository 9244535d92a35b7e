"""``robot_driver_sim``: a simulated position-streamed robot with a fixed delay.

Stands in for the FANUC controller of Fig. 11 (Section VII): commands arrive on
``/joint_command`` as they would through Remote Motion Interface, and ``/joint_states``
reports at ``rate`` what High Speed Position Output would: the position the robot is at now,
which is the command sent ``delay`` seconds ago, ``q_cur(t) = q_cmd(t − τ)``
(:class:`DelayLineRobot`; a command counts from its header stamp, an unstamped one from its
arrival). Before the first command takes effect the robot stands at ``initial_positions``;
when the commands stop it holds the last position at zero velocity, as a real controller
does.

**Protective stop.** A real position interface (FANUC RMI, a ros2_control position
controller) faults on a setpoint it cannot reach in time; so does this one, rather than
follow a merged or wild stream. The driver enters a protective stop when

- more than one publisher is on its command topic (``count_publishers``, ~10 µs: checked
  on every command and at 10 Hz, so a silent second publisher is found too);
- a command's stamp is not after the previous accepted command's (backwards, repeated);
- a command moves a joint further from the previous accepted command than its URDF velocity
  limit ``v_max`` allows over the time between their stamps, ``v_max · Δt + ROUNDING_RAD``,
  with Δt counted at most ``MAX_CREDIT_S`` (20 ms): after a pause the robot, holding, would
  take the whole step in one control cycle. (The safety filter integrates each command
  over the time since the previous one's stamp, at most 2 periods = 16 ms, so its stream
  passes; a sender that stamps at send time but integrates over a fixed period does not,
  near the limits, when its timer jitters);
- the first command (after the start) is more than ``v_max`` times one ``/joint_states``
  period (``1 / rate``) from ``initial_positions``.

In a protective stop the robot holds the position it was at when the stop began at zero
velocity (``/joint_states`` keeps reporting it; commands already accepted but not yet in
effect are dropped), every command is refused and counted, and one ERROR line says why.

**Resume rule.** The stop ends with the first command that arrives when the command topic
has had at most one publisher for the last ``RESUME_QUIET_S`` (1 s), whose stamp is after the
last accepted one and whose every joint is within ``v_max`` times one ``/joint_states`` period
(plus ``ROUNDING_RAD``) of the held position; that command starts a new stream, checked as
above. So a sender resumes by streaming again from the position ``/joint_states`` reports
(a restarted ``safety_filter`` does: its command chain starts at the predicted state, the
held position once its predecessor's commands are τ old); a stream that moved on while it
was refused stays refused, a ``safety_filter`` that kept running through the stop included
(its chain moved on): restart it. A resume's step is thus never beyond the limits.

``/diagnostics`` (10 Hz, status ``robot_driver_sim``): OK while commands are accepted (or
none came yet), ERROR ``protective stop: <reason>`` during a stop; key-values ``state``
(``running`` / ``protective_stop``), ``command_publishers``, ``accepted_commands``,
``refused_commands``, ``protective_stops``, ``stop_reason``, ``last_stop_stamp`` (node clock,
s), ``resume_needs`` (what the resume still waits for).

A robot driver is where the robot's description comes from: the node also publishes the
URDF text on ``/robot_description`` (``std_msgs/String``, latched).
"""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.simulated_robot import DelayLineRobot
from cbf_safety.ros import interface
from cbf_safety.ros.conversions import (diagnostic_array, joint_arrays_or_warn, joint_state_msg,
                                        now_s, stamp_to_ns, stamp_to_s)
from cbf_safety.ros.interface import LATCHED_QOS, STATE_QOS
from cbf_safety.ros.node_parameters import NodeParameters
from cbf_safety.ros.robot_description import load_robot, urdf_text
from cbf_safety.ros.scheduling import realtime_or_warn
from cbf_safety.ros.spinning import CbfNode, spin_node

NODE = 'robot_driver_sim'
MAX_COMMAND_RATE_HZ = 2000.0
"""Fastest command stream the delay line holds (the largest ``rate`` a node accepts)."""
CHECK_PERIOD_S = 0.1
"""Period of the publisher-count check and of ``/diagnostics``, s (10 Hz)."""
MAX_CREDIT_S = 0.02
"""Most time the interval between two consecutive commands counts for the step check, s."""
ROUNDING_RAD = 1e-6
"""Rounding tolerance of a step, rad."""
RESUME_QUIET_S = 1.0
"""How long the command topic must have had at most one publisher before a stop can end, s."""


class StreamCheck:
    """Whether a command continues the accepted stream within the joints' velocity limits.

    Keeps the last accepted command. ROS-free.

    Args:
        v_max: Velocity limit per joint [rad/s], ``> 0`` (``inf``: not checked).
        names: Joint names, for the reasons.
    """

    def __init__(self, v_max: np.ndarray, names: list[str]) -> None:
        self.v_max = np.array(v_max, dtype=float)
        self.names = list(names)
        self.last: tuple[float, np.ndarray] | None = None

    def reset(self) -> None:
        """Forget the stream (the next command starts a new one)."""
        self.last = None

    def reason(self, stamp_s: float, q: np.ndarray) -> str | None:
        """Why ``(stamp_s, q)`` does not continue the stream, or None if it does.

        Always None for the first command of a stream (see :meth:`start_reason`).
        """
        if self.last is None:
            return None
        last_stamp, last_q = self.last
        if not stamp_s > last_stamp:
            return (f'command stamp {stamp_s:.6f} s is not after the previous accepted '
                    f'command\'s {last_stamp:.6f} s (stamps going backwards or repeated)')
        dt = stamp_s - last_stamp
        return self._step_reason(q - last_q, min(dt, MAX_CREDIT_S),
                                 f'from the command accepted {dt:.4f} s before')

    def start_reason(self, q_robot: np.ndarray, q: np.ndarray, period_s: float,
                     where: str) -> str | None:
        """Why ``q`` cannot start a stream from the robot at rest at ``q_robot``, or None."""
        return self._step_reason(q - q_robot, period_s,
                                 f'from {where} (one {period_s:.4g} s period)')

    def _step_reason(self, step: np.ndarray, credit_s: float, where: str) -> str | None:
        allowed = self.v_max * credit_s + ROUNDING_RAD
        excess = np.abs(step) / allowed
        j = int(np.argmax(excess))
        if excess[j] <= 1.0:
            return None
        return (f'{self.names[j]} commanded {abs(step[j]):.4f} rad {where}: its limit '
                f'{self.v_max[j]:.4g} rad/s allows {allowed[j]:.4f} rad')

    def accept(self, stamp_s: float, q: np.ndarray) -> None:
        """Take an accepted command as the stream's last."""
        self.last = (float(stamp_s), np.array(q, dtype=float))


class RobotDriverSimNode(CbfNode):
    """Delays the command stream by τ and reports it as ``/joint_states``; stops on faults."""

    def __init__(self) -> None:
        super().__init__(NODE)
        self.params = NodeParameters(self, NODE)
        robot = load_robot(self.params['robot_description'])
        self.joint_names = list(robot.joint_names)
        q0 = np.array(self.params['initial_positions'], dtype=float)
        if q0.shape != (robot.n,):
            raise ConfigError(f'initial_positions needs {robot.n} values (one per joint of '
                              f'{robot.source}), got {q0.shape[0]}')
        v_max = np.array(robot.velocity_limit, dtype=float)
        if not np.all(v_max > 0.0):  # NaN too
            bad = [n for n, v in zip(self.joint_names, v_max) if not v > 0.0]
            raise ConfigError(f'{robot.source}: joint(s) {", ".join(bad)} have no '
                              f'velocity limit > 0; the driver checks commands against them')
        self.delay = float(self.params['delay'])
        self.period = 1.0 / float(self.params['rate'])
        self.robot = DelayLineRobot(self.delay, q0, max_rate_hz=MAX_COMMAND_RATE_HZ)
        self.check = StreamCheck(v_max, self.joint_names)
        self.commands = 0
        self.refused = 0
        self.stops = 0
        self.publisher_count = 0
        self.held: np.ndarray | None = None  # the held position during a protective stop
        self.stop_reason = ''
        self.stop_stamp: float | None = None
        self.resume_needs = ''
        self.last_stamp = -math.inf  # of the last accepted command
        self.last_q = q0.copy()  # last reported position
        self.quiet_since: float | None = now_s(self)  # at most one publisher seen since
        self.state_pub = self.create_publisher(JointState, interface.JOINT_STATES, STATE_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, interface.DIAGNOSTICS,
                                                     STATE_QOS)
        self.description_pub = self.create_publisher(String, interface.ROBOT_DESCRIPTION,
                                                     LATCHED_QOS)
        self.description_pub.publish(String(data=urdf_text(self.params['robot_description'])))
        self.command_sub = self.create_subscription(JointState, interface.JOINT_COMMAND,
                                                    self._on_command, STATE_QOS)
        self.command_topic = self.command_sub.topic_name
        scheduling = realtime_or_warn(self, int(self.params['realtime_priority']))
        self.create_timer(self.period, self._publish_state)
        self.create_timer(CHECK_PERIOD_S, self._on_check)
        self.get_logger().info(f'{robot.n} joints, delay {self.robot.delay_s:g} s, '
                               f'{self.state_pub.topic_name} at {self.params["rate"]:g} Hz, '
                               'commands checked against the URDF velocity limits, '
                               f'scheduling {scheduling}')

    # ------------------------------------------------------------------ commands

    def _count_publishers(self, now: float) -> int:
        self.publisher_count = self.count_publishers(self.command_topic)
        if self.publisher_count > 1:
            self.quiet_since = None
        elif self.quiet_since is None:
            self.quiet_since = now
        return self.publisher_count

    def _on_command(self, msg: JointState) -> None:
        joints = joint_arrays_or_warn(self, msg, self.joint_names, self.command_topic)
        if joints is None:
            return
        q, v = joints
        now = now_s(self)
        stamp = stamp_to_s(msg.header.stamp) if stamp_to_ns(msg.header.stamp) else now
        publishers = self._count_publishers(now)
        if self.held is not None:
            self._refuse_or_resume(now, stamp, q, v if len(msg.velocity) else None)
            return
        if publishers > 1:
            reason = f'{publishers} publishers on {self.command_topic}'
        elif self.check.last is None:
            reason = self.check.start_reason(self.robot.state(now)[0], q, self.period,
                                             'the robot at rest')
            if reason is None and not stamp > self.last_stamp:
                reason = f'command stamp {stamp:.6f} s is not after the previous accepted one'
        else:
            reason = self.check.reason(stamp, q)
        if reason is None:
            reason = self._accept(stamp, q, v if len(msg.velocity) else None)
        if reason is not None:
            self._stop(now, reason)
            self.refused += 1

    def _accept(self, stamp: float, q: np.ndarray, v: np.ndarray | None) -> str | None:
        try:
            self.robot.command(stamp, q, v)
        except ValueError as err:
            return str(err)
        self.check.accept(stamp, q)
        self.last_stamp = stamp
        self.commands += 1
        return None

    def _stop(self, now: float, reason: str) -> None:
        try:
            held = self.robot.state(now)[0]
        except ValueError:
            held = self.last_q.copy()
        self.held = held
        self.stop_reason = reason
        self.stop_stamp = now
        self.stops += 1
        self.resume_needs = (f'at most one publisher on {self.command_topic} for '
                             f'{RESUME_QUIET_S:g} s')
        self.get_logger().error(
            f'protective stop: {reason}; holding [{", ".join(f"{x:.4f}" for x in held)}] rad '
            f'at rest; commands refused until {self.command_topic} has had at most one '
            f'publisher for {RESUME_QUIET_S:g} s and a command starts from the held position')
        self._publish_diagnostics(now)

    def _refuse_or_resume(self, now: float, stamp: float, q: np.ndarray,
                          v: np.ndarray | None) -> None:
        assert self.held is not None
        if self.quiet_since is None or now - self.quiet_since < RESUME_QUIET_S:
            need = (f'at most one publisher on {self.command_topic} for {RESUME_QUIET_S:g} s '
                    f'({self.publisher_count} now)')
        elif not stamp > self.last_stamp:
            need = (f'a command stamped after {self.last_stamp:.6f} s (got {stamp:.6f} s)')
        else:
            why = self.check.start_reason(self.held, q, self.period, 'the held position')
            need = '' if why is None else f'a command starting from the held position ({why})'
        if not need:
            robot = DelayLineRobot(self.delay, self.held, max_rate_hz=MAX_COMMAND_RATE_HZ)
            try:
                robot.command(stamp, q, v)
            except ValueError as err:
                need = f'a valid command ({err})'
        if need:
            self.refused += 1
            self.resume_needs = need
            self.log_throttled(5.0, 'warn', f'protective stop: {self.refused} command(s) refused; '
                                            f'resuming needs {need}')
            return
        self.robot = robot
        self.check.reset()
        self.check.accept(stamp, q)
        self.last_stamp = stamp
        self.commands += 1
        self.held = None
        self.resume_needs = ''
        self.get_logger().info(f'protective stop over ({self.stop_reason}): at most one '
                               f'publisher for {now - self.quiet_since:.2f} s, the command '
                               f'starts from the held position; following it again')
        self._publish_diagnostics(now)

    # ------------------------------------------------------------------ reports

    def _publish_state(self) -> None:
        now = now_s(self)
        if self.held is not None:
            self.state_pub.publish(joint_state_msg(now, self.joint_names, self.held,
                                                   np.zeros(self.held.shape)))
            return
        try:
            q, v = self.robot.state(now)
        except ValueError as err:
            self.log_throttled(5.0, 'error', str(err))
            return
        self.last_q = q
        self.state_pub.publish(joint_state_msg(now, self.joint_names, q, v))

    def _on_check(self) -> None:
        now = now_s(self)
        publishers = self._count_publishers(now)
        if self.held is None and publishers > 1:
            self._stop(now, f'{publishers} publishers on {self.command_topic}')
            return
        self._publish_diagnostics(now)

    def _publish_diagnostics(self, now: float) -> None:
        stopped = self.held is not None
        values = {
            'state': 'protective_stop' if stopped else 'running',
            'command_publishers': self.publisher_count,
            'accepted_commands': self.commands,
            'refused_commands': self.refused,
            'protective_stops': self.stops,
            'stop_reason': self.stop_reason,
            'last_stop_stamp': '' if self.stop_stamp is None else f'{self.stop_stamp:.6f}',
            'resume_needs': self.resume_needs if stopped else '',
        }
        if stopped:
            level, message = DiagnosticStatus.ERROR, f'protective stop: {self.stop_reason}'
        elif self.commands:
            level, message = DiagnosticStatus.OK, 'following the command stream'
        else:
            level, message = DiagnosticStatus.OK, 'waiting for commands'
        self.diagnostics_pub.publish(diagnostic_array(self, NODE, level, message, values))


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; exit status 2 on unusable parameters."""
    return spin_node(RobotDriverSimNode, NODE, args)


if __name__ == '__main__':
    raise SystemExit(main())
