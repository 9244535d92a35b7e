"""The core imports no rclpy and no ROS message packages: it is plain numpy."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CORE = ROOT / 'cbf_safety' / 'core'
ROS_MODULES = ('rclpy', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'trajectory_msgs',
               'diagnostic_msgs', 'visualization_msgs', 'builtin_interfaces', 'rosidl')


def _imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split('.')[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split('.')[0])
    return names


def test_core_sources_import_no_ros() -> None:
    """No module under cbf_safety/core names a ROS package in an import statement."""
    sources = sorted(CORE.rglob('*.py'))
    assert sources, 'no core sources found'
    offenders = {str(p.relative_to(ROOT)): sorted(_imported_modules(p) & set(ROS_MODULES))
                 for p in sources}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_importing_core_loads_no_rclpy() -> None:
    """Importing every core module in a fresh interpreter leaves rclpy unloaded."""
    modules = ['cbf_safety.core.' + p.stem for p in sorted(CORE.glob('*.py'))
               if p.stem != '__init__']
    code = ('import importlib, sys\n'
            f'for name in {modules!r}: importlib.import_module(name)\n'
            f'bad = [m for m in sys.modules if m.split(".")[0] in {ROS_MODULES!r}]\n'
            'assert not bad, bad\n')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
