"""Summaries of the protocol benchmarks: one JSON-ready object per planner and protocol.

Input: the :class:`~bin_picking.benchmarks.scenes.SceneResult` of every scene of one planner.
Everything is read from structured fields of the records (outcome, phase and touched
objects of each attempt, the stop reason and no-grasp cause of each run); no message is
parsed. Crashed scenes (an exception in a core) are counted on their own and left out of
every other figure.

To add figures, write a function ``(protocol, results) -> dict`` and append it to
:data:`SUMMARY_SECTIONS`: its keys are merged into every summary (per-family figures are
one such section). World frame, metres, seconds.
"""
from __future__ import annotations

import os
import platform
import sys
from typing import Callable, Dict, List, Sequence

import numpy as np

from bin_picking.outcomes import FailureClass, GraspOutcome, GraspPhase, NoGraspCause
from bin_picking.outcomes import StopReason

FAILURE_CLASS_ORDER = tuple(str(member) for member in FailureClass)

# The papers' own figures, shown beside ours.
PAPER_FIGURES = {
    'empty-basket': {'source': 'HAF paper, Table II/III (real robot, 10 x 7 objects)',
                     'objects_removed': '70/70', 'baskets_emptied': '10/10',
                     'grasp_failures': '22 in 92 tries', 'grasp_success_rate': 70 / 92,
                     'first_try_successes': '61/70'},
    'single-object': {'source': 'LoCoMo paper, Table I (real robot, 21 objects x 5 poses)',
                      'success_rate': 96 / 105},
    'pile': {'source': 'LoCoMo paper, Table II (3 heaps): 15 of 19 first attempts; '
                       'VGN reports its own rates on its object sets',
             'first_attempts': '15/19'},
}

_UNFINISHED = {
    StopReason.EMPTIED: 'seen as empty, yet objects left (ground truth; out of view?)',
    StopReason.MAX_CONSECUTIVE_FAILURES: 'failures in a row limit',
    StopReason.MAX_ATTEMPTS: 'attempt limit', StopReason.TIME_LIMIT: 'time limit',
    StopReason.ERROR: 'perception or core error', StopReason.CANCELED: 'canceled',
    StopReason.RECOVERIES_EXHAUSTED: 'no feasible grasp after the last recovery push',
}
_NO_GRASP = {
    NoGraspCause.PLANNER_FOUND_NONE: 'planner found no grasp',
    NoGraspCause.ONLY_REPEATS: 'no feasible grasp (only repeats of failed grasps)',
    NoGraspCause.UNREACHABLE: 'no feasible grasp (reachability)',
    NoGraspCause.COLLISION: 'no feasible grasp (collision check)',
    NoGraspCause.INFEASIBLE: 'no feasible grasp',
}


def failure_class(outcome: str) -> str:
    """Table IV class of a grasp outcome ('' for a removal; an unknown outcome counts as
    bad or missing data)."""
    try:
        verdict = GraspOutcome(outcome)
    except ValueError:
        return str(FailureClass.BAD_DATA)
    return str(verdict.failure_class or '')


def collision_kind(phase: str, touched_objects: Sequence[str]) -> str:
    """What a collision (on the approach or in transit) hit, from the attempt's phase and
    the names of the bodies the robot touched (as the cell reports them)."""
    if phase == GraspPhase.PRE_GRASP:
        return 'robot in collision at the pre-grasp pose'
    names = set(touched_objects)
    if 'table' in names:
        return 'table'
    if 'basket' in names:
        return 'basket'
    return 'an object' if names else 'unknown'


def unfinished_cause(stop_reason: str, no_grasp_cause: str = '') -> str:
    """Why a scene ended with objects left, from its stop reason and no-grasp cause."""
    if stop_reason == StopReason.NO_GRASPS:
        try:
            return _NO_GRASP[NoGraspCause(no_grasp_cause)]
        except ValueError:
            return 'no feasible grasp'
    try:
        return _UNFINISHED[StopReason(stop_reason)]
    except ValueError:
        return stop_reason


def _count(table: Dict[str, int], key: str) -> None:
    table[key] = table.get(key, 0) + 1


def summarise(protocol: str, planner: str, results: Sequence) -> Dict:
    """One summary object per planner and protocol (JSON-ready).

    Keys include ``planner``, ``runs``, ``scenes_crashed`` (and ``crashed_scenes``: index,
    seed, error), ``objects_total``, ``objects_removed``, ``baskets_emptied``,
    ``grasp_attempts``, ``grasp_failures``, ``first_try_successes``,
    ``grasp_success_rate`` (a recovery push is an attempt that removes nothing, so it counts
    as a failure here), ``recovery_pushes``, ``pushes_followed_by_a_removal`` (a successful
    grasp came later in the scene), ``grasp_success_rate_without_pushes`` (grasps only),
    ``mean_planning_s``, ``failure_causes`` (Table IV classes),
    ``per_object`` (Table III: tries, failures), ``per_run``, per protocol
    ``success_rate`` (single-object) or ``declutter_rate`` (pile), and the keys of every
    section in :data:`SUMMARY_SECTIONS`.
    """
    crashed = [result for result in results if result.crashed]
    results = [result for result in results if not result.crashed]
    per_object: Dict[str, Dict[str, int]] = {}
    causes = {name: 0 for name in FAILURE_CLASS_ORDER}
    outcomes: Dict[str, int] = {}
    stop_reasons: Dict[str, int] = {}
    per_run = []
    plan_times: List[float] = []
    totals = dict(objects_total=0, objects_removed=0, baskets_emptied=0, grasp_attempts=0,
                  grasp_failures=0, first_try_successes=0)
    no_grasp_runs = 0
    unfinished: Dict[str, int] = {}
    collisions: Dict[str, int] = {}
    on_basket: Dict[str, int] = {}
    pushes = pushes_with_removal_after = 0
    for result in results:
        s = result.summary
        placed = len(result.objects_placed)
        removed = int(s['objects_removed'])
        totals['objects_total'] += placed
        totals['objects_removed'] += removed
        totals['baskets_emptied'] += int(bool(s['basket_emptied']))
        totals['grasp_attempts'] += int(s['grasp_attempts'])
        totals['grasp_failures'] += int(s['grasp_failures'])
        totals['first_try_successes'] += int(s['first_try_successes'])
        _count(stop_reasons, result.stop_reason)
        if result.stop_reason in (StopReason.NO_GRASPS, StopReason.ERROR,
                                  StopReason.RECOVERIES_EXHAUSTED) and removed < placed:
            no_grasp_runs += 1
        if removed < placed:
            _count(unfinished, unfinished_cause(result.stop_reason,
                                                s.get('no_grasp_cause', '')))
        for name, tries in s.get('tries_per_object', {}).items():
            entry = per_object.setdefault(name, {'tries': 0, 'failures': 0, 'scenes': 0})
            entry['tries'] += int(tries)
            entry['failures'] += int(s.get('failures_per_object', {}).get(name, 0))
            entry['scenes'] += 1
        for name in result.objects_placed:
            per_object.setdefault(name, {'tries': 0, 'failures': 0, 'scenes': 0})
        for index, attempt in enumerate(result.attempts):
            if attempt.get('kind') == 'push':
                pushes += 1
                later = result.attempts[index + 1:]
                pushes_with_removal_after += int(any(
                    a.get('kind') != 'push' and not a['failure_class'] for a in later))
            _count(outcomes, attempt['outcome'])
            if attempt.get('kind') == 'push':   # a push that hit something is no grasp
                _count(causes, FailureClass.RECOVERY.value)     # collision: one class
                continue
            if attempt['failure_class']:
                _count(causes, attempt['failure_class'])
            if attempt.get('closes_on_basket') and attempt['failure_class']:
                _count(on_basket, attempt['outcome'])
            if failure_class(attempt['outcome']) == FailureClass.COLLISION:
                _count(collisions, collision_kind(attempt.get('phase', ''),
                                                  attempt.get('touched_objects', [])))
        plan_times.extend(call['seconds'] for call in result.plan_calls)
        per_run.append(dict(index=result.spec['index'], seed=result.spec['seed'],
                            object=result.spec.get('single_object', ''),
                            objects_placed=placed, objects_removed=removed,
                            basket_emptied=bool(s['basket_emptied']),
                            grasp_attempts=int(s['grasp_attempts']),
                            grasp_failures=int(s['grasp_failures']),
                            first_try_successes=int(s['first_try_successes']),
                            stop_reason=result.stop_reason, message=result.message,
                            failures_per_object=s.get('failures_per_object', {}),
                            tries_per_object=s.get('tries_per_object', {}),
                            scene_s=result.timings.get('scene_s', 0.0)))
    attempts = totals['grasp_attempts']
    successes = attempts - totals['grasp_failures']
    grasps = attempts - pushes
    summary = dict(protocol=protocol, planner=planner, runs=len(results),
                   scenes_crashed=len(crashed),
                   crashed_scenes=[dict(index=r.spec['index'], seed=r.spec['seed'],
                                        error=r.error) for r in crashed],
                   **totals, grasp_successes=successes,
                   grasp_success_rate=successes / attempts if attempts else 0.0,
                   recovery_pushes=pushes,
                   pushes_followed_by_a_removal=pushes_with_removal_after,
                   grasp_success_rate_without_pushes=successes / grasps if grasps else 0.0,
                   removal_rate=(totals['objects_removed'] / totals['objects_total']
                                 if totals['objects_total'] else 0.0),
                   mean_planning_s=float(np.mean(plan_times)) if plan_times else 0.0,
                   median_planning_s=float(np.median(plan_times)) if plan_times else 0.0,
                   planning_calls=len(plan_times),
                   failure_causes=causes, collisions_with=collisions,
                   failed_grasps_on_basket=on_basket, outcomes=outcomes,
                   stop_reasons=stop_reasons,
                   runs_ended_without_grasp=no_grasp_runs,
                   scenes_left_unfinished=unfinished, per_object=per_object,
                   per_run=per_run)
    for section in SUMMARY_SECTIONS:
        summary.update(section(protocol, results, summary))
    return summary


def _single_object_section(protocol: str, results: Sequence, summary: Dict) -> Dict:
    """single-object: first-grasp success rate overall and per object."""
    if protocol != 'single-object':
        return {}
    objects: Dict[str, Dict[str, int]] = {}
    for run in summary['per_run']:
        entry = objects.setdefault(run['object'], {'trials': 0, 'successes': 0})
        entry['trials'] += 1
        entry['successes'] += int(run['objects_removed'] >= 1)
    trials = sum(e['trials'] for e in objects.values())
    return dict(success_rate=(sum(e['successes'] for e in objects.values()) / trials
                              if trials else 0.0),
                per_object_success=objects)


def _pile_section(protocol: str, results: Sequence, summary: Dict) -> Dict:
    """pile: the declutter rate (objects removed / objects placed)."""
    return dict(declutter_rate=summary['removal_rate']) if protocol == 'pile' else {}


def _family_section(protocol: str, results: Sequence, summary: Dict) -> Dict:
    """Per-family figures of the object world (bin_picking.benchmarks.families)."""
    from bin_picking.benchmarks.families import per_family
    return dict(per_family=per_family(protocol, results))


def _motion_section(protocol: str, results: Sequence, summary: Dict) -> Dict:
    """Planned arm motion (issue 13): time per attempt with the motion, picks per hour of
    simulated time, and the grasps chosen but not planned (the executive's motion-plan
    check refused them, or the driver's plan failed) in the path-planning failure class."""
    attempts = [attempt for result in results for attempt in result.attempts]
    simulated = [a.get('simulated_s', 0.0) for a in attempts]
    wall = [a.get('plan_s', 0.0) + a.get('execute_s', 0.0) for a in attempts]
    motion_plan = [a.get('motion_s', {}).get('plan', 0.0) for a in attempts
                   if a.get('motion_s', {}).get('plan')]
    rejected = sum(int(a.get('planning_rejections', 0)) for a in attempts)
    causes = dict(summary['failure_causes'])
    causes[str(FailureClass.PATH_PLANNING)] = causes.get(str(FailureClass.PATH_PLANNING), 0) \
        + rejected
    total_simulated = float(np.sum(simulated)) if simulated else 0.0
    in_transit = sum(1 for a in attempts if a['outcome'] == GraspOutcome.COLLISION_IN_TRANSIT)
    return dict(
        failure_causes=causes, grasps_not_planned=rejected,
        collisions_in_transit=in_transit,
        simulated_s_per_attempt=float(np.mean(simulated)) if simulated else 0.0,
        wall_s_per_attempt=float(np.mean(wall)) if wall else 0.0,
        driver_motion_planning_s_median=float(np.median(motion_plan)) if motion_plan else 0.0,
        driver_motion_planning_s_p95=(float(np.percentile(motion_plan, 95)) if motion_plan
                                      else 0.0),
        picks_per_hour_simulated=(summary['objects_removed'] / (total_simulated / 3600.0)
                                  if total_simulated > 0 else 0.0))


# (protocol, scene results, summary so far) -> keys to add; applied in order
SUMMARY_SECTIONS: List[Callable[[str, Sequence, Dict], Dict]] = [
    _single_object_section, _pile_section, _family_section, _motion_section]


def machine_description() -> Dict:
    """CPU count, model and Python of this machine (for the results)."""
    model = platform.processor() or platform.machine()
    try:
        with open('/proc/cpuinfo') as stream:
            for line in stream:
                if line.startswith('model name'):
                    model = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    return {'cpu_count': os.cpu_count(), 'cpu': model, 'python': sys.version.split()[0],
            'platform': platform.platform()}
