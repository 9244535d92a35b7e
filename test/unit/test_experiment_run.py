"""The live run's set-up: launch arguments land in each node's own section, typed, checked.

``ros2 launch cbf_safety experiment.launch.py bag:=... gamma:=... record:=...`` hands its
arguments to :func:`launch_parameter_file`; real ``launch`` is not on PyPI, so what can be
checked without it is checked here: the file the nodes read, and the launch file's shape.
"""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

import pytest
import yaml

from cbf_safety.core.errors import BadInputError
from cbf_safety.experiment.parameters import NODES, load_parameter_file
from cbf_safety.ros.experiment_run import (DEFAULT_LAYOUT, LAYOUTS, PIPELINE, RECORDED,
                                           launch_parameter_file, layout_executables,
                                           number_argument, run_parameters)
from support.bags import BAGS, ROOT

LAUNCH = ROOT / 'launch' / 'experiment.launch.py'


@pytest.fixture
def share(tmp_path: Path) -> Path:
    """An installed package's share folder: config/ and bags/ as colcon puts them."""
    folder = tmp_path / 'share'
    (folder / 'config').mkdir(parents=True)
    shutil.copy(ROOT / 'config' / 'experiment.yaml', folder / 'config')
    (folder / 'bags').symlink_to(BAGS)
    return folder


@pytest.mark.parametrize('text', ['10', '10.0', '1e1'])
def test_gamma_given_any_way_reaches_the_filters_own_section_as_a_float(share, tmp_path, text):
    path, recorded = launch_parameter_file(share, str(BAGS / 'cross_path'), text,
                                           str(tmp_path / 'out'), tmp_path)
    content = yaml.safe_load(path.read_text())
    assert '/**' not in content and set(content) == set(NODES)  # node sections only
    gamma = content['safety_filter']['ros__parameters']['gamma']
    assert gamma == 10.0 and isinstance(gamma, float)
    assert load_parameter_file(path)['safety_filter']['gamma'] == 10.0  # as the node reads it
    player = content['bag_player']['ros__parameters']
    assert player['bag'] == str((BAGS / 'cross_path').resolve())
    assert player['min_subscribers'] == 2  # waits for the recorder too
    recorder = content['bag_recorder']['ros__parameters']
    assert recorded and recorder['output'] == str((tmp_path / 'out').resolve())
    assert recorder['topics'] == ['/vicon/box/box', *RECORDED]


def test_no_arguments_run_the_bundled_bag_with_the_files_values(share, tmp_path) -> None:
    path, recorded = launch_parameter_file(share, '', '', '', tmp_path)
    values = load_parameter_file(path)
    assert not recorded
    assert values['safety_filter']['gamma'] == load_parameter_file(
        share / 'config' / 'experiment.yaml')['safety_filter']['gamma']
    assert values['bag_player']['bag'] == str((share / 'bags' / 'walk_around').resolve())
    assert values['bag_player']['min_subscribers'] == 1


def test_a_person_bag_goes_to_the_trackers_pose_array_input_and_method_to_the_filter(
        share, tmp_path) -> None:
    """bag:= a body tracker's PoseArray bag: the tracker takes /poses (and no Vicon topic),
    the recorder keeps it; method:=ssm reaches the filter's own section."""
    path, _ = launch_parameter_file(share, str(BAGS / 'person_hands_over'), '',
                                    str(tmp_path / 'out'), tmp_path, 'ssm')
    values = load_parameter_file(path)
    tracker = values['obstacle_tracker']
    assert tracker['pose_array_topics'] == ['/poses']
    assert tracker['input_topics'] == [''] and tracker['marker_array_topics'] == ['']
    assert values['bag_recorder']['topics'] == ['/poses', *RECORDED]
    assert values['safety_filter']['method'] == 'ssm'
    with pytest.raises(BadInputError, match="safety_filter: method"):
        launch_parameter_file(share, '', '', '', tmp_path, 'fast')


@pytest.mark.parametrize('bag, gamma, record, named', [
    ('', 'fast', '', "gamma:='fast' is not a number"),
    ('', 'nan', '', "gamma:='nan' is not a number"),
    ('/nonexistent/bag', '', '', '/nonexistent/bag'),
    ('', '', 'EXISTS', 'exists already'),
])
def test_an_unusable_argument_is_refused_with_its_reason(share, tmp_path, bag, gamma, record,
                                                         named) -> None:
    if record == 'EXISTS':
        record = str(tmp_path)
    with pytest.raises(BadInputError, match=named.replace('(', r'\(')):
        launch_parameter_file(share, bag, gamma, record, tmp_path)
    assert not (tmp_path / 'parameters.yaml').exists()  # nothing half-written


def test_a_value_the_table_refuses_is_refused_before_any_node_starts(share, tmp_path) -> None:
    with pytest.raises(BadInputError, match='safety_filter: gamma must be > 0'):
        launch_parameter_file(share, '', '-1', '', tmp_path)
    with pytest.raises(BadInputError, match='delay must be'):
        run_parameters(BAGS / 'walk_around', None, delay=-0.5)


def test_number_argument() -> None:
    assert number_argument('gamma', '5', '1/s') == 5.0
    with pytest.raises(BadInputError, match=r'1/s'):
        number_argument('gamma', 'inf', '1/s')


def test_the_launch_file_passes_only_the_written_file_to_every_node() -> None:
    """No dict parameters (they would land under /**), every node from PIPELINE + player."""
    tree = ast.parse(LAUNCH.read_text())
    nodes = [call for call in ast.walk(tree) if isinstance(call, ast.Call)
             and isinstance(call.func, ast.Name) and call.func.id == 'Node']
    assert nodes
    ours = [call for call in nodes if ast.unparse(
        {k.arg: k.value for k in call.keywords}['package']) == "'cbf_safety'"]
    for call in ours:
        keywords = {k.arg: k.value for k in call.keywords}
        assert ast.unparse(keywords['parameters']) == '[str(params)]'
    executables = {ast.unparse(k.value) for call in ours for k in call.keywords
                   if k.arg == 'executable'}
    assert executables == {'name', "'bag_player'"}  # the rest from layout_executables()
    # Each node named as its executable, but the pipeline unnamed: launch_ros's name= is a
    # __node remap, which would give all five nodes of that process one name.
    computed = next(call for call in ours if ast.unparse(
        {k.arg: k.value for k in call.keywords}['executable']) == 'name')
    assert [ast.unparse(k.value) for k in computed.keywords if k.arg is None] == [
        "{} if name == 'pipeline' else {'name': name}"]
    viewers = {ast.unparse(k.value) for call in nodes for k in call.keywords
               if k.arg == 'package'} - {"'cbf_safety'"}
    assert viewers == {"'robot_state_publisher'", "'tf2_ros'", "'rviz2'"}  # rviz:=true
    source = LAUNCH.read_text()
    assert 'launch_parameter_file' in source and 'OnProcessExit' in source
    assert 'layout_executables' in source
    assert set(PIPELINE) < set(NODES)


def test_a_layout_names_the_executables_that_run_the_pipeline() -> None:
    """pipeline (the default): one executable; separate: the five; anything else refused."""
    assert DEFAULT_LAYOUT == 'pipeline' and set(LAYOUTS) == {'pipeline', 'separate'}
    assert layout_executables('pipeline') == ('pipeline',)
    assert layout_executables('separate') == PIPELINE
    with pytest.raises(BadInputError, match="layout must be one of pipeline, separate, got 'x'"):
        layout_executables('x')
