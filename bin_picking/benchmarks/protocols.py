"""``bin-picking bench empty-basket | single-object | pile``: the papers' protocols in simulation.

- ``empty-basket`` (HAF paper, Table II): R runs (default 10) of N objects (default 7) in
  the basket; per run objects removed, basket emptied, grasp failures, first-try successes;
  per object tries and failures (Table III); failure causes (Table IV classes plus
  collisions).
- ``single-object`` (LoCoMo paper, Table I): every object of a set alone on the table (or
  the basket floor) at 5 random poses, one grasp each; success rate per object and overall.
- ``pile`` (VGN's clutter removal): rounds of 5 objects dropped as a pile on the table; a
  round ends after 2 consecutive failures or when nothing is left; grasp success rate
  (successes / attempts) and declutter rate (objects removed / objects).

Every scene is the executive's loop core (:mod:`bin_picking.executive.loop`) bound to a
fresh SimCell, the basket detector core and one planner core (:mod:`.sim_stages`). Scenes
are seeded and independent, so ``--workers K`` runs them in K processes with results
identical to ``--workers 1`` (BLAS is limited to one thread per scene in both cases).
No ROS graph. World frame, metres, seconds.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from bin_picking.planning import PLANNER_NAMES, PlannerNotAvailable

PROTOCOLS = ('empty-basket', 'single-object', 'pile')

# Table IV of the HAF paper (data, path planning, unstable grasp) plus collisions, for the
# driver's outcomes of a failed grasp.
FAILURE_CLASSES: Dict[str, str] = {
    'empty_grasp': 'bad or missing data',
    'invalid_request': 'bad or missing data',
    'unreachable': 'path planning / reachability',
    'slipped': 'unstable grasp',
    'collision_on_approach': 'collision',
}
FAILURE_CLASS_ORDER = ('bad or missing data', 'path planning / reachability', 'unstable grasp',
                       'collision')
REMOVAL_OUTCOMES = ('success', 'multiple_objects')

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

DEFAULTS = {
    'empty-basket': dict(runs=10, objects=7, table_top=False, max_consecutive_failures=8),
    'single-object': dict(runs=5, objects=21, table_top=True, max_consecutive_failures=1),
    'pile': dict(runs=20, objects=5, table_top=True, max_consecutive_failures=2),
}


# ----------------------------------------------------------------------------------------
# scenes
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SceneSpec:
    """One independent, seeded scene of a protocol (everything a worker process needs)."""

    protocol: str
    planner: str
    index: int
    seed: int
    object_count: int
    object_set: str
    table_top: bool
    hand_profile: str = 'pg70'
    camera_profile: str = 'kinect'
    basket_size: Tuple[float, ...] = ()     # inner length, width, wall height (m); () = config
    single_object: str = ''                 # single-object: the object's name in the set
    max_attempts: int = 40
    max_consecutive_failures: int = 8
    time_limit: float = 900.0
    planner_time_budget: float = 30.0
    overrides: Tuple[Tuple[str, str, object], ...] = ()   # (section, field, value)
    table_obstacle: bool = True             # table scenes: the table top is an obstacle
    check_reachability: bool = True
    log_directory: str = ''


@dataclass
class SceneResult:
    """What one scene yields (JSON-ready). Wall times are in ``timings`` only."""

    spec: Dict
    objects_placed: List[str]
    summary: Dict
    stop_reason: str
    message: str
    attempts: List[Dict]
    plan_calls: List[Dict]
    timings: Dict = field(default_factory=dict)
    error: str = ''

    def comparable(self) -> Dict:
        """The result without wall-clock quantities: equal for equal seeds and settings."""
        summary = {k: v for k, v in self.summary.items()
                   if k not in ('total_time', 'log_file', 'run', 'message')}
        attempts = [{k: v for k, v in a.items() if k not in ('plan_s', 'execute_s')}
                    for a in self.attempts]
        plan_calls = [{k: v for k, v in c.items() if k != 'seconds'} for c in self.plan_calls]
        return dict(spec=self.spec, objects_placed=self.objects_placed, summary=summary,
                    stop_reason=self.stop_reason, attempts=attempts, plan_calls=plan_calls,
                    error=self.error)


def failure_class(outcome: str) -> str:
    """Table IV class of a failed grasp's outcome ('' for a removal)."""
    if outcome in REMOVAL_OUTCOMES:
        return ''
    return FAILURE_CLASSES.get(outcome, 'bad or missing data')


def collision_kind(reason: str) -> str:
    """What a ``collision_on_approach`` hit, from the cell's message."""
    if 'pre-grasp pose' in reason:
        return 'robot in collision at the pre-grasp pose'
    hit = reason.split(' with ', 1)[1].split(' during', 1)[0] if ' with ' in reason else ''
    names = [name.strip() for name in hit.split(',') if name.strip()]
    if 'table' in names:
        return 'table'
    if 'basket' in names:
        return 'basket'
    return 'an object' if names else 'unknown'


def unfinished_cause(stop_reason: str, message: str) -> str:
    """Why a scene ended with objects left, from the loop's stop reason and message."""
    if stop_reason == 'no_grasps':
        if message.startswith('the planners found no grasp'):
            # the planner's own first reason, numbers replaced by N so that scenes group
            parts = message.split(': ', 2)
            if len(parts) < 3:
                return 'planner found no grasp'
            reason = re.sub(r'\d+(\.\d+)?', 'N', parts[2].split(';')[0]).strip()
            reason = reason.removeprefix(f'{parts[1].strip()}: ')
            return 'planner found no grasp: ' + (reason[:90] + '...' if len(reason) > 90
                                                 else reason)
        if 'repeat grasps' in message and 'first rejection' not in message:
            return 'no feasible grasp (only repeats of failed grasps)'
        if 'unreachable' in message:
            return 'no feasible grasp (reachability)'
        if 'hits' in message or 'collision' in message:
            return 'no feasible grasp (collision check)'
        return 'no feasible grasp'
    return {'emptied': 'seen as empty, yet objects left (ground truth; out of view?)',
            'max_consecutive_failures': 'failures in a row limit',
            'max_attempts': 'attempt limit', 'time_limit': 'time limit',
            'error': 'perception or core error', 'canceled': 'canceled'}.get(stop_reason,
                                                                             stop_reason)


OVERRIDE_SECTIONS = ('executive', 'cell', 'detector', 'haf', 'locomo')


def parse_overrides(texts: Sequence[str]) -> Tuple[Tuple[str, str, object], ...]:
    """``section.field=value`` strings (value in YAML) -> ((section, field, value), ...).

    Sections: executive (config/executive.yaml), cell (robot_driver.yaml), detector
    (basket_detector.yaml), haf, locomo (the planners' files). Raises ValueError for a
    malformed text or an unknown section; unknown fields fail when the settings load.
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


def validate_overrides(overrides: Sequence[Tuple[str, str, object]]) -> None:
    """Load every overridden settings type once: SettingsError (ValueError) names an
    unknown field or a value out of range before any scene starts."""
    sections: Dict[str, Dict[str, object]] = {}
    for section, name, value in overrides:
        sections.setdefault(section, {})[name] = value
    for section, values in sections.items():
        if section == 'executive':
            from bin_picking.executive.settings import load_executive_settings as load
        elif section == 'cell':
            from bin_picking.robot_driver.sim_cell import load_cell_settings as load
        elif section == 'detector':
            from bin_picking.basket_detector.detection import load_detector_settings as load
        elif section == 'haf':
            from bin_picking.haf_grasping.settings import load_haf_settings as load
        else:
            from bin_picking.locomo_grasping.settings import load_locomo_settings as load
        load(**values)


def _section(spec: SceneSpec, section: str) -> Dict[str, object]:
    return {name: value for where, name, value in spec.overrides if where == section}


def _cell_settings(spec: SceneSpec):
    from bin_picking.robot_driver.sim_cell import load_cell_settings
    overrides = dict(hand_profile=spec.hand_profile, camera_profile=spec.camera_profile,
                     table_top=spec.table_top, object_count=spec.object_count)
    overrides.update(_section(spec, 'cell'))
    if spec.basket_size:
        length, width, height = spec.basket_size
        overrides.update(basket_inner_length=float(length), basket_inner_width=float(width),
                         basket_wall_height=float(height))
    return load_cell_settings(**overrides)


_PLANNER_CACHE: Dict[Tuple, object] = {}


def _planner_for(spec: SceneSpec, hand):
    from bin_picking.planning import make_planner
    overrides = {name: _section(spec, name) for name in ('haf', 'locomo')}
    key = (spec.planner, hand, spec.planner_time_budget,
           tuple((name, tuple(sorted(values.items()))) for name, values in overrides.items()))
    if key not in _PLANNER_CACHE:
        _PLANNER_CACHE[key] = make_planner(spec.planner, hand, spec.planner_time_budget,
                                           overrides)
    return _PLANNER_CACHE[key]


def run_scene(spec: SceneSpec) -> SceneResult:
    """Build the scene of ``spec`` in a fresh SimCell and run the executive's loop on it.

    Raises PlannerNotAvailable when the planner cannot be built; every other failure of a
    run (perception, planning) is part of the result (``stop_reason``, ``message``).
    """
    from bin_picking.basket_detector.detection import load_detector_settings
    from bin_picking.benchmarks.sim_stages import SimStages, make_request
    from bin_picking.executive.records import AttemptLog
    from bin_picking.executive.settings import load_executive_settings
    from bin_picking.robot_driver.object_sets import resolve_object_set
    from bin_picking.robot_driver.sim_cell import SimCell
    started = time.perf_counter()
    cell_settings = _cell_settings(spec)
    with SimCell(cell_settings) as cell:
        planner = _planner_for(spec, cell.hand)
        object_set = spec.object_set
        if spec.single_object:
            sources = [s for s in resolve_object_set(spec.object_set)
                       if s.name == spec.single_object]
            if not sources:
                raise ValueError(f'object {spec.single_object!r} is not in object set '
                                 f'{spec.object_set!r}')
            object_set = f'single-object:{spec.single_object}'
            # a one-object set: the cell resolves object sets through this cache first
            cell.object_sources_cache[object_set] = sources
        names = cell.reset(spec.seed, object_count=spec.object_count, object_set=object_set,
                           table_top=spec.table_top)
        reset_time = time.perf_counter() - started
        executive = load_executive_settings(**dict(
            dict(hand_profile=cell.hand.name, check_reachability=spec.check_reachability,
                 max_attempts=spec.max_attempts,
                 max_consecutive_failures=spec.max_consecutive_failures),
            **_section(spec, 'executive')))
        detector = load_detector_settings(**dict(dict(table_top=spec.table_top),
                                                 **_section(spec, 'detector')))
        stages = SimStages(cell, detector, planner, executive)
        request = make_request(spec.planner, spec.max_attempts, spec.max_consecutive_failures,
                               spec.time_limit)
        directory = Path(spec.log_directory) if spec.log_directory else None
        if directory is None:
            import tempfile
            directory = Path(tempfile.mkdtemp(prefix='bin_picking_bench_'))
        path = directory / f'{spec.protocol}_{spec.planner}_{spec.index:03d}.jsonl'
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():
            path.unlink()
        with AttemptLog(path) as log:
            run = stages.run(request, log, spec.table_obstacle)
        true_basket, hand = cell.basket, cell.hand
    timings = dict(scene_s=time.perf_counter() - started, reset_s=reset_time,
                   run_s=float(run.summary.total_time))
    return scene_result(spec, names, run, stages.attempt_records, stages.plan_calls, timings,
                        hand, true_basket)


def scene_result(spec: SceneSpec, names: Sequence[str], run, attempt_records: Sequence[Dict],
                 plan_calls: Sequence[Dict], timings: Optional[Dict] = None,
                 hand=None, basket=None) -> SceneResult:
    """A SceneResult from the loop's RunResult, its attempt records (the loop's
    ``attempt_records``) and the timed planning calls. With the cell's ``hand`` and true
    ``basket``, every attempt says whether the hand closed on the basket itself."""
    attempts = [_compact_attempt(record) for record in attempt_records]
    if hand is not None and basket is not None:
        for attempt, record in zip(attempts, attempt_records):
            grasp = record.get('grasp', {})
            if 'pose' in grasp:
                attempt['closes_on_basket'] = closes_on_basket(
                    np.asarray(grasp['pose'], dtype=float),
                    float(grasp.get('opening_width', 0.0)) or hand.max_opening, hand, basket)
    return SceneResult(spec=asdict(spec), objects_placed=list(names),
                       summary=run.summary.to_dict(), stop_reason=run.stop_reason,
                       message=run.message, attempts=attempts, plan_calls=list(plan_calls),
                       timings=dict(timings or {}))


def closes_on_basket(pose: np.ndarray, opening: float, hand, basket,
                     spacing: float = 0.003) -> bool:
    """True when the volume between the open pads of a grasp (4x4 world pose, opening m)
    holds part of the basket's floor or walls (ground truth, world frame): the planner
    chose the basket itself."""
    from bin_picking.transforms import invert_transform, transform_points
    volume = hand.closing_volume(min(opening, hand.max_opening))
    reach = float(np.linalg.norm(volume.half_extents)) + spacing
    to_grasp = invert_transform(pose)
    for box in basket.boxes():
        half = np.asarray(box.half_extents, dtype=float)
        centre = np.asarray(box.centre, dtype=float)
        # only the part of the box near the grasp is sampled
        local_tcp = (pose[:3, 3] - centre) @ np.asarray(box.rotation)
        low = np.maximum(-half, local_tcp - reach)
        high = np.minimum(half, local_tcp + reach)
        if np.any(low > high):
            continue
        axes = [np.linspace(lo, hi, max(2, int(np.ceil((hi - lo) / spacing)) + 1))
                for lo, hi in zip(low, high)]
        grid = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)
        world = grid @ np.asarray(box.rotation).T + centre
        if volume.contains(transform_points(to_grasp, world)).any():
            return True
    return False


def _compact_attempt(record: Dict) -> Dict:
    grasp = record.get('grasp', {})
    return dict(attempt=record['attempt'], planner=record.get('planner', ''),
                outcome=record['outcome'], failure_class=failure_class(record['outcome']),
                object_name=record.get('object_name', ''),
                held_objects=list(record.get('held_objects', [])),
                score=float(record.get('score', 0.0)), tilt=float(grasp.get('tilt', 0.0)),
                position=[round(float(v), 6) for v in grasp.get('position', [])],
                feasibility=record.get('feasibility', {}).get('reason', ''),
                reason=record.get('reason', ''),
                plan_s=float(record.get('timings', {}).get('plan', 0.0)),
                execute_s=float(record.get('timings', {}).get('execute', 0.0)))


def _limit_threads() -> None:
    """One BLAS/OpenMP thread per scene (the same in workers and in-process)."""
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)
    except ImportError:  # threadpoolctl comes with scikit-learn; without it, env vars only
        pass


def _worker_init() -> None:
    os.environ.setdefault('OMP_NUM_THREADS', '1')
    _limit_threads()


def _run_job(spec: SceneSpec) -> Tuple[Optional[SceneResult], str]:
    """One scene; (None, why) when the planner is not available. Any other exception of
    a scene (a bug in a core) is recorded as a scene that ended in 'error' with the
    traceback's last line, so one bad scene does not end the benchmark."""
    try:
        return run_scene(spec), ''
    except PlannerNotAvailable as error:
        return None, f'planner not available: {error}'
    except Exception as error:  # a crashed scene is a result too: it counts as failed
        import traceback
        where = traceback.extract_tb(error.__traceback__)[-1]
        message = (f'{type(error).__name__}: {error} (at {Path(where.filename).name}:'
                   f'{where.lineno})')
        summary = dict(objects_removed=0, basket_emptied=False, grasp_attempts=0,
                       grasp_failures=0, first_try_successes=0, tries_per_object={},
                       failures_per_object={}, ground_truth=False)
        return SceneResult(spec=asdict(spec), objects_placed=['?'] * spec.object_count,
                           summary=summary, stop_reason='error', message=message,
                           attempts=[], plan_calls=[], error=message), ''


def run_scenes(specs: Sequence[SceneSpec], workers: int = 1,
               progress: Optional[Callable[[int, int, Optional[SceneResult]], None]] = None,
               runner: Callable[[SceneSpec], Tuple[Optional[SceneResult], str]] = _run_job
               ) -> List[Tuple[Optional[SceneResult], str]]:
    """Run every scene (in ``workers`` processes when > 1); results in the order of
    ``specs``. ``progress(done, total, result)`` is called as scenes finish."""
    results: List[Optional[Tuple[Optional[SceneResult], str]]] = [None] * len(specs)
    if workers <= 1:
        _limit_threads()
        for index, spec in enumerate(specs):
            results[index] = runner(spec)
            if progress:
                progress(index + 1, len(specs), results[index][0])
        return results  # type: ignore[return-value]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    context = multiprocessing.get_context('spawn')
    with ProcessPoolExecutor(max_workers=workers, mp_context=context,
                             initializer=_worker_init) as pool:
        futures = {pool.submit(runner, spec): index for index, spec in enumerate(specs)}
        done = 0
        for future in as_completed(futures):
            index = futures[future]
            results[index] = future.result()
            done += 1
            if progress:
                progress(done, len(specs), results[index][0])
    return results  # type: ignore[return-value]


# ----------------------------------------------------------------------------------------
# the protocols' scene lists
# ----------------------------------------------------------------------------------------
def single_object_names(object_set: str, count: int, seed: int) -> List[str]:
    """The objects of a set the single-object protocol grasps: all when the set has at most
    ``count``, else ``count`` of them chosen with ``seed`` (sorted by name)."""
    from bin_picking.robot_driver.object_sets import resolve_object_set
    names = sorted({source.name for source in resolve_object_set(object_set)})
    if count <= 0 or len(names) <= count:
        return names
    rng = np.random.default_rng(seed)
    return sorted(names[i] for i in rng.choice(len(names), size=count, replace=False))


def scene_specs(protocol: str, planner: str, runs: int, objects: int, seed: int,
                object_set: str, table_top: bool, **common) -> List[SceneSpec]:
    """The scenes of ``protocol`` for one planner.

    empty-basket / pile: ``runs`` scenes of ``objects`` objects, seeds ``seed + run``;
    single-object: each of ``objects`` objects of the set (all when the set is smaller) at
    ``runs`` poses, seeds ``seed + 1000 * object + pose``. ``common``: further SceneSpec
    fields (hand, camera, basket size, limits, log directory).
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f'unknown protocol {protocol!r}: use one of {list(PROTOCOLS)}')
    if runs < 1 or objects < 1:
        raise ValueError(f'runs and objects must be at least 1, got {runs} and {objects}')
    specs: List[SceneSpec] = []
    if protocol == 'single-object':
        names = single_object_names(object_set, objects, seed)
        common = dict(common, max_attempts=1, max_consecutive_failures=1)
        for k, name in enumerate(names):
            for pose in range(runs):
                specs.append(SceneSpec(protocol, planner, len(specs), seed + 1000 * k + pose, 1,
                                       object_set, table_top, single_object=name, **common))
        return specs
    common = dict(common)
    common.setdefault('max_consecutive_failures',
                      DEFAULTS[protocol]['max_consecutive_failures'])
    for run in range(runs):
        specs.append(SceneSpec(protocol, planner, run, seed + run, objects, object_set,
                               table_top, **common))
    return specs


# ----------------------------------------------------------------------------------------
# aggregation
# ----------------------------------------------------------------------------------------
def summarise(protocol: str, planner: str, results: Sequence[SceneResult]) -> Dict:
    """One summary object per planner and protocol (JSON-ready).

    Keys include ``planner``, ``runs``, ``objects_total``, ``objects_removed``,
    ``baskets_emptied``, ``grasp_attempts``, ``grasp_failures``, ``first_try_successes``,
    ``grasp_success_rate``, ``mean_planning_s``, ``failure_causes`` (Table IV classes),
    ``per_object`` (Table III: tries, failures), ``per_run`` and, per protocol,
    ``success_rate`` (single-object) or ``declutter_rate`` (pile).
    """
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
        stop_reasons[result.stop_reason] = stop_reasons.get(result.stop_reason, 0) + 1
        if result.stop_reason in ('no_grasps', 'error') and removed < placed:
            no_grasp_runs += 1
        if removed < placed:
            cause = unfinished_cause(result.stop_reason, result.message)
            unfinished[cause] = unfinished.get(cause, 0) + 1
        for name, tries in s.get('tries_per_object', {}).items():
            entry = per_object.setdefault(name, {'tries': 0, 'failures': 0, 'scenes': 0})
            entry['tries'] += int(tries)
            entry['failures'] += int(s.get('failures_per_object', {}).get(name, 0))
            entry['scenes'] += 1
        for name in result.objects_placed:
            per_object.setdefault(name, {'tries': 0, 'failures': 0, 'scenes': 0})
        for attempt in result.attempts:
            outcomes[attempt['outcome']] = outcomes.get(attempt['outcome'], 0) + 1
            if attempt['failure_class']:
                causes[attempt['failure_class']] = causes.get(attempt['failure_class'], 0) + 1
            if attempt.get('closes_on_basket') and attempt['failure_class']:
                on_basket[attempt['outcome']] = on_basket.get(attempt['outcome'], 0) + 1
            if attempt['outcome'] == 'collision_on_approach':
                kind = collision_kind(attempt.get('reason', ''))
                collisions[kind] = collisions.get(kind, 0) + 1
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
    summary = dict(protocol=protocol, planner=planner, runs=len(results), **totals,
                   grasp_successes=successes,
                   grasp_success_rate=successes / attempts if attempts else 0.0,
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
    if protocol == 'single-object':
        objects: Dict[str, Dict[str, int]] = {}
        for run in per_run:
            entry = objects.setdefault(run['object'], {'trials': 0, 'successes': 0})
            entry['trials'] += 1
            entry['successes'] += int(run['objects_removed'] >= 1)
        trials = sum(e['trials'] for e in objects.values())
        summary['success_rate'] = (sum(e['successes'] for e in objects.values()) / trials
                                   if trials else 0.0)
        summary['per_object_success'] = objects
    if protocol == 'pile':
        summary['declutter_rate'] = summary['removal_rate']
    from bin_picking.benchmarks.families import per_family
    summary['per_family'] = per_family(protocol, results)
    return summary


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


# ----------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------
def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Options of ``bin-picking bench <command_name>``."""
    defaults = DEFAULTS[command_name]
    parser.description = {
        'empty-basket': "HAF paper's Table II protocol: R runs of N objects in the basket.",
        'single-object': "LoCoMo paper's Table I protocol: each object alone, 5 poses.",
        'pile': 'clutter removal (VGN): rounds of 5 objects as a pile, 2 failures end a round.',
    }[command_name]
    parser.add_argument('--planner', nargs='+', default=['all'],
                        choices=list(PLANNER_NAMES) + ['all'],
                        help='planner(s) to compare; both = HAF and LoCoMo merged and re-ranked '
                             '(default all: ' + ', '.join(PLANNER_NAMES) + ')')
    runs_help = {'single-object': 'poses per object',
                 'pile': 'rounds'}.get(command_name, 'runs')
    parser.add_argument('--runs', type=int, default=defaults['runs'],
                        help=f'{runs_help} (default {defaults["runs"]})')
    objects_help = ('objects of the set to grasp (all when the set is smaller)'
                    if command_name == 'single-object' else 'objects per scene')
    parser.add_argument('--objects', type=int, default=defaults['objects'],
                        help=f'{objects_help} (default {defaults["objects"]})')
    parser.add_argument('--object-set', default='default',
                        help='default, random_urdfs, primitives, cube, household-train, '
                             'household-eval (docs/objects.md) or a folder of URDF/OBJ')
    parser.add_argument('--seed', type=int, default=0, help='first scene seed (default 0)')
    support = parser.add_mutually_exclusive_group()
    support.add_argument('--table', dest='table_top', action='store_true',
                         default=defaults['table_top'], help='objects on the table, no basket')
    support.add_argument('--basket', dest='table_top', action='store_false',
                         help='objects in the basket')
    parser.add_argument('--basket-size', type=float, nargs=3, metavar=('LENGTH', 'WIDTH',
                                                                       'HEIGHT'),
                        help='basket inner length, width and wall height, m '
                             '(default: config/robot_driver.yaml)')
    parser.add_argument('--hand', default='pg70', choices=('pg70', 'sensorhand'),
                        help='hand profile of the cell, the checks and the planners')
    parser.add_argument('--camera', default='kinect', choices=('kinect', 'ensenso'),
                        help='camera profile of the cell')
    parser.add_argument('--max-attempts', type=int, default=40,
                        help='grasp attempts per scene at most (default 40)')
    parser.add_argument('--max-consecutive-failures', type=int,
                        default=defaults['max_consecutive_failures'],
                        help='failures in a row that end a scene')
    parser.add_argument('--time-limit', type=float, default=900.0,
                        help='wall time per scene, s (default 900)')
    parser.add_argument('--planner-time-budget', type=float, default=30.0,
                        help='search time budget of HAF and LoCoMo, s (generous by default '
                             'so results do not depend on the machine load)')
    parser.add_argument('--table-obstacle', action=argparse.BooleanOptionalAction,
                        default=True,
                        help='on a table, add the table top to the executive\'s collision '
                             'check, which otherwise knows only the object cloud and baskets '
                             '(default: on; --no-table-obstacle checks as the executive '
                             'node does)')
    parser.add_argument('--no-reachability', action='store_true',
                        help='skip the arm IK check before executing')
    parser.add_argument('--set', dest='overrides', action='append', default=[],
                        metavar='SECTION.FIELD=VALUE',
                        help='override a setting for this benchmark, e.g. '
                             'executive.hand_padding=0.003 or locomo.max_tilt=0.5 (sections: '
                             + ', '.join(OVERRIDE_SECTIONS) + '); repeatable')
    parser.add_argument('--workers', type=int, default=1,
                        help='scenes run in parallel processes (same results as 1)')
    parser.add_argument('--out', default='',
                        help='output folder (default results/bench/<protocol>)')
    parser.add_argument('--no-plots', action='store_true', help='do not write PNG plots')
    parser.add_argument('--from-results', nargs='+', metavar='DIR', default=None,
                        help='run nothing: merge the <protocol>_<planner>.json summaries '
                             'found in these folders into one report in --out')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')


def _planner_list(requested: Iterable[str]) -> List[str]:
    requested = list(requested)
    if 'all' in requested:
        return list(PLANNER_NAMES)
    return list(dict.fromkeys(requested))


def run(args: argparse.Namespace) -> int:
    """Run the protocol for each planner; write JSON, Markdown and PNG; print the tables."""
    from bin_picking.benchmarks import report
    protocol = args.command_name
    out = Path(args.out or os.path.join('results', 'bench', protocol))
    out.mkdir(parents=True, exist_ok=True)
    if args.from_results:
        return _merge_results(protocol, args, out)
    planners = _planner_list(args.planner)
    if args.runs < 1 or args.objects < 1 or args.workers < 1:
        print(f'bench {protocol}: --runs, --objects and --workers must be at least 1',
              file=sys.stderr)
        return 2
    try:
        overrides = parse_overrides(args.overrides)
        validate_overrides(overrides)
    except ValueError as error:
        print(f'bench {protocol}: {error}', file=sys.stderr)
        return 2
    common = dict(hand_profile=args.hand, camera_profile=args.camera, overrides=overrides,
                  basket_size=tuple(args.basket_size or ()), max_attempts=args.max_attempts,
                  max_consecutive_failures=args.max_consecutive_failures,
                  time_limit=args.time_limit, planner_time_budget=args.planner_time_budget,
                  check_reachability=not args.no_reachability,
                  table_obstacle=args.table_obstacle,
                  log_directory=str((out / 'logs').resolve()))
    try:
        specs = {planner: scene_specs(protocol, planner, args.runs, args.objects, args.seed,
                                      args.object_set, args.table_top, **common)
                 for planner in planners}
    except ValueError as error:
        print(f'bench {protocol}: {error}', file=sys.stderr)
        return 2
    all_specs = [spec for planner in planners for spec in specs[planner]]
    bar = None
    if not args.quiet:
        try:
            from tqdm import tqdm
            bar = tqdm(total=len(all_specs), desc=f'{protocol}', unit='scene', file=sys.stderr)
        except ImportError:
            bar = None

    def progress(done: int, total: int, result: Optional[SceneResult]) -> None:
        if bar is not None:
            bar.update(1)
            if result is not None:
                bar.set_postfix_str(f'{result.spec["planner"]} #{result.spec["index"]}: '
                                    f'{result.summary["objects_removed"]}/'
                                    f'{len(result.objects_placed)} {result.stop_reason}')
    started = time.perf_counter()
    outcomes = run_scenes(all_specs, args.workers, progress)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - started
    summaries: List[Dict] = []
    unavailable: Dict[str, str] = {}
    position = 0
    for planner in planners:
        chunk = outcomes[position:position + len(specs[planner])]
        position += len(specs[planner])
        results = [result for result, _ in chunk if result is not None]
        errors = [message for result, message in chunk if result is None]
        if errors:
            unavailable[planner] = errors[0]
            print(f'bench {protocol}: {planner}: {errors[0]}', file=sys.stderr)
            continue
        summary = summarise(protocol, planner, results)
        summary['command'] = 'bin-picking ' + ' '.join(sys.argv[1:])
        summary['settings'] = dict(runs=args.runs, objects=args.objects,
                                   object_set=args.object_set, seed=args.seed,
                                   table_top=args.table_top, hand=args.hand,
                                   camera=args.camera, workers=args.workers,
                                   **{k: v for k, v in common.items()
                                      if k not in ('log_directory', 'hand_profile',
                                                   'camera_profile')})
        summary['machine'] = machine_description()
        summary['wall_time_s'] = float(sum(r.timings.get('scene_s', 0.0) for r in results))
        summaries.append(summary)
        with open(out / f'{protocol}_{planner}.json', 'w') as stream:
            json.dump(summary, stream, indent=2)
        with open(out / f'{protocol}_{planner}_scenes.json', 'w') as stream:
            json.dump([asdict(r) for r in results], stream, indent=1)
    if not summaries:
        print(f'bench {protocol}: no planner could run', file=sys.stderr)
        return 1
    text = report.markdown_report(protocol, summaries, unavailable, wall)
    (out / f'{protocol}.md').write_text(text)
    if not args.no_plots:
        report.plot_protocol(protocol, summaries, out / f'{protocol}.png')
    print(text)
    print(f'wrote {out}/{protocol}.md, {protocol}_<planner>.json'
          + ('' if args.no_plots else f', {protocol}.png'))
    return 0


def _merge_results(protocol: str, args: argparse.Namespace, out: Path) -> int:
    """Render one report from summaries written by earlier runs (planner order kept)."""
    from bin_picking.benchmarks import report
    found: Dict[str, Dict] = {}
    for folder in args.from_results:
        for planner in PLANNER_NAMES:
            path = Path(folder) / f'{protocol}_{planner}.json'
            if not path.is_file():
                continue
            summary = json.loads(path.read_text())
            scenes = Path(folder) / f'{protocol}_{planner}_scenes.json'
            if scenes.is_file():   # summarise again: reports gain what summarise adds later
                results = [SceneResult(**values) for values in json.loads(scenes.read_text())]
                summary = dict(summary, **summarise(protocol, planner, results))
            found[planner] = summary
    wanted = _planner_list(args.planner)
    summaries = [found[name] for name in wanted if name in found]
    if not summaries:
        print(f'bench {protocol}: no {protocol}_<planner>.json in {args.from_results}',
              file=sys.stderr)
        return 1
    missing = {name: 'no results found' for name in wanted if name not in found}
    wall = sum(s.get('wall_time_s', 0.0) for s in summaries)
    text = report.markdown_report(protocol, summaries, missing, wall)
    (out / f'{protocol}.md').write_text(text)
    for summary in summaries:
        with open(out / f'{protocol}_{summary["planner"]}.json', 'w') as stream:
            json.dump(summary, stream, indent=2)
    if not args.no_plots:
        report.plot_protocol(protocol, summaries, out / f'{protocol}.png')
    print(text)
    return 0
