"""The three grasp planners behind one call, for the benchmarks and ``bin-picking plan``.

``make_planner(name, hand)`` returns a :class:`PlannerAdapter` whose ``plan(cloud)`` takes an
object cloud (world frame, z up, metres) with its support (basket or table height) and
returns the planner's ranked ``GraspCandidate`` list plus what the pictures need (HAF: the
roll/tilt grids; LoCoMo: the down-sampled cloud and its contact probabilities). The planner
cores are imported lazily, so a planner that is not installed (or has no trained model) is
reported as unavailable instead of breaking the others.

Planners: ``haf`` (bin_picking.haf_grasping), ``locomo`` (bin_picking.locomo_grasping) and
``baseline`` (bin_picking.baseline_grasping: a top-down grasp across the highest blob's
short axis). Pure numpy/scipy, no rclpy.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.grasp import GraspCandidate, PlanningError
from bin_picking.hand_geometry import HandGeometry, OrientedBox

PLANNER_NAMES = ('haf', 'locomo', 'baseline')


class PlannerNotAvailable(RuntimeError):
    """The planner's core cannot be built here (module missing, no trained model, ...)."""


@dataclass
class ObjectCloud:
    """What a planner is given: object points and their support (world frame, m).

    ``basket``: the detected basket (obstacle and search region) or None on a table;
    ``support_height``: z of the basket floor or table; ``viewpoint``: camera position (m)
    the normals should face, None = straight above the cloud.
    """

    points: np.ndarray
    basket: Optional[BasketModel] = None
    support_height: float = 0.0
    viewpoint: Optional[np.ndarray] = None


@dataclass
class PlannerOutput:
    """Ranked grasps (best first), planning wall time (s), a message and picture data."""

    grasps: List[GraspCandidate]
    planning_time: float
    message: str = ''
    stage_times: Dict[str, float] = field(default_factory=dict)
    extras: Dict[str, Any] = field(default_factory=dict)


def search_region(cloud: ObjectCloud, margin: float = 0.0) -> Optional[OrientedBox]:
    """The basket's inner volume up to twice its wall height as a box (world frame), or
    None on a table (the whole cloud is searched)."""
    basket = cloud.basket
    if basket is None:
        return None
    height = 2.0 * basket.wall_height
    local = OrientedBox('search_region', (0.0, 0.0, height / 2.0),
                        (basket.inner_length / 2.0 + margin, basket.inner_width / 2.0 + margin,
                         height / 2.0))
    return local.transformed(basket.pose)


class PlannerAdapter:
    """One planner with fixed settings and hand; ``plan(cloud)`` -> PlannerOutput.

    ``plan`` raises PlanningError (a ValueError) for a cloud the planner cannot work with.
    """

    name = ''

    def __init__(self, hand: HandGeometry) -> None:
        self.hand = hand

    def plan(self, cloud: ObjectCloud) -> PlannerOutput:
        """Ranked grasps on ``cloud`` (world frame)."""
        started = time.perf_counter()
        output = self._plan(cloud)
        output.planning_time = time.perf_counter() - started
        for grasp in output.grasps:
            if not grasp.planner:
                grasp.planner = self.name
        return output

    def _plan(self, cloud: ObjectCloud) -> PlannerOutput:
        raise NotImplementedError


class BaselineAdapter(PlannerAdapter):
    """The geometric baseline: top-down across the highest blob's short axis.

    Its opening margin (added to the blob's short extent) is scaled to the hand: 15 % of
    the stroke, at most the baseline's default 2 cm (10 mm for the 68 mm PG70), so a 5 cm
    cube still fits the PG70.
    """

    name = 'baseline'

    def __init__(self, hand: HandGeometry) -> None:
        super().__init__(hand)
        from bin_picking.baseline_grasping import BaselineSettings
        default = BaselineSettings()
        self.settings = BaselineSettings(
            opening_margin=min(default.opening_margin, 0.15 * hand.max_opening))

    def _plan(self, cloud: ObjectCloud) -> PlannerOutput:
        from bin_picking.baseline_grasping import plan_baseline_grasps
        points = np.asarray(cloud.points, dtype=float).reshape(-1, 3)
        if cloud.basket is not None:
            region = search_region(cloud)
            points = points[region.contains(points)]
        grasps = plan_baseline_grasps(points, self.hand, cloud.support_height, self.settings)
        return PlannerOutput(grasps, 0.0, f'{len(grasps)} baseline grasps')


def _planner_overrides(hand: HandGeometry, time_budget: float,
                       overrides: Optional[Dict[str, Any]]) -> Dict[str, Any]:
    """A planner's setting overrides: the caller's, the time budget (s) and the hand profile."""
    values = dict(overrides or {})
    if time_budget > 0:
        values['time_budget'] = float(time_budget)
    if hand.name in ('pg70', 'sensorhand'):
        values.setdefault('hand_profile', hand.name)
    return values


class HafAdapter(PlannerAdapter):
    """The HAF planner (height accumulated features + SVM), its settings from
    config/haf_grasp_planner.yaml and the given hand."""

    name = 'haf'

    def __init__(self, hand: HandGeometry, time_budget: float = 0.0,
                 overrides: Optional[Dict[str, Any]] = None) -> None:
        super().__init__(hand)
        try:
            from bin_picking.haf_grasping.planner import HafPlanner, load_haf_settings
            self.settings = load_haf_settings(**_planner_overrides(hand, time_budget,
                                                                   overrides))
            self.planner = HafPlanner(self.settings, hand=hand)
        except (ImportError, OSError, KeyError, ValueError) as error:
            raise PlannerNotAvailable(f'HAF planner: {type(error).__name__}: {error}') \
                from error

    def _plan(self, cloud: ObjectCloud) -> PlannerOutput:
        from bin_picking.haf_grasping.planner import PlanRequest
        request = PlanRequest(points=np.asarray(cloud.points, dtype=float),
                              approach_vector=(0.0, 0.0, -1.0),
                              gripper_opening=float(self.hand.max_opening))
        if cloud.basket is not None:
            basket = cloud.basket
            centre = basket.pose.copy()
            centre[:3, 3] = basket.pose[:3, 3] + basket.pose[:3, 2] * basket.wall_height
            request.region_pose = centre
            request.region_size = (basket.inner_length, basket.inner_width,
                                   2.0 * basket.wall_height)
            request.basket = basket
        else:
            # on a table: the support is given, the region is the cloud's extent
            request.region_pose = np.eye(4)
            request.region_pose[2, 3] = cloud.support_height
            from dataclasses import replace
            if abs(self.planner.settings.support_z - cloud.support_height) > 1e-9:
                self.planner.settings = replace(self.planner.settings,
                                                support_z=float(cloud.support_height))
        result = self.planner.plan(request)
        return PlannerOutput(result.grasps, 0.0, result.message, dict(result.timings),
                             {'haf_result': result})


class LocomoAdapter(PlannerAdapter):
    """The LoCoMo planner (local contact moment), settings from
    config/locomo_grasp_planner.yaml and the given hand."""

    name = 'locomo'

    def __init__(self, hand: HandGeometry, time_budget: float = 0.0,
                 overrides: Optional[Dict[str, Any]] = None) -> None:
        super().__init__(hand)
        try:
            from bin_picking.locomo_grasping.planner import LocomoPlanner, default_settings
            self.settings = default_settings(**_planner_overrides(hand, time_budget,
                                                                  overrides))
            self.planner = LocomoPlanner(self.settings, hand=hand)
        except (ImportError, OSError, KeyError, ValueError) as error:
            raise PlannerNotAvailable(f'LoCoMo planner: {type(error).__name__}: {error}') \
                from error

    def _plan(self, cloud: ObjectCloud) -> PlannerOutput:
        from bin_picking.locomo_grasping.planner import GraspRequest
        request = GraspRequest(search_region=search_region(cloud),
                               approach=np.array([0.0, 0.0, -1.0]),
                               gripper_opening=float(self.hand.max_opening),
                               basket=cloud.basket,
                               viewpoint=None if cloud.viewpoint is None
                               else np.asarray(cloud.viewpoint, dtype=float))
        result = self.planner.plan(np.asarray(cloud.points, dtype=float), request)
        message = f'{len(result.grasps)} LoCoMo grasps'
        return PlannerOutput(result.grasps, 0.0, message, dict(result.stage_times),
                             {'points': result.points,
                              'point_probability': result.point_probability,
                              'stats': dict(result.stats)})


ADAPTERS: Dict[str, Callable[..., PlannerAdapter]] = {
    'baseline': BaselineAdapter, 'haf': HafAdapter, 'locomo': LocomoAdapter}


def make_planner(name: str, hand: HandGeometry, time_budget: float = 0.0,
                 overrides: Optional[Dict[str, Any]] = None) -> PlannerAdapter:
    """The named planner (``haf``, ``locomo`` or ``baseline``) for ``hand``.

    ``time_budget`` (s, 0 = the planner's setting) bounds HAF's and LoCoMo's search;
    ``overrides`` replace fields of their settings. Raises ValueError for an unknown name
    and PlannerNotAvailable when the planner's core cannot be built here.
    """
    if name not in ADAPTERS:
        raise ValueError(f'unknown planner {name!r}: use one of {list(PLANNER_NAMES)}')
    if name == 'baseline':
        return BaselineAdapter(hand)
    try:
        return ADAPTERS[name](hand, time_budget, overrides)
    except PlanningError as error:
        raise PlannerNotAvailable(f'{name}: {error}') from error


def available_planners(names: Sequence[str], hand: HandGeometry) -> Dict[str, str]:
    """name -> '' when the planner can be built, else why not."""
    status = {}
    for name in names:
        try:
            make_planner(name, hand)
            status[name] = ''
        except PlannerNotAvailable as error:
            status[name] = str(error)
    return status
