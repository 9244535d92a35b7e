"""Start the experiment's nodes with config/experiment.yaml (paper Fig. 11).

    ros2 launch cbf_safety experiment.launch.py
    ros2 launch cbf_safety experiment.launch.py bag:=/path/to/bag gamma:=10.0 record:=/tmp/out

Every node of the pipeline runs as its own process with the installed parameter file; the
bag player replays the bundled ``walk_around`` recording (or ``bag:=``) on the obstacle
topic, and, with ``record:=FOLDER``, the recorder writes the run as rosbag2 MCAP.
``cbf_safety demo`` does the same without ROS 2's launch tools.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PIPELINE = ('robot_driver_sim', 'obstacle_tracker', 'delay_predictor', 'nominal_trajectory',
            'safety_filter')
RECORDED = ['/vicon/box/box', '/joint_states', '/joint_command', '/obstacle/state',
            '/predicted/joint_states', '/predicted/obstacle_state', '/safety_filter/barrier',
            '/nominal/accel', '/safety_filter/markers', '/diagnostics', '/robot_description']


def generate_launch_description() -> LaunchDescription:
    """Declare the arguments and the nodes."""
    share = FindPackageShare('cbf_safety')
    params = PathJoinSubstitution([share, 'config', 'experiment.yaml'])
    bag = LaunchConfiguration('bag')
    gamma = LaunchConfiguration('gamma')
    record = LaunchConfiguration('record')
    arguments = [
        DeclareLaunchArgument('bag', default_value=PathJoinSubstitution(
            [share, 'bags', 'walk_around']), description='rosbag2 folder to play'),
        DeclareLaunchArgument('gamma', default_value='5.0', description='CBF gain [1/s]'),
        DeclareLaunchArgument('record', default_value='',
                              description='folder to record the run to (empty: no recording)'),
    ]
    nodes = [Node(package='cbf_safety', executable=name, name=name, output='screen',
                  parameters=[params]) for name in PIPELINE if name != 'safety_filter']
    nodes.append(Node(package='cbf_safety', executable='safety_filter', name='safety_filter',
                      output='screen', parameters=[params, {'gamma': gamma}]))
    nodes.append(Node(package='cbf_safety', executable='bag_recorder', name='bag_recorder',
                      output='screen', parameters=[params, {'output': record,
                                                            'topics': RECORDED}],
                      condition=IfCondition(PythonExpression(["'", record, "' != ''"]))))
    nodes.append(Node(package='cbf_safety', executable='bag_player', name='bag_player',
                      output='screen', parameters=[params, {'bag': bag}]))
    return LaunchDescription(arguments + nodes)
