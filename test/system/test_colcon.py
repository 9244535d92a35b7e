"""`colcon build` installs the package the ROS 2 way, and the installed executables run.

colcon comes from PyPI and runs with the venv's Python (the venv holds the ROS 2 wheels'
ament index, so it goes on AMENT_PREFIX_PATH).
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXECUTABLES = ('obstacle_tracker', 'delay_predictor', 'nominal_trajectory', 'safety_filter',
               'robot_driver_sim', 'bag_player', 'bag_recorder', 'cbf_safety')
NODES = EXECUTABLES[:-1]


@pytest.fixture(scope='module')
def install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build a fresh workspace holding a copy of this package's tracked files."""
    workspace = tmp_path_factory.mktemp('ws')
    source = workspace / 'src' / 'cbf_safety'
    subprocess.run(['git', 'clone', '-q', str(ROOT), str(source)], check=True)
    for path in subprocess.run(['git', 'ls-files', '--others', '--exclude-standard', '-z'],
                               cwd=ROOT, capture_output=True, check=True).stdout.split(b'\0'):
        if path:  # files not committed yet are part of the package too
            target = source / path.decode()
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes((ROOT / path.decode()).read_bytes())
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix)
    result = subprocess.run([sys.executable, '-m', 'colcon', 'build', '--base-paths', 'src'],
                            cwd=workspace, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return workspace / 'install' / 'cbf_safety'


def test_install_tree(install: Path) -> None:
    """Executables under lib/cbf_safety, data under share/cbf_safety, the ament marker."""
    for name in EXECUTABLES:
        assert os.access(install / 'lib' / 'cbf_safety' / name, os.X_OK), name
    share = install / 'share' / 'cbf_safety'
    assert (share / 'package.xml').is_file()
    assert (share / 'config' / 'experiment.yaml').is_file()
    assert (share / 'launch' / 'experiment.launch.py').is_file()
    for bag in ('walk_around', 'approach_retreat', 'cross_path', 'static_block'):
        assert (share / 'bags' / bag / 'metadata.yaml').is_file(), bag
    for urdf in ('fanuc_cr15ia_like.urdf', 'puma560.urdf'):
        assert (share / 'urdf' / urdf).is_file(), urdf
    assert (install / 'share' / 'ament_index' / 'resource_index' / 'packages'
            / 'cbf_safety').is_file()


def _installed_env(install: Path, domain: int) -> dict[str, str]:
    site = next((install / 'lib').glob('python3*/site-packages'))
    return dict(os.environ, PYTHONPATH=str(site),
                AMENT_PREFIX_PATH=os.pathsep.join([str(install), sys.prefix]),
                ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain),
                PYTHONUNBUFFERED='1')


def test_python_package_is_installed_with_its_urdfs(install: Path) -> None:
    """The install tree's site-packages holds the package, its nodes and its URDFs."""
    site = next((install / 'lib').glob('python3*/site-packages')) / 'cbf_safety'
    for module in ('core/safety_filter.py', 'ros/nodes/safety_filter.py', 'cli.py'):
        assert (site / module).is_file(), module
    assert sorted(p.name for p in (site / 'urdf').glob('*.urdf')) == [
        'fanuc_cr15ia_like.urdf', 'puma560.urdf']


@pytest.mark.parametrize('node', NODES)
def test_installed_executable_starts_and_stops(install: Path, node: str, tmp_path: Path) -> None:
    """Each installed node comes up (logs its start, keeps running), exits 0 on SIGINT."""
    args = [str(install / 'lib' / 'cbf_safety' / node), '--ros-args', '--params-file',
            str(install / 'share' / 'cbf_safety' / 'config' / 'experiment.yaml')]
    if node == 'bag_player':
        bag = install / 'share' / 'cbf_safety' / 'bags' / 'static_block'
        args += ['-p', f'bag_player:bag:={bag}']
    if node == 'bag_recorder':
        args += ['-p', f'bag_recorder:output:={tmp_path / "rec"}',
                 '-p', 'bag_recorder:topics:=[/chatter]']
    log = tmp_path / 'log.txt'
    with log.open('w') as stream:
        process = subprocess.Popen(args, env=_installed_env(install, 91 + NODES.index(node)),
                                   stdout=stream, stderr=subprocess.STDOUT,
                                   start_new_session=True)
    try:
        deadline = time.monotonic() + 60.0  # start-up: imports and the URDF, on a busy machine
        while f'[{node}]' not in log.read_text() and time.monotonic() < deadline:
            assert process.poll() is None, log.read_text()
            time.sleep(0.2)
        time.sleep(1.0)
        assert process.poll() is None, log.read_text()
        assert '[INFO]' in log.read_text() and f'[{node}]' in log.read_text()
        os.killpg(process.pid, signal.SIGINT)
        assert process.wait(timeout=15) == 0, log.read_text()
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert 'Traceback' not in log.read_text()


def test_the_launcher_finds_the_installed_executables_as_ros2_run_does(install: Path) -> None:
    """From a colcon install (its ament index first on AMENT_PREFIX_PATH) ``cbf_safety demo``
    and ``replay --realtime`` start the nodes of ``lib/cbf_safety/``; with none anywhere,
    one line says where it looked."""
    probe = ('from cbf_safety.ros.launcher import node_executable; '
             'print(node_executable("safety_filter"))')
    env = _installed_env(install, 90)
    found = subprocess.run([sys.executable, '-c', probe], env=env, capture_output=True,
                           text=True, timeout=60)
    assert found.returncode == 0, found.stderr
    assert Path(found.stdout.strip()) == install / 'lib' / 'cbf_safety' / 'safety_filter'
    missing = ('from cbf_safety.ros.launcher import node_executable; '
               'node_executable("no_such_node")')
    refused = subprocess.run([sys.executable, '-c', missing], env=env, capture_output=True,
                             text=True, timeout=60)
    assert refused.returncode != 0
    assert "executable 'no_such_node' not found (looked in" in refused.stderr
    assert str(install / 'lib' / 'cbf_safety') in refused.stderr
