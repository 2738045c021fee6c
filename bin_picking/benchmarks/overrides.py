"""``--set SECTION.FIELD=VALUE`` overrides of the benchmarks: parsing and validation.

Sections name the settings types of the scene: ``executive`` (config/executive.yaml),
``cell`` (robot_driver.yaml), ``detector`` (basket_detector.yaml), ``haf`` and ``locomo``
(the planners' files). Values are YAML. No ROS.
"""
from __future__ import annotations

from typing import Dict, Sequence, Tuple

OVERRIDE_SECTIONS = ('executive', 'cell', 'detector', 'haf', 'locomo')

Overrides = Tuple[Tuple[str, str, object], ...]     # (section, field, value)


def parse_overrides(texts: Sequence[str]) -> Overrides:
    """``section.field=value`` strings (value in YAML) -> ((section, field, value), ...).

    Raises ValueError for a malformed text or an unknown section; unknown fields fail when
    the settings load (:func:`validate_overrides`).
    """
    import yaml
    parsed = []
    for text in texts or ():
        name, separator, value = text.partition('=')
        section, dot, field_name = name.strip().partition('.')
        if not separator or not dot or not field_name:
            raise ValueError(f'override {text!r} is not section.field=value')
        if section not in OVERRIDE_SECTIONS:
            raise ValueError(f'override {text!r}: unknown section {section!r}; use one of '
                             f'{list(OVERRIDE_SECTIONS)}')
        value = yaml.safe_load(value)
        if isinstance(value, list):
            value = tuple(value)
        parsed.append((section, field_name.strip(), value))
    return tuple(parsed)


def section_values(overrides: Overrides, section: str) -> Dict[str, object]:
    """The overridden fields of one section: field -> value."""
    return {name: value for where, name, value in overrides if where == section}


def validate_overrides(overrides: Overrides) -> None:
    """Load every overridden settings type once: SettingsError (ValueError) names an
    unknown field or a value out of range before any scene starts."""
    sections: Dict[str, Dict[str, object]] = {}
    for section, name, value in overrides:
        sections.setdefault(section, {})[name] = value
    for section, values in sections.items():
        if section == 'executive':
            from bin_picking.executive.settings import load_executive_settings as load
        elif section == 'cell':
            from bin_picking.robot_driver.cell_settings import load_cell_settings as load
        elif section == 'detector':
            from bin_picking.basket_detector.detection import load_detector_settings as load
        elif section == 'haf':
            from bin_picking.haf_grasping.settings import load_haf_settings as load
        else:
            from bin_picking.locomo_grasping.settings import load_locomo_settings as load
        load(**values)
