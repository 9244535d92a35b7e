"""The public API of cbf_safety.core: the README's example, model sources, snapshots, names."""

import importlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import cbf_safety.core as core
from cbf_safety.core import ControlPoint, ModelLoadError, RobotModel, bundled_urdf_path

ROOT = Path(__file__).resolve().parents[2]

# The README's "Use the core in your own code" example, verbatim (a test checks it is there).
EXAMPLE = '''\
import numpy as np
from cbf_safety.core import (ArmSafetyFilter, ArmSafetyFilterConfig, ControlPoint,
                             ObstacleSet, RobotModel, bundled_urdf_path)

urdf_xml = bundled_urdf_path('fanuc_cr15ia_like').read_text()  # or your /robot_description
points = [ControlPoint(name, name, radius=0.1) for name in ('elbow', 'wrist', 'flange')]
robot = RobotModel.from_urdf_string(urdf_xml, points, task_frame='tool0')
q, v = np.array([-0.46, 0.3, -0.3, 0.0, -1.3, 0.0]), np.zeros(6)  # joint state, rad, rad/s
safety = ArmSafetyFilter(robot, ArmSafetyFilterConfig(), q)

obstacle = ObstacleSet(np.array([[0.83, -0.06, 0.76]]), np.zeros((1, 3)), np.zeros((1, 3)))
u_des = np.array([0.0, 2.0, 0.0, 0.0, 0.0, 0.0])  # your task: flange acceleration, m/s^2
for _ in range(50):  # every 8 ms control cycle, with the robot's state and the obstacle's
    command = safety.step(q, v, obstacle, u_des)
    q, v = command.q, command.v  # send these to the robot (here it follows exactly)
'''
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


def test_the_example_is_the_one_in_the_readme() -> None:
    assert OBSTACLE in EXAMPLE
    assert EXAMPLE in (ROOT / 'README.md').read_text(), 'README example out of date'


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
