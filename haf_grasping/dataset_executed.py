"""HAF training data labelled by executed grasps in the simulated cell (lift and hold).

For every scene seed the cell (floating-hand mode, any object set, e.g. ``household-train``)
drops a pile, captures it with the noisy camera, and the planner's own height grid is built
from the observed object points for a few hand rolls. Candidate grasp centres are the
vertices the planner would classify (something under the centre, ``feasible_windows``), and
each becomes the pose the planner would return for it, by the planner's own geometry code
(:meth:`HafGeometry.grasp_height`, :meth:`HafGeometry._pose_of`,
:meth:`HafGeometry.check_and_close`). A vertex whose pose the planner would refuse (no grasp
height, or its point check fails) is not executed; up to ``refused_per_roll`` of them per
scene and roll are kept as negatives (label source ``planner_refused``).

Labels, one real trial each unless geometrically certain:

- **executed**: the pose is executed in the cell by ``SimCell.execute_grasp`` (the same
  approach with the contact-force stop, force-limited closing, 20 cm lift, 2 s hold and the
  same success verdict as the benchmarks: the object held between both fingers), from the
  scene state saved once after the capture (``pybullet.saveState``) and restored before
  every trial (``restoreState``), so every label is one trial on the captured scene.
  Positive = ``GraspOutcome.SUCCESS``.
- **geometric ``empty``** (negative, not executed): no sample of any object's true surface
  lies between the open fingers (the closing volume, widened by ``empty_margin`` along the
  finger width): closing can only meet air.
- **geometric ``collision``** (negative, not executed): at least ``collision_points``
  true surface samples lie inside the finger boxes shrunk by ``collision_depth`` on every
  side (swept from the pre-grasp down) or inside the palm box: the hand goes into the
  object by more than that depth.
- **``planner_refused``** (negative, not executed): the planner classifies the vertex but
  refuses its pose (see above), so it can never be returned.

What the benchmarks do differently: they move the arm along planned paths to the pre-grasp
(a floating hand is placed there), and they release the object at a drop-off; the approach,
closing, lift, hold and verdict are the same code. The settling that follows a trial is
skipped (the state is restored anyway).
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import Dict, Iterator, List, Optional, Tuple

import numpy as np

from bin_picking.haf_grasping.dataset import LabelRules, _setup_scene
from bin_picking.haf_grasping.features import extract_windows
from bin_picking.haf_grasping.geometry import HafGeometry, RollGrid, basket_wall_points
from bin_picking.haf_grasping.geometry import grid_frame_rotation, make_region_frame
from bin_picking.transforms import make_transform

# label sources
EXECUTED, GEOMETRIC_EMPTY, GEOMETRIC_COLLISION, PLANNER_REFUSED = 0, 1, 2, 3
SOURCES = ('executed', 'geometric_empty', 'geometric_collision', 'planner_refused')
# outcome names stored per example (index into this tuple)
OUTCOMES = ('success', 'empty_grasp', 'collision_on_approach', 'slipped', 'multiple_objects',
            'unreachable', 'geometric_empty', 'geometric_collision', 'other', 'planner_refused')


@dataclass(frozen=True)
class TrialRules:
    """How candidates are chosen and pre-labelled (m, counts)."""

    trials_per_roll: int = 6           # executed trials per scene and roll at most
    geometric_per_roll: int = 4        # geometric negatives kept per scene and roll at most
    empty_margin: float = 0.003        # m, closing volume widened along x for 'empty'
    collision_depth: float = 0.003     # m, finger/palm boxes shrunk by this for 'collision'
    collision_points: int = 3          # true samples inside the shrunk boxes for 'collision'
    pre_grasp_distance: float = 0.07   # m, as the planner's GraspCandidate default
    refused_per_roll: int = 8          # classified vertices the planner's pose check refuses,
    #                                    kept per scene and roll as negatives at most (8, as
    #                                    `haf-dataset --refused-per-roll` and the shipped
    #                                    executed-label model's planner_refused files)


def outcome_index(name: str) -> int:
    """Index of a GraspOutcome value (or geometric label) in OUTCOMES; 'other' if unknown."""
    return OUTCOMES.index(name) if name in OUTCOMES else OUTCOMES.index('other')


def geometric_prelabel(geometry: HafGeometry, pose: np.ndarray, opening: float,
                       truth_points: np.ndarray, truth_is_object: np.ndarray,
                       rules: TrialRules) -> int:
    """EXECUTED (no certain label), GEOMETRIC_EMPTY or GEOMETRIC_COLLISION for a grasp pose
    (4x4 world_T_grasp, +z approach, +y closing) against the true surface samples (world,
    m); ``truth_is_object`` marks object samples (False: basket walls)."""
    hand = geometry.hand
    local = (truth_points - pose[:3, 3]) @ pose[:3, :3]
    half_x, half_y = geometry.footprint_half_extents(opening)
    near = (np.abs(local[:, 0]) <= half_x + rules.empty_margin) & \
        (np.abs(local[:, 1]) <= half_y) & (local[:, 2] >= -0.5)
    local, is_object = local[near], truth_is_object[near]
    fw, half_open = hand.finger_width / 2, opening / 2
    z_tip, z_palm = hand.fingertip_z, hand.palm_face_z
    depth = rules.collision_depth
    ay = np.abs(local[:, 1])
    in_finger = (np.abs(local[:, 0]) <= fw - depth) & (ay > half_open + depth) & \
        (ay <= half_open + hand.finger_thickness - depth) & (local[:, 2] <= z_tip - depth)
    palm = hand.palm_box()
    shrunk = (np.abs(local - np.asarray(palm.centre)) <= np.asarray(palm.half_extents) - depth)
    in_palm = shrunk.all(axis=1)
    if int(in_finger.sum()) + int(in_palm.sum()) >= rules.collision_points:
        return GEOMETRIC_COLLISION
    between = is_object & (np.abs(local[:, 0]) <= fw + rules.empty_margin) & \
        (ay <= half_open) & (local[:, 2] <= z_tip) & (local[:, 2] >= z_palm)
    if not between.any():
        return GEOMETRIC_EMPTY
    return EXECUTED


@contextmanager
def _trial_mode(cell):
    """Trials restore the saved state afterwards: the cell's post-trial settling is
    skipped while inside (the verdict is reached before it)."""
    cell.settle = lambda max_steps=None: 0
    try:
        yield
    finally:
        del cell.settle


class SceneTrials:
    """Executes grasps on one captured scene, each from the same saved pybullet state."""

    def __init__(self, cell):
        self.cell = cell
        self.state = cell.pb.saveState(physicsClientId=cell.client)
        self.removed = dict(cell.removed)
        self.removed_count = cell.removed_count

    def restore(self) -> None:
        """Back to the captured scene (bodies, velocities, bookkeeping of removed objects)."""
        self.cell.pb.restoreState(stateId=self.state, physicsClientId=self.cell.client)
        self.cell.removed = dict(self.removed)
        self.cell.removed_count = self.removed_count

    def run(self, pose: np.ndarray, opening: float, pre_grasp_distance: float):
        """One trial from the captured scene: the cell's GraspExecutionResult."""
        self.restore()
        with _trial_mode(self.cell):
            result = self.cell.execute_grasp(pose, opening, pre_grasp_distance)
        return result

    def close(self) -> None:
        """Restore the captured scene and free the saved state."""
        self.restore()
        self.cell.pb.removeState(self.state, physicsClientId=self.cell.client)


def planner_candidates(geometry: HafGeometry, grid: RollGrid, vi: np.ndarray, vj: np.ndarray,
                       obstacle: np.ndarray, obstacle_only: np.ndarray, opening: float
                       ) -> Iterator[Tuple[int, Optional[np.ndarray], Optional[float]]]:
    """Yields (index into vi/vj, pose, closed width) of each vertex in the order given,
    lazily (a caller that stops early does not pay for the point check of the rest): the
    pose (4x4 world_T_grasp) and closed width (m) the planner would return (its grasp
    height, pose and point check), or None and None for a vertex whose pose the planner
    refuses. ``obstacle`` is in the world frame (m), ``opening`` in m."""
    # points farther than the open hand's footprint corner (x-y, world) cannot be in it
    reach = float(np.hypot(*geometry.footprint_half_extents(opening))) + 1e-3
    for n in range(len(vi)):
        height = geometry.grasp_height(grid, int(vi[n]), int(vj[n]), opening)
        if height is None:
            yield n, None, None
            continue
        pose = geometry._pose_of(grid, int(vi[n]), int(vj[n]), height[0])
        close = np.hypot(obstacle[:, 0] - pose[0, 3], obstacle[:, 1] - pose[1, 3]) <= reach
        width = geometry.check_and_close(pose, obstacle[close], opening, obstacle_only[close])
        if width is None:
            yield n, None, None
        else:
            yield n, pose, width


def executed_scene_examples(cell, geometry: HafGeometry, seed: int, rolls_per_scene: int,
                            trial_rules: TrialRules, label_rules: LabelRules = LabelRules(),
                            object_count_range=(1, 6), table_top_fraction: float = 0.2
                            ) -> Dict[str, np.ndarray]:
    """Windows (n, 14, 14) float32 m, labels (n,) uint8, outcomes (index into OUTCOMES),
    label sources (index into SOURCES), rolls (rad), trial seconds of one scene."""
    rng, observed, truth, target = _setup_scene(cell, seed, label_rules, object_count_range,
                                                table_top_fraction, 0.0)
    opening = geometry.opening_for(0.0)
    cell_size = geometry.cell_size_for(opening)
    settings = geometry.settings
    if cell.basket is not None:
        walls = basket_wall_points(cell.basket, settings.basket_point_spacing)
        obstacle = np.concatenate([observed, walls])
        obstacle_only = np.concatenate([np.zeros(len(observed), bool), np.ones(len(walls), bool)])
        region_pose = cell.basket.pose
        region_size = np.array([cell.basket.inner_length, cell.basket.inner_width, 0.0])
    else:
        obstacle, obstacle_only = observed, np.zeros(len(observed), bool)
        region_pose = make_transform(None, [target[0], target[1], cell.settings.table_height])
        region_size = np.array([0.4, 0.4, 0.0])
    base = make_region_frame(region_pose, np.array([0.0, 0.0, -1.0]))
    pivot, support_normal = region_pose[:3, 3], region_pose[:3, 2]
    truth_is_object = truth.body >= 0
    rolls = rng.choice(settings.roll_count, size=min(rolls_per_scene, settings.roll_count),
                       replace=False)
    parts: Dict[str, list] = {k: [] for k in ('windows', 'labels', 'outcomes', 'sources',
                                              'rolls', 'trial_seconds')}
    trials = SceneTrials(cell)
    try:
        for roll_index in rolls:
            roll = np.radians(settings.roll_range_deg) * roll_index / settings.roll_count
            world_r_g = grid_frame_rotation(base, roll, 0.0)
            built = geometry.build_grid(obstacle, pivot, world_r_g, region_size, cell_size,
                                        pivot, support_normal, base)
            if built is None:
                continue
            grid, support_g, vi, vj = built
            heights = grid.heights
            vi, vj = geometry.occupied_vertices(heights, vi, vj)
            if len(vi):
                feasible = geometry.feasible_windows(extract_windows(heights, vi, vj),
                                                     opening, cell_size)
                vi, vj = vi[feasible], vj[feasible]
            if not len(vi):
                continue
            order = rng.permutation(len(vi))
            vi, vj = vi[order], vj[order]
            roll_grid = RollGrid(0.0, roll, world_r_g, pivot, grid, support_g, vi, vj,
                                 np.zeros(len(vi)), np.zeros(len(vi)))
            executed, geometric, refused = 0, 0, 0
            for n, pose, _ in planner_candidates(geometry, roll_grid, vi, vj, obstacle,
                                                 obstacle_only, opening):
                if executed >= trial_rules.trials_per_roll and \
                        geometric >= trial_rules.geometric_per_roll and \
                        refused >= trial_rules.refused_per_roll:
                    break
                if pose is None:
                    if refused >= trial_rules.refused_per_roll:
                        continue
                    source, outcome = PLANNER_REFUSED, 'planner_refused'
                    refused += 1
                else:
                    source = geometric_prelabel(geometry, pose, opening, truth.points,
                                                truth_is_object, trial_rules)
                if source == PLANNER_REFUSED:
                    pass
                elif source == EXECUTED:
                    if executed >= trial_rules.trials_per_roll:
                        continue
                    started = time.perf_counter()
                    result = trials.run(pose, opening, trial_rules.pre_grasp_distance)
                    parts['trial_seconds'].append(time.perf_counter() - started)
                    outcome = result.outcome.value
                    executed += 1
                else:
                    if geometric >= trial_rules.geometric_per_roll:
                        continue
                    outcome = SOURCES[source]
                    geometric += 1
                parts['windows'].append(extract_windows(heights, vi[n:n + 1], vj[n:n + 1]))
                parts['labels'].append(int(outcome == 'success'))
                parts['outcomes'].append(outcome_index(outcome))
                parts['sources'].append(source)
                parts['rolls'].append(roll)
    finally:
        trials.close()
    if not parts['windows']:
        return {'windows': np.zeros((0, 14, 14), np.float32),
                'labels': np.zeros(0, np.uint8), 'outcomes': np.zeros(0, np.int8),
                'sources': np.zeros(0, np.int8), 'rolls': np.zeros(0),
                'trial_seconds': np.asarray(parts['trial_seconds'])}
    return {'windows': np.concatenate(parts['windows']).astype(np.float32),
            'labels': np.asarray(parts['labels'], np.uint8),
            'outcomes': np.asarray(parts['outcomes'], np.int8),
            'sources': np.asarray(parts['sources'], np.int8),
            'rolls': np.asarray(parts['rolls'], float),
            'trial_seconds': np.asarray(parts['trial_seconds'])}


def generate_executed(seeds: List[int], settings, rolls_per_scene: int,
                      trial_rules: TrialRules, cell_overrides: dict,
                      object_count_range=(1, 6), progress=None) -> Dict[str, np.ndarray]:
    """Executed-label examples of every scene seed (one floating-hand SimCell for all);
    'scenes' holds each example's seed."""
    from bin_picking.robot_driver.sim_cell import SimCell, load_cell_settings
    geometry = HafGeometry(settings)
    keys = ('windows', 'labels', 'outcomes', 'sources', 'rolls')
    parts: Dict[str, list] = {k: [] for k in keys + ('scenes',)}
    scene_seconds, trial_seconds = [], []
    overrides = dict(cell_overrides, floating_hand=True)
    with SimCell(load_cell_settings(**overrides)) as cell:
        for seed in seeds:
            started = time.perf_counter()
            examples = executed_scene_examples(cell, geometry, int(seed), rolls_per_scene,
                                               trial_rules,
                                               object_count_range=object_count_range)
            for key in keys:
                parts[key].append(examples[key])
            parts['scenes'].append(np.full(len(examples['labels']), seed, dtype=np.int32))
            trial_seconds.extend(examples['trial_seconds'].tolist())
            scene_seconds.append(time.perf_counter() - started)
            if progress is not None:
                progress(seed, len(examples['labels']))
    result = {key: np.concatenate(values) for key, values in parts.items()}
    result['scene_seconds'] = np.asarray(scene_seconds)
    result['trial_seconds'] = np.asarray(trial_seconds)
    return result


def summarise_executed(labels: np.ndarray, outcomes: np.ndarray, sources: np.ndarray) -> dict:
    """Counts of positives/negatives, of each outcome and of each label source."""
    return {'positive': int((labels == 1).sum()), 'negative': int((labels == 0).sum()),
            'outcomes': {name: int((outcomes == k).sum()) for k, name in enumerate(OUTCOMES)
                         if (outcomes == k).any()},
            'sources': {name: int((sources == k).sum()) for k, name in enumerate(SOURCES)}}


def trial_rules_dict(rules: TrialRules) -> dict:
    """The rules as a plain dict (for metadata)."""
    return asdict(rules)
