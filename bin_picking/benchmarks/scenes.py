"""The scenes of the protocol benchmarks: their specs, one scene's run, many in parallel.

A scene is the executive's loop (:mod:`bin_picking.executive.loop`) on the simulated
pipeline (:mod:`bin_picking.sim_pipeline`: a fresh SimCell, the basket detector core and
the planner core). Scenes are seeded and independent, so :func:`run_scenes` with
``workers`` K runs them in K processes with results identical to ``workers`` 1 (BLAS is
limited to one thread per scene in both cases). A scene whose run raises (a bug in a
core) is a *crashed* scene: its result carries the traceback and counts on its own in the
summaries; with ``strict`` the exception ends the benchmark instead. No ROS graph. World
frame, metres, seconds.
"""
from __future__ import annotations

import os
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from bin_picking.benchmarks.overrides import Overrides, section_values
from bin_picking.planning import PlannerNotAvailable
from bin_picking.benchmarks.summaries import failure_class

PROTOCOLS = ('empty-basket', 'single-object', 'pile')

DEFAULTS = {
    'empty-basket': dict(runs=10, objects=7, table_top=False, max_consecutive_failures=8),
    'single-object': dict(runs=5, objects=21, table_top=True, max_consecutive_failures=1),
    'pile': dict(runs=20, objects=5, table_top=True, max_consecutive_failures=2),
}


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
    overrides: Overrides = ()               # (section, field, value)
    table_obstacle: bool = True             # table scenes: the table top is an obstacle
    check_reachability: bool = True
    log_directory: str = ''


@dataclass
class SceneResult:
    """What one scene yields (JSON-ready). Wall times are in ``timings`` only.

    ``crashed``: the run raised; ``error`` then holds the full traceback and the other
    fields are empty.
    """

    spec: Dict
    objects_placed: List[str]
    summary: Dict
    stop_reason: str
    message: str
    attempts: List[Dict]
    plan_calls: List[Dict]
    timings: Dict = field(default_factory=dict)
    error: str = ''
    crashed: bool = False

    def comparable(self) -> Dict:
        """The result without wall-clock quantities: equal for equal seeds and settings."""
        summary = {k: v for k, v in self.summary.items()
                   if k not in ('total_time', 'log_file', 'run', 'message')}
        attempts = [{k: v if k != 'motion_s' else {name: t for name, t in v.items()
                                                   if name != 'plan'}
                     for k, v in a.items() if k not in ('plan_s', 'execute_s')}
                    for a in self.attempts]
        plan_calls = [{k: v for k, v in c.items() if k != 'seconds'} for c in self.plan_calls]
        return dict(spec=self.spec, objects_placed=self.objects_placed, summary=summary,
                    stop_reason=self.stop_reason, attempts=attempts, plan_calls=plan_calls,
                    error=self.error, crashed=self.crashed)


def crashed_scene(spec: SceneSpec, error: BaseException) -> SceneResult:
    """The result of a scene whose run raised ``error``: marked crashed, with the
    traceback."""
    text = ''.join(traceback.format_exception(type(error), error, error.__traceback__))
    return SceneResult(spec=asdict(spec), objects_placed=[], summary={}, stop_reason='',
                       message=f'{type(error).__name__}: {error}', attempts=[],
                       plan_calls=[], error=text, crashed=True)


# ----------------------------------------------------------------------------------------
# one scene
# ----------------------------------------------------------------------------------------
def _cell_settings(spec: SceneSpec):
    from bin_picking.robot_driver.cell_settings import load_cell_settings
    overrides = dict(hand_profile=spec.hand_profile, camera_profile=spec.camera_profile,
                     table_top=spec.table_top, object_count=spec.object_count)
    overrides.update(section_values(spec.overrides, 'cell'))
    if spec.basket_size:
        length, width, height = spec.basket_size
        overrides.update(basket_inner_length=float(length), basket_inner_width=float(width),
                         basket_wall_height=float(height))
    return load_cell_settings(**overrides)


_PLANNER_CACHE: Dict[Tuple, object] = {}


def _planner_for(spec: SceneSpec, hand):
    from bin_picking.planning import make_planner
    # the executive section carries the merge calibration of ``both``
    overrides = {name: section_values(spec.overrides, name)
                 for name in ('haf', 'locomo', 'executive')}
    key = (spec.planner, hand, spec.planner_time_budget,
           tuple((name, tuple(sorted(values.items()))) for name, values in overrides.items()))
    if key not in _PLANNER_CACHE:
        _PLANNER_CACHE[key] = make_planner(spec.planner, hand, spec.planner_time_budget,
                                           overrides)
    return _PLANNER_CACHE[key]


def run_scene(spec: SceneSpec) -> SceneResult:
    """Build the scene of ``spec`` in a fresh SimCell and run the executive's loop on it.

    Raises PlannerNotAvailable when the planner cannot be built; a failed perception or
    planning is part of the result (``stop_reason``, ``message``); any other exception
    propagates (see :func:`run_scenes`).
    """
    import time
    from bin_picking.basket_detector.detection import load_detector_settings
    from bin_picking.executive.records import AttemptLog
    from bin_picking.executive.settings import load_executive_settings
    from bin_picking.robot_driver.object_sets import resolve_object_set
    from bin_picking.robot_driver.sim_cell import SimCell
    from bin_picking.sim_pipeline import run_request, SimPipeline
    started = time.perf_counter()
    with SimCell(_cell_settings(spec)) as cell:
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
                 max_consecutive_failures=spec.max_consecutive_failures,
                 table_obstacle=spec.table_obstacle, max_grasps=0),   # the planners' own
            **section_values(spec.overrides, 'executive')))
        detector = load_detector_settings(**dict(
            dict(table_top=spec.table_top), **section_values(spec.overrides, 'detector')))
        pipeline = SimPipeline(cell, executive, {planner.name: planner}, detector)
        request = run_request(spec.planner, spec.max_attempts, spec.max_consecutive_failures,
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
            run = pipeline.run(request, log)
        true_basket, hand = cell.basket, cell.hand
    timings = dict(scene_s=time.perf_counter() - started, reset_s=reset_time,
                   run_s=float(run.summary.total_time))
    return scene_result(spec, names, run, pipeline.attempt_records, pipeline.plan_calls,
                        timings, hand, true_basket)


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
                       summary=run.summary.to_dict(), stop_reason=str(run.stop_reason),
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
                kind=str(record.get('kind', 'grasp')), outcome=str(record['outcome']),
                failure_class=failure_class(record['outcome']),
                phase=str(record.get('phase') or ''),
                touched_objects=list(record.get('touched_objects', [])),
                object_name=record.get('object_name', ''),
                held_objects=list(record.get('held_objects', [])),
                score=float(record.get('score', 0.0)), tilt=float(grasp.get('tilt', 0.0)),
                position=[round(float(v), 6) for v in grasp.get('position', [])],
                feasibility=record.get('feasibility', {}).get('reason', ''),
                reason=record.get('reason', ''),
                plan_s=float(record.get('timings', {}).get('plan', 0.0)),
                execute_s=float(record.get('timings', {}).get('execute', 0.0)),
                simulated_s=float(record.get('timings', {}).get('simulated', 0.0)),
                motion_s=dict(record.get('timings', {}).get('motion', {})),
                plan_failure=str(record.get('plan_failure', '')),
                planning_rejections=int(record.get('feasibility', {})
                                        .get('planning_rejections', 0)),
                features=dict(record.get('features', {})))


# ----------------------------------------------------------------------------------------
# many scenes
# ----------------------------------------------------------------------------------------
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


Outcome = Tuple[Optional[SceneResult], str]


def run_job(spec: SceneSpec) -> Outcome:
    """One scene; (None, why) when the planner is not available. Any other exception is
    a crashed scene (:func:`crashed_scene`), so one bad scene does not end the benchmark
    but cannot pass for a planner failure either."""
    try:
        return run_scene(spec), ''
    except PlannerNotAvailable as error:
        return None, f'planner not available: {error}'
    except Exception as error:  # a bug in a core: recorded with its traceback
        return crashed_scene(spec, error), ''


def run_job_strict(spec: SceneSpec) -> Outcome:
    """One scene; (None, why) when the planner is not available; any other exception
    propagates."""
    try:
        return run_scene(spec), ''
    except PlannerNotAvailable as error:
        return None, f'planner not available: {error}'


def run_scenes(specs: Sequence[SceneSpec], workers: int = 1,
               progress: Optional[Callable[[int, int, Optional[SceneResult]], None]] = None,
               runner: Callable[[SceneSpec], Outcome] = run_job) -> List[Outcome]:
    """Run every scene (in ``workers`` processes when > 1); results in the order of
    ``specs``. ``progress(done, total, result)`` is called as scenes finish. An exception
    of ``runner`` (:func:`run_job_strict`) cancels the scenes not started and propagates."""
    results: List[Optional[Outcome]] = [None] * len(specs)
    if workers <= 1:
        _limit_threads()
        for index, spec in enumerate(specs):
            results[index] = runner(spec)
            if progress:
                progress(index + 1, len(specs), results[index][0])
        return results  # type: ignore[return-value]
    import multiprocessing
    from concurrent.futures import as_completed, ProcessPoolExecutor
    context = multiprocessing.get_context('spawn')
    with ProcessPoolExecutor(max_workers=workers, mp_context=context,
                             initializer=_worker_init) as pool:
        futures = {pool.submit(runner, spec): index for index, spec in enumerate(specs)}
        done = 0
        try:
            for future in as_completed(futures):
                index = futures[future]
                results[index] = future.result()
                done += 1
                if progress:
                    progress(done, len(specs), results[index][0])
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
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
