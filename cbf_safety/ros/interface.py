"""The pipeline's ROS interface in one place: topic names, message types, QoS, parameters.

docs/INTERFACES.md is the document of this module (a test checks that they agree).

**Names.** The pipeline's own topics are relative names: in the root namespace they resolve
to the names in the comments (``'joint_command'`` is ``/joint_command``,
``'safety_filter/barrier'`` is ``/safety_filter/barrier``), and a node started with
``--ros-args -r __ns:=/arm1`` uses ``/arm1/joint_command`` etc., so two arms run side by side
on one domain without remapping every topic. Where a node checks a topic (e.g. counts its
publishers) it uses the resolved name of its own publisher or subscription (``topic_name``),
which also follows ``-r`` remaps. ``/diagnostics`` (the diagnostic aggregator's convention)
and ``/clock`` stay absolute. The mocap inputs are the tracker's ``input_topics`` parameter,
used as given; result bags keep their absolute topic names.

**Quality of service**, chosen per data flow:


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

**Parameters** are declared from the table of :mod:`cbf_safety.experiment.parameters`
(``PARAMETERS``, re-exported here), which the offline replay reads from the same file.
"""

from __future__ import annotations

from dataclasses import dataclass

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

from cbf_safety.experiment.parameters import (CONTROLLER_TOPIC, NODES, PARAMETERS,
                                              SHARED_PARAMETERS, specs_for)

__all__ = ['JOINT_COMMAND', 'JOINT_STATES', 'ROBOT_DESCRIPTION', 'OBSTACLE_STATE',
           'PREDICTED_JOINT_STATES', 'PREDICTED_OBSTACLE_STATE', 'NOMINAL_ACCEL', 'BARRIER',
           'MARKERS', 'TIMING', 'SPEED_SCALE', 'DIAGNOSTICS', 'CLOCK', 'MOCAP_QOS', 'STATE_QOS',
           'LATCHED_QOS', 'CLOCK_QOS', 'WORLD_FRAME', 'EXIT_BAD_INPUT', 'Topic', 'TOPICS',
           'NODES', 'PARAMETERS', 'SHARED_PARAMETERS', 'specs_for']

# --------------------------------------------------------------------------- names

JOINT_COMMAND = 'joint_command'
"""/joint_command: the filter's position commands to the driver."""
JOINT_STATES = 'joint_states'
"""/joint_states: the driver's measured robot."""
ROBOT_DESCRIPTION = 'robot_description'
"""/robot_description: the driver's URDF (latched)."""
OBSTACLE_STATE = 'obstacle/state'
"""/obstacle/state: the tracker's estimates."""
PREDICTED_JOINT_STATES = 'predicted/joint_states'
"""/predicted/joint_states: the robot at t + tau."""
PREDICTED_OBSTACLE_STATE = 'predicted/obstacle_state'
"""/predicted/obstacle_state: the obstacles at t + tau."""
NOMINAL_ACCEL = 'nominal/accel'
"""/nominal/accel: the line task's Cartesian acceleration."""
NOMINAL_JOINT_TRAJECTORY = 'nominal/joint_trajectory'
"""/nominal/joint_trajectory: a streamed joint target (MoveIt Servo's JointTrajectory)."""
NOMINAL_JOINT_POSITIONS = 'nominal/joint_positions'
"""/nominal/joint_positions: a streamed joint target (MoveIt Servo's Float64MultiArray)."""
BARRIER = 'safety_filter/barrier'
"""/safety_filter/barrier: the filter's barrier values."""
MARKERS = 'safety_filter/markers'
"""/safety_filter/markers: the filter's RViz markers."""
TIMING = 'safety_filter/timing'
"""/safety_filter/timing: the mocap sample behind each command."""
SPEED_SCALE = 'safety_filter/speed_scale'
"""/safety_filter/speed_scale: SSM's speed override s in [0, 1] (``method: ssm`` only)."""
SPEED_SCALE_TIMEOUT_S = 0.25
"""The line task stops when the newest speed scale is older than this (s); see
``nominal_trajectory``."""
CONTROLLER_COMMANDS = CONTROLLER_TOPIC
"""/forward_position_controller/commands: the commands for ros2_control (the default of the
filter's ``controller_topic`` parameter)."""

DIAGNOSTICS = '/diagnostics'
"""Absolute: the diagnostic aggregator's convention, one topic for the whole system."""
CLOCK = '/clock'
"""Absolute: the ROS time source's topic."""


# --------------------------------------------------------------------------- QoS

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
"""Exit status of a node whose parameters or files are unusable (docs/INTERFACES.md)."""


# --------------------------------------------------------------------------- the table


@dataclass(frozen=True)
class Topic:
    """One topic of the pipeline: its name, message type, QoS and who talks on it.

    Attributes:
        name: the name as the nodes use it (relative unless it starts with ``/``).
        msgtype: the ROS message type, ``pkg/msg/Type``.
        qos: the name of the profile above (``STATE_QOS``, ...).
        publishers: the nodes that publish it.
        subscribers: the nodes that subscribe to it.
        parameter: the parameter that names it, where one does (the name is its default).
    """

    name: str
    msgtype: str
    qos: str
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    parameter: str = ''


TOPICS: tuple[Topic, ...] = (
    Topic(JOINT_COMMAND, 'sensor_msgs/msg/JointState', 'STATE_QOS', ('safety_filter',),
          ('robot_driver_sim', 'delay_predictor')),
    Topic(JOINT_STATES, 'sensor_msgs/msg/JointState', 'STATE_QOS', ('robot_driver_sim',),
          ('delay_predictor', 'safety_filter')),
    Topic(ROBOT_DESCRIPTION, 'std_msgs/msg/String', 'LATCHED_QOS', ('robot_driver_sim',), ()),
    Topic(OBSTACLE_STATE, 'trajectory_msgs/msg/MultiDOFJointTrajectory', 'STATE_QOS',
          ('obstacle_tracker',), ('delay_predictor', 'safety_filter')),
    Topic(PREDICTED_JOINT_STATES, 'sensor_msgs/msg/JointState', 'STATE_QOS',
          ('delay_predictor',), ('nominal_trajectory', 'safety_filter')),
    Topic(PREDICTED_OBSTACLE_STATE, 'trajectory_msgs/msg/MultiDOFJointTrajectory', 'STATE_QOS',
          ('delay_predictor',), ('safety_filter',)),
    Topic(NOMINAL_ACCEL, 'geometry_msgs/msg/AccelStamped', 'STATE_QOS', ('nominal_trajectory',),
          ('safety_filter',)),
    Topic(NOMINAL_JOINT_TRAJECTORY, 'trajectory_msgs/msg/JointTrajectory', 'STATE_QOS', (),
          ('safety_filter',)),
    Topic(NOMINAL_JOINT_POSITIONS, 'std_msgs/msg/Float64MultiArray', 'STATE_QOS', (),
          ('safety_filter',)),
    Topic(BARRIER, 'std_msgs/msg/Float64MultiArray', 'STATE_QOS', ('safety_filter',), ()),
    Topic(MARKERS, 'visualization_msgs/msg/MarkerArray', 'STATE_QOS', ('safety_filter',), ()),
    Topic(TIMING, 'sensor_msgs/msg/TimeReference', 'STATE_QOS', ('safety_filter',), ()),
    Topic(SPEED_SCALE, 'std_msgs/msg/Float64', 'STATE_QOS', ('safety_filter',),
          ('nominal_trajectory',)),
    Topic(CONTROLLER_COMMANDS, 'std_msgs/msg/Float64MultiArray', 'STATE_QOS',
          ('safety_filter',), (), parameter='controller_topic'),
    Topic(DIAGNOSTICS, 'diagnostic_msgs/msg/DiagnosticArray', 'STATE_QOS',
          ('obstacle_tracker', 'safety_filter', 'robot_driver_sim'), ()),
    Topic(CLOCK, 'rosgraph_msgs/msg/Clock', 'CLOCK_QOS', ('bag_player',), ()),
)
"""The pipeline's topics (the mocap inputs are the tracker's ``input_topics``, MOCAP_QOS)."""
