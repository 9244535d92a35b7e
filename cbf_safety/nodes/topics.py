"""The pipeline's topic names, in one place.

The pipeline's own topics are relative names: in the root namespace they resolve to the
names in the comments (``'joint_command'`` is ``/joint_command``, ``'safety_filter/barrier'``
is ``/safety_filter/barrier``), and a node started with ``--ros-args -r __ns:=/arm1`` uses
``/arm1/joint_command`` etc., so two arms run side by side on one domain without remapping
every topic. Where a node checks a topic (e.g. counts its publishers) it uses the resolved
name of its own publisher or subscription (``topic_name``), which also follows ``-r`` remaps.

``/diagnostics`` (the diagnostic aggregator's convention) and ``/clock`` stay absolute. The
mocap inputs are the tracker's ``input_topics`` parameter, used as given; result bags keep
their absolute topic names.
"""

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
BARRIER = 'safety_filter/barrier'
"""/safety_filter/barrier: the filter's barrier values."""
MARKERS = 'safety_filter/markers'
"""/safety_filter/markers: the filter's RViz markers."""
TIMING = 'safety_filter/timing'
"""/safety_filter/timing: the mocap sample behind each command."""

DIAGNOSTICS = '/diagnostics'
"""Absolute: the diagnostic aggregator's convention, one topic for the whole system."""
CLOCK = '/clock'
"""Absolute: the ROS time source's topic."""
