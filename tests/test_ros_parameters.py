"""declare_settings: YAML defaults, --params-file overrides, descriptors, validation (rclpy)."""
from dataclasses import dataclass
from typing import Tuple

import pytest

from bin_picking.settings import SettingsError, setting

pytestmark = pytest.mark.ros


@dataclass(frozen=True)
class _PlannerSettings:
    resolution: float = setting('height grid cell size [m]', 0.001, 0.1)
    rolls: int = setting('number of hand rolls', 1, 24, dynamic=True)
    tilts: Tuple[float, ...] = setting('tilt angles [rad]', 0.0, 1.5, dynamic=True)
    hand: str = setting('hand profile', choices=['pg70', 'sensorhand'],
                        fixed_reason='the hand model is built at start-up')


@pytest.fixture
def config_dir(tmp_path, monkeypatch):
    (tmp_path / 'test_planner.yaml').write_text(
        'test_planner:\n  ros__parameters:\n    resolution: 0.01\n    rolls: 12\n'
        '    tilts: [0.0, 0.35]\n    hand: sensorhand\n')
    monkeypatch.setenv('BIN_PICKING_CONFIG_DIR', str(tmp_path))
    return tmp_path


def _node(context, arguments=None):
    from rclpy.node import Node
    return Node('test_planner', context=context, cli_args=arguments)


def test_defaults_come_from_the_yaml_file(ros_context, config_dir):
    from bin_picking.ros_parameters import declare_settings
    node = _node(ros_context)
    settings = declare_settings(node, _PlannerSettings, 'test_planner')
    assert settings == _PlannerSettings(0.01, 12, (0.0, 0.35), 'sensorhand')
    descriptor = node.describe_parameter('resolution')
    assert descriptor.description == 'height grid cell size [m]'
    assert not descriptor.read_only      # fixed ones are refused with a reason instead
    assert 'fixed at start-up' in descriptor.additional_constraints
    assert 'changeable at run time' in node.describe_parameter('rolls').additional_constraints
    assert descriptor.floating_point_range[0].from_value == pytest.approx(0.001)
    assert node.describe_parameter('rolls').integer_range[0].to_value == 24
    node.destroy_node()


def test_empty_list_default_and_override(ros_context, config_dir, tmp_path):
    from bin_picking.ros_parameters import declare_settings
    (config_dir / 'test_planner.yaml').write_text(
        'test_planner:\n  ros__parameters:\n    resolution: 0.01\n    rolls: 12\n'
        '    tilts: []\n    hand: pg70\n')
    node = _node(ros_context)
    assert declare_settings(node, _PlannerSettings, 'test_planner').tilts == ()
    node.destroy_node()
    node = _node(ros_context, ['--ros-args', '-p', 'tilts:=[0.2, 0.4]'])
    assert declare_settings(node, _PlannerSettings, 'test_planner').tilts == (0.2, 0.4)
    node.destroy_node()


def test_params_file_overrides_defaults(ros_context, config_dir, tmp_path):
    from bin_picking.ros_parameters import declare_settings
    params = tmp_path / 'override.yaml'
    params.write_text('test_planner:\n  ros__parameters:\n    rolls: 6\n    hand: pg70\n')
    node = _node(ros_context, ['--ros-args', '--params-file', str(params)])
    settings = declare_settings(node, _PlannerSettings, 'test_planner')
    assert (settings.rolls, settings.hand, settings.resolution) == (6, 'pg70', 0.01)
    node.destroy_node()


@pytest.mark.parametrize('override, message', [
    ('rolls:=30', 'rolls'), ('hand:=robotiq', 'must be one of'),
    ('resolution:=0.5', 'resolution')])
def test_invalid_values_are_refused_with_the_parameter_named(ros_context, config_dir,
                                                             override, message):
    from bin_picking.ros_parameters import declare_settings
    node = _node(ros_context, ['--ros-args', '-p', override])
    with pytest.raises(SettingsError, match=message):
        declare_settings(node, _PlannerSettings, 'test_planner')
    node.destroy_node()


def test_run_time_changes_are_validated_into_new_settings(ros_context, config_dir):
    from rclpy.parameter import Parameter

    from bin_picking.ros_parameters import declare_settings
    node = _node(ros_context)
    taken = []

    def take(settings):
        if settings.rolls == 13:
            raise ValueError('13 rolls do not suit this planner')
        taken.append(settings)

    first = declare_settings(node, _PlannerSettings, 'test_planner', on_change=take)
    result = node.set_parameters([Parameter('rolls', value=6)])[0]
    assert result.successful, result.reason
    assert taken[-1] == _PlannerSettings(0.01, 6, (0.0, 0.35), 'sensorhand')
    assert first.rolls == 12                       # frozen: a new object, not a mutation
    result = node.set_parameters([Parameter('tilts', value=[0.1, 2.0])])[0]
    assert not result.successful and "'tilts[1]'" in result.reason and '1.5' in result.reason
    result = node.set_parameters([Parameter('rolls', value=13)])[0]
    assert not result.successful and '13 rolls' in result.reason
    result = node.set_parameters([Parameter('rolls', value=0)])[0]   # rclpy's range check
    assert not result.successful
    result = node.set_parameters([Parameter('hand', value='pg70')])[0]
    assert not result.successful
    assert 'hand is fixed at start-up: the hand model is built at start-up' in result.reason
    result = node.set_parameters([Parameter('resolution', value=0.02)])[0]
    assert not result.successful and 'once, at start-up' in result.reason
    assert node.get_parameter('rolls').value == 6 and node.get_parameter('hand').value == \
        'sensorhand'
    assert len(taken) == 1
    node.destroy_node()


def test_without_on_change_every_run_time_change_is_refused(ros_context, config_dir):
    from rclpy.parameter import Parameter

    from bin_picking.ros_parameters import declare_settings
    node = _node(ros_context)
    declare_settings(node, _PlannerSettings, 'test_planner')
    result = node.set_parameters([Parameter('rolls', value=6)])[0]
    assert not result.successful and 'only at start-up' in result.reason
    node.destroy_node()


def test_unknown_start_up_names_are_warned_about(ros_context, config_dir):
    from bin_picking.ros_parameters import warn_unknown_overrides
    from bin_picking.ros_parameters import declare_settings
    node = _node(ros_context, ['--ros-args', '-p', 'rols:=3', '-p', 'rolls:=4'])
    assert declare_settings(node, _PlannerSettings, 'test_planner').rolls == 4
    assert warn_unknown_overrides(node, ['resolution', 'rolls', 'tilts', 'hand']) == ['rols']
    node.destroy_node()
