"""Install cbf_safety with pip (``pip install -e .``) or colcon (``colcon build``)."""

import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'cbf_safety'

# Keep in step with the <exec_depend> keys of package.xml (test/test_package_metadata.py).
INSTALL_REQUIRES = [
    'ros-jazzy-rclpy[fastrtps]',
    'ros-jazzy-common-interfaces',
    'pin',
    'proxsuite',
    'numpy',
    'scipy',
    'matplotlib',
    'pyyaml',
    'tqdm',
    'mcap',
    'rosbags',
]

TEST_REQUIRES = [
    'pytest',
    'hypothesis',
    'flake8',
    'pydocstyle',
    'daqp',
    'colcon-common-extensions',
]


def tree(folder: str) -> list[tuple[str, list[str]]]:
    """Return data_files entries that install ``folder`` under share/cbf_safety/."""
    entries = []
    for root, _dirs, files in os.walk(folder):
        paths = sorted(os.path.join(root, f) for f in files)
        if paths:
            entries.append((os.path.join('share', PACKAGE, root), paths))
    return entries


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={PACKAGE: ['urdf/*.urdf']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/urdf', glob('cbf_safety/urdf/*.urdf')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
        *tree('config'),
        *tree('bags'),
    ],
    python_requires='>=3.10',
    install_requires=INSTALL_REQUIRES,
    extras_require={'test': TEST_REQUIRES, 'bench': ['osqp']},
    zip_safe=True,
    maintainer='cbf_safety developers',
    maintainer_email='cbf-safety@example.com',
    description='Control Barrier Function safety filter for industrial arms (ROS 2 Jazzy).',
    license='Apache-2.0',
    tests_require=TEST_REQUIRES,
    entry_points={
        'console_scripts': [
            'cbf_safety = cbf_safety.cli:main',
            'obstacle_tracker = cbf_safety.ros.nodes.obstacle_tracker:main',
            'delay_predictor = cbf_safety.ros.nodes.delay_predictor:main',
            'nominal_trajectory = cbf_safety.ros.nodes.nominal_trajectory:main',
            'safety_filter = cbf_safety.ros.nodes.safety_filter:main',
            'robot_driver_sim = cbf_safety.ros.nodes.robot_driver_sim:main',
            'bag_player = cbf_safety.ros.nodes.bag_player:main',
            'bag_recorder = cbf_safety.ros.nodes.bag_recorder:main',
            'pipeline = cbf_safety.ros.nodes.pipeline:main',
        ],
    },
)
