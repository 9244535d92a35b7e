"""The filter's output for ros2_control: Float64MultiArray positions in the controller's order.

ros2_control's ``forward_position_controller`` takes streamed positions as
``std_msgs/Float64MultiArray`` on ``/forward_position_controller/commands``, the joints in
the order of its ``joints`` parameter. The filter sends the positions of every
``/joint_command`` there too, reordered by ``controller_joints``.
"""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from cbf_safety.experiment.closed_loop import ExperimentConfig
from support.fault_helpers import DEEP

NAMES = list(ExperimentConfig().robot().joint_names)
ORDER = [NAMES[i] for i in (5, 4, 3, 0, 1, 2)]  # any order a controller may list them in
RATE_HZ = 125.0


def test_every_command_reaches_the_controller_topic_in_its_joint_order(ros) -> None:
    """Same cycles, same positions, the controller's order, at the filter's rate."""
    processes, probe = ros
    commands = probe.record('/joint_command', JointState, DEEP)
    controller = probe.record('/forward_position_controller/commands', Float64MultiArray,
                              DEEP)
    processes.start('robot_driver_sim')
    processes.start('delay_predictor')
    joints = ', '.join(ORDER)
    processes.start('safety_filter', f'controller_joints:=[{joints}]')
    # No obstacle data: the filter brakes (stale) and still commands every cycle.
    assert probe.spin_until(lambda: len(controller) > 300, 30.0), processes.log('safety_filter')
    probe.spin_for(0.5)  # the last pairs arrive
    n = min(len(commands), len(controller))
    assert n > 300 and abs(len(commands) - len(controller)) <= 2
    index = [NAMES.index(name) for name in ORDER]
    sent = np.array([list(msg.position) for _, msg in commands[:n]])
    got = np.array([list(msg.data) for _, msg in controller[:n]])
    assert got.shape == (n, 6)
    np.testing.assert_array_equal(got, sent[:, index])
    assert not np.array_equal(got, sent)  # the order did change something
    arrivals = np.array([t for t, _ in controller[:n]])
    period = float(np.median(np.diff(arrivals)))
    assert abs(period - 1.0 / RATE_HZ) < 0.3 / RATE_HZ, period
    assert probe.node.count_publishers('/forward_position_controller/commands') == 1
