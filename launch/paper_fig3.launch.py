"""Launch the paper's Fig. 3 run in realtime: plant, controller, reference and recorder.

``ros2 launch friction_control paper_fig3.launch.py [output:=BAG]``

The scenario is the installed ``config/paper_fig3_full_state.yaml`` (eqs. 9-10, position and
velocity measured, y = sin t); the nodes are started by ``pipeline.launch.py`` with
``timing_mode:=realtime`` and the recorder on, so the bag holds what ``report`` turns into
Figs. 3 and 4. After the 60 s of the scenario every node exits by itself (the recorder
once the bag is finished), and with them the launch; Ctrl-C ends it earlier.
"""
from launch import LaunchDescription
from launch.actions import IncludeLaunchDescription
from launch.substitutions import PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'friction_control'


def generate_launch_description() -> LaunchDescription:
    """The pipeline of ``pipeline.launch.py`` on the Fig. 3 scenario, realtime, recorded."""
    share = FindPackageShare(PACKAGE)
    return LaunchDescription([
        IncludeLaunchDescription(
            PathJoinSubstitution([share, 'launch', 'pipeline.launch.py']),
            launch_arguments={
                'scenario': PathJoinSubstitution(
                    [share, 'config', 'paper_fig3_full_state.yaml']),
                'timing_mode': 'realtime',
                'record': 'true',
            }.items()),
    ])
