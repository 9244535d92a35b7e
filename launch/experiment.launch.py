"""Run the experiment's nodes on a bag (paper Fig. 11); end when the bag is played.

    ros2 launch cbf_safety experiment.launch.py
    ros2 launch cbf_safety experiment.launch.py bag:=/path/to/bag gamma:=10 record:=/tmp/out
    ros2 launch cbf_safety experiment.launch.py bag:=/path/to/person_bag method:=ssm

The pipeline's five nodes run in the one ``pipeline`` process (``layout:=separate``: each
its own process, as ``ros2 run`` starts them); the bag player replays the bundled
``walk_around`` recording (or ``bag:=``, any bag whose TransformStamped, PoseArray and
MarkerArray topics the tracker then takes), ``method:=ssm`` runs the ISO/TS 15066 baseline
instead of the CBF filter, and with ``record:=FOLDER``
the recorder writes the run as rosbag2 MCAP (the player waits for it). When the bag is
played the launch ends: every node gets SIGINT, the recorder closes its bag. ``rviz:=true``
adds RViz2 with ``config/rviz/experiment.rviz``, robot_state_publisher and the world ->
base_link transform (from a ROS install: they are not part of this package).

The arguments go into one parameter file with a section per node
(:func:`cbf_safety.ros.experiment_run.launch_parameter_file`, the set-up ``cbf_safety demo``
uses): a value handed to launch_ros as a dict would land under ``/**``, which the package
file's node sections override. ``gamma:=10`` and ``gamma:=10.0`` are the same number; a
value that is not a number, a bag that cannot be read or a record folder that exists ends
the launch at once, exit status 1, with one line saying why.
"""

import tempfile
from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, LogInfo, OpaqueFunction,
                            RegisterEventHandler)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from cbf_safety.core.errors import BadInputError
from cbf_safety.ros.experiment_run import LAYOUTS, layout_executables, launch_parameter_file


def _nodes(context):
    """Write the run's parameter file from the arguments and return the node actions."""
    share = Path(get_package_share_directory('cbf_safety'))
    folder = Path(tempfile.mkdtemp(prefix='cbf_safety_launch_'))
    try:
        params, recorded = launch_parameter_file(
            share, LaunchConfiguration('bag').perform(context),
            LaunchConfiguration('gamma').perform(context),
            LaunchConfiguration('record').perform(context), folder,
            LaunchConfiguration('method').perform(context))
    except BadInputError as err:
        # launch prints it on one line ("Caught exception in launch ...: <err>"), starts no
        # node and exits 1.
        raise RuntimeError(f'cbf_safety: {err}') from None
    views = _views(share) if LaunchConfiguration('rviz').perform(context) == 'true' else []
    executables = layout_executables(LaunchConfiguration('layout').perform(context))
    names = [*executables, *(['bag_recorder'] if recorded else [])]
    # No name= for the pipeline: launch_ros would remap __node, renaming all five nodes.
    nodes = [Node(package='cbf_safety', executable=name,
                  **({} if name == 'pipeline' else {'name': name}), output='screen',
                  parameters=[str(params)]) for name in names]
    player = Node(package='cbf_safety', executable='bag_player', name='bag_player',
                  output='screen', parameters=[str(params)])
    done = RegisterEventHandler(OnProcessExit(
        target_action=player,
        on_exit=[LogInfo(msg='cbf_safety: the bag is played; stopping every node'),
                 EmitEvent(event=Shutdown(reason='bag played'))]))
    # A node that ends by itself (a start value it refuses, a crash) ends the run: the rest
    # of the pipeline without it would only brake.
    lost = [RegisterEventHandler(OnProcessExit(
        target_action=node, on_exit=[EmitEvent(event=Shutdown(reason=f'{name} exited'))]))
        for node, name in zip(nodes, names)]
    return [LogInfo(msg=f'cbf_safety: parameters in {params}'), *nodes, player, done, *lost,
            *views]


def _views(share):
    """RViz2 with the package's config, and the TF it needs (the arm's links, world).

    Checked before any node starts: a missing package would otherwise end the launch after
    the pipeline's nodes were started.
    """
    missing = []
    for package in ('robot_state_publisher', 'tf2_ros', 'rviz2'):
        try:
            get_package_share_directory(package)
        except PackageNotFoundError:
            missing.append(package)
    if missing:
        raise RuntimeError(f'cbf_safety: rviz:=true needs {", ".join(missing)} (e.g. apt '
                           f'install ros-jazzy-rviz2 ros-jazzy-robot-state-publisher '
                           f'ros-jazzy-tf2-ros); nothing started')
    urdf = (share / 'urdf' / 'fanuc_cr15ia_like.urdf').read_text()
    return [
        Node(package='robot_state_publisher', executable='robot_state_publisher',
             name='robot_state_publisher', output='screen',
             parameters=[{'robot_description': urdf}]),
        Node(package='tf2_ros', executable='static_transform_publisher',
             name='world_to_base_link', output='screen',
             arguments=['--frame-id', 'world', '--child-frame-id', 'base_link']),
        Node(package='rviz2', executable='rviz2', name='rviz2', output='screen',
             arguments=['-d', str(share / 'config' / 'rviz' / 'experiment.rviz')]),
    ]


def generate_launch_description() -> LaunchDescription:
    """Declare the arguments; the nodes are made from their values at launch time."""
    return LaunchDescription([
        DeclareLaunchArgument('bag', default_value='',
                              description='rosbag2 folder or .mcap file to play '
                                          '(default: the bundled walk_around)'),
        DeclareLaunchArgument('gamma', default_value='',
                              description='CBF gain gamma [1/s] (default: the parameter '
                                          "file's, 5.0)"),
        DeclareLaunchArgument('record', default_value='',
                              description='folder to record the run to, must not exist '
                                          '(default: no recording)'),
        DeclareLaunchArgument('method', default_value='', choices=['', 'cbf', 'ssm'],
                              description='the safety layer: cbf (eq. (18)) or ssm (ISO/TS '
                                          "15066 speed and separation monitoring; default: "
                                          "the parameter file's, cbf)"),
        DeclareLaunchArgument('layout', default_value=LAYOUTS[0], choices=list(LAYOUTS),
                              description='the five nodes in one process (pipeline) or '
                                          'each its own process (separate)'),
        DeclareLaunchArgument('rviz', default_value='false', choices=['true', 'false'],
                              description='also start RViz2 with config/rviz/experiment.rviz '
                                          '(and robot_state_publisher for the TF)'),
        OpaqueFunction(function=_nodes),
    ])
