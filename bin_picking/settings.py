"""Typed, frozen settings objects whose defaults come from ``config/<node>.yaml``.

Each node's tunables are one frozen dataclass in its pure core. Fields are declared with
:func:`setting` (description, range, choices); their default values live in the node's YAML
file (``<node_name>: ros__parameters: ...``), the same file ``--params-file`` takes, so there
is one source of defaults for ROS nodes, command-line tools, benchmarks and tests.

Checks belong to the declaration: a field's range, choices and (for lists) its length are
given to :func:`setting`; a check across fields is the settings class's ``check(self)``
method (raise :class:`SettingsError`), which :func:`settings_from_mapping` calls after the
field checks. Constructors of the cores then take the settings as valid.

Pure Python: no rclpy. ``bin_picking.ros_parameters`` declares the same fields as ROS
parameters.
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys
import typing
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Sequence, Type, TypeVar

import yaml

T = TypeVar('T')

SCALAR_TYPES = (bool, int, float, str)


class SettingsError(ValueError):
    """A parameter value that is missing, of the wrong type or out of its range."""


FIXED_REASON = 'the node builds its core from it once, at start-up'


def setting(description: str, low: Optional[float] = None, high: Optional[float] = None,
            choices: Optional[Sequence[str]] = None, size: Optional[int] = None,
            dynamic: bool = False, fixed_reason: str = '') -> Any:
    """Declare a settings field: a description with units, an inclusive range or choices.

    For sequence fields the range applies to every element, and ``size`` (if given) is the
    number of elements the list must have. ``dynamic``: the running node may take a new
    value (``ros2 param set``), validated like the start-up value; otherwise the value is
    fixed at start-up and a change is refused with ``fixed_reason`` (default FIXED_REASON)
    as the reason.
    """
    return dataclasses.field(metadata={'description': description, 'low': low, 'high': high,
                                       'choices': tuple(choices) if choices else None,
                                       'size': size, 'dynamic': bool(dynamic),
                                       'fixed_reason': fixed_reason or FIXED_REASON})


def field_specs(settings_type: type) -> Dict[str, dict]:
    """name -> {'type': scalar type, 'sequence': bool, 'description', 'low', 'high',
    'choices', 'size', 'dynamic', 'fixed_reason'} for every field of a settings
    dataclass."""
    hints = typing.get_type_hints(settings_type)
    specs = {}
    for spec_field in dataclasses.fields(settings_type):
        hint = hints[spec_field.name]
        origin = typing.get_origin(hint)
        if origin in (tuple, list):
            element = typing.get_args(hint)[0]
            sequence = True
        else:
            element, sequence = hint, False
        if element not in SCALAR_TYPES:
            raise TypeError(f'{settings_type.__name__}.{spec_field.name}: unsupported type {hint}')
        specs[spec_field.name] = dict({'dynamic': False, 'fixed_reason': FIXED_REASON},
                                      **spec_field.metadata, type=element, sequence=sequence)
        specs[spec_field.name].setdefault('size', None)
    return specs


def _coerce(name: str, value: Any, spec: dict) -> Any:
    kind = spec['type']
    if kind is bool:
        if not isinstance(value, bool):
            raise SettingsError(f'parameter {name!r} must be true or false, got {value!r}')
        return value
    if kind is str:
        if not isinstance(value, str):
            raise SettingsError(f'parameter {name!r} must be a string, got {value!r}')
        if spec.get('choices') and value not in spec['choices']:
            raise SettingsError(f'parameter {name!r} must be one of {list(spec["choices"])}, '
                                f'got {value!r}')
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SettingsError(f'parameter {name!r} must be a number, got {value!r}')
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise SettingsError(f'parameter {name!r} must be an integer, got {value!r}')
        value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise SettingsError(f'parameter {name!r} must be finite, got {value!r}')
    low, high = spec.get('low'), spec.get('high')
    if (low is not None and value < low) or (high is not None and value > high):
        raise SettingsError(f'parameter {name!r} = {value} is outside its range '
                            f'[{low}, {high}] ({spec["description"]})')
    return value


def settings_from_mapping(settings_type: Type[T], values: Mapping[str, Any]) -> T:
    """Validate ``values`` (every field, nothing else) into a frozen ``settings_type``.

    Raises SettingsError naming the first missing, unknown, mistyped or out-of-range value,
    a list of the wrong length, or the failed cross-field check (``check()`` of the class).
    """
    specs = field_specs(settings_type)
    unknown = sorted(set(values) - set(specs))
    if unknown:
        raise SettingsError(f'unknown parameters for {settings_type.__name__}: {unknown}')
    missing = sorted(set(specs) - set(values))
    if missing:
        raise SettingsError(f'missing parameters for {settings_type.__name__}: {missing}')
    kwargs = {}
    for name, spec in specs.items():
        value = values[name]
        if spec['sequence']:
            if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
                raise SettingsError(f'parameter {name!r} must be a list, got {value!r}')
            if spec['size'] is not None and len(value) != spec['size']:
                raise SettingsError(f'parameter {name!r} must have {spec["size"]} values, got '
                                    f'{len(value)}: {list(value)} ({spec["description"]})')
            kwargs[name] = tuple(_coerce(f'{name}[{i}]', item, spec)
                                 for i, item in enumerate(value))
        else:
            kwargs[name] = _coerce(name, value, spec)
    settings = settings_type(**kwargs)
    check = getattr(settings, 'check', None)
    if callable(check):
        check()
    return settings


def settings_values(settings: Any) -> Dict[str, Any]:
    """name -> value of every field of a settings object (sequences as tuples)."""
    return {spec_field.name: getattr(settings, spec_field.name)
            for spec_field in dataclasses.fields(settings)}


def config_directory() -> Path:
    """Folder holding the installed ``config/*.yaml`` files.

    Looked up in this order: ``$BIN_PICKING_CONFIG_DIR``; the ament index (colcon install);
    ``<sys.prefix>/share/bin_picking/config`` (pip install into a venv); the source tree.
    """
    env = os.environ.get('BIN_PICKING_CONFIG_DIR')
    candidates = [Path(env)] if env else []
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('bin_picking')) / 'config')
    except Exception:  # not installed through the ament index: try the other places
        pass
    candidates.append(Path(sys.prefix) / 'share' / 'bin_picking' / 'config')
    candidates.append(Path(__file__).resolve().parent.parent / 'config')
    for candidate in candidates:
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError('no bin_picking config directory found in: '
                            + ', '.join(str(c) for c in candidates))


def read_parameters_file(path: os.PathLike, node_name: str) -> Dict[str, Any]:
    """The ``node_name: ros__parameters:`` mapping of a ROS 2 parameters YAML file.

    Keys under ``/**`` are merged in first, so a file written for ``--params-file`` works.
    """
    with open(path) as stream:
        document = yaml.safe_load(stream) or {}
    values: Dict[str, Any] = {}
    for key in ('/**', node_name, '/' + node_name):
        section = document.get(key) or {}
        values.update(section.get('ros__parameters') or {})
    if not values:
        raise SettingsError(f'{path} has no "{node_name}: ros__parameters:" section')
    return values


def default_values(node_name: str, config_file: Optional[str] = None) -> Dict[str, Any]:
    """Default parameter values of a node, from ``config/<config_file or node_name>.yaml``."""
    path = config_directory() / f'{config_file or node_name}.yaml'
    return read_parameters_file(path, node_name)


def load_settings(settings_type: Type[T], node_name: str,
                  overrides: Optional[Mapping[str, Any]] = None,
                  config_file: Optional[str] = None) -> T:
    """Defaults from the node's YAML file, with ``overrides`` applied, validated and frozen."""
    values = default_values(node_name, config_file)
    values.update(overrides or {})
    return settings_from_mapping(settings_type, values)
