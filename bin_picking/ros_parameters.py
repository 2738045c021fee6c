"""Declare a settings dataclass as ROS 2 parameters and read it back validated.

Every field becomes one parameter with its description and range; the default comes from the
executable's ``config/<node>.yaml`` (found by its default node name, whatever the node is
renamed to at run time); values given with ``--params-file`` or ``-p`` override it. The
node validates them once at start-up into a frozen settings object.

At run time (``ros2 param set``), a field declared ``setting(..., dynamic=True)`` may change:
the new values are validated together with the others into a *new* frozen settings object,
handed to the node's ``on_change`` (which may refuse it with a ValueError), and only then
taken; any refusal is a ``SetParametersResult`` with the reason. A field that is not dynamic
is refused with the reason it is fixed (the demo_nodes_py set-parameters-callback pattern).
"""
from __future__ import annotations

import difflib
from typing import Callable, Dict, List, Optional, Type, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from bin_picking.settings import default_values, field_specs, settings_from_mapping
from bin_picking.settings import SettingsError, settings_values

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

# parameters every rclpy node has or that rclpy itself reads: never "unknown"
_ROS_OWN_PARAMETERS = ('use_sim_time', 'start_type_description_service')


def _descriptor(name: str, spec: dict) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(
        name=name, type=_PARAMETER_TYPES[(spec['type'], spec['sequence'])],
        description=spec['description'], read_only=False)
    constraints = []
    if spec['choices']:
        constraints.append('one of: ' + ', '.join(spec['choices']))
    if spec.get('size') is not None:
        constraints.append(f'exactly {spec["size"]} values')
    constraints.append('changeable at run time' if spec['dynamic']
                       else f'fixed at start-up ({spec["fixed_reason"]})')
    descriptor.additional_constraints = '; '.join(constraints)
    if spec['type'] is float and (spec['low'] is not None or spec['high'] is not None):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(spec['low'] if spec['low'] is not None else -1e300),
            to_value=float(spec['high'] if spec['high'] is not None else 1e300), step=0.0)]
    elif spec['type'] is int and (spec['low'] is not None or spec['high'] is not None):
        descriptor.integer_range = [IntegerRange(
            from_value=int(spec['low'] if spec['low'] is not None else -2 ** 62),
            to_value=int(spec['high'] if spec['high'] is not None else 2 ** 62), step=1)]
    return descriptor


def declare_settings(node: Node, settings_type: Type[T], config_name: str,
                     on_change: Optional[Callable[[T], None]] = None) -> T:
    """Declare every field of ``settings_type`` on ``node`` and return the validated settings.

    Defaults: the ``<config_name>: ros__parameters:`` section of ``config/<config_name>.yaml``.
    ``config_name`` is the executable's default node name, never the run-time name, so a node
    renamed with ``-r __node:=other`` or started in a namespace keeps its defaults (its own
    ``--params-file`` and ``-p`` values still override them). Raises SettingsError (a
    ValueError) with a message naming the parameter when a value is missing, mistyped or out
    of range.
    Names given at start-up (``-p``, a params file) that are not fields are warned about.
    ``on_change(new_settings)`` is called for every accepted run-time change of dynamic
    fields; without it every run-time change is refused.
    """
    defaults = default_values(config_name)
    specs = field_specs(settings_type)
    values = {}
    for name, spec in specs.items():
        descriptor = _descriptor(name, spec)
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
    settings = settings_from_mapping(settings_type, values)
    warn_unknown_overrides(node, list(specs))
    current = [settings]

    def on_set(parameters: List[Parameter]) -> SetParametersResult:
        result = _apply_change(current[0], settings_type, specs, parameters, on_change)
        if isinstance(result, SetParametersResult):
            node.get_logger().warning(f'parameter change refused: {result.reason}')
            return result
        if result is not current[0]:
            current[0] = result
            node.get_logger().info('parameters changed: ' + ', '.join(
                f'{p.name}={p.value!r}' for p in parameters if p.name in specs))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return settings


def _apply_change(settings, settings_type, specs: Dict[str, dict],
                  parameters: List[Parameter], on_change):
    """The new settings object, or a refusing SetParametersResult with the reason."""
    changes = {p.name: p.value for p in parameters if p.name in specs}
    if not changes:
        return settings
    fixed = [name for name in changes if not specs[name]['dynamic']]
    if fixed:
        reasons = '; '.join(f'{name} is fixed at start-up: {specs[name]["fixed_reason"]}'
                            for name in fixed)
        return SetParametersResult(
            successful=False, reason=f'{reasons}. Restart the node with -p NAME:=VALUE')
    if on_change is None:
        return SetParametersResult(successful=False,
                                   reason='this node reads its parameters only at start-up')
    values = settings_values(settings)
    for name, value in changes.items():
        spec = specs[name]
        if spec['sequence']:
            value = [] if value is None else list(value)
        if spec['type'] is float and value is not None:
            value = [float(v) for v in value] if spec['sequence'] else float(value)
        values[name] = value
    try:
        new_settings = settings_from_mapping(settings_type, values)
        on_change(new_settings)
    except ValueError as error:     # SettingsError, or the core refusing the combination
        return SetParametersResult(successful=False, reason=str(error))
    return new_settings


def warn_unknown_overrides(node: Node, declared: List[str]) -> List[str]:
    """Warn about parameter names given at start-up that ``node`` does not declare; return
    them (they would otherwise be ignored without a word, e.g. a misspelt ``-p``)."""
    overrides = getattr(node, '_parameter_overrides', None) or {}
    known = set(declared) | set(_ROS_OWN_PARAMETERS)
    unknown = sorted(name for name in overrides
                     if name not in known and not name.startswith('qos_overrides.'))
    for name in unknown:
        close = difflib.get_close_matches(name, declared, n=1)
        hint = f'; did you mean {close[0]!r}?' if close else ''
        node.get_logger().warning(f'parameter {name!r} given at start-up is not a parameter '
                                  f'of this node and is ignored{hint}')
    return unknown
