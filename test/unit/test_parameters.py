"""The parameter table, config/experiment.yaml and the experiment's defaults agree."""

from pathlib import Path

import numpy as np
import pytest

from cbf_safety.core.errors import BadInputError
from cbf_safety.core.inverse_kinematics import solve_pose
from cbf_safety.experiment.closed_loop import FLANGE_DOWN, ExperimentConfig
from cbf_safety.experiment.parameters import (START_POSITIONS, default_parameters,
                                              experiment_config, load_parameter_file, specs_for)

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config' / 'experiment.yaml'


def test_config_file_equals_code_defaults() -> None:
    """Every value in config/experiment.yaml is the code's default, and none is missing."""
    import yaml
    content = yaml.safe_load(CONFIG.read_text())
    written = {section.lstrip('/'): set(body['ros__parameters']) for section, body in
               content.items()}
    for node, values in default_parameters().items():
        own = {s.name for s in specs_for(node)} - {'robot_description', 'delay'}
        assert own <= written.get(node, set()) | written['**'], node
    assert load_parameter_file(CONFIG) == default_parameters()


def test_experiment_config_from_file_is_the_default_experiment() -> None:
    """The file read into an ExperimentConfig gives the core's default experiment."""
    built = experiment_config(load_parameter_file(CONFIG))
    default = ExperimentConfig()
    assert built.filter == default.filter
    assert [(p.name, p.frame, p.radius) for p in built.control_points] == [
        (p.name, p.frame, p.radius) for p in default.control_points]
    np.testing.assert_allclose(built.task.line_start, default.task.line_start)
    assert built.tracker == default.tracker
    assert built.delay_s == default.delay_s
    assert built.capsules == default.capsules
    assert built.method == default.method == 'cbf'
    assert built.ssm == default.ssm_config()  # the file's SSM is the core's from the limits


def test_the_ssm_parameters_build_iso_ts_15066s_times_and_refuse_a_joint_target() -> None:
    """T_r = sensing + 1/rate + τ, T_s = v_max/a_max; ``ssm`` with a joint target is refused."""
    from cbf_safety.core.errors import ConfigError
    from cbf_safety.experiment.parameters import method, separation_config, supervisor_config
    values = default_parameters()['safety_filter']
    values.update(method='ssm', delay=0.2, rate=250.0, ssm_sensing_latency=0.03,
                  max_joint_velocity=[2.0], max_joint_acceleration=[5.0],
                  ssm_human_speed=1.8)
    ssm = separation_config(values)
    assert ssm.reaction_time_s == pytest.approx(0.03 + 0.004 + 0.2)
    assert ssm.stopping_time_s == pytest.approx(0.4)
    assert ssm.human_speed_m_s == 1.8
    assert supervisor_config(values).obstacle_rows is False  # SSM: no eq. (17) rows
    with pytest.raises(ConfigError, match="needs nominal_input 'task'"):
        method({**values, 'nominal_input': 'joint_trajectory'})
    with pytest.raises(ConfigError, match='method must be one of cbf, ssm'):
        method({**values, 'method': 'iso'})


def test_start_positions_put_the_flange_on_line_start() -> None:
    """The driver's default initial_positions are the solved start pose (to 1e-5 rad)."""
    config = ExperimentConfig()
    q = solve_pose(config.robot(), config.task.line_start, FLANGE_DOWN,
                   np.array(config.start_guess))
    np.testing.assert_allclose(q, START_POSITIONS, atol=1e-5)


@pytest.mark.parametrize('body, message', [
    ('safety_filter:\n  ros__parameters:\n    gama: 5.0\n', "unknown parameter 'gama'"),
    ('safety_filter:\n  ros__parameters:\n    gamma: -1.0\n', 'gamma must be > 0'),
    ('safety_filter:\n  ros__parameters:\n    gamma: .nan\n', 'gamma must be finite'),
    ('safety_filter:\n  ros__parameters:\n    gamma: fast\n', 'gamma must be of type float'),
    ('planner:\n  ros__parameters:\n    gamma: 1.0\n', "unknown node 'planner'"),
    ('safety_filter: [1, 2]\n', 'has no ros__parameters'),
])
def test_bad_parameter_files_are_refused_by_name(tmp_path: Path, body: str,
                                                 message: str) -> None:
    """A wrong name, range, type or section is refused with a message naming it."""
    path = tmp_path / 'params.yaml'
    path.write_text(body)
    with pytest.raises(BadInputError, match=message):
        load_parameter_file(path)


def test_integer_given_for_a_float_is_accepted(tmp_path: Path) -> None:
    """gamma: 5 (an integer in YAML) is taken as 5.0, as ROS does for doubles."""
    path = tmp_path / 'params.yaml'
    path.write_text('safety_filter:\n  ros__parameters:\n    gamma: 20\n')
    assert experiment_config(load_parameter_file(path)).filter.gamma == 20.0


def test_readme_documents_every_parameter() -> None:
    """The README's parameter table has a row for every declared parameter."""
    from cbf_safety.experiment.parameters import PARAMETERS, SHARED_PARAMETERS
    readme = (ROOT / 'README.md').read_text()
    for node, specs in PARAMETERS.items():
        for spec in specs:
            assert f'| `{node}` | `{spec.name}` |' in readme, (node, spec.name)
    for spec in SHARED_PARAMETERS:
        assert f'| `{spec.name}` |' in readme, spec.name


def test_safety_limits_may_only_be_lowered_at_run_time() -> None:
    """tighten_only limits: at most the start value, element by element; others unchecked."""
    from cbf_safety.experiment.parameters import PARAMETERS, tightened
    specs = {s.name: s for s in PARAMETERS['safety_filter']}
    velocity, gamma = specs['max_joint_velocity'], specs['gamma']
    assert tightened(velocity, [2.0], [1.5]) is None
    assert tightened(velocity, [2.0], [2.0, 1.0, 1.0, 1.0, 1.0, 1.0]) is None
    assert 'may only be lowered' in tightened(velocity, [2.0], [2.1])
    assert 'exceeds the start value [1, 2]' in tightened(velocity, [1.0, 2.0], [1.5])
    assert tightened(specs['obstacle_timeout'], 0.25, 0.3) is not None
    assert tightened(gamma, 5.0, 50.0) is None  # γ is tuned live, both ways
    tightening = {s.name for specs_ in PARAMETERS.values() for s in specs_ if s.tighten_only}
    assert tightening == {'max_joint_velocity', 'max_joint_acceleration', 'obstacle_timeout',
                          'stale_timeout'}


def test_the_interface_document_lists_every_parameter_as_declared() -> None:
    """docs/INTERFACES.md's parameter rows are exactly what the table declares (type, range,
    read-only / only-lower), so the contract other programs read cannot drift."""
    from cbf_safety.experiment.parameters import interface_rows
    text = (ROOT / 'docs' / 'INTERFACES.md').read_text()
    start = text.index('<!-- parameter rows: generated by '
                       'cbf_safety.experiment.parameters.interface_rows() -->')
    end = text.index('<!-- end of parameter rows -->')
    rows = [line for line in text[start:end].splitlines() if line.startswith('| `')]
    assert rows == interface_rows()
