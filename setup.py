"""ament_python set-up: executables go to lib/friction_control, data to share/friction_control.

Two ways to install, one layout:

* ``colcon build`` (``setup.py install``/``develop``): the ament_python layout, the node
  executables in ``lib/friction_control`` (setup.cfg's ``install_scripts``).
* ``pip install .`` or ``pip install -e .`` (a wheel, as requirements.txt does into the README's
  venv): the console script ``friction-control`` in the venv's ``bin/``, and the same ament
  layout under the venv's prefix, the node executables as small launchers in
  ``lib/friction_control`` (a wheel cannot put console scripts there), so that the venv is an
  ament prefix of its own: with ``AMENT_PREFIX_PATH`` naming it, ``ros2 run friction_control
  plant`` and ``ros2 launch friction_control ...`` work without a colcon workspace.
"""
import os
import runpy
import sys
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

package_name = 'friction_control'
NODE_SCRIPTS = [
    'plant = friction_control.nodes.entry:plant',
    'controller = friction_control.nodes.entry:controller',
    'reference = friction_control.nodes.entry:reference',
    'recorder = friction_control.nodes.entry:recorder',
]
"""The node executables: through the light ``entry`` module, so that a Ctrl-C while a node
imports ends it quietly (friction_control/nodes/entry.py)."""
NODES = tuple(script.split(' = ')[0] for script in NODE_SCRIPTS)
CLI = 'friction-control = friction_control.commands.cli:main'
ESTIMATORS = runpy.run_path(os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                         'friction_control', 'control', 'registered.py'))
"""The built-in estimators' entry points: the list the package itself falls back on."""
WHEEL_COMMANDS = ('bdist_wheel', 'editable_wheel', 'dist_info')
"""setuptools commands of a pip install (PEP 517 builds); colcon runs install or develop."""
BUILT_BY_PIP = any(command in sys.argv for command in WHEEL_COMMANDS)
LAUNCHER = """#!/bin/sh
# ros2 run friction_control {node}: the node of the friction_control installed by pip into
# this prefix (a venv), run by the prefix's own Python.
exec "$(dirname "$0")/../../bin/python" -m friction_control.nodes.entry {node} "$@"
"""


def node_launchers() -> list[str]:
    """The launchers of a pip install, written into build/ (executable)."""
    folder = Path('build') / 'ament_launchers'
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for node in NODES:
        path = folder / node
        path.write_text(LAUNCHER.format(node=node))
        os.chmod(path, 0o755)
        paths.append(str(path))
    return paths


data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml']),
    ('share/' + package_name + '/config', glob('config/*.yaml')),
    ('share/' + package_name + '/config/studies', glob('config/studies/*.yaml')),
    ('share/' + package_name + '/config/suite', glob('config/suite/*.yaml')),
    ('share/' + package_name + '/config/suite_lugre', glob('config/suite_lugre/*.yaml')),
    ('share/' + package_name + '/config/foxglove', glob('config/foxglove/*.json')),
    ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
]
console_scripts = NODE_SCRIPTS
if BUILT_BY_PIP:
    data_files.append(('lib/' + package_name, node_launchers()))
    console_scripts = [CLI]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={'friction_control.nodes': ['fastdds_profiles.xml']},
    data_files=data_files,
    install_requires=['setuptools', 'numpy', 'PyYAML', 'mcap>=1.6', 'mcap-ros2-support',
                      'matplotlib'],
    zip_safe=True,
    maintainer='friction_control developers',
    maintainer_email='friction-control@example.com',
    description='Motion stage with friction, exact stick-slip simulation and a force-balance '
                'friction estimator (ROS 2 nodes and an offline core).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={'console_scripts': console_scripts,
                  ESTIMATORS['GROUP']: ESTIMATORS['BUILTIN_ENTRY_POINTS']},
)
