"""The public API of cbf_safety.core: the README's example, model sources, snapshots, names."""

import importlib
import subprocess
import sys
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import cbf_safety.core as core
from cbf_safety.core import ControlPoint, ModelLoadError, RobotModel, bundled_urdf_path

ROOT = Path(__file__).resolve().parents[2]

SECTION = '### Use the filter from Python'


def readme_examples() -> list[str]:
    """The Python blocks of the README's "Use the filter from Python" section, in order."""
    text = (ROOT / 'README.md').read_text()
    section = text[text.index(SECTION):]
    section = section[:section.index('\n## ')]
    return re.findall(r'```python\n(.*?)```', section, re.S)


EXAMPLE, CELL_EXAMPLE = readme_examples()
OBSTACLE = '[[0.83, -0.06, 0.76]]'
FAR_OBSTACLE = '[[0.83, 5.0, 0.76]]'


def _run_example(code: str) -> dict:
    namespace: dict = {}
    exec(compile(code, 'README example', 'exec'), namespace)  # noqa: S102 (our own text)
    return namespace


def _flange_speed_along_y(run: dict) -> float:
    snap = run['robot'].snapshot(run['q'], run['v'])
    return float((snap.task_jacobian[:3] @ run['v'])[1])


def test_the_readme_example_slows_the_arm_before_an_obstacle_in_its_way() -> None:
    """The flange, pulled along +y, is held back by an obstacle on its way, not by a far one."""
    near = _run_example(EXAMPLE)
    far = _run_example(EXAMPLE.replace(OBSTACLE, FAR_OBSTACLE))
    speed_near, speed_far = _flange_speed_along_y(near), _flange_speed_along_y(far)
    # 0.4 s at 2 m/s^2 from rest: the unobstructed flange reaches ~0.8 m/s.
    assert speed_far == pytest.approx(0.8, abs=0.05)
    assert speed_near < 0.5 * speed_far
    assert near['command'].result.status.name == 'OPTIMAL'
    assert np.all(near['command'].distance > 0.05)  # every control point stays clear


def test_the_readme_cell_example_keeps_the_arm_off_the_obstacle_table_and_fixture() -> None:
    """Joint 1 swings the arm past the obstacle, clear of it; the fixture stops it."""
    run = _run_example(EXAMPLE + CELL_EXAMPLE)
    command = run['command']
    assert command.result.status.name == 'OPTIMAL'
    assert 0.0 < run['closest'] < 0.1  # passed close to the obstacle, never into it
    assert set(command.cell_barrier) == {'table', 'fixture'}
    assert np.all(command.cell_barrier['table'] > 0.1)
    assert -2.5e-3 < command.cell_barrier['fixture'].min() < 0.01  # held at its boundary
    target = np.array([-0.46 + 0.8, 0.3, -0.3, 0.0, -1.3, 0.0])
    assert np.abs(run['q'] - target)[1:3].min() > 0.03  # joints 2 and 3 bent away
    free = _run_example(EXAMPLE + CELL_EXAMPLE.replace('barriers=[table, fixture]',
                                                       'barriers=[table]'))
    np.testing.assert_allclose(free['q'], target, atol=0.01)  # without it: at the target
    assert 0.0 < free['closest'] < 0.1


def test_the_readme_section_has_both_examples_and_names_its_test() -> None:
    assert OBSTACLE in EXAMPLE and 'step_joint' in CELL_EXAMPLE
    assert 'test/unit/test_core_api.py' in (ROOT / 'README.md').read_text()


def _fanuc_points() -> list[ControlPoint]:
    return [ControlPoint('elbow', 'elbow', radius=0.1),
            ControlPoint('tip', 'tool0', [0.01, 0.02, 0.15], 0.05)]


def test_text_model_and_path_sources_give_the_same_kinematics() -> None:
    """URDF text, a pinocchio.Model and the file: the same numbers, to 1e-12."""
    path = bundled_urdf_path('fanuc_cr15ia_like')
    xml = path.read_text()
    pin_model = pin.buildModelFromUrdf(str(path))
    frames_before = pin_model.nframes
    robots = {
        'path': RobotModel(path, _fanuc_points(), 'tool0'),
        'text': RobotModel.from_urdf_string(xml, _fanuc_points(), 'tool0'),
        'text via constructor': RobotModel('\n  ' + xml, _fanuc_points(), 'tool0'),
        'model': RobotModel.from_model(pin_model, _fanuc_points(), 'tool0'),
    }
    assert pin_model.nframes == frames_before  # the given model is copied, not modified
    assert robots['path'].urdf_path == path
    for name in ('text', 'text via constructor', 'model'):
        assert robots[name].urdf_path is None
    assert robots['path'].source == 'fanuc_cr15ia_like.urdf'
    assert 'fanuc_cr15ia_like' in robots['text'].source
    assert 'fanuc_cr15ia_like' in robots['model'].source
    reference = robots['path']
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(np.maximum(reference.position_lower, -np.pi),
                        np.minimum(reference.position_upper, np.pi))
        v = rng.normal(size=6)
        want = reference.snapshot(q, v)
        for name, robot in robots.items():
            got = robot.snapshot(q, v)
            for field in ('positions', 'jacobians', 'jdot_qdot', 'task_position',
                          'task_rotation', 'task_jacobian', 'task_jdot_qdot'):
                np.testing.assert_allclose(getattr(got, field), getattr(want, field),
                                           rtol=0, atol=1e-12, err_msg=f'{name}: {field}')
            np.testing.assert_allclose(robot.mass_matrix(q), reference.mass_matrix(q),
                                       rtol=0, atol=1e-12, err_msg=name)
            np.testing.assert_allclose(robot.gravity(q), reference.gravity(q),
                                       rtol=0, atol=1e-12, err_msg=name)


def test_bad_sources_raise_model_load_errors_naming_the_source() -> None:
    with pytest.raises(ModelLoadError, match='cannot parse URDF text'):
        RobotModel.from_urdf_string('<robot name="x"><link name="a"/><bad')
    with pytest.raises(ModelLoadError, match='pinocchio.Model'):
        RobotModel.from_model('not a model')  # type: ignore[arg-type]
    xml = bundled_urdf_path('fanuc_cr15ia_like').read_text()
    with pytest.raises(ModelLoadError, match="unknown frame 'nope' in URDF text"):
        RobotModel.from_urdf_string(xml, [ControlPoint('p', 'nope')])
    with pytest.raises(ModelLoadError, match='fixed-base arm'):
        RobotModel.from_model(pin.Model())


def test_two_snapshots_stay_independent() -> None:
    robot = RobotModel.bundled('fanuc_cr15ia_like', _fanuc_points(), 'tool0')
    q1, q2 = np.zeros(6), np.full(6, 0.3)
    first = robot.snapshot(q1, np.ones(6))
    kept = {name: np.copy(value) for name, value in vars(first).items()}
    second = robot.snapshot(q2, np.ones(6))
    repeat = robot.snapshot(q2, np.ones(6))  # the same state again (a cached computation)
    assert second is not first and repeat is not second
    assert not np.allclose(second.positions, first.positions)
    for name, value in kept.items():
        np.testing.assert_array_equal(getattr(first, name), value, err_msg=name)
        assert getattr(second, name) is not getattr(first, name)
    second.positions[:] = 0.0  # a caller's edit touches neither the model nor the others
    np.testing.assert_array_equal(repeat.positions, robot.snapshot(q2, np.ones(6)).positions)
    assert not np.allclose(repeat.positions, 0.0)


def test_every_public_name_imports() -> None:
    assert len(core.__all__) == len(set(core.__all__))
    assert set(core.__all__) == set(core._EXPORTS)
    for name in core.__all__:
        value = getattr(core, name)
        module = importlib.import_module(f'cbf_safety.core.{core._EXPORTS[name]}')
        assert value is getattr(module, name), name
    with pytest.raises(AttributeError):
        getattr(core, 'no_such_name')
    star: dict = {}
    exec('from cbf_safety.core import *', star)  # noqa: S102
    assert set(core.__all__) <= set(star)


def test_importing_the_core_package_is_cheap_and_loads_no_submodule() -> None:
    """``import cbf_safety.core`` loads nothing heavy; names load on first access."""
    code = ('import sys\n'
            'import cbf_safety.core as core\n'
            'heavy = [m for m in sys.modules if m.startswith("cbf_safety.core.")\n'
            '         or m.split(".")[0] in ("pinocchio", "proxsuite", "scipy", "rclpy")]\n'
            'assert not heavy, heavy\n'
            'core.ArmSafetyFilter\n'
            'assert "cbf_safety.core.arm_safety_filter" in sys.modules\n'
            'assert "rclpy" not in sys.modules\n')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
