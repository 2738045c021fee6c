"""Declare a settings dataclass as ROS 2 parameters and read it back validated.

Every field becomes one parameter with its description and range; the default comes from the
node's ``config/<node>.yaml``; values given with ``--params-file`` or ``-p`` override it.
Parameters are read-only after start-up: the node validates them once into a frozen object.
"""
from __future__ import annotations

from typing import Optional, Type, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import ParameterType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from bin_picking.settings import default_values, field_specs, settings_from_mapping
from bin_picking.settings import SettingsError

T = TypeVar('T')

_PARAMETER_TYPES = {
    (bool, False): ParameterType.PARAMETER_BOOL,
    (int, False): ParameterType.PARAMETER_INTEGER,
    (float, False): ParameterType.PARAMETER_DOUBLE,
    (str, False): ParameterType.PARAMETER_STRING,
    (bool, True): ParameterType.PARAMETER_BOOL_ARRAY,
    (int, True): ParameterType.PARAMETER_INTEGER_ARRAY,
    (float, True): ParameterType.PARAMETER_DOUBLE_ARRAY,
    (str, True): ParameterType.PARAMETER_STRING_ARRAY,
}


def declare_settings(node: Node, settings_type: Type[T],
                     config_file: Optional[str] = None) -> T:
    """Declare every field of ``settings_type`` on ``node`` and return the validated settings.

    Defaults: ``config/<config_file or node name>.yaml``. Raises SettingsError (a ValueError)
    with a message naming the parameter when a value is missing, mistyped or out of range.
    """
    defaults = default_values(node.get_name(), config_file)
    values = {}
    for name, spec in field_specs(settings_type).items():
        descriptor = ParameterDescriptor(
            name=name, type=_PARAMETER_TYPES[(spec['type'], spec['sequence'])],
            description=spec['description'], read_only=True)
        if spec['choices']:
            descriptor.additional_constraints = 'one of: ' + ', '.join(spec['choices'])
        if spec['size'] is not None:
            descriptor.additional_constraints = f'exactly {spec["size"]} values'
        if spec['type'] is float and (spec['low'] is not None or spec['high'] is not None):
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(spec['low'] if spec['low'] is not None else -1e300),
                to_value=float(spec['high'] if spec['high'] is not None else 1e300), step=0.0)]
        elif spec['type'] is int and (spec['low'] is not None or spec['high'] is not None):
            descriptor.integer_range = [IntegerRange(
                from_value=int(spec['low'] if spec['low'] is not None else -2 ** 62),
                to_value=int(spec['high'] if spec['high'] is not None else 2 ** 62), step=1)]
        default = defaults.get(name)
        if spec['type'] is float and default is not None:
            default = [float(v) for v in default] if spec['sequence'] else float(default)
        try:
            if default is None or (spec['sequence'] and len(default) == 0):
                # an empty list has no ROS type of its own: declare by type, read back as []
                node.declare_parameter(name, Parameter.Type(descriptor.type), descriptor)
            else:
                node.declare_parameter(name, default, descriptor)
        except (InvalidParameterValueException, InvalidParameterTypeException) as error:
            raise SettingsError(f'parameter {name!r} ({spec["description"]}): {error}') \
                from error
        value = node.get_parameter_or(name, Parameter(name, value=None)).value
        values[name] = [] if value is None and spec['sequence'] else value
    return settings_from_mapping(settings_type, values)
