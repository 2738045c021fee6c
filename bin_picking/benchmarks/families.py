"""Per-family figures of the benchmark protocols (the object world's families, issue 14).

An object's family is the first folder of its name in the set
(:func:`bin_picking.object_world.object_family`: 'mug/mug_002' -> 'mug'); objects of the
pybullet_data sets are their own family ('duck') or 'random_urdfs'.
"""
from __future__ import annotations

from typing import Dict, List, Sequence

from bin_picking.object_world import object_family
from bin_picking.outcomes import REMOVAL_OUTCOMES


def per_family(protocol: str, results: Sequence) -> Dict[str, Dict[str, float]]:
    """Figures per family over the scenes ``results`` (SceneResult) of one planner.

    Every protocol: ``objects`` (placed), ``removed`` (held by a successful grasp),
    ``attempts`` and ``failures`` (attempts aimed at an object of the family, i.e. the
    object nearest to the TCP of a failed grasp), ``grasp_success_rate``;
    single-object also ``trials``, ``successes`` and ``success_rate`` (first grasp).
    """
    families: Dict[str, Dict[str, float]] = {}

    def entry(name: str) -> Dict[str, float]:
        return families.setdefault(object_family(name), dict(
            objects=0, removed=0, attempts=0, failures=0, trials=0, successes=0))

    for result in results:
        for name in result.objects_placed:
            entry(name)['objects'] += 1
        for attempt in result.attempts:
            success = attempt['outcome'] in REMOVAL_OUTCOMES
            held = list(attempt.get('held_objects', []))
            target = attempt.get('object_name', '') or (held[0] if held else '')
            if target:
                entry(target)['attempts'] += 1
                entry(target)['failures'] += int(not success)
            if success:
                for name in held:
                    entry(name)['removed'] += 1
        if protocol == 'single-object' and result.spec.get('single_object'):
            single = entry(result.spec['single_object'])
            single['trials'] += 1
            single['successes'] += int(result.summary.get('objects_removed', 0) >= 1)
    for values in families.values():
        tries = values['attempts']
        values['grasp_success_rate'] = (tries - values['failures']) / tries if tries else 0.0
        if protocol == 'single-object':
            values['success_rate'] = (values['successes'] / values['trials']
                                      if values['trials'] else 0.0)
        else:
            del values['trials'], values['successes']
    return dict(sorted(families.items()))


def family_rows(summaries: Sequence[Dict], single: bool) -> List[List[str]]:
    """Markdown rows, one per family, one cell per planner: single-object 'rate
    (successes/trials)', else 'removed/objects, grasp success rate (failures/attempts)'."""
    names = sorted({name for s in summaries for name in s.get('per_family', {})})
    rows = []
    for name in names:
        cells = []
        for s in summaries:
            values = s.get('per_family', {}).get(name)
            if values is None:
                cells.append('-')
            elif single:
                cells.append(f'{100 * values["success_rate"]:.0f} % '
                             f'({values["successes"]}/{values["trials"]})')
            else:
                rate = (f'{100 * values["grasp_success_rate"]:.0f} %'
                        if values['attempts'] else '-')
                cells.append(f'{values["removed"]}/{values["objects"]}, {rate} '
                             f'({values["failures"]}/{values["attempts"]})')
        rows.append([name] + cells)
    return rows
