"""``bin-picking bench basket``: basket detection accuracy and speed over random scenes.

Each scene: a basket of random size (inner length 0.30-0.45 m, width 0.20 m to length - 4
cm, wall 8-15 cm high and 6-20 mm thick), any yaw, tilted up to ``--max-tilt-deg``, 1 to
``--max-objects`` objects dropped and settled in the simulated cell
(``bin_picking.robot_driver.sim_cell``), up to ``--rim-objects`` static boxes lying over the
rim (they hide parts of it), a Kinect-like camera 1.0-1.2 m above the basket with a random
offset and roll (or, with ``--oblique-deg``, up to that angle off the vertical), noise and
holes. Ground truth: ``SceneState.basket`` for the pose and
dimensions, ``CaptureResult.point_body_ids`` for the object points kept and the basket points
removed. ``--synthetic`` uses the pure-numpy ray-cast scenes of
``bin_picking.basket_detector.synthetic`` instead (no pybullet; they also hold 0 objects).

Times: ``time_s`` is the wall time of ``detect_basket``, ``cpu_time_s`` the CPU time of this
process during it (the two differ when other processes share the cores; the JSON records
the load average).

Errors: position = distance between the fitted and true inner floor centres; yaw = angle
between the x axes (modulo the basket's 180 degree symmetry); tilt = angle between the z
axes; dimension = largest absolute error of inner length, width, wall height and wall
thickness. Kept = share of the object points inside the true inner volume that are in the
object cloud; removed = share of the basket's points that are not.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import Any, Dict, List, Optional

import numpy as np

from bin_picking.basket_detector.detection import BasketDetectorSettings, detect_basket
from bin_picking.basket_detector.detection import load_detector_settings
from bin_picking.basket_model import BasketModel
from bin_picking.transforms import make_transform, rot_z, rotation_about_axis

BOUNDS = {'position_error_m': 0.01, 'yaw_error_deg': 2.0, 'dimension_error_m': 0.01}
TABLE_BOUNDS = {'support_height_error_m': 0.005}
POINT_BOUNDS = {'object_points_kept': 0.98, 'basket_points_removed': 0.99}
TIME_BOUND_S = 0.2
NOT_OBJECTS = ('basket', 'table', 'floor', 'hand', 'arm')


def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Options of ``bin-picking bench basket``."""
    parser.add_argument('--scenes', type=int, default=100, help='number of random scenes')
    parser.add_argument('--seed', type=int, default=0, help='seed of the first scene')
    parser.add_argument('--json', metavar='FILE', help='write the results to FILE as JSON')
    parser.add_argument('--synthetic', action='store_true',
                        help='pure-numpy ray-cast scenes instead of the simulated cell')
    parser.add_argument('--known-dimensions', action='store_true',
                        help='give the detector the true dimensions (fit the pose only)')
    parser.add_argument('--max-tilt-deg', type=float, default=10.0,
                        help='largest basket tilt, degrees')
    parser.add_argument('--max-objects', type=int, default=10, help='most objects per scene')
    parser.add_argument('--rim-objects', type=int, default=2,
                        help='most static boxes lying over the rim per scene')
    parser.add_argument('--oblique-deg', type=float, default=0.0,
                        help='view the basket from up to this angle off the vertical, degrees '
                        '(0: from above with a random offset)')
    parser.add_argument('--table-top', action='store_true',
                        help='table-top scenes (no basket): only the table plane is removed')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='override a detector parameter (YAML value), repeatable')
    parser.add_argument('--timing-repeats', type=int, default=1, metavar='K',
                        help='detect K times per scene and keep the fastest wall time (filters '
                        'out other processes on a shared machine; accuracy uses the first)')
    parser.add_argument('--quiet', action='store_true', help='no line per scene')


def _overrides(pairs: List[str]) -> Dict[str, Any]:
    import yaml
    values = {}
    for pair in pairs:
        if '=' not in pair:
            raise SystemExit(f'--set needs NAME=VALUE, got {pair!r}')
        name, value = pair.split('=', 1)
        values[name] = yaml.safe_load(value)
    return values


def random_basket_pose(rng: np.random.Generator, max_tilt: float, support_z: float
                       ) -> BasketModel:
    """A random basket resting with the lowest corner of its floor at ``support_z`` (m)."""
    length = rng.uniform(0.30, 0.45)
    width = rng.uniform(0.20, length - 0.04)
    height = rng.uniform(0.08, 0.15)
    thickness = rng.uniform(0.006, 0.02)
    axis_angle = rng.uniform(0, 2 * np.pi)
    rotation = rotation_about_axis([np.cos(axis_angle), np.sin(axis_angle), 0.0],
                                   rng.uniform(0.0, max_tilt)) @ rot_z(rng.uniform(-np.pi, np.pi))
    centre = [rng.uniform(0.5, 0.7), rng.uniform(-0.1, 0.1), 0.0]
    model = BasketModel(make_transform(rotation, centre), length, width, height, thickness, 0.01)
    lowest = min(float(box.corners()[:, 2].min()) for box in model.boxes())
    pose = model.pose.copy()
    pose[2, 3] += support_z - lowest
    return BasketModel(pose, length, width, height, thickness, 0.01)


def look_at_pose(position: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """4x4 world_T_optical of a camera at ``position`` looking at ``target`` (ROS optical:
    z forward, x right, y down), turned by ``roll`` rad about its view axis."""
    forward = np.asarray(target, float) - np.asarray(position, float)
    forward /= np.linalg.norm(forward)
    hint = np.array([np.cos(roll), np.sin(roll), 0.0])
    right = np.cross(forward, hint)
    if np.linalg.norm(right) < 1e-6:
        right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return make_transform(np.column_stack([right, down, forward]), position)


def rim_boxes(rng: np.random.Generator, basket: BasketModel, count: int) -> List[tuple]:
    """Up to ``count`` (name, size, world position, yaw) boxes lying over the rim."""
    boxes = []
    yaw = float(np.arctan2(basket.pose[1, 0], basket.pose[0, 0]))
    half_l, half_w = basket.inner_length / 2.0, basket.inner_width / 2.0
    for index in range(count):
        side = int(rng.integers(4))
        along_x = side < 2
        half_along = half_w if along_x else half_l
        along = rng.uniform(0.05, max(0.06, half_along))
        across = rng.uniform(0.04, 0.09)
        thick = rng.uniform(0.02, 0.05)
        sign = 1.0 if side % 2 else -1.0
        offset = rng.uniform(-across / 2.0, across / 2.0 - basket.wall_thickness)
        room = max(0.0, half_along - along / 2.0)
        slide = rng.uniform(-room, room)
        lift = basket.wall_height + rng.uniform(0.003, 0.03) + thick / 2.0
        if along_x:
            local = [sign * (half_l + offset), slide, lift]
            size = [across, along, thick]
        else:
            local = [slide, sign * (half_w + offset), lift]
            size = [along, across, thick]
        position = basket.pose[:3, :3] @ np.asarray(local) + basket.pose[:3, 3]
        boxes.append((f'rim_box_{index}', size, position, yaw))
    return boxes


def scene_errors(truth: BasketModel, fitted: BasketModel) -> Dict[str, float]:
    """Pose and dimension errors of a fitted basket against the truth (m, degrees)."""
    position = float(np.linalg.norm(fitted.pose[:3, 3] - truth.pose[:3, 3]))
    x_dot = abs(float(fitted.pose[:3, 0] @ truth.pose[:3, 0]))
    yaw = float(np.degrees(np.arccos(np.clip(x_dot, 0.0, 1.0))))
    tilt = float(np.degrees(np.arccos(np.clip(fitted.pose[:3, 2] @ truth.pose[:3, 2], -1, 1))))
    dims = {
        'inner_length_error_m': abs(fitted.inner_length - truth.inner_length),
        'inner_width_error_m': abs(fitted.inner_width - truth.inner_width),
        'wall_height_error_m': abs(fitted.wall_height - truth.wall_height),
        'wall_thickness_error_m': abs(fitted.wall_thickness - truth.wall_thickness),
    }
    return dict(position_error_m=position, yaw_error_deg=yaw, tilt_error_deg=tilt,
                dimension_error_m=max(dims.values()), **dims)


def point_fractions(points: np.ndarray, is_object: np.ndarray, is_basket: np.ndarray,
                    truth: Optional[BasketModel], object_mask: np.ndarray) -> Dict[str, float]:
    """Share of the object points inside the true basket (all of them without a basket) that
    are kept, and of the basket (or table) points that are removed (NaN when none)."""
    inside = truth.inside_mask(points) if truth is not None else np.ones(len(points), bool)
    objects_inside = is_object & inside
    kept = float(object_mask[objects_inside].mean()) if objects_inside.any() else float('nan')
    removed = float(1.0 - object_mask[is_basket].mean()) if is_basket.any() else float('nan')
    return {'object_points_kept': kept, 'basket_points_removed': removed,
            'object_points': int(objects_inside.sum()), 'basket_points': int(is_basket.sum())}


class _CellScenes:
    """Random scenes from the simulated cell."""

    def __init__(self, args: argparse.Namespace):
        from bin_picking.robot_driver.sim_cell import SimCell, load_cell_settings
        self.settings = load_cell_settings()
        self.cell = SimCell(self.settings)
        self.args = args

    def make(self, seed: int) -> dict:
        if self.args.table_top:
            return self._make_table_top(seed)
        rng = np.random.default_rng([seed, 4242])
        basket = random_basket_pose(rng, np.radians(self.args.max_tilt_deg),
                                    self.settings.table_height)
        target = basket.pose[:3, 3] + basket.pose[:3, 2] * basket.wall_height * 0.5
        position = target + np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1),
                                      rng.uniform(1.0, 1.2)])
        camera = look_at_pose(position, target, rng.uniform(-np.pi, np.pi))
        if getattr(self.args, 'oblique_deg', 0.0) > 0.0:
            view = np.radians(rng.uniform(0.0, self.args.oblique_deg))
            azimuth = rng.uniform(-np.pi, np.pi)
            distance = np.linalg.norm(position - target)
            position = target + distance * np.array([np.sin(view) * np.cos(azimuth),
                                                     np.sin(view) * np.sin(azimuth),
                                                     np.cos(view)])
            camera = look_at_pose(position, target, rng.uniform(-np.pi, np.pi))
        count = int(rng.integers(1, max(1, self.args.max_objects) + 1))
        self.cell.reset(seed=seed, object_count=count, basket=basket, table_top=False,
                        camera_pose=camera)
        occluders = int(rng.integers(0, self.args.rim_objects + 1))
        for name, size, centre, yaw in rim_boxes(rng, basket, occluders):
            self.cell.add_box(name, size, centre, yaw)
        capture = self.cell.capture()
        truth = self.cell.scene_state().basket
        names = capture.body_names
        ids = capture.point_body_ids
        object_ids = [body for body, name in names.items() if name not in NOT_OBJECTS]
        basket_ids = [body for body, name in names.items() if name == 'basket']
        return dict(points=capture.points, is_object=np.isin(ids, object_ids),
                    is_basket=np.isin(ids, basket_ids), truth=truth, objects=count,
                    rim_objects=occluders)

    def _make_table_top(self, seed: int) -> dict:
        rng = np.random.default_rng([seed, 4244])
        table_z = self.settings.table_height
        target = np.array([*self.settings.basket_position[:2], table_z])
        position = target + np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1),
                                      rng.uniform(0.9, 1.2)])
        camera = look_at_pose(position, target, rng.uniform(-np.pi, np.pi))
        count = int(rng.integers(1, max(1, self.args.max_objects) + 1))
        self.cell.reset(seed=seed, object_count=count, table_top=True, camera_pose=camera)
        capture = self.cell.capture()
        names = capture.body_names
        ids = capture.point_body_ids
        object_ids = [body for body, name in names.items() if name not in NOT_OBJECTS]
        table_ids = [body for body, name in names.items() if name == 'table']
        return dict(points=capture.points, is_object=np.isin(ids, object_ids),
                    is_basket=np.isin(ids, table_ids), truth=None, objects=count,
                    rim_objects=0, table_top=True, support_z=table_z)

    def close(self) -> None:
        self.cell.close()


class _SyntheticScenes:
    """Random pure-numpy scenes (``bin_picking.basket_detector.synthetic``)."""

    def __init__(self, args: argparse.Namespace):
        if args.table_top:
            raise SystemExit('bench basket: --table-top needs the simulated cell (no '
                             '--synthetic)')
        self.args = args

    def make(self, seed: int) -> dict:
        from bin_picking.basket_detector import synthetic
        rng = np.random.default_rng([seed, 4243])
        count = int(rng.integers(0, self.args.max_objects + 1))
        occluders = int(rng.integers(0, self.args.rim_objects + 1))
        scene = synthetic.random_scene(seed, object_count=count, rim_occluders=occluders,
                                       max_tilt=np.radians(self.args.max_tilt_deg))
        return dict(points=scene.points, is_object=scene.labels >= synthetic.LABEL_FIRST_OBJECT,
                    is_basket=scene.labels == synthetic.LABEL_BASKET, truth=scene.basket,
                    objects=count, rim_objects=occluders)

    def close(self) -> None:
        pass


def _settings_for(base: BasketDetectorSettings, truth: BasketModel, known: bool
                  ) -> BasketDetectorSettings:
    if not known:
        return base
    from dataclasses import replace
    return replace(base, known_dimensions=True, inner_length=truth.inner_length,
                   inner_width=truth.inner_width, wall_height=truth.wall_height,
                   wall_thickness=truth.wall_thickness)


def percentiles(values: List[float]) -> Dict[str, Optional[float]]:
    """p50/p90/p95/p99/max (and min) of the finite values; failures count as infinite."""
    array = np.asarray(values, dtype=float)
    array = array[~np.isnan(array)]
    if array.size == 0:
        return {key: None for key in ('min', 'p50', 'p90', 'p95', 'p99', 'max')}
    result = {'min': float(array.min())}
    for q in (50, 90, 95, 99):
        value = float(np.percentile(array, q))
        result[f'p{q}'] = value if np.isfinite(value) else None
    result['max'] = float(array.max()) if np.isfinite(array.max()) else None
    return result


def low_percentiles(values: List[float]) -> Dict[str, Optional[float]]:
    """min/p1/p5/p50 of fractions (the low tail is the bad one)."""
    array = np.asarray(values, dtype=float)
    array = array[~np.isnan(array)]
    if array.size == 0:
        return {key: None for key in ('min', 'p1', 'p5', 'p50')}
    return {'min': float(array.min()), 'p1': float(np.percentile(array, 1)),
            'p5': float(np.percentile(array, 5)), 'p50': float(np.percentile(array, 50))}


def summarise(records: List[dict], table_top: bool = False) -> dict:
    """Percentiles of every error and the share of scenes within the issue's bounds.

    In table-top mode the pose errors are replaced by the support height error and
    ``basket_points_removed`` counts the table's points.
    """
    count = len(records)
    summary: Dict[str, Any] = {'scenes': count,
                               'failures': sum(1 for r in records if not r['success'])}
    errors = {}
    bounds = TABLE_BOUNDS if table_top else BOUNDS
    keys = (('support_height_error_m',) if table_top else
            ('position_error_m', 'yaw_error_deg', 'tilt_error_deg', 'dimension_error_m',
             'inner_length_error_m', 'inner_width_error_m', 'wall_height_error_m',
             'wall_thickness_error_m'))
    for key in keys + ('time_s', 'cpu_time_s'):
        errors[key] = percentiles([r.get(key, float('inf')) for r in records])
    for key in POINT_BOUNDS:
        errors[key] = low_percentiles([r.get(key, 0.0) for r in records])
    summary['percentiles'] = errors
    within = {}
    for key, bound in bounds.items():
        within[key] = float(np.mean([r.get(key, np.inf) < bound for r in records]))
    for key, bound in POINT_BOUNDS.items():
        within[key] = float(np.mean([not (r.get(key, 0.0) < bound) for r in records]))
    within['time_s'] = float(np.mean([r['time_s'] < TIME_BOUND_S for r in records]))
    within['cpu_time_s'] = float(np.mean([r['cpu_time_s'] < TIME_BOUND_S for r in records]))
    if not table_top:
        within['pose_and_dimensions'] = float(np.mean(
            [all(r.get(k, np.inf) < b for k, b in BOUNDS.items()) for r in records]))
    summary['fraction_within_bounds'] = within
    object_total = sum(r.get('object_points', 0) for r in records)
    basket_total = sum(r.get('basket_points', 0) for r in records)
    summary['pooled'] = {
        'object_points_kept': (sum(r.get('object_points_kept_count', 0) for r in records)
                               / object_total if object_total else None),
        'basket_points_removed': (sum(r.get('basket_points_removed_count', 0)
                                      for r in records) / basket_total
                                  if basket_total else None),
        'mean_points_per_cloud': float(np.mean([r['points'] for r in records])),
    }
    summary['bounds'] = {**bounds, **POINT_BOUNDS, 'time_s': TIME_BOUND_S,
                         'required_fraction_of_scenes': 0.95}
    return summary


def run_scene(scenes, seed: int, base: BasketDetectorSettings, known: bool,
              timing_repeats: int = 1) -> dict:
    """Make one scene, detect, score; returns a JSON-ready record."""
    scene = scenes.make(seed)
    truth = scene['truth']
    if scene.get('table_top'):
        from dataclasses import replace
        settings = replace(base, table_top=True)
    else:
        settings = _settings_for(base, truth, known)
    record: Dict[str, Any] = {'seed': seed, 'objects': scene['objects'],
                              'rim_objects': scene['rim_objects'],
                              'points': int(scene['points'].shape[0])}
    started, cpu_started = time.perf_counter(), time.process_time()
    try:
        detection = detect_basket(scene['points'], settings)
    except ValueError as error:
        record.update(success=False, message=str(error), time_s=time.perf_counter() - started,
                      cpu_time_s=time.process_time() - cpu_started)
        return record
    record['time_s'] = time.perf_counter() - started
    record['cpu_time_s'] = time.process_time() - cpu_started
    for _ in range(max(0, timing_repeats - 1)):
        started, cpu_started = time.perf_counter(), time.process_time()
        detect_basket(scene['points'], settings)
        record['time_s'] = min(record['time_s'], time.perf_counter() - started)
        record['cpu_time_s'] = min(record['cpu_time_s'], time.process_time() - cpu_started)
    record.update(success=True, message=detection.message)
    if scene.get('table_top'):
        record['support_height_error_m'] = abs(detection.support_height - scene['support_z'])
        fractions = point_fractions(scene['points'], scene['is_object'], scene['is_basket'],
                                    None, detection.object_mask)
    else:
        record.update(scene_errors(truth, detection.basket))
        fractions = point_fractions(scene['points'], scene['is_object'], scene['is_basket'],
                                    truth, detection.object_mask)
    record.update(fractions)
    record['object_points_kept_count'] = (0 if np.isnan(fractions['object_points_kept'])
                                          else round(fractions['object_points_kept']
                                                     * fractions['object_points']))
    record['basket_points_removed_count'] = (0 if np.isnan(fractions['basket_points_removed'])
                                             else round(fractions['basket_points_removed']
                                                        * fractions['basket_points']))
    return record


def _line(record: dict) -> str:
    if not record['success']:
        return f"seed {record['seed']}: FAILED ({record['message']})"
    if 'support_height_error_m' in record:
        return (f"seed {record['seed']}: table {record['support_height_error_m'] * 1000:.1f} mm"
                f" off, kept {record['object_points_kept']:.3f}, table removed "
                f"{record['basket_points_removed']:.4f}, {record['time_s'] * 1000:.0f} ms")
    return (f"seed {record['seed']}: pos {record['position_error_m'] * 1000:.1f} mm, yaw "
            f"{record['yaw_error_deg']:.2f} deg, dims {record['dimension_error_m'] * 1000:.1f} mm,"
            f" kept {record['object_points_kept']:.3f}, removed "
            f"{record['basket_points_removed']:.4f}, {record['time_s'] * 1000:.0f} ms "
            f"({record['points']} points, {record['objects']} objects, "
            f"{record['rim_objects']} over the rim)")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; print a summary and optionally write the JSON."""
    if args.scenes < 1:
        print('bench basket: --scenes must be at least 1', file=sys.stderr)
        return 2
    base = load_detector_settings(**_overrides(args.set))
    scenes = _SyntheticScenes(args) if args.synthetic else _CellScenes(args)
    records = []
    started = time.perf_counter()
    try:
        for index in range(args.scenes):
            record = run_scene(scenes, args.seed + index, base, args.known_dimensions,
                               args.timing_repeats)
            records.append(record)
            if not args.quiet:
                print(_line(record), flush=True)
    finally:
        scenes.close()
    summary = summarise(records, args.table_top)
    result = {
        'benchmark': 'basket', 'source': 'synthetic' if args.synthetic else 'sim_cell',
        'seed': args.seed, 'known_dimensions': bool(args.known_dimensions),
        'table_top': bool(args.table_top), 'timing_repeats': args.timing_repeats,
        'oblique_deg': args.oblique_deg,
        'max_tilt_deg': args.max_tilt_deg, 'max_objects': args.max_objects,
        'rim_objects': args.rim_objects, 'wall_time_s': time.perf_counter() - started,
        'machine': {'cpu_count': os.cpu_count(), 'machine': platform.machine(),
                    'python': sys.version.split()[0],
                    'load_average': list(os.getloadavg()) if hasattr(os, 'getloadavg') else None},
        'settings': base.__dict__, 'summary': summary, 'scenes': records,
    }
    within = summary['fraction_within_bounds']
    print(f"{summary['scenes']} scenes, {summary['failures']} failures; within bounds: "
          + ', '.join(f'{key} {100 * value:.0f} %' for key, value in within.items()))
    for key, values in summary['percentiles'].items():
        print(f'  {key}: ' + ', '.join(f'{q} {v:.4g}' for q, v in values.items()
                                       if v is not None))
    if args.json:
        with open(args.json, 'w') as stream:
            json.dump(result, stream, indent=2, default=float)
        print(f'wrote {args.json}')
    return 0
