"""The executive node against the real nodes, each in its own process: faults.

- a planner that is down: the executive says so in feedback and uses the other planner when
  the goal allows it, and aborts with a message naming the planner when it does not;
- a planner that times out (the executive's planner_timeout below the planner's run time);
- the robot driver dying mid-run: the action aborts with a clear message, the JSON Lines
  log stays complete and parseable;
- cancel: the run stops after the current motion, the goal ends canceled.
"""
from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path
from typing import List, Tuple

import pytest

from bin_picking.executive.records import read_log
from conftest import call_service

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CONFIG = Path(sys.prefix) / 'share' / 'bin_picking' / 'config'
ALLOW, FORBID = 1, 2     # EmptyBasket.Goal.FALLBACK_ALLOW, FALLBACK_FORBID (checked below)


def node_args(name: str, *parameters: str) -> List[str]:
    """--ros-args with the node's installed config file and ``name:=value`` overrides."""
    arguments = ['--ros-args', '--params-file', str(CONFIG / f'{name}.yaml')]
    for parameter in parameters:
        arguments += ['-p', parameter]
    return arguments


def executive_args(log_directory: Path, *parameters: str) -> List[str]:
    return node_args('executive', f'log_directory:={log_directory}', 'service_wait:=2.0',
                     *parameters)


def reset_scene(node, executor, objects: int, seed: int) -> list:
    """A pile of ``objects`` cubes (quick to plan for: these tests are about faults)."""
    from bin_picking_interfaces.srv import ResetScene
    reply = call_service(node, executor, ResetScene, '/robot_driver/reset_scene',
                         ResetScene.Request(seed=seed, object_count=objects,
                                            object_set='cube'), timeout=120.0)
    assert reply.success, reply.message
    return list(reply.object_names)


def run_goal(node, executor, goal, timeout: float, on_feedback=None
             ) -> Tuple[int, object, list]:
    """Send an EmptyBasket goal from ``node``; return (status, result, feedback list)."""
    from rclpy.action import ActionClient

    from bin_picking.node_support import SERVICE_CLIENT_QOS
    from bin_picking_interfaces.action import EmptyBasket
    client = ActionClient(node, EmptyBasket, '/executive/empty_basket',
                          goal_service_qos_profile=SERVICE_CLIENT_QOS,
                          result_service_qos_profile=SERVICE_CLIENT_QOS,
                          cancel_service_qos_profile=SERVICE_CLIENT_QOS)
    deadline = time.monotonic() + 60.0
    while not client.server_is_ready():
        executor.spin_once(timeout_sec=0.1)
        assert time.monotonic() < deadline, 'the executive action server never appeared'
    feedback = []

    def collect(message):
        feedback.append(message.feedback)
        if on_feedback is not None:
            on_feedback(message.feedback)

    send = client.send_goal_async(goal, feedback_callback=collect)
    deadline = time.monotonic() + timeout
    while not send.done():
        executor.spin_once(timeout_sec=0.05)
        assert time.monotonic() < deadline
    handle = send.result()
    assert handle.accepted
    node.goal_handles = [handle]
    result = handle.get_result_async()
    while not result.done():
        executor.spin_once(timeout_sec=0.05)
        assert time.monotonic() < deadline, f'no result within {timeout} s; feedback {feedback}'
    client.destroy()
    return result.result().status, result.result().result, feedback


@pytest.fixture
def client_node(ros_context, ros_executor):
    from rclpy.node import Node
    node = Node('executive_test_client', context=ros_context)
    ros_executor.add_node(node)
    yield node
    node.destroy_node()


def assert_log_complete(path: str) -> list:
    """Every line of the log parses; the run's first and last records are there."""
    lines = [line for line in Path(path).read_text().splitlines() if line.strip()]
    records = read_log(path)
    assert len(records) == len(lines), 'a log line does not parse'
    assert records[0]['type'] == 'run_start' and records[-1]['type'] == 'run_end'
    return records


def test_planner_down_or_timing_out(start_node, client_node, ros_executor, tmp_path):
    from action_msgs.msg import GoalStatus

    from bin_picking_interfaces.action import EmptyBasket
    assert (ALLOW, FORBID) == (EmptyBasket.Goal.FALLBACK_ALLOW, EmptyBasket.Goal.FALLBACK_FORBID)
    start_node('robot_driver', node_args('robot_driver'))
    start_node('basket_detector', node_args('basket_detector'))
    start_node('locomo_grasp_planner', node_args('locomo_grasp_planner'))
    executive = start_node('executive', executive_args(tmp_path))     # no HAF planner running
    reset_scene(client_node, ros_executor, objects=2, seed=3)

    status, result, feedback = run_goal(
        client_node, ros_executor,
        EmptyBasket.Goal(planner='haf', fallback=ALLOW, max_attempts=1), timeout=240.0)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    down = [f for f in feedback if f.event == 'planner_unavailable']
    assert down and 'haf' in down[0].reason and 'not available' in down[0].reason
    events = [f for f in feedback if f.event]
    assert [f.event_number for f in events] == list(range(1, len(events) + 1))
    assert all(f.attempt == 0 and f.outcome == '' for f in events)
    assert any(f.event == 'planner_fallback' for f in events)
    attempts = [f for f in feedback if not f.event]
    assert all(f.attempt >= 1 for f in attempts)
    assert result.grasp_attempts == len(attempts) <= 1
    assert all(f.planner == 'locomo' for f in attempts)
    assert result.stop_reason in ('max_attempts', 'emptied', 'no_grasps'), result.message
    records = assert_log_complete(result.log_file)
    assert any(r.get('event') == 'planner_fallback' for r in records)

    status, result, feedback = run_goal(
        client_node, ros_executor,
        EmptyBasket.Goal(planner='haf', fallback=FORBID, max_attempts=1), timeout=120.0)
    assert status == GoalStatus.STATUS_ABORTED
    assert result.stop_reason == 'error' and 'haf' in result.message
    assert 'fallback is not allowed' in result.message
    assert result.grasp_attempts == 0
    assert executive.process.poll() is None, 'the executive must keep serving'

    # cancel: the run stops after the current motion (canceled at the first feedback: an
    # attempt, or a plan that found nothing, so the test does not depend on the planner)
    reset_scene(client_node, ros_executor, objects=3, seed=4)
    handles = []

    def cancel_at_first_feedback(feedback):
        if not handles:
            handles.append(feedback.attempts_done)
            for goal_handle in list(client_node.goal_handles):
                goal_handle.cancel_goal_async()

    status, result, feedback = run_goal(
        client_node, ros_executor, EmptyBasket.Goal(planner='locomo', fallback=FORBID),
        timeout=240.0, on_feedback=cancel_at_first_feedback)
    assert handles, f'no feedback before the run ended: {result.message}'
    assert status == GoalStatus.STATUS_CANCELED, result.message
    assert result.stop_reason == 'canceled'
    assert result.grasp_attempts <= handles[0] + 1   # the motion under way finishes
    assert assert_log_complete(result.log_file)[-1]['stop_reason'] == 'canceled'
    executive.stop()

    # the real LoCoMo planner cannot answer in 10 ms: a timeout, reported as such
    start_node('executive', executive_args(tmp_path, 'planner_timeout:=0.01'))
    status, result, feedback = run_goal(
        client_node, ros_executor,
        EmptyBasket.Goal(planner='locomo', fallback=FORBID, max_attempts=1),
        timeout=120.0)
    assert status == GoalStatus.STATUS_ABORTED
    assert 'did not answer within' in result.message and 'locomo' in result.message
    timed_out = [f for f in feedback if f.event == 'planner_unavailable']
    assert timed_out and 'did not answer within' in timed_out[0].reason


def test_driver_dying_mid_run_aborts_with_the_log_intact(start_node, client_node,
                                                         ros_executor, tmp_path):
    from action_msgs.msg import GoalStatus

    from bin_picking.executive.dds_profile import write_profile
    from bin_picking_interfaces.action import EmptyBasket
    # the start script's short DDS lease: the killed driver leaves the graph after 3 s
    profile = {'FASTRTPS_DEFAULT_PROFILES_FILE': str(write_profile(tmp_path / 'dds.xml'))}
    driver = start_node('robot_driver', node_args('robot_driver'), env=profile)
    start_node('basket_detector', node_args('basket_detector'))
    start_node('locomo_grasp_planner', node_args('locomo_grasp_planner'))
    executive = start_node('executive', executive_args(tmp_path))
    reset_scene(client_node, ros_executor, objects=4, seed=5)
    killed_after = []
    attempts_before_kill = []

    def kill_driver_at_first_feedback(feedback):
        # after an attempt, or after a plan that found nothing (the loop then captures
        # again): either way mid-run, whatever the planner makes of the scene
        if not killed_after:
            killed_after.append(time.monotonic())
            attempts_before_kill.append(feedback.attempts_done)
            os.killpg(driver.process.pid, signal.SIGKILL)

    started = time.monotonic()
    status, result, feedback = run_goal(
        client_node, ros_executor, EmptyBasket.Goal(planner='locomo', fallback=ALLOW),
        timeout=300.0, on_feedback=kill_driver_at_first_feedback)
    assert killed_after, f'the run ended before any feedback: {result.message}'
    assert status == GoalStatus.STATUS_ABORTED
    assert result.stop_reason == 'error'
    assert 'robot_driver' in result.message
    assert 'not available' in result.message or 'went away' in result.message \
        or 'did not answer' in result.message
    records = assert_log_complete(result.log_file)
    attempts = [r for r in records if r['type'] == 'attempt']
    assert [r['attempt'] for r in attempts] == list(range(1, attempts_before_kill[0] + 1)) \
        or [r['attempt'] for r in attempts] == list(range(1, attempts_before_kill[0] + 2))
    assert records[-1]['stop_reason'] == 'error'
    assert any(r.get('event') == 'stage_error' for r in records)
    # noticed within the lease (3 s) + the vanish grace (1 s) + the stage under way
    assert time.monotonic() - killed_after[0] < 15.0
    assert time.monotonic() - started < 120
    assert executive.process.poll() is None, 'the executive must survive the driver'


def test_default_goal_asks_both_planners_and_merges(start_node, client_node, ros_executor,
                                                    tmp_path):
    """Issue 14 item 4: ``both`` is the executive's default. A default goal ({}) asks the HAF
    and LoCoMo services of the graph, merges their grasps (each attempt records both
    planners' core times and ``requested_planner`` both); with HAF gone it goes on with
    LoCoMo alone (fallback allowed by default) and says so in feedback."""
    from action_msgs.msg import GoalStatus

    from bin_picking_interfaces.action import EmptyBasket
    start_node('robot_driver', node_args('robot_driver'))
    start_node('basket_detector', node_args('basket_detector'))
    haf = start_node('haf_grasp_planner', node_args('haf_grasp_planner'))
    start_node('locomo_grasp_planner', node_args('locomo_grasp_planner'))
    start_node('executive', executive_args(tmp_path))
    reset_scene(client_node, ros_executor, objects=2, seed=1)

    status, result, feedback = run_goal(client_node, ros_executor,
                                        EmptyBasket.Goal(max_attempts=1), timeout=300.0)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    records = assert_log_complete(result.log_file)
    assert records[0]['planner'] == 'both'
    assert not [f for f in feedback if f.event == 'planner_unavailable'], \
        [f.reason for f in feedback if f.event]
    attempts = [r for r in records if r['type'] == 'attempt']
    assert len(attempts) == 1, result.message
    assert attempts[0]['requested_planner'] == 'both'
    assert set(attempts[0]['timings']['planner_core']) == {'haf', 'locomo'}
    assert attempts[0]['planner'] in ('haf', 'locomo')
    assert 'merged_score' in attempts[0]

    haf.stop()
    status, result, feedback = run_goal(client_node, ros_executor,
                                        EmptyBasket.Goal(max_attempts=1), timeout=300.0)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    down = [f for f in feedback if f.event == 'planner_unavailable']
    assert down and down[0].planner == 'haf'
    records = assert_log_complete(result.log_file)
    assert records[0]['planner'] == 'both'
    attempts = [r for r in records if r['type'] == 'attempt']
    assert all(r['planner'] == 'locomo' for r in attempts)
    assert all(set(r['timings']['planner_core']) == {'locomo'} for r in attempts)


def test_a_recovery_push_through_the_graph(start_node, client_node, ros_executor, tmp_path):
    """Issue 14 item 4 through the nodes: the executive's own motion plan of every pick ends
    at a drop-off out of reach (its parameter), so no grasp is feasible; the executive asks
    the driver for a push (ExecuteGrasp mode push), records it as an attempt (outcome
    pushed, feedback event recovery) and stops with recoveries_exhausted after its one
    push."""
    from action_msgs.msg import GoalStatus

    from bin_picking_interfaces.action import EmptyBasket
    start_node('robot_driver', node_args('robot_driver'))
    start_node('basket_detector', node_args('basket_detector'))
    start_node('locomo_grasp_planner', node_args('locomo_grasp_planner'))
    start_node('executive', executive_args(
        tmp_path, 'motion_drop_off_position:=[1.9, 1.9, 0.25]', 'max_recoveries:=1',
        'replan_captures:=0', 'max_candidates:=2', 'max_variations:=1'))
    reset_scene(client_node, ros_executor, objects=3, seed=3)
    status, result, feedback = run_goal(
        client_node, ros_executor, EmptyBasket.Goal(planner='locomo', fallback=FORBID),
        timeout=400.0)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.stop_reason == 'recoveries_exhausted', result.message
    assert result.grasp_attempts == 1 and result.objects_removed == 0
    assert any(f.event == 'recovery' for f in feedback)
    pushes = [f for f in feedback if not f.event]
    assert [(f.planner, f.outcome) for f in pushes] == [('recovery', 'pushed')], \
        [(f.planner, f.outcome, f.reason) for f in pushes]
    records = assert_log_complete(result.log_file)
    attempts = [r for r in records if r['type'] == 'attempt']
    assert attempts[0]['kind'] == 'push' and attempts[0]['phase'] == 'push'
    assert attempts[0]['touched_objects'], attempts[0]['reason']
