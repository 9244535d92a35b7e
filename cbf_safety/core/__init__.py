"""ROS-free core: robot model, barriers, QP safety filter, estimators and simulation.

Nothing in this package imports rclpy or ROS message types (a test asserts it): nodes in
``cbf_safety.ros.nodes`` translate messages to and from these numpy-level classes.

The public API is importable from here, e.g.::

    from cbf_safety.core import ArmSafetyFilter, ControlPoint, RobotModel

The names are loaded lazily (PEP 562) on first access, so ``import cbf_safety.core`` (and
any ``cbf_safety.core.<module>`` import, which runs this file first) stays cheap and
cannot create an import cycle: only the submodule that defines a name is imported.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: Public name -> submodule of cbf_safety.core that defines it.
_EXPORTS: dict[str, str] = {
    # robot model
    'RobotModel': 'robot_model',
    'ControlPoint': 'robot_model',
    'KinematicsSnapshot': 'robot_model',
    'bundled_urdf_path': 'robot_model',
    # the arm's filter, eq. (18)
    'ArmSafetyFilter': 'arm_safety_filter',
    'ArmSafetyFilterConfig': 'arm_safety_filter',
    'ArmCommand': 'arm_safety_filter',
    'ObstacleSet': 'arm_safety_filter',
    # the arm filter's barriers (the ArmBarrier protocol) and its joint-space nominal
    'ArmBarrier': 'arm_barriers',
    'ObstacleBarrier': 'arm_barriers',
    'PlaneBarrier': 'arm_barriers',
    'BoxBarrier': 'arm_barriers',
    'distance_velocity_rows': 'arm_barriers',
    'Capsule': 'capsule_barrier', 'CapsuleBarrier': 'capsule_barrier',
    'LimbBarrier': 'limb_barrier',
    'JointTargetTracker': 'joint_nominal',
    'JointTargetTrackerConfig': 'joint_nominal',
    # the QP
    'SafetyFilterQP': 'safety_filter',
    'SafetyFilterSettings': 'safety_filter',
    'FilterStatus': 'safety_filter',
    'FilterResult': 'safety_filter',
    # barriers
    'BarrierRows': 'barriers',
    'DoubleIntegratorBarrier': 'barriers',
    'SphereBarrier': 'barriers',
    'CircleBarrier': 'barriers',
    'DistanceVelocityBarrier': 'barriers',
    'EnergyBarrier': 'barriers',
    # supervision, estimation, prediction
    'CycleSupervisor': 'supervisor',
    'SupervisorConfig': 'supervisor',
    'Decision': 'supervisor',
    'ObstacleTracker': 'obstacle_tracker',
    'ObstacleTrackerConfig': 'obstacle_tracker',
    'ObstacleStates': 'obstacle_states',
    'DelayPredictor': 'delay_predictor',
    'DelayPredictorConfig': 'delay_predictor',
    'SavitzkyGolayDifferentiator': 'savitzky_golay',
    'KinematicEstimate': 'savitzky_golay',
    # nominal task and start pose
    'LineTask': 'nominal_task',
    'LineTaskConfig': 'nominal_task',
    'FLANGE_DOWN': 'nominal_task',
    'solve_pose': 'inverse_kinematics',
    # the ISO/TS 15066 baseline: speed and separation monitoring
    'SeparationMonitor': 'separation_monitor',
    'SeparationMonitorConfig': 'separation_monitor',
    'protective_separation': 'separation_monitor',
    'pair_separations': 'separation_monitor',
    'speed_scale': 'separation_monitor',
    # a person's limbs (capsules between keypoints)
    'Limb': 'person_limbs',
    'PERSON_LIMBS': 'person_limbs',
    'limb_segments': 'person_limbs',
    # simulated robots
    'DelayLineRobot': 'simulated_robot',
    'DynamicRobot': 'simulated_robot',
    # errors
    'CbfSafetyError': 'errors',
    'ConfigError': 'errors',
    'BadInputError': 'errors',
    'ModelLoadError': 'errors',
}

#: The public API (the keys of _EXPORTS; a test checks they agree).
__all__ = ['RobotModel', 'ControlPoint', 'KinematicsSnapshot', 'bundled_urdf_path',
           'ArmSafetyFilter', 'ArmSafetyFilterConfig', 'ArmCommand', 'ObstacleSet',
           'ArmBarrier', 'ObstacleBarrier', 'PlaneBarrier', 'BoxBarrier',
           'distance_velocity_rows', 'JointTargetTracker', 'JointTargetTrackerConfig',
           'Capsule', 'CapsuleBarrier', 'LimbBarrier',
           'SafetyFilterQP', 'SafetyFilterSettings', 'FilterStatus', 'FilterResult',
           'BarrierRows', 'DoubleIntegratorBarrier', 'SphereBarrier', 'CircleBarrier',
           'DistanceVelocityBarrier', 'EnergyBarrier', 'CycleSupervisor', 'SupervisorConfig',
           'Decision', 'ObstacleTracker', 'ObstacleTrackerConfig', 'ObstacleStates',
           'DelayPredictor', 'DelayPredictorConfig', 'SavitzkyGolayDifferentiator',
           'KinematicEstimate', 'LineTask', 'LineTaskConfig', 'FLANGE_DOWN', 'solve_pose',
           'SeparationMonitor', 'SeparationMonitorConfig', 'protective_separation',
           'pair_separations', 'speed_scale', 'Limb', 'PERSON_LIMBS', 'limb_segments',
           'DelayLineRobot', 'DynamicRobot', 'CbfSafetyError', 'ConfigError',
           'BadInputError', 'ModelLoadError']


def __getattr__(name: str) -> Any:
    """Import the submodule that defines ``name`` on first access (PEP 562)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(f'{__name__}.{module}'), name)
    globals()[name] = value  # later accesses skip this function
    return value


def __dir__() -> list[str]:
    """List the public API along with the module's own names."""
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # for type checkers and IDEs; at run time the names load lazily
    from cbf_safety.core.arm_barriers import (ArmBarrier, BoxBarrier, ObstacleBarrier,
                                              PlaneBarrier, distance_velocity_rows)
    from cbf_safety.core.arm_safety_filter import (ArmCommand, ArmSafetyFilter,
                                                   ArmSafetyFilterConfig, ObstacleSet)
    from cbf_safety.core.barriers import (BarrierRows, CircleBarrier, DistanceVelocityBarrier,
                                          DoubleIntegratorBarrier, EnergyBarrier,
                                          SphereBarrier)
    from cbf_safety.core.capsule_barrier import Capsule, CapsuleBarrier
    from cbf_safety.core.delay_predictor import DelayPredictor, DelayPredictorConfig
    from cbf_safety.core.errors import (BadInputError, CbfSafetyError, ConfigError,
                                        ModelLoadError)
    from cbf_safety.core.inverse_kinematics import solve_pose
    from cbf_safety.core.limb_barrier import LimbBarrier
    from cbf_safety.core.joint_nominal import JointTargetTracker, JointTargetTrackerConfig
    from cbf_safety.core.nominal_task import FLANGE_DOWN, LineTask, LineTaskConfig
    from cbf_safety.core.obstacle_states import ObstacleStates
    from cbf_safety.core.obstacle_tracker import ObstacleTracker, ObstacleTrackerConfig
    from cbf_safety.core.robot_model import (ControlPoint, KinematicsSnapshot, RobotModel,
                                             bundled_urdf_path)
    from cbf_safety.core.safety_filter import (FilterResult, FilterStatus, SafetyFilterQP,
                                               SafetyFilterSettings)
    from cbf_safety.core.savitzky_golay import KinematicEstimate, SavitzkyGolayDifferentiator
    from cbf_safety.core.person_limbs import PERSON_LIMBS, Limb, limb_segments
    from cbf_safety.core.separation_monitor import (SeparationMonitor, SeparationMonitorConfig,
                                                    pair_separations, protective_separation,
                                                    speed_scale)
    from cbf_safety.core.simulated_robot import DelayLineRobot, DynamicRobot
    from cbf_safety.core.supervisor import CycleSupervisor, Decision, SupervisorConfig
