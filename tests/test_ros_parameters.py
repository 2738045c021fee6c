"""declare_settings: YAML defaults, --params-file overrides, descriptors, validation (rclpy)."""
from dataclasses import dataclass
from typing import Tuple

import pytest

from bin_picking.settings import SettingsError, setting

pytestmark = pytest.mark.ros


@dataclass(frozen=True)
class _PlannerSettings:
    resolution: float = setting('height grid cell size [m]', 0.001, 0.1)
    rolls: int = setting('number of hand rolls', 1, 24)
    tilts: Tuple[float, ...] = setting('tilt angles [rad]', 0.0, 1.5)
    hand: str = setting('hand profile', choices=['pg70', 'sensorhand'])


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
    settings = declare_settings(node, _PlannerSettings)
    assert settings == _PlannerSettings(0.01, 12, (0.0, 0.35), 'sensorhand')
    descriptor = node.describe_parameter('resolution')
    assert descriptor.description == 'height grid cell size [m]'
    assert descriptor.read_only
    assert descriptor.floating_point_range[0].from_value == pytest.approx(0.001)
    assert node.describe_parameter('rolls').integer_range[0].to_value == 24
    node.destroy_node()


def test_empty_list_default_and_override(ros_context, config_dir, tmp_path):
    from bin_picking.ros_parameters import declare_settings
    (config_dir / 'test_planner.yaml').write_text(
        'test_planner:\n  ros__parameters:\n    resolution: 0.01\n    rolls: 12\n'
        '    tilts: []\n    hand: pg70\n')
    node = _node(ros_context)
    assert declare_settings(node, _PlannerSettings).tilts == ()
    node.destroy_node()
    node = _node(ros_context, ['--ros-args', '-p', 'tilts:=[0.2, 0.4]'])
    assert declare_settings(node, _PlannerSettings).tilts == (0.2, 0.4)
    node.destroy_node()


def test_params_file_overrides_defaults(ros_context, config_dir, tmp_path):
    from bin_picking.ros_parameters import declare_settings
    params = tmp_path / 'override.yaml'
    params.write_text('test_planner:\n  ros__parameters:\n    rolls: 6\n    hand: pg70\n')
    node = _node(ros_context, ['--ros-args', '--params-file', str(params)])
    settings = declare_settings(node, _PlannerSettings)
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
        declare_settings(node, _PlannerSettings)
    node.destroy_node()
