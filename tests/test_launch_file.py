"""launch/empty_basket.launch.py: installed, parses, names the five nodes; runs under launch.

The structural checks run everywhere. The run itself needs the ``launch`` and ``launch_ros``
Python packages (a ROS install; they are not on PyPI) and skips, with the reason, without
them.
"""
import ast
import importlib.util
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from conftest import REPO

LAUNCH_FILE = REPO / 'launch' / 'empty_basket.launch.py'
NODES = ['robot_driver', 'basket_detector', 'haf_grasp_planner', 'locomo_grasp_planner',
         'executive']
ARGUMENTS = ['planner', 'hand', 'camera', 'object_set', 'objects', 'seed', 'send_goal',
             'record']


def _keyword(call: ast.Call, name: str):
    for keyword in call.keywords:
        if keyword.arg == name and isinstance(keyword.value, ast.Constant):
            return keyword.value.value
    return None


def test_launch_file_parses_and_names_the_five_nodes():
    tree = ast.parse(LAUNCH_FILE.read_text(), filename=str(LAUNCH_FILE))
    calls = [node for node in ast.walk(tree) if isinstance(node, ast.Call)]
    nodes = [call for call in calls if getattr(call.func, 'id', None) == 'Node']
    assert sorted(_keyword(call, 'executable') for call in nodes) == sorted(NODES)
    assert {_keyword(call, 'package') for call in nodes} == {None}  # package=PACKAGE
    functions = {node.name for node in ast.walk(tree) if isinstance(node, ast.FunctionDef)}
    assert 'generate_launch_description' in functions
    declared = {element.elts[0].value for node in ast.walk(tree)
                if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', '') ==
                'ARGUMENTS' for element in node.value.elts}
    assert set(ARGUMENTS) <= declared, set(ARGUMENTS) - declared


def test_launch_file_and_package_xml_are_installed():
    share = Path(sys.prefix) / 'share' / 'bin_picking'
    assert (share / 'launch' / 'empty_basket.launch.py').read_text() == LAUNCH_FILE.read_text()
    package_xml = (share / 'package.xml').read_text()
    for dependency in ('launch', 'launch_ros'):
        assert f'<exec_depend>{dependency}</exec_depend>' in package_xml
    assert (Path(sys.prefix) / 'lib' / 'bin_picking' / 'empty_basket_client').is_file()


def test_start_script_starts_the_same_nodes_with_the_same_options():
    script = (REPO / 'scripts' / 'empty_basket.sh').read_text()
    for node in NODES:
        assert f'start_node {node}' in script
    for option in ('--hand', '--camera', '--record', '--planner', '--objects', '--seed',
                   '--object-set'):
        assert f'{option})' in script, option
    launch_text = LAUNCH_FILE.read_text()
    for parameter in ('hand_profile', 'camera_profile', 'record_file', 'log_directory'):
        assert parameter in script and parameter in launch_text, parameter


def _launch_available() -> str:
    """'' when launch and launch_ros import, else the reason to skip."""
    for module in ('launch', 'launch_ros'):
        if importlib.util.find_spec(module) is None:
            return f'{module} is not importable (not on PyPI; needs a ROS 2 install)'
    return ''


RUN_LAUNCH = textwrap.dedent('''
    import sys
    import launch
    from launch.actions import IncludeLaunchDescription
    from launch.launch_description_sources import PythonLaunchDescriptionSource
    service = launch.LaunchService(argv=sys.argv[2:])
    service.include_launch_description(IncludeLaunchDescription(
        PythonLaunchDescriptionSource(sys.argv[1]),
        launch_arguments=[tuple(a.split(':=', 1)) for a in sys.argv[2:]]))
    sys.exit(service.run())
''')


@pytest.mark.ros
@pytest.mark.skipif(bool(_launch_available()), reason=_launch_available() or 'available')
def test_launch_file_runs_the_graph_and_the_goal(tmp_path):
    """What ``ros2 launch bin_picking empty_basket.launch.py ...`` does, through the launch
    API: the graph comes up, the goal runs on a one-cube basket, the run is recorded and the
    launch ends by itself when the goal client exits."""
    from mcap.reader import make_reader

    installed = Path(sys.prefix) / 'share' / 'bin_picking' / 'launch' / 'empty_basket.launch.py'
    record = tmp_path / 'run.mcap'
    log = tmp_path / 'launch.out'
    arguments = ['planner:=locomo', 'objects:=1', 'object_set:=cube', 'seed:=3',
                 f'record:={record}', f'run_dir:={tmp_path / "runs"}', 'hand:=pg70']
    with open(log, 'w') as out:
        process = subprocess.Popen([sys.executable, '-c', RUN_LAUNCH, str(installed)]
                                   + arguments, stdout=out, stderr=subprocess.STDOUT,
                                   start_new_session=True, env=dict(os.environ))
        try:
            code = process.wait(timeout=420)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGINT)
            time.sleep(5)
            os.killpg(process.pid, signal.SIGKILL)
            pytest.fail('the launch did not end within 420 s:\n' + log.read_text()[-3000:])
    text = log.read_text()
    assert code == 0, text[-3000:]
    assert '[send_goal] run ended: ' in text, text[-3000:]
    for node in NODES:
        assert f'[{node}-' in text, f'{node} was not started by the launch file'
    with open(record, 'rb') as stream:
        topics = {}
        for _, channel, _ in make_reader(stream).iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
    assert topics.get('/bin_picking/capture_cloud', 0) >= 1
    assert topics.get('/bin_picking/attempt', 0) >= 1
    assert topics.get('/bin_picking/result') == 1
