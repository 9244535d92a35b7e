"""What the cbf_safety nodes share: parameter declaration, QoS, message conversions, main().

The nodes are thin: each converts messages to numpy arrays and seconds here, hands them to
the same core classes the offline replay (:func:`cbf_safety.core.closed_loop.run_closed_loop`)
steps, and converts the answer back. Times are float seconds of the node clock (ROS time,
so ``use_sim_time`` is honoured) and of the header stamps.

Quality of service, chosen per data flow:

- **Motion-capture input** (``/vicon/...``, ``geometry_msgs/TransformStamped``):
  ``SENSOR_DATA``, best effort, keep last 5. A 100 Hz position that arrives late is worth
  less than the next one; retransmissions would only add delay. A best-effort subscription
  also matches a reliable publisher (vicon_bridge's default, ``bag_player``).
- **States and commands** (``/joint_command``, ``/joint_states``, ``/obstacle/state``,
  ``/predicted/*``, ``/nominal/accel``): ``RELIABLE``, volatile, keep last 10. Every command
  must reach the robot driver and every state the predictor; keep-last bounds the queue so
  a slow reader drops old samples instead of growing latency without limit.
- **Monitoring** (``/diagnostics``, ``/safety_filter/barrier``, ``/safety_filter/markers``):
  ``RELIABLE``, volatile, keep last 10, so a recorder gets every value.
- **Robot description** (``/robot_description``, ``std_msgs/String``): ``RELIABLE``,
  ``TRANSIENT_LOCAL``, keep last 1 ("latched"): a node or recorder that starts later still
  receives the URDF once.
- **Clock** (``/clock`` from ``bag_player``): ``RELIABLE``, keep last 1, as ``ros2 bag play``
  publishes it.

Under Fast DDS the nodes send over UDPv4 only, never shared memory, so that a reader that
dies does not stall a writer (:func:`udp_transport`).
"""

from __future__ import annotations

import array
import contextlib
import importlib
import os
import signal
import sys
import tempfile
from typing import Any, Callable, Iterator

import numpy as np
import rclpy
import yaml
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Transform, Twist
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from cbf_safety.core.errors import CbfSafetyError, ConfigError
from cbf_safety.core.obstacle_states import ObstacleStates
from cbf_safety.core.robot_model import ControlPoint, RobotModel, bundled_urdf_path
from cbf_safety.parameters import ParameterSpec, specs_for, tightened

MOCAP_QOS: QoSProfile = qos_profile_sensor_data
"""Motion-capture input: best effort, keep last 5 (see the module docstring)."""

STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
"""States, commands and monitoring: reliable, volatile, keep last 10."""

LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""/robot_description: reliable, transient local, keep last 1 (latched)."""

CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
"""/clock: reliable, keep last 1."""

WORLD_FRAME = 'world'
"""Frame of every position the nodes exchange."""

EXIT_BAD_INPUT = 2
"""Exit status of a node whose parameters or files are unusable (INTERFACES.md)."""


# --------------------------------------------------------------------------- parameters


def plain_value(value: Any) -> Any:
    """Return a parameter value as plain Python (lists for ROS arrays)."""
    if isinstance(value, (array.array, np.ndarray, tuple)):
        return [v.item() if isinstance(v, np.generic) else v for v in value]
    return value


def parameter_descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """Build the ROS descriptor of one parameter of the table.

    Scalars get a ``FloatingPointRange`` or ``IntegerRange`` (which rclpy enforces, also for
    overrides at start); arrays carry their per-element bounds in ``additional_constraints``
    (ROS ranges apply to scalars only). A strict lower bound is noted there too: ROS ranges
    are inclusive, so the node's on-set check refuses the bound itself.
    """
    descriptor = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    kind = type(spec.default)
    bounded = spec.low is not None or spec.high is not None
    low = spec.low if spec.low is not None else -sys.float_info.max
    high = spec.high if spec.high is not None else sys.float_info.max
    if bounded and kind is float:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(low), to_value=float(high), step=0.0)]
    elif bounded and kind is int:
        descriptor.integer_range = [IntegerRange(
            from_value=int(max(low, -2 ** 63)), to_value=int(min(high, 2 ** 63 - 1)), step=1)]
    notes = []
    if bounded:
        lower = '>' if spec.low_exclusive else '>='
        what = 'each value' if kind is list else 'value'
        if spec.low is not None:
            notes.append(f'{what} {lower} {spec.low:g}')
        if spec.high is not None:
            notes.append(f'{what} <= {spec.high:g}')
    if kind is float or kind is list and spec.default and isinstance(spec.default[0], float):
        notes.append('finite')
    if spec.read_only:
        notes.append('read-only (set at start)')
    descriptor.additional_constraints = ', '.join(notes)
    return descriptor


def command_line_values(arguments: list[str], node_name: str) -> dict[str, Any]:
    """Return the ``-p [node:]name:=value`` rules of ``arguments`` that apply to a node.

    Values are parsed as YAML, as rcl parses them. Only rules inside ``--ros-args`` (up to
    ``--``) count; a rule without a node prefix applies to every node.
    """
    values: dict[str, Any] = {}
    inside, expect_rule = False, False
    for token in arguments:
        if expect_rule:
            expect_rule = False
            target, _, text = token.partition(':=')
            node, _, name = target.rpartition(':')
            if name and (not node or node.lstrip('/') == node_name):
                try:
                    values[name] = yaml.safe_load(text)
                except yaml.YAMLError:
                    values[name] = text
        elif token == '--ros-args':
            inside = True
        elif token == '--':
            inside = False
        elif inside and token in ('-p', '--param'):
            expect_rule = True
    return values


COMMAND_LINE: list[str] = sys.argv
"""The arguments the node process was started with (set by :func:`spin_node`)."""

Validator = Callable[[dict[str, Any], set[str]], 'str | None']
Applier = Callable[[dict[str, Any], set[str]], None]


class NodeParameters:
    """A node's parameters from :mod:`cbf_safety.parameters`, declared, checked and applied.

    Every parameter of ``specs_for(table)`` is declared with a descriptor built by
    :func:`parameter_descriptor`. Each change (at start from overrides and parameter files,
    and at run time through the parameter services) is checked in the on-set callback with
    ``spec.check``; a run-time change is then checked by :attr:`validator`
    ``(values, changed) -> reason or None`` (for checks that need several values or the
    core's own validation). A refusal returns its reason and keeps the old value. Accepted
    run-time changes reach the function given to :meth:`on_change` in the post-set callback.
    Checks across values at start are the node's: it builds its core configuration from
    :attr:`values`, which raises :class:`ConfigError`.

    A ``-p`` value on the command line is checked too before anything is declared: rcl
    silently drops one whose type differs from the parameter file's value for the same
    name (``-p a_max:=fast`` would run with the file's a_max), so such a value is refused
    here instead of ignored.

    Raises:
        ConfigError: At construction, when a start value is refused (one line, naming it).
    """

    def __init__(self, node: Node, table: str, arguments: list[str] | None = None) -> None:
        self._specs = {spec.name: spec for spec in specs_for(table)}
        self.validator: Validator | None = None
        self._apply: Applier | None = None
        self._refusal: str | None = None
        self.values: dict[str, Any] = {}
        given = command_line_values(COMMAND_LINE if arguments is None else arguments,
                                    node.get_name())
        for name, value in given.items():
            spec = self._specs.get(name)
            reason = spec.check(value) if spec is not None else None
            if reason:
                raise ConfigError(f'parameter refused: {reason} (-p {name}:=...)')
        node.add_on_set_parameters_callback(self._on_set)
        try:
            declared = node.declare_parameters('', [
                (spec.name, spec.default, parameter_descriptor(spec))
                for spec in self._specs.values()])
        except ParameterException as err:
            reason = self._refusal or ' '.join(str(err).split())
            raise ConfigError(f'parameter refused: {reason}') from None
        self.values = {p.name: plain_value(p.value) for p in declared}
        self.start = dict(self.values)
        """The start values (``tighten_only`` limits may not rise above them)."""
        node.add_post_set_parameters_callback(self._on_post_set)

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def on_change(self, apply: Applier) -> None:
        """Register the function that applies accepted run-time changes."""
        self._apply = apply

    def _on_set(self, parameters: list[Parameter]) -> SetParametersResult:
        candidate = dict(self.values)
        changed = set()
        for parameter in parameters:
            spec = self._specs.get(parameter.name)
            if spec is None:
                continue
            value = plain_value(parameter.value)
            reason = spec.check(value)
            if not reason and self.values:  # at run time: safety limits only go down
                reason = tightened(spec, self.start[spec.name], value)
            if reason:
                self._refusal = reason
                return SetParametersResult(successful=False, reason=reason)
            candidate[parameter.name] = value
            changed.add(parameter.name)
        if self.values and changed and self.validator is not None:
            reason = self.validator(candidate, changed)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _on_post_set(self, parameters: list[Parameter]) -> None:
        changed = {p.name for p in parameters if p.name in self._specs}
        for parameter in parameters:
            if parameter.name in changed:
                self.values[parameter.name] = plain_value(parameter.value)
        if changed and self._apply is not None:
            self._apply(dict(self.values), changed)


def validated(build: Callable[[dict[str, Any]], Any]) -> Validator:
    """Turn a builder that raises ConfigError/ValueError into an on-set validator."""
    def validate(values: dict[str, Any], _changed: set[str]) -> str | None:
        try:
            build(values)
        except (CbfSafetyError, ValueError) as err:
            return one_line(err)
        return None
    return validate


def load_robot(robot_description: str, control_points: list[str] | None = None,
               radii: list[float] | None = None, task_frame: str | None = None) -> RobotModel:
    """Load the robot model: the URDF path of ``robot_description`` or the bundled arm.

    Raises:
        ConfigError: control_points and radii differ in length.
        ModelLoadError: The URDF does not load or a frame is unknown.
    """
    names = list(control_points or [])
    sizes = list(radii or [0.0] * len(names))
    if len(names) != len(sizes):
        raise ConfigError(f'control_points ({len(names)}) and control_point_radii '
                          f'({len(sizes)}) must have the same length')
    points = [ControlPoint(name, name, np.zeros(3), float(r)) for name, r in zip(names, sizes)]
    path = robot_description or bundled_urdf_path('fanuc_cr15ia_like')
    with _library_stderr() as printed:
        model = RobotModel(path, points, task_frame)
    if printed:  # a model that loads: keep what the URDF parser said (warnings)
        sys.stderr.write(printed[0])
    return model


@contextlib.contextmanager
def _library_stderr() -> Iterator[list[str]]:
    """Capture what C++ libraries print on file descriptor 2 (urdfdom's parse errors).

    A URDF that does not load makes urdfdom print its own lines before Pinocchio raises;
    the node's one FATAL line says the same, so on an exception the capture is dropped.
    Otherwise the captured text is in the yielded list.
    """
    printed: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as capture:
        os.dup2(capture.fileno(), 2)
        try:
            yield printed
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            capture.seek(0)
            text = capture.read().decode(errors='replace')
            if text:
                printed.append(text)


def urdf_text(robot_description: str) -> str:
    """Return the URDF text of ``robot_description``: URDF text, a path, or '' (bundled)."""
    if robot_description.lstrip().startswith('<'):
        return robot_description
    path = robot_description or bundled_urdf_path('fanuc_cr15ia_like')
    with open(path, encoding='utf-8') as handle:
        return handle.read()


# --------------------------------------------------------------------------- conversions


def stamp_to_s(stamp: TimeMsg) -> float:
    """Return a ``builtin_interfaces/Time`` as seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_to_ns(stamp: TimeMsg) -> int:
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(ns: int) -> TimeMsg:
    """Return integer nanoseconds as a ``builtin_interfaces/Time``."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return TimeMsg(sec=sec, nanosec=nanosec)


def s_to_stamp(seconds: float) -> TimeMsg:
    """Return seconds as a ``builtin_interfaces/Time`` (rounded to the nanosecond)."""
    return ns_to_stamp(round(seconds * 1e9))


def now_s(node: Node) -> float:
    """Return the node clock's time in seconds (sim time when ``use_sim_time``)."""
    return node.get_clock().now().nanoseconds * 1e-9


def joint_state_msg(stamp_s: float, names: list[str], q: np.ndarray,
                    v: np.ndarray) -> JointState:
    """Build a JointState (positions rad, velocities rad/s) in the given joint order."""
    msg = JointState()
    msg.header.stamp = s_to_stamp(stamp_s)
    msg.name = list(names)
    msg.position = [float(x) for x in q]
    msg.velocity = [float(x) for x in v]
    return msg


class CbfNode(Node):
    """A Node whose publishers have no default QoS-event handlers.

    rclpy gives every publisher handlers for incompatible-QoS and incompatible-type events,
    and its executor adds each to the wait set it rebuilds on every spin: measured here, 5
    publishers, 4 subscriptions and a 500 Hz timer took 544 µs of CPU per tick with them,
    376 µs without; in the live pipeline the filter's CPU per command went from 3.2 to 2.3 ms.
    A subscriber that asks for an incompatible QoS still gets its own warning from its side;
    the subscriptions here keep theirs (a user's publisher, e.g. a robot driver's
    best-effort ``/joint_states``, may be the incompatible one; dropping theirs measured no
    gain).
    """

    def create_publisher(self, *args: Any, event_callbacks: Any = None, **kwargs: Any) -> Any:
        """Create a publisher (``Node.create_publisher``) without default event handlers."""
        if event_callbacks is None:
            event_callbacks = PublisherEventCallbacks(use_default_callbacks=False)
        return super().create_publisher(*args, event_callbacks=event_callbacks, **kwargs)


def joint_arrays(msg: JointState, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Return (q, v) of a JointState in the order of ``names`` (the URDF's).

    A message without names is taken to be in URDF order; a missing velocity is zero.

    Raises:
        ValueError: A joint is missing, the sizes do not match, or a value is not finite.
    """
    n = len(names)
    position = np.asarray(msg.position, dtype=float)
    velocity = np.asarray(msg.velocity, dtype=float) if len(msg.velocity) else np.zeros(
        position.shape)
    if velocity.shape != position.shape:
        raise ValueError(f'{len(msg.velocity)} velocities for {len(msg.position)} positions')
    if len(msg.name):
        if len(msg.name) != position.shape[0]:
            raise ValueError(f'{len(msg.name)} names for {position.shape[0]} positions')
        index = {name: i for i, name in enumerate(msg.name)}
        missing = [name for name in names if name not in index]
        if missing:
            raise ValueError(f'joint(s) {", ".join(missing)} missing')
        order = [index[name] for name in names]
        position, velocity = position[order], velocity[order]
    elif position.shape != (n,):
        raise ValueError(f'expected {n} positions, got {position.shape[0]}')
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
        raise ValueError('non-finite joint value')
    return position, velocity


def joint_arrays_or_warn(node: Node, msg: JointState, names: list[str], topic: str
                         ) -> tuple[np.ndarray, np.ndarray] | None:
    """Return :func:`joint_arrays` of ``msg``, or None after a throttled warning naming why."""
    try:
        return joint_arrays(msg, names)
    except ValueError as err:
        node.get_logger().warn(f'{topic} ignored: {err}', throttle_duration_sec=5.0)
        return None


def obstacle_state_msg(states: ObstacleStates) -> MultiDOFJointTrajectory:
    """Build the ``/obstacle/state`` message: one point, obstacle k in slot k."""
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = s_to_stamp(states.stamp_s)
    msg.header.frame_id = WORLD_FRAME
    msg.joint_names = list(states.names)
    point = MultiDOFJointTrajectoryPoint()
    for p, v, a in zip(states.positions, states.velocities, states.accelerations):
        transform = Transform()
        transform.translation.x, transform.translation.y, transform.translation.z = (
            float(p[0]), float(p[1]), float(p[2]))
        transform.rotation.w = 1.0
        twist = Twist()
        twist.linear.x, twist.linear.y, twist.linear.z = float(v[0]), float(v[1]), float(v[2])
        accel = Twist()
        accel.linear.x, accel.linear.y, accel.linear.z = float(a[0]), float(a[1]), float(a[2])
        point.transforms.append(transform)
        point.velocities.append(twist)
        point.accelerations.append(accel)
    msg.points = [point]
    return msg


def obstacle_states(msg: MultiDOFJointTrajectory) -> ObstacleStates:
    """Read an ``/obstacle/state`` message (missing velocities/accelerations are zero).

    Raises:
        ValueError: No point, sizes that do not match, or a non-finite value.
    """
    if not msg.points:
        raise ValueError('obstacle state without a point')
    point = msg.points[0]
    k = len(point.transforms)
    if len(msg.joint_names) != k:
        raise ValueError(f'{len(msg.joint_names)} names for {k} obstacle transforms')
    if msg.header.frame_id not in ('', WORLD_FRAME):
        raise ValueError(f'obstacle frame {msg.header.frame_id!r} is not {WORLD_FRAME!r}')
    positions = np.array([[t.translation.x, t.translation.y, t.translation.z]
                          for t in point.transforms], dtype=float).reshape(k, 3)
    velocities = np.zeros((k, 3))
    accelerations = np.zeros((k, 3))
    for i, twist in enumerate(point.velocities[:k]):
        velocities[i] = (twist.linear.x, twist.linear.y, twist.linear.z)
    for i, twist in enumerate(point.accelerations[:k]):
        accelerations[i] = (twist.linear.x, twist.linear.y, twist.linear.z)
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(velocities))
            and np.all(np.isfinite(accelerations))):
        raise ValueError('non-finite obstacle state')
    return ObstacleStates(stamp_to_s(msg.header.stamp), list(msg.joint_names), positions,
                          velocities, accelerations)


def status_name(node: Node, name: str) -> str:
    """Return the /diagnostics status name of a node: ``name``, or ``arm1/name`` in /arm1.

    /diagnostics stays one absolute topic for all arms, so a namespaced node's status says
    whose it is; in the root namespace it is ``name`` as always.
    """
    namespace = node.get_namespace().strip('/')
    return f'{namespace}/{name}' if namespace else name


def diagnostic_status(name: str, level: bytes, message: str,
                      values: dict[str, Any]) -> DiagnosticStatus:
    """Build a DiagnosticStatus with key-values (floats printed with 6 significant digits)."""
    status = DiagnosticStatus(level=level, name=name, message=message, hardware_id=name)
    for key, value in values.items():
        text = f'{value:.6g}' if isinstance(value, float) else str(value)
        status.values.append(KeyValue(key=key, value=text))
    return status


def message_class(msgtype: str) -> Any:
    """Return the rclpy message class of ``pkg/msg/Type``, or None when it is not installed."""
    package, _, name = msgtype.rpartition('/')
    try:
        return getattr(importlib.import_module(package.replace('/', '.')), name)
    except (ImportError, AttributeError, ValueError):
        return None


def one_line(err: BaseException) -> str:
    """Return an exception's message on one line (its type name if it has none)."""
    text = ' '.join(str(err).split())
    return text or type(err).__name__


# --------------------------------------------------------------------------- main()


#: Longest wait of a node's executor before it looks at its shutdown flag, s.
SPIN_WAKE_S = 0.1


FASTDDS_RMWS = ('rmw_fastrtps_cpp', 'rmw_fastrtps_dynamic_cpp')
"""The RMW implementations that are Fast DDS (Jazzy's default, used when none is set)."""

LOCALHOST_UDP_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>cbf_safety_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="cbf_safety_localhost_udp" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports><transport_id>cbf_safety_loopback</transport_id></userTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""
"""Fast DDS participant profile: ``LOCALHOST`` discovery (unicast to 127.0.0.1, no
multicast, up to 32 participants) over UDPv4 on the loopback interface, no shared memory."""


@contextlib.contextmanager
def udp_transport() -> Iterator[None]:
    """Keep the node's Fast DDS participant off the shared-memory transport (a context).

    Fast DDS 2.14 (Jazzy) sends to a reader in another process on the same host through
    shared memory, into a port guarded by a mutex in the shared segment. A reader process
    killed while it holds that mutex (SIGKILL, a crash) leaves it locked, and a writer
    sending there waits in ``publish()`` for the 1 s lock timeout Fast DDS builds Boost with
    (``BOOST_INTERPROCESS_TIMEOUT_WHEN_LOCKING_DURATION_MS``), holding its writer for every
    other reader too, and again for the next sample. Measured with ``robot_driver_sim``
    SIGKILLed while commands flow: after 5 of 60 kills the safety filter's
    ``/joint_command`` publish blocked 1.0 s (once 1.0 s, then 2.0 s more), its main thread
    in ``SharedMemManager::Port::try_push`` > ``interprocess_mutex::lock`` (py-spy); with
    UDPv4 only, after none of 80. A 2-node rclpy publisher (1 kHz): 2 of 30 subscriber
    kills, none over UDP, which costs 0.08 ms a hop (median 0.64 to 0.72 ms at 125 Hz).

    So, before ``rclpy.init`` and until the node (and its participant) exists: under
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (or ``ROS_LOCALHOST_ONLY=1``), for which
    rmw_fastrtps adds the shared-memory transport itself, the same discovery comes from
    :data:`LOCALHOST_UDP_PROFILE` (a temporary file, ``FASTRTPS_DEFAULT_PROFILES_FILE``)
    and the range is set to ``SYSTEM_DEFAULT`` so that rmw_fastrtps takes the profile;
    otherwise ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``. Nothing changes under another RMW,
    with a Fast DDS profile file of one's own, with ``FASTDDS_BUILTIN_TRANSPORTS`` already
    set (``DEFAULT`` brings shared memory back) or with ``ROS_STATIC_PEERS`` (LOCALHOST).
    """
    env = os.environ
    profile: str | None = None
    if (env.get('RMW_IMPLEMENTATION') or FASTDDS_RMWS[0]) in FASTDDS_RMWS and not any(
            env.get(name) for name in ('FASTRTPS_DEFAULT_PROFILES_FILE',
                                       'FASTDDS_DEFAULT_PROFILES_FILE',
                                       'FASTDDS_BUILTIN_TRANSPORTS')):
        localhost = (env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST'
                     or not env.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
                     and env.get('ROS_LOCALHOST_ONLY') == '1')
        if not localhost:
            env['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'
        elif not env.get('ROS_STATIC_PEERS'):
            with tempfile.NamedTemporaryFile('w', prefix='cbf_safety_fastdds_', suffix='.xml',
                                             delete=False) as handle:
                handle.write(LOCALHOST_UDP_PROFILE)
            profile = handle.name
            env['FASTRTPS_DEFAULT_PROFILES_FILE'] = profile
            env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
            env.pop('ROS_LOCALHOST_ONLY', None)
    try:
        yield
    finally:
        if profile is not None:  # read when the participant was made
            with contextlib.suppress(OSError):
                os.remove(profile)


class ShutdownRequest:
    """Notes SIGINT/SIGTERM without interrupting a callback; install before ``rclpy.init``.

    rclpy's own signal handler shuts the context down (``rclpy.spin`` then raises
    ``ExternalShutdownException`` between callbacks) and calls the handler that was there
    before it. With Python's default SIGINT handler that is a ``KeyboardInterrupt`` raised
    wherever the interpreter happens to be, e.g. halfway through writing a bag. The handler
    installed here only records that a shutdown was asked for, so a callback that raced
    with the shutdown (its publish finds the context gone) can be told apart from a failure.
    """

    def __init__(self) -> None:
        self.requested = False

    @classmethod
    def install(cls) -> 'ShutdownRequest':
        """Install the handler for SIGINT and SIGTERM (main thread, before rclpy.init)."""
        request = cls()

        def note(_signum: int, _frame: Any) -> None:
            request.requested = True

        signal.signal(signal.SIGINT, note)
        signal.signal(signal.SIGTERM, note)
        return request


def create_node(factory: Callable[[], Node], name: str) -> Node | None:
    """Build a node; on a start-up problem log one line and return None (no traceback).

    A start-up problem is a refused parameter, a URDF that does not load, an unknown frame,
    an unreadable bag: :class:`CbfSafetyError` or ``ValueError`` raised while constructing.
    """
    try:
        return factory()
    except (CbfSafetyError, ValueError) as err:
        rclpy.logging.get_logger(name).fatal(one_line(err))
        return None


def spin_node(node_class: type, name: str, args: list[str] | None = None) -> int:
    """Run a node the Jazzy way until SIGINT/SIGTERM and return the process exit status.

    ``rclpy.init``, build the node (a bad parameter at start: one FATAL line, exit 2),
    ``rclpy.spin``, and always ``destroy_node`` and ``try_shutdown``. A callback cut short by
    the shutdown it raced with is not an error; a node that sets ``failure`` exits with its
    ``failure_status`` (default 1). A SIGINT/SIGTERM that arrives while the node is being
    built ends it there, exit 0: before ``rclpy.init`` rclpy would not see it (the node
    would spin until SIGKILLed), after it the set-up fails on a context that is gone.
    """
    global COMMAND_LINE
    COMMAND_LINE = list(sys.argv if args is None else args)
    shutdown = ShutdownRequest.install()
    with udp_transport():
        rclpy.init(args=args)
        try:
            node = create_node(node_class, name)
        except Exception:
            if not shutdown.requested:
                raise
            node = None  # stopped while starting: its context went away under the set-up
    if shutdown.requested:  # SIGINT/SIGTERM while starting (before rclpy could act on it)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        return 0
    if node is None:
        rclpy.try_shutdown()
        return EXIT_BAD_INPUT
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        # rclpy.spin() waits until rclpy's signal handler wakes it, which was lost in about
        # 1 of 10 SIGINTs here (the node then idled until SIGKILL): waits of at most
        # SPIN_WAKE_S let the flag set by ShutdownRequest end the loop regardless.
        while node.context.ok() and not shutdown.requested:
            executor.spin_once(timeout_sec=SPIN_WAKE_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if not shutdown.requested and node.context.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return int(getattr(node, 'failure_status', 1)) if getattr(node, 'failure', False) else 0
