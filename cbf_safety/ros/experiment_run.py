"""The live experiment's set-up, one for the demo, the realtime replay, the bench and launch.

``cbf_safety demo``, ``cbf_safety replay --realtime``, the live bench and ``ros2 launch
cbf_safety experiment.launch.py`` share it: which nodes run, which topics the recorder
keeps, and the one parameter file they all read: node sections only (no ``/**``), every
value explicit. rcl applies a node's own section over any ``/**`` value, so a value given
as a launch argument or a ``-p`` rule for all nodes would lose against the package's
parameter file; written into the node's own section it cannot. Plain Python (no rclpy, no
launch), so it is tested without either.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from cbf_safety.core.errors import BadInputError
from cbf_safety.core.obstacle_inputs import MARKER_ARRAY, POSE_ARRAY, TRANSFORM
from cbf_safety.experiment.bag_io import read_obstacles
from cbf_safety.experiment.obstacle_samples import ObstacleSamples
from cbf_safety.experiment.parameters import (NODES, default_parameters, load_parameter_file,
                                              specs_for, write_parameter_file)

PIPELINE = ('robot_driver_sim', 'obstacle_tracker', 'delay_predictor', 'nominal_trajectory',
            'safety_filter')
"""The nodes of Fig. 11, in the order they are started (the player comes last)."""
LAYOUTS = ('pipeline', 'separate')
"""How the nodes of :data:`PIPELINE` run: all five in the ``pipeline`` executable (one
process, one executor; the default, as it takes fewer cores at a lower latency: README,
Performance), or each its own process."""
DEFAULT_LAYOUT = 'pipeline'


def layout_executables(layout: str) -> tuple[str, ...]:
    """Return the executables that run :data:`PIPELINE` in ``layout`` (see :data:`LAYOUTS`).

    Raises:
        BadInputError: Not a known layout.
    """
    if layout not in LAYOUTS:
        raise BadInputError(f'layout must be one of {", ".join(LAYOUTS)}, got {layout!r}')
    return ('pipeline',) if layout == 'pipeline' else PIPELINE


RECORDED = ('/joint_states', '/joint_command', '/obstacle/state', '/predicted/joint_states',
            '/predicted/obstacle_state', '/safety_filter/barrier', '/nominal/accel',
            '/safety_filter/markers', '/diagnostics', '/robot_description')
"""What the recorder keeps besides the obstacle input topics."""
#: The tracker's topic parameter of each input kind.
TOPIC_PARAMETERS = {TRANSFORM: 'input_topics', POSE_ARRAY: 'pose_array_topics',
                    MARKER_ARRAY: 'marker_array_topics'}


def run_parameters(bag: Path, result: Path | None, params: Path | None = None,
                   gamma: float | None = None, delay: float | None = None,
                   use_predictor: bool = True, method: str | None = None
                   ) -> tuple[dict[str, dict[str, Any]], ObstacleSamples]:
    """Return every node's parameters for a live run on ``bag``, and the bag's obstacle samples.

    The tracker takes the bag's obstacle inputs, as the offline replay does: every
    TransformStamped, PoseArray and MarkerArray topic, each on the topic parameter of its
    kind (the file's topics replaced; the radii kept); the recorder keeps them all.

    Args:
        bag: the obstacle recording to play (checked: a bad bag is refused here, before any
            node starts).
        result: the folder the recorder writes (must not exist), or None for no recording.
        params: a parameter file (default: the package's defaults).
        gamma: γ of the filter, 1/s (default: the file's).
        delay: the robot's command delay τ, s (default: the file's).
        use_predictor: False for the ablation: predict nothing, plan on the measured state.
        method: the filter's safety layer, ``cbf`` or ``ssm`` (default: the file's).

    Raises:
        BadInputError: The bag, the parameter file or the result folder is unusable.
    """
    values = load_parameter_file(params) if params is not None else default_parameters()
    samples, _ = read_obstacles(bag)
    topics = [spec.topic for spec in samples.inputs]
    if gamma is not None:
        values['safety_filter']['gamma'] = float(gamma)
    if delay is not None:
        for node in ('robot_driver_sim', 'delay_predictor', 'safety_filter'):
            values[node]['delay'] = float(delay)
    if method is not None:
        values['safety_filter']['method'] = str(method)
    if not use_predictor:
        values['delay_predictor']['delay'] = 0.0
        values['safety_filter']['delay'] = 0.0
    for kind, name in TOPIC_PARAMETERS.items():  # [''] is "none of this kind"
        values['obstacle_tracker'][name] = [spec.topic for spec in samples.inputs
                                            if spec.kind == kind] or ['']
    values['bag_player']['bag'] = str(Path(bag).resolve())  # nodes run in their log folder
    if result is not None:
        result = Path(result).resolve()
        if result.exists():
            raise BadInputError(f'{result} exists already; choose another folder to record to')
        values['bag_recorder'].update(output=str(result), topics=[*topics, *RECORDED])
        # The recorder subscribes only once it sees the player's publisher: wait for it too.
        values['bag_player']['min_subscribers'] = 2
    for node in NODES:  # an override the table refuses is refused here, not by a node
        for spec in specs_for(node):
            problem = spec.check(values[node][spec.name])
            if problem:
                raise BadInputError(f'{node}: {problem}')
    return {node: values[node] for node in NODES}, samples


def number_argument(name: str, text: str, unit: str) -> float:
    """Return a launch argument as a finite number (``10`` and ``10.0`` alike).

    Raises:
        BadInputError: Not a finite number (the message names the argument and the unit).
    """
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise BadInputError(f'{name}:={text!r} is not a number ({unit})')
    return value


def launch_parameter_file(share: Path, bag: str, gamma: str, record: str,
                          folder: Path, method: str = '') -> tuple[Path, bool]:
    """Write the parameter file of ``experiment.launch.py``'s arguments.

    Returns the file and whether the run is recorded.

    Args:
        share: the package's share folder (its ``config/experiment.yaml`` is the base).
        bag: ``bag:=``, a rosbag2 folder or .mcap file ('' for the bundled walk_around):
            any bag with TransformStamped, PoseArray or MarkerArray obstacle topics.
        gamma: ``gamma:=``, γ in 1/s ('' for the file's).
        record: ``record:=``, the folder to record to ('' for none).
        folder: where to write ``parameters.yaml``.
        method: ``method:=``, the filter's safety layer ``cbf`` or ``ssm`` ('' for the
            file's).

    Raises:
        BadInputError: An argument is unusable (one line naming it).
    """
    bag_path = Path(bag).expanduser() if bag else share / 'bags' / 'walk_around'
    values, _ = run_parameters(
        bag_path, Path(record).expanduser() if record else None,
        share / 'config' / 'experiment.yaml',
        number_argument('gamma', gamma, '1/s') if gamma else None, method=method or None)
    path = Path(folder) / 'parameters.yaml'
    write_parameter_file(path, values)
    return path, bool(record)
