"""Tunables of the executive (the empty-the-basket loop), defaults in config/executive.yaml.

Pure Python (no rclpy): the node declares these fields as ROS parameters with
``bin_picking.ros_parameters.declare_settings``; tests and tools load them with
:func:`load_executive_settings`. Units: metres, radians, seconds.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Tuple

from bin_picking.planning import FeatureCalibration, GRASP_FEATURES
from bin_picking.settings import load_settings, SettingsError, setting

NODE_NAME = 'executive'
PLANNERS = ('haf', 'locomo', 'both')
CLIENTS = 'the node creates its service clients at start-up'
HAND = 'the hand geometry of the checks is built at start-up and must be the driver\'s'


@dataclass(frozen=True)
class ExecutiveSettings:
    """Every parameter of the ``executive`` node (see config/executive.yaml)."""

    # --- which planner, limits of a run --------------------------------------------------
    planner: str = setting('default planner when the goal leaves it empty: haf, locomo or '
                           'both (merged and re-ranked)', choices=PLANNERS, dynamic=True)
    allow_fallback: bool = setting('default for goals: use the other planner when the chosen '
                                   'one is down or times out', dynamic=True)
    max_attempts: int = setting('grasp executions (and recovery pushes) per run before '
                                'giving up', 1, 10000,
                                dynamic=True)
    max_consecutive_failures: int = setting('failed executions in a row before giving up',
                                            1, 10000, dynamic=True)
    time_limit: float = setting('wall time of a run before giving up, s', 1.0, 1e6, dynamic=True)
    # --- emptiness -------------------------------------------------------------------------
    empty_height: float = setting('object points count only above this height over the '
                                  'basket floor (or table), m', 0.0, 0.2)
    empty_point_tolerance: int = setting('the basket counts as empty with at most this many '
                                         'object points left', 0, 100000)
    empty_confirmations: int = setting('fresh captures that must agree that the basket is '
                                       'empty before the run ends', 1, 10)
    drop_off_ignore_radius: float = setting('object points within this horizontal distance '
                                            'of motion_drop_off_position are left out of '
                                            'every perception (objects already removed, '
                                            'bounced or rolled from the drop-off into view; '
                                            '0 = keep all), m', 0.0, 0.5, dynamic=True)
    cluster_voxel: float = setting('voxel size of the connected-component count of objects '
                                   'seen, m', 0.002, 0.05)
    cluster_min_points: int = setting('smallest point cluster counted as an object', 1, 100000)
    # --- services --------------------------------------------------------------------------
    capture_service: str = setting('Capture service of the robot driver', fixed_reason=CLIENTS)
    execute_service: str = setting('ExecuteGrasp service of the robot driver',
                                   fixed_reason=CLIENTS)
    scene_state_service: str = setting('SceneState service of the driver (ground truth, used '
                                       'only to name objects in the records); empty = unused',
                                       fixed_reason=CLIENTS)
    detect_basket_service: str = setting('DetectBasket service of the basket detector',
                                         fixed_reason=CLIENTS)
    haf_service: str = setting('PlanGrasps service of the HAF planner', fixed_reason=CLIENTS)
    locomo_service: str = setting('PlanGrasps service of the LoCoMo planner', fixed_reason=CLIENTS)
    service_wait: float = setting('how long to wait for a service to appear, s', 0.1, 600.0,
                                  dynamic=True)
    driver_timeout: float = setting('reply timeout of capture and scene state, s', 0.5, 600.0,
                                    dynamic=True)
    execute_timeout: float = setting('reply timeout of one grasp execution, s', 1.0, 600.0,
                                     dynamic=True)
    detect_timeout: float = setting('reply timeout of the basket detector, s', 0.5, 600.0,
                                    dynamic=True)
    planner_timeout: float = setting('reply timeout of a planner, s', 0.01, 600.0, dynamic=True)
    # --- planning request ------------------------------------------------------------------
    max_grasps: int = setting('grasps asked of each planner (0 = its own setting)', 0, 1000,
                              dynamic=True)
    max_tilt: float = setting('largest approach tilt from straight down asked of the '
                              'planners, rad (negative = their own setting)', -1.0, 1.6,
                              dynamic=True)
    replan_captures: int = setting('fresh captures (and plans) before giving up when the '
                                   'planners return nothing feasible', 0, 100, dynamic=True)
    max_candidates: int = setting('hypotheses checked for feasibility per plan', 1, 1000,
                                  dynamic=True)
    # --- feasibility -----------------------------------------------------------------------
    hand_profile: str = setting('hand geometry profile (bin_picking.hand_geometry); must be '
                                'the driver\'s', choices=('pg70', 'sensorhand'), fixed_reason=HAND)
    pre_grasp_distance: float = setting('straight approach from the pre-grasp pose, m',
                                        0.0, 0.5)
    path_step: float = setting('0: check the exact volume swept along the approach (fast); '
                               '> 0: place the hand every path_step m instead, m', 0.0, 0.1)
    octree_resolution: float = setting('cell size of the octree built from the observed '
                                       'object cloud, m', 0.001, 0.05)
    hand_padding: float = setting('added to every half extent of the hand boxes in the '
                                  'checks, m (negative shrinks them: tolerance to noise)',
                                  -0.01, 0.05)
    cloud_contact_tolerance: int = setting('occupied octree cells a hand box may touch '
                                           'before it counts as a collision with the cloud',
                                           0, 1000)
    table_obstacle: bool = setting('table-top scenes (no basket): the table top (the '
                                   'detector\'s support height) is an obstacle too')
    check_reachability: bool = setting('check that the arm reaches the grasp (see '
                                       'reachability)')
    reachability: str = setting('plan: the executive plans the whole pick (arm and hand) in '
                                'its perceived world; driver: ask execute_grasp check_only',
                                choices=('plan', 'driver'))
    motion_lift_height: float = setting('lift after closing that the plan checks (the '
                                        'driver\'s lift_height), m', 0.0, 0.6)
    motion_planning_time: float = setting('RRT-Connect time limit per joint-space segment of '
                                          'the check, s', 0.01, 30.0)
    motion_obstacle_margin: float = setting('clearance of the arm links from the basket and '
                                            'table in joint space, m', 0.0, 0.1)
    motion_cloud_resolution: float = setting('octree cell of the observed cloud for the arm, '
                                             'm', 0.002, 0.05)
    motion_drop_off_position: Tuple[float, ...] = setting(
        'TCP position of the release (the driver\'s), m', -2.0, 2.0, size=3)
    perturbation_approach_angle: float = setting('largest change of the approach direction '
                                                 'when a hypothesis is infeasible, rad',
                                                 0.0, 0.8)
    perturbation_roll_angle: float = setting('largest change of the roll about the approach '
                                             'when a hypothesis is infeasible, rad', 0.0, 0.8)
    perturbation_steps: int = setting('steps per side of each perturbation angle', 0, 10)
    max_variations: int = setting('variations (incl. the original) checked per hypothesis',
                                  1, 10000)
    max_reachability_checks: int = setting('reachability queries per hypothesis', 1, 1000)
    min_points_between_fingers: int = setting('a grasp (variation) with fewer observed object '
                                              'points between the open pads (fingertips up '
                                              'to 3 cm towards the palm) would close on '
                                              'nothing: refused (0 = off)', 0, 100000,
                                              dynamic=True)
    # --- memory of failures ----------------------------------------------------------------
    failure_radius: float = setting('a grasp whose TCP is this close to a failed one is the '
                                    'same grasp, m', 0.0, 0.5)
    failure_angle: float = setting('... and whose approach and closing axes are this close, '
                                   'rad', 0.0, 3.2)
    max_failures_per_grasp: int = setting('failures of the same grasp before it is not tried '
                                          'again', 1, 1000)
    failure_near_radius: float = setting('a hypothesis whose TCP is this close to a recent '
                                         'failure aims at the object that just failed: grasps '
                                         'of other objects are tried first, m', 0.0, 0.5)
    failure_retry_angle: float = setting('... and if also its approach and closing axes are '
                                         'this close (same planner) it is a near-identical '
                                         'retry, tried last, rad', 0.0, 3.2)
    failure_recent_attempts: int = setting('failures of the last N attempts order the next '
                                           'hypotheses this way (0 = off)', 0, 1000)
    focus_max_clusters: int = setting('when the whole cloud gives no feasible grasp, plan on '
                                      'up to this many object clusters one at a time (each '
                                      'alone; checked in the whole scene) before fresh '
                                      'captures and recovery pushes (0 = off)', 0, 50,
                                      dynamic=True)
    focus_before_failed_object: bool = setting('when the grasp chosen on the whole cloud lies '
                                               'on an object (cluster) that failed '
                                               'max_failures_per_object times since the '
                                               'latest removal, first plan the other '
                                               'clusters alone (as focus_max_clusters) and '
                                               'take a feasible grasp of theirs (the '
                                               'planners\' lists can hold only that object); '
                                               'none feasible: push one of the others (a '
                                               'recovery push, not that object, when pushes '
                                               'are left and it is not pushed itself), '
                                               'else the grasp goes ahead (needs '
                                               'focus_max_clusters > 0 and '
                                               'max_failures_per_object > 0)',
                                               dynamic=True)
    max_failures_per_object: int = setting('hypotheses within failure_near_radius of this '
                                           'many failures since the latest removal (and not '
                                           'on a cluster pushed since; any '
                                           'roll, approach or planner: the same object) are '
                                           'not tried until an object is removed or '
                                           'theirs is pushed, those in '
                                           'a cluster with this many go last (0 = off)',
                                           0, 1000, dynamic=True)
    retry_after_removal: bool = setting('when only repeats of failed grasps are left, a '
                                        'grasp that failed before the latest removal may '
                                        'be tried once more (the pile has changed since)',
                                        dynamic=True)
    # --- recovery motion (issue 14 item 4) -------------------------------------------------
    max_recoveries: int = setting('recovery pushes per run when objects are seen but no grasp '
                                  'is feasible (0 = stop with no_grasps at once)', 0, 100,
                                  dynamic=True)
    recoveries_per_removal: int = setting('when the run\'s max_recoveries pushes are used '
                                          'up, this many more pushes are allowed after each '
                                          'removal (the pushes since the latest removal '
                                          'count; the pile has changed since; needs '
                                          'max_recoveries > 0; 0 = the run\'s '
                                          'max_recoveries only)', 0, 100, dynamic=True)
    recovery_push_distance: float = setting('push length past the near edge of the pushed '
                                            'cluster, m', 0.01, 0.2, dynamic=True)
    recovery_push_clearance: float = setting('gap between the closed fingers and the cluster '
                                             'where the push starts, m', 0.0, 0.05,
                                             dynamic=True)
    recovery_push_height: float = setting('highest fingertip height above the floor of a '
                                          'push (half the cluster height, at least '
                                          'recovery_min_push_height), m', 0.002, 0.1,
                                          dynamic=True)
    recovery_min_push_height: float = setting('lowest fingertip height above the floor of a '
                                              'push (clear of the floor), m', 0.002, 0.05,
                                              dynamic=True)
    recovery_max_clusters: int = setting('object clusters (nearest a wall first) a recovery '
                                         'designs pushes for', 1, 50, dynamic=True)
    recovery_max_tilt: float = setting('largest tilt of the push approach away from the wall '
                                       '(0, half and this are tried), rad', 0.0, 1.0,
                                       dynamic=True)
    recovery_max_candidates: int = setting('push candidates checked per recovery', 1, 500,
                                           dynamic=True)
    recovery_wall_pushes: bool = setting('besides the pushes away from the nearest wall and '
                                         'to the centre, design pushes diagonally out of a '
                                         'corner and along the wall at the cluster\'s edge '
                                         'away from it (for objects flush against a wall)',
                                         dynamic=True)
    recovery_high_pushes: bool = setting('also push tall clusters with the palm passing over '
                                         'the wall tops (fingertips wall height + 1 cm - '
                                         'finger length above the floor)', dynamic=True)
    recovery_flat_height: float = setting('a cluster whose top is below this height above '
                                          'the floor and which is wider than the stroke in '
                                          'every horizontal direction (a plate lying flat: '
                                          'no grasp from above, a push only slides it) is '
                                          'not pushed, m (0 = push it)', 0.0, 0.1,
                                          dynamic=True)
    push_after_object_failures: int = setting('when the only feasible grasp is on an object '
                                              'that failed this many times since the latest '
                                              'removal or a push of it, push it first (a '
                                              'recovery push, counted as an attempt; 0 = '
                                              'off)', 0, 100, dynamic=True)
    max_pushes_per_object: int = setting('a push for an object\'s failures '
                                         '(push_after_object_failures) is skipped, its grasp '
                                         'goes ahead, when the grasp\'s TCP lies within '
                                         'failure_near_radius of where this many earlier '
                                         'pushes of the run moved a cluster (the cloud '
                                         'changed there): a push already failed to make it '
                                         'graspable (0 = no limit)', 0, 100, dynamic=True)
    failure_other_planner_first: bool = setting('`both`: after a failure on an object, its '
                                                'hypotheses of the other planner go before '
                                                'other rolls of the planner that failed',
                                                dynamic=True)
    # --- merging the planners of `both` ------------------------------------------------------
    merge_haf_calibration: Tuple[float, ...] = setting(
        'offset and slope of the logistic P(hold) = 1 / (1 + exp(-(offset + slope * score))) '
        'of a HAF grasp score, fitted on executed trials (bin-picking merge-calibration); '
        'with both planners calibrated, `both` ranks their grasps by this estimate, else by '
        'relative score and rank; a slope of 0 turns the calibration off. 2 values (the '
        'score alone) or 2 + one weight per name of merge_haf_features (added to the logit '
        'times the feature, in its units; change the names first, then the values)',
        -1000.0, 1000.0, dynamic=True)
    merge_locomo_calibration: Tuple[float, ...] = setting(
        'offset and slope of the same logistic for a LoCoMo grasp score, optionally followed '
        'by one weight per name of merge_locomo_features (see merge_haf_calibration)',
        -1000.0, 1000.0, dynamic=True)
    merge_haf_features: Tuple[str, ...] = setting(
        'grasp features (bin_picking.planning.grasp_features: units in the names, mm / deg, '
        'flags 0 or 1) whose weights follow offset and slope in merge_haf_calibration; '
        'ignored while that has 2 values; empty = the score alone',
        choices=GRASP_FEATURES, dynamic=True)
    merge_locomo_features: Tuple[str, ...] = setting(
        'grasp features weighed by merge_locomo_calibration (see merge_haf_features)',
        choices=GRASP_FEATURES, dynamic=True)
    # --- records ---------------------------------------------------------------------------
    log_directory: str = setting('folder for the JSON Lines attempt logs and summaries; empty '
                                 '= $ROS_LOG_DIR/bin_picking_runs (or ~/.ros/log/...)')
    record_file: str = setting('record every run as ROS 2 messages into this MCAP file '
                               '(clouds, basket, planned and executed grasps, markers, '
                               'attempts; a later run of the node writes <stem>_2.mcap, ...); '
                               'empty = no recording',
                               fixed_reason='the recorder subscribes to the marker topics at '
                                            'start-up')

    def check(self) -> None:
        """Cross-field checks: each merge calibration has 2 values or 2 + one weight per
        feature named for it (SettingsError otherwise)."""
        for planner in ('haf', 'locomo'):
            values = getattr(self, f'merge_{planner}_calibration')
            names = getattr(self, f'merge_{planner}_features')
            if len(values) not in (2, 2 + len(names)):
                raise SettingsError(
                    f'merge_{planner}_calibration has {len(values)} values: it takes 2 '
                    f'(offset, slope) or {2 + len(names)} (offset, slope and one weight per '
                    f'name of merge_{planner}_features {list(names)})')
            if len(set(names)) != len(names):
                raise SettingsError(f'merge_{planner}_features names a feature twice: '
                                    f'{list(names)}')


def merge_calibration(settings: ExecutiveSettings, features: bool = True) -> Dict[str, Any]:
    """planner -> (offset, slope), or a FeatureCalibration when weights of named features
    follow them, of the calibration of ``both`` (empty when a slope is 0: then the merge
    falls back to relative scores and ranks). ``features`` False: (offset, slope) only,
    for one planner alone, whose own order a score-only calibration keeps."""

    calibrations: Dict[str, Any] = {}
    for planner in ('haf', 'locomo'):
        values = tuple(getattr(settings, f'merge_{planner}_calibration'))
        names = tuple(getattr(settings, f'merge_{planner}_features'))
        if len(values) < 2 or values[1] == 0:
            return {}
        if features and len(values) == 2 + len(names) and names:
            calibrations[planner] = FeatureCalibration(float(values[0]), float(values[1]),
                                                       names, tuple(map(float, values[2:])))
        else:
            calibrations[planner] = (float(values[0]), float(values[1]))
    return calibrations


def load_executive_settings(**overrides: Any) -> ExecutiveSettings:
    """Executive settings: defaults from config/executive.yaml with ``overrides`` applied."""
    return load_settings(ExecutiveSettings, NODE_NAME, overrides)
