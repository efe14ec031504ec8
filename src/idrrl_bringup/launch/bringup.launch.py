"""``ros2 launch idrrl_bringup bringup.launch.py`` for an apt install of ROS 2 Jazzy: the
simulator, the learner and the recorder with one parameters file, as ``idrrl-bringup`` starts
them (the PyPI wheels this project runs on by default have no ``launch``; there ``idrrl-bringup``
is the launcher, and it also checks the file, orders the start and stops the run).

Arguments (``name:=value``):

- ``params``: the ROS 2 parameters file with sections arm_sim:, learner:, recorder:
  (default: this package's config/bringup.yaml, 5 short lockstep episodes);
- ``run_id``: names ``<runs_root>/<id>`` and ``<bags_root>/<id>`` (default: the UTC start time);
- ``runs_root``, ``bags_root``: the learner's and the recorder's directories (defaults: runs,
  bags, relative to the working directory);
- ``episodes``: max_episodes of the simulator and the learner (0: the file's).

As with idrrl-bringup, the learner holds its first command until the simulator and the
recorder are matched (``command_subscribers: 2``) and the simulator begins once the recorder
is (``start_subscribers: 1``), so that the first episode is recorded whole; discovery stays on
this machine unless ROS_AUTOMATIC_DISCOVERY_RANGE is set. Check a file first with
``idrrl-bringup --params FILE --dry-run`` (launch does not: a misspelled key stops the node
that does not know it).
"""

from __future__ import annotations

import os
import time

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'idrrl_bringup'
NODES = (  # (package, executable, node name = params section)
    ('arm_sim', 'arm_sim', 'arm_sim'),
    ('idrrl_learner', 'learner', 'learner'),
    ('idrrl_bags', 'recorder', 'recorder'),
)


def _default_params() -> str:
    from ament_index_python.packages import get_package_share_directory

    return os.path.join(get_package_share_directory(PACKAGE), 'config', 'bringup.yaml')


def _nodes(context, *args, **kwargs):
    params = LaunchConfiguration('params').perform(context) or _default_params()
    run_id = LaunchConfiguration('run_id').perform(context) or time.strftime(
        '%Y%m%dT%H%M%SZ', time.gmtime())
    runs_root = LaunchConfiguration('runs_root').perform(context)
    bags_root = LaunchConfiguration('bags_root').perform(context)
    episodes = int(LaunchConfiguration('episodes').perform(context) or 0)
    overrides = {
        'arm_sim': {'start_subscribers': 1},
        'learner': {'run_id': run_id, 'runs_root': runs_root, 'command_subscribers': 2},
        'recorder': {'run_id': run_id, 'bags_root': bags_root},
    }
    if episodes > 0:
        overrides['arm_sim']['max_episodes'] = episodes
        overrides['learner']['max_episodes'] = episodes
    return [Node(package=pkg, executable=exe, name=name, output='screen',
                 parameters=[params, overrides[name]]) for pkg, exe, name in NODES]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE',
                               os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') or 'LOCALHOST'),
        DeclareLaunchArgument('params', default_value='',
                              description='parameters file (default: config/bringup.yaml)'),
        DeclareLaunchArgument('run_id', default_value='', description='run id (UTC time)'),
        DeclareLaunchArgument('runs_root', default_value='runs'),
        DeclareLaunchArgument('bags_root', default_value='bags'),
        DeclareLaunchArgument('episodes', default_value='0',
                              description='max_episodes of simulator and learner (0: file)'),
        OpaqueFunction(function=_nodes),
    ])
