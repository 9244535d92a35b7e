"""The package's two dependency lists (pip, rosdep) agree, and the layout is complete."""

import ast
import re
import xml.etree.ElementTree as ElementTree
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# pip requirement -> the rosdep keys in package.xml that provide the same thing (every key
# checked by hand against ros/rosdistro: rosdep/base.yaml, python.yaml, jazzy/distribution.yaml).
PIP_TO_ROSDEP = {
    'ros-jazzy-rclpy': {'rclpy', 'rcl_interfaces', 'builtin_interfaces', 'rosgraph_msgs'},
    'ros-jazzy-common-interfaces': {'diagnostic_msgs', 'geometry_msgs', 'sensor_msgs',
                                    'std_msgs', 'trajectory_msgs', 'visualization_msgs'},
    'pin': {'pinocchio'},
    'proxsuite': {'proxsuite'},
    'numpy': {'python3-numpy'},
    'scipy': {'python3-scipy'},
    'matplotlib': {'python3-matplotlib'},
    'pyyaml': {'python3-yaml'},
    'tqdm': {'python3-tqdm'},
    'mcap': set(),  # no rosdep key: pip only (README, Two ways in)
    'rosbags': {'python3-rosbags-pip'},
}
TEST_PIP_TO_ROSDEP = {
    'pytest': {'python3-pytest'},
    'hypothesis': {'python3-hypothesis'},
    'flake8': {'python3-flake8'},
    'pydocstyle': {'pydocstyle'},
    'daqp': set(),  # no rosdep key: pip only
    'colcon-common-extensions': {'python3-colcon-common-extensions'},
}


def _setup_list(name: str) -> list[str]:
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', None) == name:
            return [re.split(r'[\[<>=~! ]', item)[0] for item in ast.literal_eval(node.value)]
    raise AssertionError(f'{name} not found in setup.py')


def _package_xml(tag: str) -> set[str]:
    root = ElementTree.parse(ROOT / 'package.xml').getroot()
    return {element.text.strip() for element in root.iter(tag)}


def test_format_3_ament_python() -> None:
    """package.xml is format 3, names the package, and builds with ament_python."""
    root = ElementTree.parse(ROOT / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == 'cbf_safety'
    assert root.findtext('export/build_type') == 'ament_python'


def test_run_dependencies_agree() -> None:
    """Each pip requirement maps to rosdep keys that package.xml declares, and back."""
    pip = _setup_list('INSTALL_REQUIRES')
    assert sorted(pip) == sorted(PIP_TO_ROSDEP)
    expected = set().union(*PIP_TO_ROSDEP.values())
    assert _package_xml('exec_depend') == expected


def test_test_dependencies_agree() -> None:
    """The test extras and package.xml's test_depend keys name the same tools."""
    pip = _setup_list('TEST_REQUIRES')
    assert sorted(pip) == sorted(TEST_PIP_TO_ROSDEP)
    assert _package_xml('test_depend') == set().union(*TEST_PIP_TO_ROSDEP.values())


def test_layout_of_the_contract() -> None:
    """The top-level files and folders that other programs rely on exist."""
    for name in ('package.xml', 'setup.py', 'setup.cfg', 'resource/cbf_safety', 'cbf_safety',
                 'config', 'bags', 'test', 'README.md', 'Makefile', '.ci/run'):
        assert (ROOT / name).exists(), name
    readme = (ROOT / 'README.md').read_text()
    first_section = readme.split('\n## ')[1] if '\n## ' in readme else readme
    assert 'make demo' in first_section and 'make test' in first_section
