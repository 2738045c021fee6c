"""Recording a run into MCAP: schemas decode, and a real run's file holds what happened.

- unit: messages written by RunRecorder decode again with mcap-ros2-support (the ros2msg
  schema text generated from the rclpy classes is complete and right);
- process layer: the executive (``record_file``) with the driver, detector and LoCoMo, each
  its own process, empties a one-cube basket; the file has one capture cloud, object cloud
  and basket per perception, one planned-grasp set per plan, every executed grasp, one
  attempt message per feedback message and the result, in the counts the goal reported.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import call_service

CONFIG = Path(sys.prefix) / 'share' / 'bin_picking' / 'config'


def read_back(path: Path) -> dict:
    """topic -> list of decoded messages (mcap-ros2-support)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    topics = {}
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        for schema, channel, _, decoded in reader.iter_decoded_messages():
            assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
            topics.setdefault(channel.topic, []).append(decoded)
    return topics


@pytest.mark.ros
def test_recorded_messages_decode_with_their_schemas(tmp_path):
    from geometry_msgs.msg import PoseArray
    from sensor_msgs.msg import PointField

    from bin_picking.executive.recorder import RunRecorder
    from bin_picking.grasp import GraspCandidate
    from bin_picking.ros_conversions import grasp_to_msg, make_header, xyz_to_cloud
    from bin_picking_interfaces.action import EmptyBasket

    points = np.random.default_rng(0).uniform(-0.1, 0.1, (50, 3)).astype(np.float32)
    cloud = xyz_to_cloud(points, make_header('world'))
    pose = np.eye(4)
    pose[:3, 3] = (0.6, 0.05, 0.1)
    fingers = np.array([[0.6, 0.03, 0.1], [0.6, 0.07, 0.1]])
    grasp = grasp_to_msg(GraspCandidate(pose=pose, opening_width=0.05, score=0.75,
                                        planner='haf', finger_points=fingers),
                         make_header('world'))
    recorder = RunRecorder(tmp_path / 'unit.mcap')
    recorder.write('/c', cloud)
    recorder.write('/g', grasp)
    recorder.write('/p', PoseArray(header=make_header('world'), poses=[grasp.pose] * 3))
    recorder.write('/a', EmptyBasket.Feedback(attempt=2, outcome='success', planner='haf'))
    assert recorder.close() == {'/c': 1, '/g': 1, '/p': 1, '/a': 1}
    topics = read_back(tmp_path / 'unit.mcap')
    decoded_cloud = topics['/c'][0]
    assert (decoded_cloud.width, decoded_cloud.header.frame_id) == (50, 'world')
    assert [f.datatype for f in decoded_cloud.fields] == [PointField.FLOAT32] * 3
    assert np.array_equal(np.frombuffer(bytes(decoded_cloud.data), np.float32).reshape(-1, 3),
                          points)
    decoded_grasp = topics['/g'][0]
    assert decoded_grasp.pose.position.x == pytest.approx(0.6)
    assert (decoded_grasp.score, decoded_grasp.planner) == (0.75, 'haf')
    assert len(topics['/p'][0].poses) == 3
    assert (topics['/a'][0].attempt, topics['/a'][0].outcome) == (2, 'success')


@pytest.mark.ros
@pytest.mark.slow
def test_a_recorded_run_holds_every_stage(start_node, ros_context, ros_executor, tmp_path):
    from rclpy.node import Node

    from bin_picking_interfaces.action import EmptyBasket
    from bin_picking_interfaces.srv import ResetScene
    from test_executive_node import run_goal

    record = tmp_path / 'run.mcap'

    def config(name, *parameters):
        arguments = ['--ros-args', '--params-file', str(CONFIG / f'{name}.yaml')]
        for parameter in parameters:
            arguments += ['-p', parameter]
        return arguments

    start_node('robot_driver', config('robot_driver'))
    start_node('basket_detector', config('basket_detector'))
    start_node('locomo_grasp_planner', config('locomo_grasp_planner'))
    executive = start_node('executive', config('executive', f'log_directory:={tmp_path}',
                                               f'record_file:={record}'))
    client = Node('recording_test_client', context=ros_context)
    ros_executor.add_node(client)
    try:
        reply = call_service(client, ros_executor, ResetScene, '/robot_driver/reset_scene',
                             ResetScene.Request(seed=3, object_count=1, object_set='cube'),
                             timeout=120.0)
        assert reply.success, reply.message
        _, result, feedback = run_goal(
            client, ros_executor, EmptyBasket.Goal(planner='locomo', allow_fallback=False),
            timeout=300.0)
    finally:
        client.destroy_node()
    assert record.is_file(), executive.output()[-3000:]
    topics = read_back(record)
    counts = {topic: len(messages) for topic, messages in topics.items()}
    perceptions = counts.get('/bin_picking/capture_cloud', 0)
    assert perceptions >= 1, counts
    assert counts['/bin_picking/object_cloud'] == perceptions
    assert counts['/bin_picking/basket'] == perceptions        # the basket is always found
    assert counts['/bin_picking/planned_grasps'] >= 1
    assert counts.get('/bin_picking/planned_grasp', 0) >= 1
    assert counts.get('/bin_picking/executed_grasp', 0) == result.grasp_attempts >= 1
    assert counts['/bin_picking/executed_grasp_pose'] == result.grasp_attempts
    assert counts['/bin_picking/attempt'] == len(feedback)
    assert [m.outcome for m in topics['/bin_picking/attempt']] == [f.outcome for f in feedback]
    assert counts['/bin_picking/result'] == 1
    recorded = topics['/bin_picking/result'][0]
    assert (recorded.objects_removed, recorded.grasp_attempts) == \
        (result.objects_removed, result.grasp_attempts)
    assert counts.get('/locomo_grasp_planner/markers', 0) >= 1
    assert counts.get('/basket_detector/basket_markers', 0) >= 1
    cloud = topics['/bin_picking/capture_cloud'][0]
    assert cloud.header.frame_id == 'world' and cloud.width * cloud.height > 1000
