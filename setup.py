"""ament_python build script for hexapod_control.

Data files under config/, msg_configs/ and launch/ are globbed when setup.py runs, so a
new file there is installed by the next ``colcon build`` without editing this
file (scripts/setup.sh rebuilds whenever one of them changes).
"""
from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'hexapod_control'
HERE = os.path.dirname(os.path.abspath(__file__))


def tree_data_files(src_dir):
    """(install_dir, [files]) pairs for every non-hidden file below src_dir."""
    # the top directory is always created, even when it holds no file yet
    entries = {os.path.join('share', package_name, src_dir): []}
    root = os.path.join(HERE, src_dir)
    for path in sorted(glob(os.path.join(root, '**', '*'), recursive=True)):
        if not os.path.isfile(path):
            continue
        rel = os.path.relpath(path, HERE)
        if any(part.startswith('.') or part == '__pycache__' for part in rel.split(os.sep)):
            continue  # .gitkeep and friends; the bytecode of a launch file python has loaded
        dest = os.path.join('share', package_name, os.path.dirname(rel))
        entries.setdefault(dest, []).append(rel)
    return sorted(entries.items())


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages',
         ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml', 'LICENSE']),
        *tree_data_files('config'),
        *tree_data_files('msg_configs'),
        *tree_data_files('launch'),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Hexapod Control Developers',
    maintainer_email='dev@example.com',
    description='Kinematics, feedforward control and a simulated plant for a '
                'hexapod (Stewart) platform, with ROS 2 Jazzy nodes.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ik_node = hexapod_control.nodes.ik_node:main',
            'fk_node = hexapod_control.nodes.fk_node:main',
            'feedforward_node = hexapod_control.nodes.feedforward_node:main',
            'plant_node = hexapod_control.nodes.plant_node:main',
            'composed = hexapod_control.tools.composed:main',
            'target = hexapod_control.tools.target:main',
            'run_program = hexapod_control.tools.run_program:main',
            'monitor = hexapod_control.tools.monitor:main',
            'record = hexapod_control.tools.record:main',
            'demo = hexapod_control.tools.demo:main',
            'studies = hexapod_control.tools.studies:main',
            'bringup = hexapod_control.tools.bringup:main',
        ],
    },
)
