"""The robot_driver node in-process with object-world sets: a generated folder as its
object_set parameter, and a named set asked for in a reset request."""
from __future__ import annotations

import pytest

from conftest import call_service

pytestmark = pytest.mark.ros


def test_driver_loads_a_generated_folder_and_a_named_set(ros_context, ros_executor, tmp_path,
                                                         monkeypatch):
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from bin_picking import object_world
    from bin_picking.robot_driver.robot_driver_node import RobotDriverNode
    from bin_picking_interfaces.srv import ResetScene, SceneState

    folder = tmp_path / 'objects'
    object_world.generate_set(folder, ['cylinder', 'ring'], 2, seed=8, split='train')
    small = object_world.NamedSet('household-eval', count=1, seed=900001, split='eval',
                                  families=('cone', 'mug'))
    monkeypatch.setitem(object_world.NAMED_OBJECT_SETS, 'household-eval', small)
    monkeypatch.setenv('BIN_PICKING_OBJECT_CACHE', str(tmp_path / 'cache'))
    node = RobotDriverNode(context=ros_context, parameter_overrides=[
        Parameter('floating_hand', value=True), Parameter('object_count', value=3),
        Parameter('object_set', value=str(folder))])
    client = Node('object_world_test_client', context=ros_context)
    ros_executor.add_node(node)
    ros_executor.add_node(client)
    try:
        def names_after(**fields):
            request = ResetScene.Request(object_count=-1)
            for name, value in fields.items():
                setattr(request, name, value)
            reply = call_service(client, ros_executor, ResetScene, '/robot_driver/reset_scene',
                                 request)
            assert reply.success, reply.message
            state = call_service(client, ros_executor, SceneState, '/robot_driver/scene_state',
                                 SceneState.Request())
            return [o.name for o in state.objects]

        names = names_after(seed=3)
        assert len(names) == 3
        assert all(name.split('/')[0] in ('cylinder', 'ring') for name in names)
        named = names_after(seed=4, object_count=2, object_set='household-eval')
        assert len(named) == 2
        assert set(named) <= {'cone/cone_000', 'mug/mug_000'}
    finally:
        client.destroy_node()
        node.destroy_node()
