"""The empty-the-basket loop (HAF paper, Algorithm 1) as a pure core.

capture + detect basket (``perceive``) -> plan (``plan``: HAF, LoCoMo or both merged and
re-ranked) -> feasibility (``check``: collisions, reachability, approach/roll variations) ->
execute (``execute``) -> verify with a fresh capture -> repeat, until the basket is empty
(confirmed by fresh captures), the planners find nothing feasible, or a limit is reached.

The stages are callables passed in, so the same loop runs against the ROS services (the
executive node) and against fakes in tests. Failures of a stage are signalled with the
exceptions below; a planner that is down or times out is reported and, when allowed, the
other planner takes over; the driver failing ends the run with ``stop_reason='error'``.
Every attempt is appended to the :class:`~bin_picking.executive.records.AttemptLog` before
the next motion starts. World frame, metres, seconds. No rclpy.
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np
from scipy.spatial import cKDTree

from bin_picking.basket_model import BasketModel
from bin_picking.executive.failure_memory import FailureMemory
from bin_picking.executive.feasibility import FeasibilityResult
from bin_picking.executive.records import AttemptLog, RunSummary, summarise_attempts
from bin_picking.executive.recovery import PushCandidate, RecoveryStages
from bin_picking.executive.scene_analysis import basket_is_empty, count_objects
from bin_picking.executive.scene_analysis import object_clusters
from bin_picking.executive.settings import ExecutiveSettings, merge_calibration, PLANNERS
from bin_picking.grasp import GraspCandidate
from bin_picking.outcomes import FeasibilityRejection, GraspOutcome, GraspPhase
from bin_picking.outcomes import no_grasp_cause, NoGraspCause, REMOVAL_OUTCOMES, StopReason
from bin_picking.planning import grasp_features, json_features, merge_ranked, PlanResult

SINGLE_PLANNERS = ('haf', 'locomo')
# m: a grasp TCP this close (horizontally) to an object cluster's points aims at that object
# (the TCP lies between the pads, over the object's footprint as the camera sees it from
# above; a slipped object lies a few cm from where it was grasped)
OBJECT_TCP_DISTANCE = 0.025
# m: a push candidate whose cluster centroid lies this close to a cluster's centroid pushes
# that cluster (the same points, the perception noise of a centroid is a few mm)
TARGET_CENTROID = 0.01
# a push moved its cluster when fewer than this share of the cluster's points have a point of
# the fresh capture within PUSH_MOVED_DISTANCE m (household-train seeds 100 and 101, two
# captures of the same scene: 0.996-1.0 per cluster; a cluster shifted 14 mm: 0.65-0.92)
PUSH_MOVED_DISTANCE = 0.005
PUSH_MOVED_SHARE = 0.95
# m: a cluster this far from every wall is clear of them (the PG70's palm needs about 4 cm
# between an object and a wall taller than its lowest point)
PUSH_CLEAR_GAP = 0.04


class StageError(RuntimeError):
    """A stage could not be carried out (service down, timed out, refused)."""


class PlannerUnavailable(StageError):
    """The planner did not answer (not running or timed out)."""


class DriverFailure(StageError):
    """The robot driver did not answer or failed: the run cannot go on."""


class PerceptionFailure(StageError):
    """Capture or basket detection failed: the run cannot go on."""


@dataclass
class Perception:
    """What one capture + basket detection yields (world frame)."""

    object_points: np.ndarray              # (N, 3) m, inside the basket above its floor
    basket: Optional[BasketModel]          # None in table-top mode
    support_height: float = 0.0            # m, basket floor / table height
    objects_seen: int = -1                 # -1: counted by the loop from object_points
    duration: float = 0.0                  # s wall
    message: str = ''
    stage_times: Dict[str, float] = field(default_factory=dict)   # s, e.g. capture, detect
    viewpoint: Optional[np.ndarray] = None  # (3,) m, world position of the camera, if known


@dataclass
class ExecutionResult:
    """What the driver reports after one grasp execution."""

    outcome: GraspOutcome
    held_objects: List[str] = field(default_factory=list)
    message: str = ''                       # for people; the fields say what happened
    duration: float = 0.0
    reachable: bool = True
    touched_objects: List[str] = field(default_factory=list)  # what the fingers closed on,
    #                                         or what the hand/arm hit (when reported)
    phase: Optional[GraspPhase] = None      # where the verdict was reached (when reported)
    simulated_time: float = 0.0             # s of (simulated) robot time of the attempt
    motion_times: Dict[str, float] = field(default_factory=dict)  # plan (s wall), transit,
    #                                         approach, close, lift, transfer (s)
    plan_failure: str = ''                  # the driver's motion plan failed: no_ik, ...


@dataclass
class RunRequest:
    """One EmptyBasket goal with the executive's defaults filled in."""

    planner: str
    allow_fallback: bool
    max_attempts: int
    max_consecutive_failures: int
    time_limit: float

    @classmethod
    def from_goal(cls, settings: ExecutiveSettings, planner: str = '',
                  allow_fallback: Optional[bool] = None, max_attempts: int = 0,
                  max_consecutive_failures: int = 0, time_limit: float = 0.0) -> 'RunRequest':
        """Goal fields, 0/'' meaning the settings' value. Raises ValueError for a bad planner
        or a negative limit."""
        planner = planner or settings.planner
        if planner not in PLANNERS:
            raise ValueError(f'unknown planner {planner!r}: use one of {list(PLANNERS)}')
        if max_attempts < 0 or max_consecutive_failures < 0 or not np.isfinite(time_limit) \
                or time_limit < 0:
            raise ValueError('limits must be >= 0 (0 = the executive\'s parameter)')
        return cls(planner=planner,
                   allow_fallback=settings.allow_fallback if allow_fallback is None
                   else bool(allow_fallback),
                   max_attempts=int(max_attempts or settings.max_attempts),
                   max_consecutive_failures=int(max_consecutive_failures
                                                or settings.max_consecutive_failures),
                   time_limit=float(time_limit or settings.time_limit))


@dataclass
class RunResult:
    """How a run ended: the summary (Table II/III form) and where the log is."""

    summary: RunSummary
    stop_reason: StopReason
    message: str
    log_file: str
    no_grasp_cause: Optional[NoGraspCause] = None   # with stop_reason no_grasps


class EmptyBasketLoop:
    """Algorithm 1 with feasibility checks, retries, failure memory, limits and records.

    ``perceive() -> Perception``; ``plan(planner, perception) -> PlanResult`` (raises
    PlannerUnavailable); ``check(grasp, perception) -> FeasibilityResult``;
    ``execute(grasp) -> ExecutionResult`` (raises DriverFailure). Optional:
    ``feedback(dict)`` after every attempt and event, ``should_stop() -> bool`` (cancel),
    ``identify(grasp, result) -> str`` names the object a failed grasp aimed at (evaluation
    only), ``truth() -> dict | None`` ground-truth counts (``objects_in_basket``,
    ``objects_removed``) for the summary. ``recovery`` (RecoveryStages): when objects are
    seen but no grasp is feasible after the fresh captures, up to ``max_recoveries`` pushes
    per run (designed from the cloud, checked, executed, recorded as attempts with outcome
    ``pushed``) before the run stops (``recoveries_exhausted``).
    """

    def __init__(self, settings: ExecutiveSettings,
                 perceive: Callable[[], Perception],
                 plan: Callable[[str, Perception], PlanResult],
                 check: Callable[[GraspCandidate, Perception], FeasibilityResult],
                 execute: Callable[[GraspCandidate], ExecutionResult],
                 log: AttemptLog,
                 feedback: Optional[Callable[[Dict], None]] = None,
                 should_stop: Optional[Callable[[], bool]] = None,
                 identify: Optional[Callable[[GraspCandidate, ExecutionResult], str]] = None,
                 truth: Optional[Callable[[], Optional[Dict]]] = None,
                 clock: Callable[[], float] = time.monotonic,
                 recovery: Optional[RecoveryStages] = None) -> None:
        self.settings = settings
        self._perceive = perceive
        self._plan = plan
        self._check = check
        self._execute = execute
        self.log = log
        self._feedback = feedback or (lambda message: None)
        self._should_stop = should_stop or (lambda: False)
        self._identify = identify
        self._truth = truth
        self._clock = clock
        self._recovery = recovery
        self._recoveries = 0
        self._pushes_done: List[Tuple[np.ndarray, np.ndarray]] = []
        self.memory = FailureMemory(settings.failure_radius, settings.failure_angle,
                                    settings.max_failures_per_grasp,
                                    near_radius=settings.failure_near_radius,
                                    retry_angle=settings.failure_retry_angle,
                                    recent_attempts=settings.failure_recent_attempts,
                                    other_planner_first=settings.failure_other_planner_first)
        self.attempt_records: List[Dict] = []
        self._started = 0.0
        self._objects_seen = 0
        self._attempt = 0
        self._last_removal = 0          # attempt number of the latest removal (0: none)
        self._last_push = 0             # attempt number of the latest recovery push (0: none)
        # (attempt number, (P, 2) world x y m of the pushed cluster's points) of each push:
        # a push forgets the failures within failure_near_radius of the cluster it pushed
        self._pushed_clusters: List[Tuple[int, np.ndarray]] = []
        # (attempt number, (P, 2) world x y m) swept by the pushes that moved their cluster
        # (max_pushes_per_object)
        self._moved_zones: List[Tuple[int, np.ndarray]] = []
        self._targeted_refused = -1     # failures remembered when a targeted push was refused
        self._labelled = None           # (perception, cluster labeller) of _cluster_labels

    # ------------------------------------------------------------------------------------
    def _elapsed(self) -> float:
        return self._clock() - self._started

    def _perception(self) -> Perception:
        perception = self._perceive()
        radius = self.settings.drop_off_ignore_radius
        points = np.asarray(perception.object_points, dtype=float).reshape(-1, 3)
        if radius > 0 and len(points):
            # removed objects released at the drop-off bounce and roll (up to 22 cm
            # measured): in table-top scenes the camera sees some of them again
            drop = np.asarray(self.settings.motion_drop_off_position, dtype=float)[:2]
            keep = np.linalg.norm(points[:, :2] - drop, axis=1) >= radius
            if not keep.all():
                perception.object_points = perception.object_points[keep]
                perception.objects_seen = -1
        if perception.objects_seen < 0:
            perception.objects_seen = count_objects(
                perception.object_points, self.settings.cluster_voxel,
                self.settings.cluster_min_points)
        self._objects_seen = perception.objects_seen
        return perception

    def _is_empty(self, perception: Perception) -> bool:
        return basket_is_empty(perception.object_points, perception.support_height,
                               self.settings.empty_height, self.settings.empty_point_tolerance,
                               perception.basket)

    def _event(self, kind: str, reason: str, planner: str = '', **extra) -> None:
        record = dict(type='event', event=kind, attempt=self._attempt, planner=planner,
                      reason=reason, objects_seen_left=self._objects_seen,
                      elapsed=self._elapsed(), **extra)
        self.log.write(record)
        self._feedback(dict(attempt=self._attempt, planner=planner, score=0.0, outcome=kind,
                            reason=reason, object_name='', objects_seen_left=self._objects_seen,
                            elapsed=record['elapsed'], event=kind))

    def _plan_all(self, request: RunRequest, perception: Perception
                  ) -> Tuple[List[GraspCandidate], List[PlanResult], float]:
        """Ask the requested planner(s); fall back when allowed. Raises StageError when no
        planner answered."""
        wanted = list(SINGLE_PLANNERS) if request.planner == 'both' else [request.planner]
        started = self._clock()
        results: List[PlanResult] = []
        down: Dict[str, str] = {}
        if len(wanted) > 1:   # separate processes: ask them at the same time
            with ThreadPoolExecutor(max_workers=len(wanted)) as pool:
                futures = [pool.submit(self._plan, planner, perception) for planner in wanted]
                outcomes = []
                for future in futures:
                    try:
                        outcomes.append(future.result())
                    except PlannerUnavailable as error:
                        outcomes.append(error)
        else:
            outcomes = []
            try:
                outcomes.append(self._plan(wanted[0], perception))
            except PlannerUnavailable as error:
                outcomes.append(error)
        for planner, outcome in zip(wanted, outcomes):
            if isinstance(outcome, PlannerUnavailable):
                down[planner] = str(outcome)
                self._event('planner_unavailable',
                            f'planner {planner} is unavailable: {outcome}', planner)
            else:
                results.append(outcome)
        if down and request.allow_fallback:
            for planner in SINGLE_PLANNERS:
                if planner in wanted or results:
                    continue
                try:
                    results.append(self._plan(planner, perception))
                    self._event('planner_fallback', f'using planner {planner} instead of '
                                f'{", ".join(down)}', planner)
                except PlannerUnavailable as error:
                    down[planner] = str(error)
                    self._event('planner_unavailable',
                                f'fallback planner {planner} is unavailable too: {error}',
                                planner)
        if down and not request.allow_fallback:
            raise StageError('planner ' + '; '.join(f'{p} unavailable ({m})'
                                                    for p, m in down.items())
                             + ' and fallback is not allowed')
        if not results:
            raise StageError('no planner answered: ' + '; '.join(f'{p}: {m}'
                                                                 for p, m in down.items()))
        failures_by_planner: Dict[str, int] = {}
        for record in self.attempt_records:
            if record['outcome'] not in REMOVAL_OUTCOMES:
                failures_by_planner[record['planner']] = \
                    failures_by_planner.get(record['planner'], 0) + 1
        # the features of both's calibration weigh only a merge of both planners (session
        # 9's fit was made and A/B-tested for both; with one planner asked they would
        # re-order its own list: household-train LoCoMo seeds 100/500/800, see
        # docs/executive.md); a score-only calibration keeps a planner's order
        calibration = merge_calibration(self.settings, features=len(wanted) > 1)
        merged = merge_ranked(results, failures_by_planner, calibration,
                              support_height=perception.support_height)
        return merged, results, self._clock() - started

    def _choose(self, candidates: List[GraspCandidate], perception: Perception,
                failures_after: int = 0
                ) -> Tuple[Optional[GraspCandidate], Optional[FeasibilityResult], Dict]:
        """The first hypothesis that repeats no failure (of the attempts after number
        ``failures_after``; 0: of the run) and is feasible (after variations)."""
        started = self._clock()
        blocked_count = 0
        reasons: List[str] = []
        kinds: List[List[FeasibilityRejection]] = []
        checked = 0
        if candidates:
            poses = np.stack([g.pose for g in candidates])
            near_exhausted, cluster_exhausted = self._object_failures(poses, perception)
            blocked = self.memory.blocked(poses, failures_after) | near_exhausted
            # other objects first, then other rolls/planners, near-identical retries last;
            # hypotheses in a cluster that failed max_failures_per_object times go after all
            # others (touching objects share a cluster: they are not blocked by it)
            order = self.memory.retry_order(poses, [g.planner for g in candidates],
                                            self._attempt + 1)
            failed_there = self._planner_failed_on_object(candidates, perception)
            order = sorted(order, key=lambda i: (bool(cluster_exhausted[i]),
                                                 bool(failed_there[i])))
            candidates = [candidates[i] for i in order]
            blocked = blocked[order]
        else:
            blocked = np.zeros(0, dtype=bool)
        for grasp, is_blocked in zip(candidates, blocked):
            if is_blocked:
                blocked_count += 1
                continue
            if checked >= self.settings.max_candidates:
                break
            checked += 1
            try:
                result = self._check(grasp, perception)
            except ValueError as error:
                reasons.append(f'invalid hypothesis: {error}')
                kinds.append([FeasibilityRejection.INVALID_HYPOTHESIS])
                continue
            if result.feasible:
                return result.grasp, result, dict(
                    check_time=self._clock() - started, hypotheses_checked=checked,
                    hypotheses_blocked=blocked_count,
                    planning_rejections=_planning_rejections(kinds))
            reasons.append(result.reason)
            kinds.append(list(result.rejection_kinds))
        summary = dict(check_time=self._clock() - started, hypotheses_checked=checked,
                       hypotheses_blocked=blocked_count,
                       planning_rejections=_planning_rejections(kinds), rejections=reasons[:10],
                       rejection_kinds=kinds[:10],
                       cause=no_grasp_cause(kinds, blocked_count))
        return None, None, summary

    def _counted_failures(self, planner: str = '') -> np.ndarray:
        """(F, 3) world TCP positions (m) of the failures that still say where an object
        keeps failing: after the latest removal (it changed the scene) and not within
        failure_near_radius (horizontally) of the points of a cluster pushed after them
        (that object has moved; failures on the other objects still count); only those of
        ``planner`` when given."""
        radius = self.settings.failure_near_radius
        kept = []
        for failure in self.memory.failures:
            if failure.attempt <= self._last_removal \
                    or (planner and failure.planner != planner):
                continue
            position = failure.pose[:3, 3]
            if any(attempt > failure.attempt and len(xy) and float(np.min(np.linalg.norm(
                    xy - position[:2], axis=1))) <= radius
                    for attempt, xy in self._pushed_clusters):
                continue
            kept.append(position)
        return np.asarray(kept, dtype=float).reshape(-1, 3)

    def _failures_on_object(self, position: np.ndarray, perception: Perception,
                            planner: str = '', cluster: bool = True,
                            failed: Optional[np.ndarray] = None) -> int:
        """Failures still counted (_counted_failures) whose TCP lies within
        failure_near_radius of ``position`` (3,) world m, or (``cluster``) in its object
        cluster of ``perception`` (the larger count); only those of ``planner`` when
        given. ``failed``: those failures' (F, 3) positions when the caller has them."""
        if failed is None:
            failed = self._counted_failures(planner)
        if not len(failed):
            return 0
        count = int(np.sum(np.linalg.norm(failed - position, axis=1)
                           <= self.settings.failure_near_radius))
        labels_of = self._cluster_labels(perception) if cluster else None
        if labels_of is not None:
            label = int(labels_of(np.asarray(position, dtype=float)[None])[0])
            if label >= 0:
                count = max(count, int(np.sum(labels_of(failed) == label)))
        return count

    def _planner_failed_on_object(self, candidates: List[GraspCandidate],
                                  perception: Perception) -> np.ndarray:
        """(K,) True for the hypotheses of a planner that already failed on their object
        (failures still counted, _counted_failures), when the hypotheses come from several planners
        (`both`) and ``failure_other_planner_first`` is on: those go after the other
        planner's (household-train both, seed 502: five HAF grasps on a compound slipped
        one after the other, HAF's new grasps on it lying farther than
        failure_near_radius from the failures, before LoCoMo's grasp that took it)."""
        flags = np.zeros(len(candidates), dtype=bool)
        if not self.settings.failure_other_planner_first \
                or len({g.planner for g in candidates}) < 2:
            return flags
        failed = {planner: self._counted_failures(planner)
                  for planner in {g.planner for g in candidates}}
        for index, grasp in enumerate(candidates):
            flags[index] = self._failures_on_object(grasp.position, perception,
                                                    grasp.planner,
                                                    failed=failed[grasp.planner]) > 0
        return flags

    def _object_failures(self, poses: np.ndarray, perception: Perception
                         ) -> Tuple[np.ndarray, np.ndarray]:
        """Two (K,) masks for the hypotheses (K, 4, 4), counting the failures still counted
        (_counted_failures) against ``max_failures_per_object``: blocked, the
        limit reached within ``failure_near_radius`` of the TCP (the same object); last, the
        limit reached in the same cluster of the perception (a failure's and a hypothesis's
        TCP horizontally within OBJECT_TCP_DISTANCE of the same cluster's points: grasps on
        a bowl's rim lie up to 15 cm apart, but objects that touch share a cluster, so the
        cluster only sends its hypotheses to the end of the order)."""
        limit = self.settings.max_failures_per_object
        near = np.zeros(len(poses), dtype=bool)
        # a removal changed the scene, a push the pushed cluster: the failures before them
        # there no longer say where the objects that keep failing are
        failed = self._counted_failures()
        if limit <= 0 or len(failed) < limit:
            return near, near.copy()
        counts = (np.linalg.norm(poses[:, None, :3, 3] - failed[None], axis=2)
                  <= self.settings.failure_near_radius).sum(axis=1)
        in_cluster = counts.copy()
        labels_of = self._cluster_labels(perception)
        if labels_of is not None:
            targets, failed_in = labels_of(poses[:, :3, 3]), labels_of(failed)
            for index, label in enumerate(targets):
                if label >= 0:
                    in_cluster[index] = max(counts[index], int(np.sum(failed_in == label)))
        return counts >= limit, in_cluster >= limit

    def _cluster_labels(self, perception: Perception):
        """points (M, 3) -> (M,) cluster index of the horizontally nearest object point of
        ``perception`` within OBJECT_TCP_DISTANCE (-1: none); None without points.
        Built once per perception."""
        if self._labelled is not None and self._labelled[0] is perception:
            return self._labelled[1]
        points = np.asarray(perception.object_points, dtype=float).reshape(-1, 3)
        points = points[np.isfinite(points).all(axis=1)]
        labeller: Optional[Callable[[np.ndarray], np.ndarray]] = None
        if len(points):
            labels = np.full(len(points), -1, dtype=int)
            for index, group in enumerate(object_clusters(points, self.settings.cluster_voxel,
                                                          self.settings.cluster_min_points)):
                labels[group] = index
            tree = cKDTree(points[:, :2])

            def label_points(query: np.ndarray) -> np.ndarray:
                distance, nearest = tree.query(
                    np.asarray(query, dtype=float).reshape(-1, 3)[:, :2])
                return np.where(distance <= OBJECT_TCP_DISTANCE, labels[nearest], -1)
            labeller = label_points
        self._labelled = (perception, labeller)
        return labeller

    def _retry_after_removal(self, candidates: List[GraspCandidate], perception: Perception,
                             check_info: Dict):
        """When only repeats of failed grasps are left, the failures from before the
        latest removal no longer block (``retry_after_removal``): the pile has changed
        since (household-train basket, seed 101: a cone slipped with a rod between the
        fingers, a neighbour was taken, and the run ended on the cone's one blocked
        hypothesis). A retry that fails again is remembered and blocks for good (it
        happened after the latest removal). Returns (grasp, feasibility, check info,
        0.0, []) or None."""
        if not self.settings.retry_after_removal or not candidates \
                or not check_info.get('hypotheses_blocked') or self._last_removal <= 0:
            return None
        grasp, feasibility, info = self._choose(candidates, perception, self._last_removal)
        if grasp is None:
            return None
        info = dict(info, retried_after_removal=self._last_removal)
        self._event('retry_after_removal', f'a grasp that failed before attempt '
                    f'{self._last_removal} (an object was removed since) is tried again',
                    grasp.planner)
        return grasp, feasibility, info, 0.0, []

    def _on_failed_object(self, grasp: GraspCandidate, perception: Perception) -> bool:
        """Whether ``focus_before_failed_object`` asks to plan the other objects alone
        before ``grasp``: it lies on an object that failed ``max_failures_per_object``
        times (failures still counted, _counted_failures, within failure_near_radius of
        its TCP or in its cluster) and other clusters are seen. Household-train HAF seed
        502: a compound failed 13 times, the last 8 in a row, while a rod and a cylinder
        were never tried: HAF's whole-cloud list held only the compound's grasps."""
        limit = self.settings.max_failures_per_object
        if not self.settings.focus_before_failed_object or limit <= 0 \
                or self.settings.focus_max_clusters <= 0 or perception.objects_seen < 2:
            return False
        return self._failures_on_object(np.asarray(grasp.position, dtype=float),
                                        perception) >= limit

    def _focused_choice(self, request: RunRequest, perception: Perception,
                        skip: Optional[np.ndarray] = None):
        """Plan on each object cluster alone when the whole cloud gave nothing feasible.

        The planners rank the whole cloud, so their few best grasps can all lie on objects
        that cannot be taken (near-identical repeats of failures, refused by the checks)
        while another object has grasps that never make their list. Up to
        ``focus_max_clusters`` clusters of the cloud (1 cm connected voxels; clusters away
        from the recent failures first, then the larger) are planned on one at a time,
        each as a cloud of its own, and the hypotheses are checked in the *whole*
        perception (collisions with every other object, motion plan, failure memory).
        Returns (grasp, feasibility, check info, plan time s, plan results) of the first
        feasible one, or None (off, a single object, nothing feasible). ``skip`` (3,)
        world m: the clusters with a point horizontally within OBJECT_TCP_DISTANCE of it
        are not planned on (the object that keeps failing, focus_before_failed_object)."""
        limit = self.settings.focus_max_clusters
        points = np.asarray(perception.object_points, dtype=float).reshape(-1, 3)
        if limit <= 0 or len(points) == 0:
            return None
        groups = object_clusters(points, self.settings.cluster_voxel,
                                 self.settings.cluster_min_points)
        if len(groups) < 2:
            return None     # one object: its own cloud is the cloud already planned on
        if skip is not None:
            groups = [g for g in groups if float(np.min(np.linalg.norm(
                points[g][:, :2] - skip[:2], axis=1))) > OBJECT_TCP_DISTANCE]
            if not groups:
                return None
        recent = self.memory.recent_positions(self._attempt + 1)

        def order(group: np.ndarray) -> Tuple[bool, int]:
            centre = points[group].mean(axis=0)
            near = bool(len(recent)) and bool(np.min(np.linalg.norm(
                recent - centre, axis=1)) <= self.settings.failure_near_radius
                + 0.5 * float(np.ptp(points[group], axis=0)[:2].max()))
            return near, -len(group)
        groups = sorted(groups, key=order)[:limit]
        started = self._clock()
        results: List[PlanResult] = []
        tried = 0
        for index, group in enumerate(groups):
            if self._should_stop():
                return None
            tried += 1
            focus = replace(perception, object_points=points[group], objects_seen=1)
            candidates, plan_results, _ = self._plan_all(request, focus)
            results.extend(plan_results)
            if not candidates:
                continue
            grasp, feasibility, check_info = self._choose(candidates, perception)
            if grasp is not None:
                check_info = dict(check_info, focused_cluster=index,
                                  focused_points=int(len(group)),
                                  focused_clusters_tried=tried)
                self._event('focused_plan', f'cluster {index + 1} of {len(groups)} planned '
                            f'alone ({len(group)} points): a feasible '
                            f'{grasp.planner} grasp', request.planner,
                            focused_cluster=index, focused_points=int(len(group)))
                return grasp, feasibility, check_info, self._clock() - started, results
        if skip is None:
            self._event('no_feasible_grasp', f'none of the {tried} object clusters planned '
                        'alone has a feasible grasp', request.planner,
                        focused_clusters_tried=tried)
        else:       # the whole cloud's grasp is feasible and goes ahead (or a push first)
            self._event('no_feasible_other_object', f'none of the {tried} other object '
                        'clusters planned alone has a feasible grasp', request.planner,
                        focused_clusters_tried=tried)
        return None

    # ------------------------------------------------------------------------------------
    def run(self, request: RunRequest) -> RunResult:
        """Empty the basket; returns how the run ended. Never raises for a stage failure:
        it ends the run with stop reason ``error`` and the message."""
        self._started = self._clock()
        self._attempt = 0
        self._last_removal = 0
        self._last_push = 0
        self._pushed_clusters = []
        self._moved_zones = []
        self._targeted_refused = -1
        failures = consecutive = removed = 0
        stop_reason, message = StopReason.ERROR, ''
        cause: Optional[NoGraspCause] = None
        truth_start = self._call_truth()
        self.log.write(dict(type='run_start', planner=request.planner,
                            allow_fallback=request.allow_fallback,
                            max_attempts=request.max_attempts,
                            max_consecutive_failures=request.max_consecutive_failures,
                            time_limit=request.time_limit, ground_truth=truth_start))
        objects_initial = 0
        replans_left = self.settings.replan_captures
        focus_tried = False
        try:
            perception = self._perception()
            objects_initial = perception.objects_seen
            while True:
                if self._is_empty(perception):
                    confirmed, perception = self._confirm_empty(perception)
                    if confirmed:
                        stop_reason = StopReason.EMPTIED
                        message = (f'basket empty after {self._attempt} attempts, confirmed '
                                   f'by {self.settings.empty_confirmations} fresh capture(s)')
                        break
                    continue
                stop = self._limits(request, failures, consecutive)
                if stop:
                    stop_reason, message = stop
                    break
                candidates, plan_results, plan_time = self._plan_all(request, perception)
                grasp, feasibility, check_info = None, None, {}
                if candidates:
                    if self._should_stop():
                        stop_reason = StopReason.CANCELED
                        message = 'canceled before the next motion'
                        break
                    grasp, feasibility, check_info = self._choose(candidates, perception)
                if grasp is None:
                    if not candidates:
                        stuck_cause = NoGraspCause.PLANNER_FOUND_NONE
                        message = 'the planners found no grasp: ' + '; '.join(
                            f'{r.planner}: {r.message or "nothing"}' for r in plan_results)
                        self._event('no_grasp', message, request.planner,
                                    cause=stuck_cause)
                    else:
                        stuck_cause = check_info['cause']
                        message = self._no_feasible_message(len(candidates), check_info)
                        self._event('no_feasible_grasp', message, request.planner,
                                    **check_info)
                    focused = None
                    if not focus_tried:     # once per capture episode (fresh captures next)
                        focus_tried = True
                        focused = self._focused_choice(request, perception)
                        if focused is None:
                            focused = self._retry_after_removal(candidates, perception,
                                                                check_info)
                    if focused is not None:
                        grasp, feasibility, check_info, focus_time, focus_results = focused
                        plan_time += focus_time
                        plan_results = list(plan_results) + focus_results
                    else:
                        if replans_left > 0:      # a fresh capture may show what noise hid
                            replans_left -= 1
                            perception = self._perception()
                            continue
                        recovered = self._recover(request, perception, failures, consecutive)
                        if isinstance(recovered, Perception):
                            perception, replans_left = recovered, self.settings.replan_captures
                            focus_tried = False
                            continue
                        stop_reason, message, cause = self._stop_after_recovery(
                            recovered, message, stuck_cause)
                        break
                elif not focus_tried and self._on_failed_object(grasp, perception):
                    focus_tried = True      # once per capture episode, as above
                    self._event('focus_before_failed_object', 'the chosen grasp lies on an '
                                f'object that failed {self.settings.max_failures_per_object} '
                                'times: the other clusters are planned alone first',
                                grasp.planner)
                    focused = self._focused_choice(request, perception,
                                                   skip=np.asarray(grasp.position, dtype=float))
                    if focused is not None:
                        grasp, feasibility, check_info, focus_time, focus_results = focused
                        check_info = dict(check_info, focused_before_failed_object=True)
                        plan_time += focus_time
                        plan_results = list(plan_results) + focus_results
                    elif not self._push_first(grasp, perception):
                        # nothing feasible on the others: push one of them (not the
                        # failing object) when pushes are left, else the grasp goes ahead
                        pushed = self._recover(request, perception, failures, consecutive,
                                               skip=np.asarray(grasp.position, dtype=float))
                        if isinstance(pushed, Perception):
                            perception, replans_left = pushed, self.settings.replan_captures
                            focus_tried = False
                            continue
                        if pushed is not None:      # a limit came first
                            stop_reason, message = pushed
                            break
                if self._push_first(grasp, perception):
                    pushed = self._recover(request, perception, failures, consecutive,
                                           target=grasp.position)
                    if isinstance(pushed, Perception):
                        perception, replans_left = pushed, self.settings.replan_captures
                        focus_tried = False
                        continue
                    if pushed is not None:      # a limit came first
                        stop_reason, message = pushed
                        break
                    self._targeted_refused = len(self.memory)   # grasp as chosen
                focus_tried = False
                replans_left = self.settings.replan_captures
                if self._should_stop():
                    stop_reason = StopReason.CANCELED
                    message = 'canceled before the next motion'
                    break
                self._attempt += 1
                result = self._execute(grasp)   # DriverFailure ends the run
                success = result.outcome in REMOVAL_OUTCOMES
                object_name = result.held_objects[0] if success and result.held_objects \
                    else self._name_target(grasp, result)
                if success:
                    removed += max(1, len(result.held_objects))
                    consecutive = 0
                    self._last_removal = self._attempt
                else:
                    failures += 1
                    consecutive += 1
                    self.memory.remember(grasp.pose, result.outcome, self._attempt,
                                         grasp.planner)
                verify_started = self._clock()
                perception_used = perception
                perception = self._perception()      # verify: fresh capture
                record = dict(
                    type='attempt', attempt=self._attempt, planner=grasp.planner,
                    requested_planner=request.planner, score=float(grasp.score),
                    merged_score=float(grasp.details.get('merged_score', grasp.score)),
                    grasp=grasp.to_dict(), pre_grasp_distance=float(grasp.pre_grasp_distance),
                    features=json_features(grasp_features(
                        grasp, support_height=perception_used.support_height)),
                    feasibility=dict(reason=feasibility.reason,
                                     variations_checked=feasibility.variations_checked,
                                     reachability_checks=feasibility.reachability_checks,
                                     offset=list(feasibility.offset), **check_info),
                    timings=dict(perceive=perception_used.duration,
                                 perceive_stages=dict(perception_used.stage_times),
                                 plan=plan_time,
                                 planner_core={r.planner: r.planning_time for r in plan_results},
                                 check=check_info['check_time'], execute=result.duration,
                                 verify=self._clock() - verify_started,
                                 simulated=float(result.simulated_time),
                                 motion=dict(result.motion_times)),
                    plan_failure=result.plan_failure,
                    outcome=result.outcome, reason=result.message,
                    phase=result.phase, touched_objects=list(result.touched_objects),
                    held_objects=list(result.held_objects), object_name=object_name,
                    objects_seen_left=perception.objects_seen, elapsed=self._elapsed(),
                    failures_remembered=len(self.memory))
                self.log.write(record)
                self.attempt_records.append(record)
                self._feedback(dict(attempt=self._attempt, planner=grasp.planner,
                                    score=float(grasp.score), outcome=result.outcome,
                                    reason=result.message, object_name=object_name,
                                    objects_seen_left=perception.objects_seen,
                                    elapsed=record['elapsed']))
        except StageError as error:
            stop_reason = StopReason.ERROR
            message = f'{type(error).__name__}: {error}'
            try:
                self._event('stage_error', message)
            except Exception:  # the log must not hide the original error
                pass
        if stop_reason == StopReason.RECOVERIES_EXHAUSTED:
            message = f'{message} (after all {self._recoveries} recovery pushes of the run)'
        return self._finish(request, stop_reason, message, objects_initial, truth_start, cause)

    # ------------------------------------------------------------------------------------
    def _stop_after_recovery(self, recovered: Optional[Tuple[StopReason, str]], message: str,
                             cause: NoGraspCause
                             ) -> Tuple[StopReason, str, Optional[NoGraspCause]]:
        """(stop reason, message, no-grasp cause) when no recovery push let the run go on:
        ``recovered`` is _recover's (stop reason, message) when a limit came first (no
        cause), None when no push was possible (no_grasps / recoveries_exhausted with
        ``message`` and ``cause``)."""
        if recovered is not None:
            return recovered[0], recovered[1], None
        return self._no_grasp_stop(), message, cause

    def _no_grasp_stop(self) -> StopReason:
        """no_grasps, or recoveries_exhausted when the pushes of the run are used up."""
        if self._recovery is not None and self.settings.max_recoveries > 0 \
                and not self._pushes_left():
            return StopReason.RECOVERIES_EXHAUSTED
        return StopReason.NO_GRASPS

    def _pushes_left(self) -> bool:
        """Whether a recovery push may still be made: fewer than ``max_recoveries`` in the
        run, or, once those are used up, fewer than ``recoveries_per_removal`` since the
        latest removal (a removal after them changed the pile: household-train LoCoMo
        seed 101 ended on a mug at a wall with its three pushes spent before the cone
        they freed was taken)."""
        if self.settings.max_recoveries <= 0:
            return False
        if self._recoveries < self.settings.max_recoveries:
            return True
        renewed = self.settings.recoveries_per_removal
        if renewed <= 0 or self._last_removal <= 0:
            return False
        since = sum(1 for attempt, _ in self._pushed_clusters if attempt > self._last_removal)
        return since < renewed

    def _push_first(self, grasp: GraspCandidate, perception: Perception) -> bool:
        """Whether to push the object of the chosen ``grasp`` before grasping it.

        Counted are the failures still counted (_counted_failures: since the latest
        removal, not on a cluster pushed since) of every planner: the object has failed
        ``push_after_object_failures`` times within failure_near_radius of the grasp's TCP
        or in its cluster of ``perception`` (grasps on a bowl's rim lie up to 15 cm apart),
        and the grasp's own spot has failed (a failure within failure_near_radius; with
        failure_other_planner_first one of the grasp's planner: the other planner's first
        grasp on the object is tried, not pushed). Objects that touch share a cluster, so
        the cluster count alone would push an untried neighbour of the object that keeps
        failing; per planner, 2 HAF + 2 LoCoMo failures would never count 3. Pushes must
        be left and no targeted push refused since the latest failure. The chosen grasp is
        on such an object only when no hypothesis on another object was feasible (their
        clusters go last in _choose). Not when ``max_pushes_per_object`` earlier pushes of
        the run moved a cluster to within failure_near_radius of the grasp's TCP (their
        swept areas): a push already failed to make that object graspable (household-train
        seeds 100 and 502: a box and a compound pushed 6-7 cm slipped again, and again
        after a second push)."""
        limit = self.settings.push_after_object_failures
        if limit <= 0 or self._recovery is None or len(perception.object_points) == 0 \
                or not self._pushes_left() \
                or self._targeted_refused == len(self.memory):
            return False
        own = grasp.planner if self.settings.failure_other_planner_first else ''
        if self._failures_on_object(grasp.position, perception, own, cluster=False) == 0:
            return False
        if self._failures_on_object(grasp.position, perception) < limit:
            return False
        most = self.settings.max_pushes_per_object
        radius = self.settings.failure_near_radius
        moved = sum(1 for _, zone in self._moved_zones if float(np.min(np.linalg.norm(
            zone - np.asarray(grasp.position, dtype=float)[:2], axis=1))) <= radius)
        if most > 0 and moved >= most:
            if self._targeted_refused != len(self.memory):
                self._event('push_skipped', f'the object of the chosen grasp failed {limit} '
                            f'times again after {moved} push(es) moved it: not pushed again '
                            '(max_pushes_per_object)', 'recovery')
            self._targeted_refused = len(self.memory)
            return False
        return True

    def _recover(self, request: RunRequest, perception: Perception, failures: int,
                 consecutive: int, target: Optional[np.ndarray] = None,
                 skip: Optional[np.ndarray] = None):
        """A recovery push when objects are seen and none of the grasps is feasible, or
        (``target``, a world point) of the object there that keeps failing (_push_first).

        Returns the fresh Perception after an executed push (the loop goes on), a (stop
        reason, message) pair when a limit ends the run first, or None when no push is
        possible (recovery off, none left, no object points, no feasible candidate): the
        caller stops with no_grasps / recoveries_exhausted. ``skip`` (a world point): a
        push of another cluster than the one there (focus_before_failed_object: the object
        that keeps failing; trigger ``failed_object_others``)."""
        if self._recovery is None or not self._pushes_left() \
                or len(perception.object_points) == 0:
            return None
        stop = self._limits(request, failures, consecutive)
        if stop:
            return stop
        started = self._clock()
        try:
            candidates = self._recovery.design(perception, self._pushes_done, target=target)
        except ValueError as error:
            self._event('no_feasible_push', f'no recovery push designed: {error}', 'recovery')
            return None
        if target is None:
            candidates = self._unmoved_again(candidates)
        if skip is not None:
            candidates = self._other_clusters(candidates, perception, skip)
        chosen: Optional[PushCandidate] = None
        chosen_reason = ''
        rejections: List[str] = []
        checked = 0
        for candidate in candidates[:self.settings.recovery_max_candidates]:
            checked += 1
            try:
                verdict = self._recovery.check(candidate, perception)
            except ValueError as error:     # as _choose does for grasp hypotheses
                rejections.append(f'invalid push candidate: {error}')
                continue
            if verdict.feasible:
                chosen, chosen_reason = candidate, verdict.reason
                break
            rejections.append(verdict.reason)
        check_time = self._clock() - started
        if chosen is None:
            reason = (f'none of the {len(candidates)} recovery push candidates is feasible'
                      + (f'; first rejection: {rejections[0]}' if rejections else ''))
            self._event('no_feasible_push', reason, 'recovery', candidates=len(candidates),
                        rejections=rejections[:5])
            return None
        if self._should_stop():
            return StopReason.CANCELED, 'canceled before the next motion'
        self._recoveries += 1
        trigger = 'no_feasible_grasp' if target is None else 'object_failures'
        if skip is not None:
            trigger = 'failed_object_others'
        renewed = self._recoveries > self.settings.max_recoveries
        self._event('recovery', f'recovery push {self._recoveries} '
                    + (f'({self.settings.max_recoveries} per run, recoveries_per_removal: '
                       'renewed after a removal)' if renewed
                       else f'of {self.settings.max_recoveries}')
                    + ('' if target is None else ' (the only feasible grasp is on an object '
                       f'that failed {self.settings.push_after_object_failures} times)')
                    + f': cluster of {chosen.cluster_points} '
                    f'points {chosen.wall_gap * 100:.1f} cm from {chosen.wall}, pushed '
                    f'{chosen.kind} by {chosen.distance * 100:.0f} cm (tilt '
                    f'{np.degrees(chosen.tilt):.0f} deg)', 'recovery', push=chosen.to_dict(),
                    trigger=trigger)
        self._attempt += 1
        result = self._recovery.execute(chosen)     # DriverFailure ends the run
        self._last_push = self._attempt
        self._pushes_done.append((chosen.pose[:3, 3].copy(), chosen.direction.copy()))
        cluster = self._pushed_cluster(chosen, perception)
        self._pushed_clusters.append((self._attempt, cluster[:, :2]))
        verify_started = self._clock()
        fresh = self._perception()
        if _cloud_moved(cluster, fresh.object_points):
            direction = np.asarray(chosen.direction, dtype=float)[:2]
            self._moved_zones.append((self._attempt, np.concatenate(
                [cluster[:, :2] + share * chosen.distance * direction
                 for share in (0.0, 0.5, 1.0)])))
        record = dict(
            type='attempt', kind='push', attempt=self._attempt, planner='recovery',
            requested_planner=request.planner, score=0.0, merged_score=0.0,
            push=chosen.to_dict(), recovery=self._recoveries, trigger=trigger,
            feasibility=dict(reason=chosen_reason, candidates=len(candidates),
                             hypotheses_checked=checked, rejections=rejections[:5],
                             check_time=check_time),
            timings=dict(perceive=perception.duration,
                         perceive_stages=dict(perception.stage_times), plan=0.0,
                         planner_core={}, check=check_time, execute=result.duration,
                         verify=self._clock() - verify_started,
                         simulated=float(result.simulated_time),
                         motion=dict(result.motion_times)),
            plan_failure=result.plan_failure, outcome=result.outcome, reason=result.message,
            phase=result.phase, touched_objects=list(result.touched_objects),
            held_objects=[], object_name=(result.touched_objects[0] if result.touched_objects
                                          else ''),
            objects_seen_left=fresh.objects_seen, elapsed=self._elapsed(),
            failures_remembered=len(self.memory))
        self.log.write(record)
        self.attempt_records.append(record)
        self._feedback(dict(attempt=self._attempt, planner='recovery', score=0.0,
                            outcome=result.outcome, reason=result.message,
                            object_name=record['object_name'],
                            objects_seen_left=fresh.objects_seen, elapsed=record['elapsed']))
        return fresh

    def _other_clusters(self, candidates: List[PushCandidate], perception: Perception,
                        skip: np.ndarray) -> List[PushCandidate]:
        """The push candidates without those of the cluster(s) of ``perception`` with a
        point horizontally within OBJECT_TCP_DISTANCE of ``skip`` (world m): their pushed
        cluster's centroid lies within TARGET_CENTROID m of such a cluster's centroid."""
        points = np.asarray(perception.object_points, dtype=float).reshape(-1, 3)
        try:
            groups = object_clusters(points, self.settings.cluster_voxel,
                                     self.settings.cluster_min_points) if len(points) else []
        except ValueError:      # a cloud too large to grid
            return []
        centres = [points[g].mean(axis=0)[:2] for g in groups
                   if float(np.min(np.linalg.norm(points[g][:, :2] - skip[:2], axis=1)))
                   <= OBJECT_TCP_DISTANCE]
        return [c for c in candidates
                if all(float(np.linalg.norm(np.asarray(c.cluster_centroid, dtype=float)[:2]
                                            - centre)) > TARGET_CENTROID
                       for centre in centres)]

    def _unmoved_again(self, candidates: List[PushCandidate]) -> List[PushCandidate]:
        """The push candidates (no feasible grasp) without those of a cluster at least
        PUSH_CLEAR_GAP m from every wall whose centroid lies (horizontally) within
        failure_near_radius of where ``max_pushes_per_object`` earlier pushes moved a
        cluster with no grasp attempted since: the push moved that object clear of the
        walls and still nothing on it is feasible, so another push of it would not make it
        graspable (household-train LoCoMo seeds 501 and 502: a ring and a compound pushed
        6-7 cm from a wall, then pushed again at once, and the run ended the same)."""
        most = self.settings.max_pushes_per_object
        if most <= 0 or not self._moved_zones:
            return candidates
        last_grasp = max((r['attempt'] for r in self.attempt_records
                          if r.get('kind') != 'push'), default=0)
        zones = [zone for attempt, zone in self._moved_zones if attempt > last_grasp]
        radius = self.settings.failure_near_radius

        def pushed_in_vain(candidate: PushCandidate) -> bool:
            centre = np.asarray(candidate.cluster_centroid, dtype=float)[:2]
            return candidate.wall_gap >= PUSH_CLEAR_GAP and sum(
                1 for zone in zones
                if float(np.min(np.linalg.norm(zone - centre, axis=1))) <= radius) >= most
        kept = [c for c in candidates if not pushed_in_vain(c)]
        if len(kept) < len(candidates):
            self._event('push_skipped', f'{len(candidates) - len(kept)} push candidates of '
                        'an object that a push moved clear of the walls, with still no '
                        'feasible grasp: left out (max_pushes_per_object)', 'recovery')
        return kept

    def _pushed_cluster(self, push: PushCandidate, perception: Perception) -> np.ndarray:
        """(P, 3) world points (m) of the cluster of ``perception`` that ``push`` pushes
        (the cluster whose centroid is nearest the push's cluster centroid; the centroid
        alone when the cloud has no cluster)."""
        centroid = np.asarray(push.cluster_centroid, dtype=float).reshape(3)
        points = np.asarray(perception.object_points, dtype=float).reshape(-1, 3)
        try:
            groups = object_clusters(points, self.settings.cluster_voxel,
                                     self.settings.cluster_min_points) if len(points) else []
        except ValueError:      # a cloud too large to grid
            groups = []
        if not groups:
            return centroid[None].copy()
        group = min(groups, key=lambda g: float(np.linalg.norm(points[g].mean(axis=0)
                                                               - centroid)))
        return points[group].copy()

    def _limits(self, request: RunRequest, failures: int,
                consecutive: int) -> Optional[Tuple[StopReason, str]]:
        if self._should_stop():
            return StopReason.CANCELED, 'canceled'
        if self._attempt >= request.max_attempts:
            return (StopReason.MAX_ATTEMPTS,
                    f'reached the limit of {request.max_attempts} attempts')
        if consecutive >= request.max_consecutive_failures:
            return (StopReason.MAX_CONSECUTIVE_FAILURES,
                    f'{consecutive} failed attempts in a row (limit '
                    f'{request.max_consecutive_failures})')
        if self._elapsed() >= request.time_limit:
            return StopReason.TIME_LIMIT, f'time limit of {request.time_limit:.0f} s reached'
        return None

    def _confirm_empty(self, perception: Perception) -> Tuple[bool, Perception]:
        for _ in range(self.settings.empty_confirmations):
            perception = self._perception()
            if not self._is_empty(perception):
                return False, perception
        return True, perception

    def _name_target(self, grasp: GraspCandidate, result: ExecutionResult) -> str:
        if self._identify is None:
            return ''
        try:
            return self._identify(grasp, result) or ''
        except StageError:
            return ''

    def _call_truth(self) -> Optional[Dict]:
        if self._truth is None:
            return None
        try:
            return self._truth()
        except StageError:
            return None

    @staticmethod
    def _no_feasible_message(count: int, info: Dict) -> str:
        parts = [f'none of the {count} hypotheses is feasible']
        if info.get('hypotheses_blocked'):
            parts.append(f'{info["hypotheses_blocked"]} repeat grasps that already failed')
        if info.get('rejections'):
            parts.append('first rejection: ' + info['rejections'][0])
        return '; '.join(parts)

    def _finish(self, request: RunRequest, stop_reason: StopReason, message: str,
                objects_initial: int, truth_start: Optional[Dict],
                cause: Optional[NoGraspCause] = None) -> RunResult:
        total_time = self._elapsed()
        truth_end = self._call_truth() if stop_reason != StopReason.ERROR or truth_start \
            else None
        ground_truth = bool(truth_start) and bool(truth_end)
        emptied = stop_reason == StopReason.EMPTIED
        removed = None
        if ground_truth:
            objects_initial = int(truth_start['objects_in_basket'])
            removed = int(objects_initial - truth_end['objects_in_basket'])
            emptied = emptied and int(truth_end['objects_in_basket']) == 0
        summary = summarise_attempts(
            self.attempt_records, run=self.log.path.stem, planner=request.planner,
            objects_initial=objects_initial, basket_emptied=emptied, stop_reason=stop_reason,
            message=message, total_time=total_time, objects_removed=removed,
            ground_truth=ground_truth, log_file=str(self.log.path),
            no_grasp_cause=cause or '')
        try:
            self.log.write(dict(type='run_end', stop_reason=stop_reason, message=message,
                                summary=summary.to_dict(), ground_truth=truth_end))
        except OSError:
            pass
        return RunResult(summary=summary, stop_reason=stop_reason, message=message,
                         log_file=str(self.log.path), no_grasp_cause=cause)


def _cloud_moved(before: np.ndarray, after: np.ndarray) -> bool:
    """Whether the surface of the (P, 3) world points ``before`` (m) changed in the (N, 3)
    cloud ``after``: fewer than PUSH_MOVED_SHARE of them have a point of ``after`` within
    PUSH_MOVED_DISTANCE."""
    before = np.asarray(before, dtype=float).reshape(-1, 3)
    after = np.asarray(after, dtype=float).reshape(-1, 3)
    after = after[np.isfinite(after).all(axis=1)]
    if len(before) < 2:
        return False
    if not len(after):
        return True
    distance, _ = cKDTree(after).query(before, distance_upper_bound=PUSH_MOVED_DISTANCE)
    return float(np.mean(np.isfinite(distance))) < PUSH_MOVED_SHARE


def _planning_rejections(kinds: List[List[FeasibilityRejection]]) -> int:
    """Hypotheses refused by the reachability / motion-plan check: chosen by a planner (in
    rank order) and collision-free for the hand, but no arm motion was planned for them."""
    return sum(1 for kind_list in kinds if any(kind.is_unreachable for kind in kind_list))
