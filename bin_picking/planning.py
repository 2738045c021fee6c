"""The one contract every grasp planner of the package follows (pure Python, no rclpy).

A planner is any object with a ``name``, a ``hand`` (``bin_picking.hand_geometry``) and
``plan(request: PlanRequest) -> PlanResult``:

- :class:`PlanRequest` holds the object cloud and what the caller asks for, all in one frame
  (``frame_id``, z up, metres, radians). ``None`` means "the planner's own setting".
- :class:`PlanResult` holds the ranked grasps (best first), a message for a person, the time
  of each stage (s) and the wall time of the whole call.
- **No grasp is an empty result with a reason in ``message``.** An exception
  (:class:`~bin_picking.grasp.PlanningError`, a ValueError) means the request itself is
  unusable: wrong shapes, non-finite numbers, frames that disagree, sizes out of bounds.
- :func:`validate_request` is the one validation of a request (the same rules for every
  planner and for the ``PlanGrasps`` service); :func:`search_region` is the one definition
  of the basket's search region; :func:`merge_ranked` re-ranks several planners' grasps on a
  common scale.

Planners: ``haf`` (:class:`bin_picking.haf_grasping.planner.HafPlanner`), ``locomo``
(:class:`bin_picking.locomo_grasping.planner.LocomoPlanner`), ``baseline``
(:class:`bin_picking.baseline_grasping.BaselinePlanner`) and ``both``
(:class:`CombinedPlanner`: HAF and LoCoMo merged and re-ranked). :func:`make_planner` builds
any of them by name. Adding a planner: implement the protocol, add a factory to
:data:`PLANNER_FACTORIES`.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Dict, List, Mapping, Optional, Protocol, Sequence, Tuple

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.grasp import GraspCandidate, PlanningError
from bin_picking.hand_geometry import HandGeometry, OrientedBox

WORLD_FRAME = 'world'
DEFAULT_APPROACH = (0.0, 0.0, -1.0)     # straight down in a z-up frame
MAX_POINTS = 150_000                    # larger clouds are sub-sampled (seeded) to about this many
MAX_INPUT_POINTS = 20_000_000           # larger clouds are refused
MAX_CLOUD_EXTENT = 10.0                 # m; a cloud spanning more is refused (mm units?)
MIN_CLOUD_EXTENT = 1e-3                 # m; a cloud spanning less is refused (identical points)
MAX_BASKET_EXTENT = 3.0                 # m; largest basket side or wall height accepted
MAX_TIME_BUDGET = 600.0                 # s
UNBOUNDED_HEIGHT = MAX_CLOUD_EXTENT      # m, region height that crops nothing in practice


class PlannerNotAvailable(RuntimeError):
    """The planner's core cannot be built here (module missing, no trained model, ...)."""


@dataclass
class PlanRequest:
    """One planning request. Every length in m, angle in rad, all in ``frame_id`` (z up).

    points: (N, 3) object points. region: grasp centres / contacts must lie in this box
    (None: the whole cloud; obstacles are always the whole cloud). approach: unit vector the
    approach must stay within ``max_tilt`` of (None: straight down). opening: the stroke to
    plan for (None: the hand's). support_height: z of the table or basket floor (None: the
    basket's floor, else the planner's setting). viewpoint: camera position the surface
    normals face (None: the planner's setting). basket: obstacle boxes, in ``frame_id``.
    """

    points: np.ndarray
    frame_id: str = WORLD_FRAME
    region: Optional[OrientedBox] = None
    approach: Optional[np.ndarray] = None
    max_tilt: Optional[float] = None
    opening: Optional[float] = None
    max_grasps: Optional[int] = None
    time_budget: Optional[float] = None
    basket: Optional[BasketModel] = None
    basket_frame_id: Optional[str] = None
    support_height: Optional[float] = None
    viewpoint: Optional[np.ndarray] = None


@dataclass
class PlanResult:
    """What a planner returns: ranked grasps (best first) and how they were found.

    message: for a person (why nothing was found, or what was searched). stage_times: s per
    stage, without a total. planning_time: s wall of the whole ``plan`` call. extras: what
    markers and pictures need (HAF: ``grids``; LoCoMo: ``points``, ``point_probability``,
    ``stats``), opaque to everybody else.
    """

    planner: str
    grasps: List[GraspCandidate] = field(default_factory=list)
    message: str = ''
    stage_times: Dict[str, float] = field(default_factory=dict)
    planning_time: float = 0.0
    extras: Dict[str, Any] = field(default_factory=dict)


class GraspPlanner(Protocol):
    """What the executive, the benchmarks, the CLI and the planner nodes rely on."""

    name: str
    hand: HandGeometry

    def plan(self, request: PlanRequest) -> PlanResult:
        """Ranked grasps for ``request``; PlanningError only for an unusable request."""


def search_region(basket: Optional[BasketModel], margin: float = 0.0
                  ) -> Optional[OrientedBox]:
    """The basket's inner volume up to twice its wall height as a box (the basket's frame),
    grown by ``margin`` m sideways; None without a basket (the whole cloud is searched)."""
    if basket is None:
        return None
    height = 2.0 * basket.wall_height
    local = OrientedBox('search_region', (0.0, 0.0, height / 2.0),
                        (basket.inner_length / 2.0 + margin, basket.inner_width / 2.0 + margin,
                         height / 2.0))
    return local.transformed(basket.pose)


def object_request(points: np.ndarray, hand: HandGeometry,
                   basket: Optional[BasketModel] = None, support_height: Optional[float] = None,
                   viewpoint: Optional[np.ndarray] = None, max_grasps: Optional[int] = None,
                   frame_id: str = WORLD_FRAME) -> PlanRequest:
    """The request the executive's loop makes of a perceived scene (world frame, z up): the
    object points, the basket's :func:`search_region` (None on a table) with the basket as
    obstacle, a straight-down approach, the hand's full stroke, the support height (m) and
    the camera position (m) as viewpoint."""
    return PlanRequest(points=points, frame_id=frame_id, region=search_region(basket),
                       approach=np.asarray(DEFAULT_APPROACH), opening=float(hand.max_opening),
                       max_grasps=max_grasps, basket=basket, support_height=support_height,
                       viewpoint=viewpoint)


def region_pose_and_size(region: OrientedBox) -> Tuple[np.ndarray, np.ndarray]:
    """4x4 pose (box centre and axes) and full extents (3,) m of a search region box."""
    pose = np.eye(4)
    pose[:3, :3] = np.asarray(region.rotation, dtype=float)
    pose[:3, 3] = region.centre
    return pose, 2.0 * np.asarray(region.half_extents, dtype=float)


def region_from_pose_and_size(pose: np.ndarray, size) -> Optional[OrientedBox]:
    """The search region box of a pose (4x4) and full extents (m). All-zero extents mean
    "the whole cloud" (None); a zero height alone means "no height limit" (UNBOUNDED_HEIGHT).
    PlanningError for a negative or non-finite size, a zero length or width, or a pose that
    is not a finite transform."""
    size = np.asarray(size, dtype=float).reshape(-1)
    if size.shape != (3,) or not np.all(np.isfinite(size)):
        raise PlanningError(f'search region size must be 3 finite numbers, got '
                            f'{size.tolist()}')
    if np.all(size == 0):
        return None
    if np.any(size < 0) or np.any(size[:2] == 0):
        raise PlanningError(f'search region size must be all zero (the whole cloud) or have a '
                            f'positive length and width (a zero height: no height limit), got '
                            f'{size.tolist()} m')
    if size[2] == 0:
        size = np.array([size[0], size[1], UNBOUNDED_HEIGHT])
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise PlanningError('search region pose is not a finite 4x4 transform (NaN?)')
    return OrientedBox('search_region', tuple(pose[:3, 3]), tuple(size / 2.0),
                       tuple(map(tuple, pose[:3, :3])))


def validate_request(request: PlanRequest, hand: HandGeometry,
                     expected_frame: str = WORLD_FRAME) -> PlanRequest:
    """The one validation of a planning request: the same rules for every planner.

    Returns a normalised copy: points as a finite (N, 3) float64 array (more than
    MAX_POINTS first sub-sampled to about MAX_POINTS with a fixed seed, then non-finite rows
    dropped), approach a unit vector, 0 / negative "use the default" values turned into
    None. Raises PlanningError naming the
    field for: a cloud that is not (N, 3), too large, or wider than MAX_CLOUD_EXTENT (units?);
    a frame other than ``expected_frame`` (z up world; there is no tf here: transform the
    cloud first) or a basket in another frame than the cloud; a non-finite or inverted
    region; a zero-length or non-finite approach; max_tilt NaN or over 180 deg; an opening
    that is non-finite, negative or wider than the hand's stroke; a time budget that is
    non-finite, negative or over MAX_TIME_BUDGET; a basket with non-finite or out-of-bounds
    dimensions.
    """
    frame = request.frame_id or ''
    if frame != expected_frame:
        shown = repr(frame) if frame else 'an empty frame_id'
        raise PlanningError(f'the cloud is in {shown}, but this planner plans in '
                            f'{expected_frame!r} (z up); transform the cloud into '
                            f'{expected_frame!r} first')
    if request.basket is not None and request.basket_frame_id is not None \
            and request.basket_frame_id != frame:
        raise PlanningError(f'the basket is in frame {request.basket_frame_id!r} but the '
                            f'cloud in {frame!r}: both must be in the same frame')
    points = np.asarray(request.points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise PlanningError(f'the cloud must be an (N, 3) array of points, got shape '
                            f'{points.shape}')
    if points.shape[0] > MAX_INPUT_POINTS:
        raise PlanningError(f'the cloud has {points.shape[0]} points; at most '
                            f'{MAX_INPUT_POINTS} are accepted')
    if len(points) > MAX_POINTS:
        # first, so that a huge cloud costs little more than a normal one: seeded,
        # order-keeping, O(N). A Kinect frame has 307k points, a pile's object cloud after
        # the basket cut far fewer; beyond this the planners' grids and voxels gain nothing
        keep = np.random.default_rng(0).random(len(points), dtype=np.float32) \
            < MAX_POINTS / len(points)
        points = points[keep]
    points = np.asarray(points, dtype=np.float64)
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        points = points[finite]
    problem = cloud_extent_problem(points)
    if problem:
        raise PlanningError(problem)
    approach = None
    if request.approach is not None:
        vector = np.asarray(request.approach, dtype=np.float64).reshape(-1)
        if vector.shape != (3,) or not np.all(np.isfinite(vector)):
            raise PlanningError(f'approach vector must be 3 finite numbers, got '
                                f'{vector.tolist()}')
        norm = float(np.linalg.norm(vector))
        approach = vector / norm if norm > 1e-9 else None
    max_tilt = request.max_tilt
    if max_tilt is not None:
        max_tilt = float(max_tilt)
        if not math.isfinite(max_tilt) or max_tilt > math.pi:
            raise PlanningError(f'max_tilt must be a finite number <= pi rad (negative: the '
                                f'planner\'s setting), got {max_tilt}')
        max_tilt = None if max_tilt < 0 else max_tilt
    opening = request.opening
    if opening is not None:
        if not math.isfinite(float(opening)) or opening < 0:
            raise PlanningError(f'gripper_opening must be a finite number >= 0 m (0 = the '
                                f'hand\'s stroke), got {opening}')
        if opening > hand.max_opening + 1e-9:
            raise PlanningError(f'gripper opening {opening * 1000:.1f} mm is wider than the '
                                f'{hand.name} stroke ({hand.max_opening * 1000:.1f} mm)')
        opening = float(opening) or None
    budget = request.time_budget
    if budget is not None:
        if not math.isfinite(float(budget)) or budget < 0 or budget > MAX_TIME_BUDGET:
            raise PlanningError(f'time_budget must be a finite number in [0, '
                                f'{MAX_TIME_BUDGET:g}] s (0 = the planner\'s setting), got '
                                f'{budget}')
        budget = float(budget) or None
    max_grasps = request.max_grasps
    if max_grasps is not None:
        if int(max_grasps) < 0:
            raise PlanningError(f'max_grasps must be >= 0, got {max_grasps}')
        max_grasps = int(max_grasps) or None
    region = request.region
    if region is not None:
        centre = np.asarray(region.centre, dtype=float)
        half = np.asarray(region.half_extents, dtype=float)
        rotation = np.asarray(region.rotation, dtype=float)
        if not (np.all(np.isfinite(centre)) and np.all(np.isfinite(half))
                and np.all(np.isfinite(rotation))):
            raise PlanningError('the search region is not finite (NaN in its pose or size)')
        if np.any(half <= 0):
            raise PlanningError(f'the search region has a zero or negative side: '
                                f'{(2 * half).tolist()} m')
        if np.any(2 * half > MAX_CLOUD_EXTENT):
            raise PlanningError(f'the search region {(2 * half).tolist()} m is larger than '
                                f'{MAX_CLOUD_EXTENT} m')
    if request.basket is not None:
        _check_basket(request.basket)
    support = request.support_height
    if support is not None and not math.isfinite(float(support)):
        raise PlanningError(f'support height must be finite, got {support}')
    viewpoint = request.viewpoint
    if viewpoint is not None:
        viewpoint = np.asarray(viewpoint, dtype=np.float64).reshape(-1)
        if viewpoint.shape != (3,) or not np.all(np.isfinite(viewpoint)):
            raise PlanningError('the viewpoint must be 3 finite numbers')
    return replace(request, points=points, approach=approach, max_tilt=max_tilt,
                   opening=opening, time_budget=budget, max_grasps=max_grasps,
                   viewpoint=viewpoint)


def cloud_extent_problem(points: np.ndarray) -> str:
    """Why the finite (N, 3) ``points`` (m) cannot be a cloud of objects, or '' when they
    can: wider than MAX_CLOUD_EXTENT (millimetres, garbage values) or, with two points or
    more, narrower than MIN_CLOUD_EXTENT (identical points, micrometres)."""
    if len(points) < 2:
        return ''
    extent = float(max(np.ptp(points[:, axis]) for axis in range(3)))
    if not math.isfinite(extent) or extent > MAX_CLOUD_EXTENT:
        return (f'the cloud\'s extent is {extent:.4g} m, larger than the {MAX_CLOUD_EXTENT:g} m '
                'accepted: is it in millimetres, or are its values garbage? Clouds are in '
                'metres')
    if extent < MIN_CLOUD_EXTENT:
        return (f'the cloud\'s extent is only {extent:.3g} m: its {len(points)} points are '
                'identical or at a tiny scale (micrometres?); clouds are in metres and need '
                f'at least {MIN_CLOUD_EXTENT * 1000:g} mm of extent')
    return ''


def _check_basket(basket: BasketModel) -> None:
    """PlanningError unless the basket's pose is finite and its sizes are in bounds."""
    pose = np.asarray(basket.pose, dtype=float)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise PlanningError('the basket pose is not a finite 4x4 transform')
    sizes = {'inner_length': basket.inner_length, 'inner_width': basket.inner_width,
             'wall_height': basket.wall_height, 'wall_thickness': basket.wall_thickness,
             'floor_thickness': basket.floor_thickness}
    for name, value in sizes.items():
        value = float(value)
        if not math.isfinite(value) or value < 0 or value > MAX_BASKET_EXTENT:
            raise PlanningError(f'basket {name} = {value:g} m is outside [0, '
                                f'{MAX_BASKET_EXTENT:g}] m')
    if basket.inner_length <= 0 or basket.inner_width <= 0:
        raise PlanningError(f'basket inner size {basket.inner_length:g} x '
                            f'{basket.inner_width:g} m must be positive')


def timed(planner_name: str, started: float, result: PlanResult) -> PlanResult:
    """``result`` with its planner name and planning time (s since ``started``) set and the
    planner name filled into grasps that have none."""
    result.planner = planner_name
    result.planning_time = time.perf_counter() - started
    for grasp in result.grasps:
        if not grasp.planner:
            grasp.planner = planner_name
    return result


ScoreCalibration = Mapping[str, Any]
"""planner name -> (offset, slope): P(grasp holds) = 1 / (1 + exp(-(offset + slope * score))),
or a :class:`FeatureCalibration` (offset, slope and one weight per named grasp feature)."""

FINGERTIP_OFFSET = 0.02     # m, TCP to fingertips along the approach (half the PG70's pad)
SHORT_CONTACT = 0.002       # m, HAF's pad-contact estimate at or below which grasps slipped
LONG_CONTACT = 0.010        # m: ``contact_shortfall_mm`` is the estimate's shortfall below it
GRASP_FEATURES = ('rank', 'tilt_deg', 'opening_mm', 'tcp_clearance_mm',
                  'fingertip_clearance_mm', 'contact_length_mm', 'short_contact',
                  'closed_width_mm', 'grasped_height_mm', 'rim_grasp', 'contact_width_mm',
                  'min_contact_probability', 'contact_probability_product', 'imbalance_mm',
                  'low_fingertips', 'locomo_ranking', 'contact_shortfall_mm')
"""Names of :func:`grasp_features` (units in the names: mm, deg; flags 0 / 1)."""
LOW_FINGERTIPS = 10.0       # mm above the support: ``low_fingertips`` is 1 at or below it


def json_features(features: Mapping[str, float]) -> Dict[str, Optional[float]]:
    """``features`` for a JSON record: NaN as None (null), the rest rounded to 6 digits."""
    return {name: (round(float(value), 6) if value is not None and math.isfinite(value)
                   else None) for name, value in features.items()}


@dataclass(frozen=True)
class FeatureCalibration:
    """P(grasp holds) = sigmoid(offset + slope * score + sum(weight_i * feature_i)), the
    features named by ``features`` (:data:`GRASP_FEATURES`, from :func:`grasp_features`; a
    feature a grasp lacks counts 0)."""

    offset: float
    slope: float
    features: Tuple[str, ...] = ()
    weights: Tuple[float, ...] = ()

    def score_logit(self, score: float) -> float:
        """offset + slope * score; -inf for a non-finite score."""
        if not np.isfinite(score):
            return -math.inf
        return self.offset + self.slope * float(score)

    def feature_logit(self, features: Mapping[str, float]) -> float:
        """The weighted sum of the named features (a missing or non-finite one counts 0)."""
        total = 0.0
        for name, weight in zip(self.features, self.weights):
            value = features.get(name, math.nan)
            if value is not None and np.isfinite(value):
                total += weight * float(value)
        return total

    def probability(self, score: float, features: Mapping[str, float]) -> float:
        """Estimated chance in [0, 1] that a grasp of ``score`` with ``features`` holds; 0
        for a non-finite score."""
        return logistic(self.score_logit(score) + self.feature_logit(features))


def logistic(logit: float) -> float:
    """1 / (1 + exp(-logit)) in [0, 1] (0 for -inf)."""
    if logit == -math.inf:
        return 0.0
    return float(0.5 * (1.0 + math.tanh(0.5 * logit)))


def as_feature_calibration(value: Any) -> FeatureCalibration:
    """A :class:`FeatureCalibration` from one (offset, slope) pair or a FeatureCalibration."""
    if isinstance(value, FeatureCalibration):
        return value
    offset, slope = value
    return FeatureCalibration(float(offset), float(slope))


def _number(value: Any) -> float:
    if isinstance(value, bool):
        return float(value)
    try:
        number = float(value)
    except (TypeError, ValueError):
        return math.nan
    return number if math.isfinite(number) else math.nan


def grasp_features(grasp: GraspCandidate, rank: Optional[int] = None,
                   support_height: Optional[float] = None) -> Dict[str, float]:
    """The named per-grasp features (:data:`GRASP_FEATURES`) the merge of ``both`` may weigh,
    from what the planner put into ``grasp.details`` and the grasp's pose (world frame, z up).

    rank: 0-based rank within its own planner (default ``details['planner_rank']``).
    support_height: z (m) of the basket floor / table; without it the clearances are NaN.
    ``tcp_clearance_mm``: TCP height above the support; ``fingertip_clearance_mm``: the lower
    fingertip's (TCP + FINGERTIP_OFFSET along the approach, +- half the opening along the
    closing axis); ``low_fingertips``: 1 when that is at most LOW_FINGERTIPS mm.
    HAF: ``contact_length_mm`` (the shorter pad contact estimate), ``short_contact`` (1 when
    it is at most SHORT_CONTACT), ``contact_shortfall_mm`` (LONG_CONTACT minus the estimate,
    at least 0; NaN, i.e. no shortfall, where HAF made no estimate: rim grasps, low objects,
    or the rules that need it off), ``closed_width_mm``, ``grasped_height_mm``,
    ``rim_grasp``.
    LoCoMo: ``contact_width_mm``, ``min_contact_probability`` / ``contact_probability_product``
    (of the two fingers' contact probabilities), ``imbalance_mm``, ``locomo_ranking`` (its
    ``details['ranking']``). Missing values are NaN.
    """
    details = grasp.details or {}
    nan = math.nan
    if rank is None:
        rank = details.get('planner_rank')
    features = {name: nan for name in GRASP_FEATURES}
    features['rank'] = _number(rank)
    features['tilt_deg'] = math.degrees(_number(grasp.tilt))
    features['opening_mm'] = 1e3 * _number(grasp.opening_width)
    if support_height is not None and np.isfinite(support_height):
        position = np.asarray(grasp.position, dtype=float)
        tips = position + FINGERTIP_OFFSET * np.asarray(grasp.approach, dtype=float)
        half = 0.5 * _number(grasp.opening_width)
        half = half if np.isfinite(half) else 0.0
        lowest = tips[2] - abs(float(grasp.closing_axis[2])) * half
        features['tcp_clearance_mm'] = 1e3 * (float(position[2]) - float(support_height))
        features['fingertip_clearance_mm'] = 1e3 * (lowest - float(support_height))
        features['low_fingertips'] = float(features['fingertip_clearance_mm']
                                           <= LOW_FINGERTIPS)
    contact = _number(details.get('contact_length', nan))
    features['contact_length_mm'] = 1e3 * contact
    if 'contact_length' in details:
        features['short_contact'] = float(np.isfinite(contact) and contact <= SHORT_CONTACT)
    if np.isfinite(contact):
        features['contact_shortfall_mm'] = 1e3 * max(0.0, LONG_CONTACT - contact)
    for name, key in (('closed_width_mm', 'closed_width'),
                      ('grasped_height_mm', 'grasped_height'),
                      ('contact_width_mm', 'contact_width'), ('imbalance_mm', 'imbalance')):
        features[name] = 1e3 * _number(details.get(key, nan))
    features['locomo_ranking'] = _number(details.get('ranking', nan))
    if 'rim_grasp' in details:
        features['rim_grasp'] = _number(details['rim_grasp'])
    probabilities = details.get('C')
    if probabilities is not None and len(probabilities) == 2:
        pair = [_number(p) for p in probabilities]
        features['min_contact_probability'] = min(pair)
        features['contact_probability_product'] = pair[0] * pair[1]
    return features


def calibrated_probability(score: float, offset: float, slope: float) -> float:
    """The logistic estimate of the chance that a grasp of this ``score`` holds, in [0, 1]
    (``offset`` and ``slope`` from :func:`fit_score_calibration`); 0 for a non-finite score."""
    if not np.isfinite(score):
        return 0.0
    return logistic(offset + slope * float(score))


def fit_score_calibration(scores: Sequence[float], held: Sequence[bool],
                          regularisation: float = 1e-3) -> Tuple[float, float]:
    """Logistic regression of executed outcomes on a planner's scores: (offset, slope) of
    P(held) = sigmoid(offset + slope * score). ``held`` is one bool per executed grasp (the
    benchmarks' judge: lifted and held). A small L2 ``regularisation`` keeps the fit finite
    when the outcomes are separable. Raises ValueError with fewer than 10 trials, non-finite
    scores, or outcomes that are all alike (nothing to calibrate)."""
    offset, slope, _ = fit_feature_calibration(scores, np.zeros((len(scores), 0)), held,
                                               regularisation)
    return offset, slope


def fit_feature_calibration(scores: Sequence[float], features: np.ndarray,
                            held: Sequence[bool], regularisation: float = 1e-3
                            ) -> Tuple[float, float, Tuple[float, ...]]:
    """Logistic regression of executed outcomes on a planner's score and ``features`` (an
    (N, K) array, one column per named feature in its units; NaN = the grasp lacks it and
    counts 0, as in :meth:`FeatureCalibration.probability`): (offset, slope, K weights) of
    P(held) = sigmoid(offset + slope * score + features @ weights). The L2
    ``regularisation`` acts on the standardised slope and weights (a column that never varies
    gets weight 0). Raises ValueError like :func:`fit_score_calibration`."""
    x = np.asarray(scores, dtype=float).ravel()
    y = np.asarray(held, dtype=float).ravel()
    if x.shape != y.shape or x.size < 10:
        raise ValueError(f'a calibration needs at least 10 scored trials, got {x.size}')
    if not np.all(np.isfinite(x)):
        raise ValueError('scores must be finite')
    if y.min() == y.max():
        raise ValueError('every trial has the same outcome: nothing to calibrate')
    extra = np.asarray(features, dtype=float).reshape(x.size, -1)
    columns = np.column_stack([x, np.where(np.isfinite(extra), extra, 0.0)])
    centre = columns.mean(axis=0)
    spread = columns.std(axis=0)
    constant = spread <= 1e-12
    spread[constant] = 1.0
    standard = (columns - centre) / spread
    standard[:, constant] = 0.0
    design = np.column_stack([np.ones(x.size), standard])
    penalty = np.full(design.shape[1], float(regularisation))
    penalty[0] = 1e-9
    weights = np.zeros(design.shape[1])
    for _ in range(100):     # Newton's method on the penalised log-likelihood
        probability = 0.5 * (1.0 + np.tanh(0.5 * (design @ weights)))
        gradient = design.T @ (probability - y) + penalty * weights
        curvature = (design.T * (probability * (1 - probability))) @ design + np.diag(penalty)
        step = np.linalg.solve(curvature, gradient)
        weights -= step
        if np.max(np.abs(step)) < 1e-10:
            break
    scaled = weights[1:] / spread
    scaled[constant] = 0.0
    offset = float(weights[0] - scaled @ centre)
    return offset, float(scaled[0]), tuple(float(w) for w in scaled[1:])


def calibration_quality(probabilities: Sequence[float], held: Sequence[bool]
                        ) -> Dict[str, float]:
    """How well estimated chances of holding predict executed outcomes: ``log_loss`` (mean
    negative log-likelihood, nats; lower is better), ``brier`` (mean squared error) and
    ``auc`` (the chance that a held grasp is estimated above a missed one; NaN with one
    class only), ``trials``."""
    p = np.clip(np.asarray(probabilities, dtype=float).ravel(), 1e-6, 1 - 1e-6)
    y = np.asarray(held, dtype=bool).ravel()
    if p.size == 0:
        return dict(log_loss=math.nan, brier=math.nan, auc=math.nan, trials=0)
    log_loss = float(-np.mean(np.where(y, np.log(p), np.log(1 - p))))
    brier = float(np.mean((p - y) ** 2))
    positive, negative = p[y], p[~y]
    if positive.size and negative.size:
        above = (positive[:, None] > negative[None, :]).sum()
        ties = (positive[:, None] == negative[None, :]).sum()
        auc = float((above + 0.5 * ties) / (positive.size * negative.size))
    else:
        auc = math.nan
    return dict(log_loss=log_loss, brier=brier, auc=auc, trials=int(p.size))


def merge_ranked(results: Sequence[PlanResult],
                 failures_by_planner: Optional[Dict[str, int]] = None,
                 calibration: Optional[ScoreCalibration] = None,
                 support_height: Optional[float] = None) -> List[GraspCandidate]:
    """All planners' grasps in one list, re-ranked on a common scale.

    Scores of different planners are not comparable (HAF's are weighted vote counts,
    LoCoMo's products of probabilities). With a ``calibration`` for every planner that has
    grasps (planner -> (offset, slope), fitted on executed trials by
    ``bin-picking merge-calibration``), a grasp's merged score is its estimated chance of
    holding (:func:`calibrated_probability`), its score's part never above that of a grasp
    its own planner ranked higher (with a score alone: never above that grasp's estimate).
    Otherwise it is half its score divided by its planner's best score (when that is
    positive) and half its rank within its planner (1 for the best, towards 0 for
    the last). Sorted by merged score; ties go to the planner with fewer failed executions
    in this run (``failures_by_planner``), then keep the planners' order. The merged score
    is stored in ``details['merged_score']``, the grasp's 0-based rank within its planner in
    ``details['planner_rank']``. A calibration may be a :class:`FeatureCalibration`: then
    the estimate also weighs the grasp's named :func:`grasp_features` (``support_height``:
    z in m of the basket floor / table, for the clearance features), and those may send a
    grasp before one its planner ranked higher (a short pad contact after a long one).
    """
    failures_by_planner = failures_by_planner or {}
    calibration = dict(calibration or {})
    calibrated = all(result.planner in calibration for result in results if result.grasps)
    scored: List[Tuple[float, int, int, int, GraspCandidate]] = []
    for planner_index, result in enumerate(results):
        grasps = list(result.grasps)
        if not grasps:
            continue
        scores = np.array([g.score for g in grasps], dtype=float)
        best = float(np.max(scores))
        count = len(grasps)
        ceiling = math.inf      # the score part of the logit of the grasps ranked higher
        for rank, grasp in enumerate(grasps):
            if calibrated:
                model = as_feature_calibration(calibration[result.planner])
                features = grasp_features(grasp, rank, support_height) if model.features \
                    else {}
                ceiling = min(ceiling, model.score_logit(grasp.score))
                merged = logistic(ceiling + model.feature_logit(features))
            else:
                relative = grasp.score / best if best > 0 and np.isfinite(grasp.score) else 0.0
                merged = 0.5 * float(np.clip(relative, 0.0, 1.0)) + 0.5 * (1.0 - rank / count)
            grasp.details = dict(grasp.details, merged_score=merged, planner_rank=rank)
            scored.append((merged, failures_by_planner.get(result.planner, 0), rank,
                           planner_index, grasp))
    scored.sort(key=lambda item: (-item[0], item[1], item[2], item[3]))
    return [item[4] for item in scored]


class CombinedPlanner:
    """Several planners on the same request, their grasps merged by :func:`merge_ranked`.

    ``both`` is HAF and LoCoMo. The result's stage times are the members' prefixed with
    their names (``haf.svm``, ``locomo.pairing``, ...); ``extras['members']`` holds each
    member's own PlanResult. A member that raises PlanningError makes the whole request
    invalid (the members share one validation, so they agree on what is invalid).
    """

    def __init__(self, members: Sequence[GraspPlanner], name: str = 'both',
                 calibration: Optional[ScoreCalibration] = None) -> None:
        if not members:
            raise ValueError('a combined planner needs at least one member')
        self.name = name
        self.members = list(members)
        self.hand = self.members[0].hand
        self.calibration = dict(calibration or {})

    def plan(self, request: PlanRequest) -> PlanResult:
        """Every member's grasps on ``request``, merged and cut to the request's max_grasps
        (or the sum of what the members return)."""
        started = time.perf_counter()
        results = [member.plan(request) for member in self.members]
        grasps = merge_ranked(results, calibration=self.calibration,
                              support_height=request.support_height)
        if request.max_grasps:
            grasps = grasps[:int(request.max_grasps)]
        stage_times = {f'{r.planner}.{stage}': seconds for r in results
                       for stage, seconds in r.stage_times.items()}
        message = '; '.join(f'{r.planner}: {r.message}' for r in results)
        if not grasps:
            message = 'no grasp found: ' + message
        return timed(self.name, started,
                     PlanResult(self.name, grasps, message, stage_times,
                                extras={'members': results}))


def _make_haf(hand: HandGeometry, overrides: Dict[str, Any]) -> GraspPlanner:
    from bin_picking.haf_grasping.planner import HafPlanner
    from bin_picking.haf_grasping.settings import load_haf_settings
    return HafPlanner(load_haf_settings(**overrides), hand=hand)


def _make_locomo(hand: HandGeometry, overrides: Dict[str, Any]) -> GraspPlanner:
    from bin_picking.locomo_grasping.planner import LocomoPlanner
    from bin_picking.locomo_grasping.settings import load_locomo_settings
    return LocomoPlanner(load_locomo_settings(**overrides), hand=hand)


def _make_baseline(hand: HandGeometry, overrides: Dict[str, Any]) -> GraspPlanner:
    from bin_picking.baseline_grasping import BaselinePlanner
    return BaselinePlanner(hand)


PLANNER_FACTORIES: Dict[str, Callable[[HandGeometry, Dict[str, Any]], GraspPlanner]] = {
    'haf': _make_haf, 'locomo': _make_locomo, 'baseline': _make_baseline}
COMBINATIONS: Dict[str, Tuple[str, ...]] = {'both': ('haf', 'locomo')}
PLANNER_NAMES = tuple(PLANNER_FACTORIES) + tuple(COMBINATIONS)


def planner_overrides(hand: HandGeometry, time_budget: float = 0.0,
                      overrides: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """Setting overrides of one planner: the caller's, the time budget (s, 0 = the
    setting's) and the hand profile when it is one of the named profiles."""
    values = dict(overrides or {})
    if time_budget > 0:
        values['time_budget'] = float(time_budget)
    if hand.name in ('pg70', 'sensorhand'):
        values.setdefault('hand_profile', hand.name)
    return values


def make_planner(name: str, hand: HandGeometry, time_budget: float = 0.0,
                 overrides: Optional[Dict[str, Dict[str, Any]]] = None) -> GraspPlanner:
    """The named planner (``haf``, ``locomo``, ``baseline`` or ``both``) for ``hand``.

    ``time_budget`` (s, 0 = each planner's setting) bounds HAF's and LoCoMo's search;
    ``overrides`` maps a planner name to setting overrides (``{'haf': {'max_tilt_deg':
    20}}``); its ``'executive'`` entry overrides the executive settings that a combination
    takes its merge from (``merge_haf_calibration``, ``merge_locomo_calibration``). Raises
    ValueError for an unknown name and PlannerNotAvailable when a core cannot be built here
    (no trained model, missing module, invalid settings).
    """
    overrides = overrides or {}
    if name in COMBINATIONS:
        # the merge of the executive's settings (config/executive.yaml and the caller's
        # executive overrides), as the loop merges
        from bin_picking.executive.settings import load_executive_settings, merge_calibration
        executive = load_executive_settings(**overrides.get('executive', {}))
        return CombinedPlanner([make_planner(member, hand, time_budget, overrides)
                                for member in COMBINATIONS[name]], name,
                               merge_calibration(executive))
    if name not in PLANNER_FACTORIES:
        raise ValueError(f'unknown planner {name!r}: use one of {list(PLANNER_NAMES)}')
    values = overrides.get(name, {})
    if name != 'baseline':
        values = planner_overrides(hand, time_budget, values)
    try:
        return PLANNER_FACTORIES[name](hand, values)
    except (ImportError, OSError, KeyError, ValueError) as error:
        raise PlannerNotAvailable(f'{name} planner: {type(error).__name__}: {error}') \
            from error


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
