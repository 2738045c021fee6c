"""Empty the basket: the five bin_picking nodes with their config files, and the goal.

    ros2 launch bin_picking empty_basket.launch.py planner:=both hand:=pg70 objects:=3 seed:=1

Starts ``robot_driver``, ``basket_detector``, ``haf_grasp_planner``, ``locomo_grasp_planner``
and ``executive``, each with its installed ``config/<node>.yaml`` (the same files and the same
overrides as ``scripts/empty_basket.sh``), then (``send_goal:=true``) the goal client, which
waits for the graph, resets the scene (object set, count, seed), sends EmptyBasket, prints
the summary, and ends the launch when it exits. ``send_goal:=false`` only starts the graph.

Arguments (``ros2 launch bin_picking empty_basket.launch.py --show-args``): planner, hand,
camera, object_set, objects, seed, send_goal, record (an .mcap file), gui, fallback,
run_dir. The hand is one choice for the whole graph: driver, both planners and the
executive get the same ``hand_profile``.

Every node gets the start script's Fast DDS profile (UDP on 127.0.0.1 only, no shared memory
in /dev/shm, a 3 s participant lease; ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET so that
rmw_fastrtps keeps the profile's transports) unless FASTRTPS_DEFAULT_PROFILES_FILE is set.
"""
import os
import tempfile

from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, ExecuteProcess, OpaqueFunction,
                            RegisterEventHandler, SetEnvironmentVariable)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackagePrefix, FindPackageShare

PACKAGE = 'bin_picking'
CHOICES = {'planner': ('haf', 'locomo', 'both'), 'hand': ('pg70', 'sensorhand'),
           'camera': ('kinect', 'ensenso'), 'send_goal': ('true', 'false'),
           'gui': ('true', 'false'), 'fallback': ('true', 'false')}
ARGUMENTS = [
    ('planner', 'both', 'grasp planner of the goal: haf, locomo or both (merged, the default)'),
    ('hand', 'pg70', 'hand of the whole cell (driver, planners, executive): pg70 or '
                     'sensorhand'),
    ('camera', 'kinect', "the driver's camera profile: kinect or ensenso"),
    ('object_set', '', "object set of the scene reset (default: the driver's parameter)"),
    ('objects', '-1', "objects in the pile (-1: the driver's parameter)"),
    ('seed', '0', 'scene seed of the reset'),
    ('send_goal', 'true', 'reset the scene and send the EmptyBasket goal, then end the launch'),
    ('record', '', 'record the run as ROS 2 messages into this .mcap file (empty: no '
                   'recording)'),
    ('gui', 'false', 'open the pybullet window'),
    ('fallback', 'true', 'let the executive use the other planner when the chosen one is down'),
    ('run_dir', '', "folder of the executive's attempt log (empty: ~/.ros/bin_picking_runs)"),
]


def _value(context, name: str) -> str:
    """A launch argument, checked against its choices (ValueError names the argument)."""
    value = context.launch_configurations[name]
    if name in CHOICES and value not in CHOICES[name]:
        raise ValueError(f'{name}:={value!r} is not one of {", ".join(CHOICES[name])}')
    return value


def _graph(context):
    """The actions of the graph for the resolved launch arguments."""
    share = FindPackageShare(PACKAGE).perform(context)
    prefix = FindPackagePrefix(PACKAGE).perform(context)
    config = os.path.join(share, 'config')
    hand = _value(context, 'hand')
    planner = _value(context, 'planner')
    record = _value(context, 'record')
    run_dir = _value(context, 'run_dir')
    actions = []
    if not os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE'):
        from bin_picking.executive.dds_profile import profile_environment, write_profile
        profile = write_profile(os.path.join(tempfile.mkdtemp(prefix='bin_picking_dds_'),
                                             'fastdds_profile.xml'))
        actions += [SetEnvironmentVariable(name, value)
                    for name, value in profile_environment(profile).items()]

    def params(node: str, **overrides) -> list:
        return [os.path.join(config, f'{node}.yaml'), overrides] if overrides else \
            [os.path.join(config, f'{node}.yaml')]

    executive_overrides = {'hand_profile': hand}
    if record:
        executive_overrides['record_file'] = os.path.abspath(os.path.expanduser(record))
    if run_dir:
        executive_overrides['log_directory'] = os.path.abspath(os.path.expanduser(run_dir))
    actions += [
        Node(package=PACKAGE, executable='robot_driver', output='screen',
             parameters=params('robot_driver', hand_profile=hand,
                               camera_profile=_value(context, 'camera'),
                               gui=_value(context, 'gui') == 'true')),
        Node(package=PACKAGE, executable='basket_detector', output='screen',
             parameters=params('basket_detector')),
        Node(package=PACKAGE, executable='haf_grasp_planner', output='screen',
             parameters=params('haf_grasp_planner', hand_profile=hand)),
        Node(package=PACKAGE, executable='locomo_grasp_planner', output='screen',
             parameters=params('locomo_grasp_planner', hand_profile=hand)),
        Node(package=PACKAGE, executable='executive', output='screen',
             parameters=params('executive', **executive_overrides)),
    ]
    if _value(context, 'send_goal') == 'true':
        optional = {'locomo': 'haf', 'haf': 'locomo'}.get(planner, '')
        command = [os.path.join(prefix, 'lib', PACKAGE, 'empty_basket_client'),
                   '--planner', planner, '--objects', str(int(_value(context, 'objects'))),
                   '--object-set', _value(context, 'object_set'),
                   '--seed', str(int(_value(context, 'seed'))), '--optional', optional]
        if _value(context, 'fallback') == 'false':
            command.append('--no-fallback')
        client = ExecuteProcess(cmd=command, name='empty_basket_client', output='screen')
        actions += [client, RegisterEventHandler(OnProcessExit(
            target_action=client,
            on_exit=[EmitEvent(event=Shutdown(reason='the EmptyBasket goal client ended'))]))]
    return actions


def generate_launch_description() -> LaunchDescription:
    """The launch arguments and the graph (see the module docstring)."""
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=description,
                               **({'choices': list(CHOICES[name])} if name in CHOICES else {}))
         for name, default, description in ARGUMENTS]
        + [OpaqueFunction(function=_graph)])
