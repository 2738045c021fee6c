"""Node processes renamed, in namespaces, side by side; one hand per cell; UDP-only transport.

Real node processes (the installed launchers), as ``ros2 run bin_picking <node> --ros-args
-r __node:=...`` starts them:

- a renamed detector (with its params file, as a launch ``Node(name=...)`` passes it) and one
  in a namespace serve side by side; before the config name was decoupled from the run-time
  name the renamed one died with ``FileNotFoundError .../config/detector2.yaml``;
- two HAF planners with different hands run side by side, each reports its own hand, and the
  one whose hand is not the driver's says so at start, naming both hands;
- while these graphs run, no process of theirs (nor this test process) maps or holds a Fast
  DDS shared-memory file in /dev/shm: the transport is UDP only (issue 12 item 10; under
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` rmw_fastrtps added shared memory to every
  participant).
"""
import os
import sys
import time
from pathlib import Path

import pytest

from conftest import call_service

pytestmark = pytest.mark.ros

CONFIG = Path(sys.prefix) / 'share' / 'bin_picking' / 'config'


def _group_pids(pgid: int) -> list:
    """Every live process of process group ``pgid``."""
    pids = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / 'stat').read_text().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid:
            pids.append(int(entry.name))
    return pids


def fast_dds_shared_memory(pid: int) -> set:
    """/dev/shm files of Fast DDS (``fastrtps_*``, ``sem.fastrtps_*``) that ``pid`` maps or
    has open."""
    found = set()
    proc = Path('/proc') / str(pid)
    try:
        for line in (proc / 'maps').read_text().splitlines():
            if '/dev/shm/' in line and 'fastrtps' in line:
                found.add(line.split()[-1])
        for fd in (proc / 'fd').iterdir():
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith('/dev/shm/') and 'fastrtps' in target:
                found.add(target)
    except OSError:
        pass
    return found


def assert_udp_only(processes) -> None:
    """No node process (whole process groups) and not this process use Fast DDS SHM."""
    used = {}
    for node_process in processes:
        assert node_process.process.poll() is None, node_process.output()[-2000:]
        for pid in _group_pids(node_process.process.pid):
            if fast_dds_shared_memory(pid):
                used[pid] = sorted(fast_dds_shared_memory(pid))
    own = fast_dds_shared_memory(os.getpid())
    assert not own, f'the test process maps Fast DDS shared memory: {sorted(own)}'
    assert not used, f'node processes map Fast DDS shared memory: {used}'


def _wait_for_output(node_process, text: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        output = node_process.output()
        if text in output:
            return output
        assert node_process.process.poll() is None, output[-3000:]
        time.sleep(0.2)
    pytest.fail(f'{text!r} not printed within {timeout} s:\n{node_process.output()[-3000:]}')


def test_renamed_and_namespaced_detectors_serve_side_by_side(start_node, ros_context,
                                                             ros_executor):
    from rclpy.node import Node

    from bin_picking_interfaces.srv import DetectBasket
    renamed = start_node('basket_detector', [
        '--ros-args', '-r', '__node:=detector2',
        '--params-file', str(CONFIG / 'basket_detector.yaml')])
    namespaced = start_node('basket_detector', ['--ros-args', '-r', '__ns:=/cell2'])
    client = Node('naming_test_client', context=ros_context)
    ros_executor.add_node(client)
    try:
        for service in ('/detector2/detect_basket', '/cell2/basket_detector/detect_basket'):
            reply = call_service(client, ros_executor, DetectBasket, service,
                                 DetectBasket.Request(), timeout=60.0)
            # an empty cloud is refused with a message: the node is up and serving
            assert not reply.success and reply.message, service
        assert 'FileNotFoundError' not in renamed.output()
        assert_udp_only([renamed, namespaced])
    finally:
        client.destroy_node()


def test_two_planners_with_different_hands_and_the_hand_check(start_node, ros_context,
                                                              ros_executor):
    from rcl_interfaces.srv import GetParameters
    from rclpy.node import Node

    driver = start_node('robot_driver', ['--ros-args', '-p', 'hand_profile:=pg70'])
    same = start_node('haf_grasp_planner', [
        '--ros-args', '-r', '__node:=haf_pg70', '-p', 'hand_profile:=pg70'])
    other = start_node('haf_grasp_planner', [
        '--ros-args', '-r', '__node:=haf_sensorhand', '-p', 'hand_profile:=sensorhand'])
    client = Node('hand_test_client', context=ros_context)
    ros_executor.add_node(client)
    try:
        for name, hand in (('haf_pg70', 'pg70'), ('haf_sensorhand', 'sensorhand')):
            reply = call_service(client, ros_executor, GetParameters,
                                 f'/{name}/get_parameters',
                                 GetParameters.Request(names=['hand_profile']), timeout=60.0)
            assert reply.values[0].string_value == hand, name
        warning = _wait_for_output(other, 'hand mismatch', timeout=90.0)
        line = next(text for text in warning.splitlines() if 'hand mismatch' in text)
        assert 'WARN' in line and "'sensorhand'" in line and "'pg70'" in line, line
        agreed = _wait_for_output(same, 'hand check: hand pg70 here and on the driver',
                                  timeout=30.0)
        assert 'hand mismatch' not in agreed
        assert_udp_only([driver, same, other])
    finally:
        client.destroy_node()
