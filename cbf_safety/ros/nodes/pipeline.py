"""``pipeline``: the nodes of the hot path in one process, on one executor.

Composition, the rclpy way: ``obstacle_tracker``, ``delay_predictor``,
``nominal_trajectory``, ``safety_filter`` and (unless ``--no-driver``) ``robot_driver_sim``,
the same node classes as their own executables, built in one process and spun on one
executor (:func:`cbf_safety.ros.spinning.spin_nodes`). Each keeps its name, parameters,
topics and services: ``--params-file`` sections and ``-p node:name:=value`` rules reach
each node by its name, ``-r __ns:=/arm1`` moves them all, and ``ros2 param`` talks to each.
What the process saves is the per-process cost: one DDS participant, one Python
interpreter, one executor waking for all of them.

    pipeline --ros-args --params-file config/experiment.yaml
    pipeline --no-driver --ros-args ...   # a real robot's driver runs elsewhere
"""

from __future__ import annotations

import sys

from cbf_safety.ros.nodes import (delay_predictor, nominal_trajectory, obstacle_tracker,
                                  robot_driver_sim, safety_filter)
from cbf_safety.ros.spinning import spin_nodes

NODES = ((obstacle_tracker.ObstacleTrackerNode, obstacle_tracker.NODE),
         (delay_predictor.DelayPredictorNode, delay_predictor.NODE),
         (nominal_trajectory.NominalTrajectoryNode, nominal_trajectory.NODE),
         (safety_filter.SafetyFilterNode, safety_filter.NODE),
         (robot_driver_sim.RobotDriverSimNode, robot_driver_sim.NODE))
"""The nodes the process runs, in the order they are built."""
NO_DRIVER = '--no-driver'


def main(args: list[str] | None = None) -> int:
    """Run the pipeline's nodes until SIGINT/SIGTERM; exit status 2 on unusable parameters."""
    argv = list(sys.argv if args is None else args)
    ros_start = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    without_driver = NO_DRIVER in argv[:ros_start]
    if without_driver:
        argv.remove(NO_DRIVER)
    nodes = [n for n in NODES if not (without_driver and n[1] == robot_driver_sim.NODE)]
    return spin_nodes(nodes, argv)


if __name__ == '__main__':
    raise SystemExit(main())
