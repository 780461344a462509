"""ament_python set-up: executables go to lib/friction_control, data to share/friction_control."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'friction_control'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={'friction_control.nodes': ['fastdds_profiles.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/config/studies', glob('config/studies/*.yaml')),
        ('share/' + package_name + '/config/suite', glob('config/suite/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools', 'numpy', 'PyYAML', 'mcap>=1.6', 'mcap-ros2-support',
                      'matplotlib'],
    zip_safe=True,
    maintainer='friction_control developers',
    maintainer_email='friction-control@example.com',
    description='Motion stage with friction, exact stick-slip simulation and a force-balance '
                'friction estimator (ROS 2 nodes and an offline core).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'plant = friction_control.nodes.plant_node:main',
            'controller = friction_control.nodes.controller_node:main',
            'reference = friction_control.nodes.reference_node:main',
            'recorder = friction_control.nodes.recorder_node:main',
        ],
    },
)
