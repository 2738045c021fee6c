"""``bin-picking bench speed --planner haf``: HAF planning time per stage on a fixed scene.

The scene: the simulated cell (``robot_driver.sim_cell``) with a seeded pile in the basket,
one 640 x 480 Kinect-like capture, basket points removed (as the planner receives clouds),
the basket passed as obstacle. The search region is 0.30 x 0.40 m at 1 cm cells (sensorhand).
Timed: 12 rolls x 1 tilt and 12 rolls x 3 tilts (median of ``--repeats``), each stage
(prepare, grids, features, svm, weighting, refine) reported, plus the time scikit-learn's
``SVC.decision_function`` takes for the same model on the same inputs and the ratio.
"""
from __future__ import annotations

import argparse
import time
from typing import Dict, List

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """HAF options of ``bin-picking bench speed``."""
    group = parser.add_argument_group('haf planner')
    group.add_argument('--haf-objects', type=int, default=8, help='objects in the pile')
    group.add_argument('--haf-region', type=float, nargs=2, default=[0.30, 0.40],
                       metavar=('X', 'Y'), help='search region size, m')
    group.add_argument('--haf-resolution', type=float, default=0.01, help='grid cell, m')
    group.add_argument('--haf-tilts', type=float, nargs='+', default=[0.0, 20.0, 40.0],
                       help='tilts (deg) of the second configuration')
    group.add_argument('--haf-hand', default='sensorhand', choices=('sensorhand', 'pg70'))
    group.add_argument('--haf-model', default='', help='model .npz (default: shipped)')
    group.add_argument('--haf-blas-threads', type=int, default=-1,
                       help='BLAS threads while planning (-1 = the config file\'s setting)')
    group.add_argument('--haf-precision', choices=('float32', 'float64', ''), default='',
                       help='SVM precision (default: the config file\'s)')
    group.add_argument('--haf-skip-sklearn', action='store_true',
                       help='do not time scikit-learn (it is slow)')


def benchmark_scene(seed: int, objects: int) -> Dict:
    """The fixed scene: object points (N, 3), the basket model, capture size."""
    from bin_picking.robot_driver.sim_cell import SimCell, load_cell_settings
    with SimCell(load_cell_settings(camera_profile='kinect', camera_width=640,
                                    camera_height=480)) as cell:
        cell.reset(seed, object_count=objects)
        capture = cell.capture()
        object_ids = np.array(sorted(cell.objects))
        mask = np.isin(capture.point_body_ids, object_ids)
        return {'points': capture.points[mask].astype(np.float64), 'basket': cell.basket,
                'captured_points': int(len(capture.points)),
                'image': [capture.width, capture.height]}


def _median_timings(runs: List[Dict[str, float]]) -> Dict[str, float]:
    return {key: round(float(np.median([r[key] for r in runs])), 4) for key in runs[0]}


def run(args: argparse.Namespace) -> dict:
    """Time the planner; print a table; return the JSON-ready result."""
    from bin_picking.haf_grasping.planner import HafPlanner
    from bin_picking.haf_grasping.settings import load_haf_settings
    from bin_picking.planning import PlanRequest, UNBOUNDED_HEIGHT, region_from_pose_and_size
    from bin_picking.haf_grasping.svm import HafModel, default_model_path, sklearn_classifier
    from bin_picking.transforms import rot_z
    scene = benchmark_scene(args.seed, args.haf_objects)
    model = HafModel.load(args.haf_model or default_model_path())
    region_pose = scene['basket'].pose.copy()
    if args.haf_region[1] > args.haf_region[0]:
        region_pose[:3, :3] = region_pose[:3, :3] @ rot_z(np.pi / 2)  # 0.40 along the basket
    results = {'scene': {'seed': args.seed, 'objects': args.haf_objects,
                         'image': scene['image'], 'captured_points': scene['captured_points'],
                         'object_points': int(len(scene['points'])),
                         'region_m': list(args.haf_region),
                         'resolution_m': args.haf_resolution, 'hand': args.haf_hand},
               'model': {'support_vectors': int(len(model.support_vectors)),
                         'features': len(model.features)},
               'load_average_before': list(__import__('os').getloadavg()),
               'configurations': {}}
    configurations = {'12_rolls_1_tilt': [0.0], f'12_rolls_{len(args.haf_tilts)}_tilts':
                      list(args.haf_tilts)}
    print(f'HAF speed: {scene["image"][0]}x{scene["image"][1]} capture, '
          f'{len(scene["points"])} object points, region {args.haf_region} m at '
          f'{args.haf_resolution} m, model {len(model.support_vectors)} SVs x '
          f'{len(model.features)} features')
    for name, tilts in configurations.items():
        overrides = {}
        if args.haf_blas_threads >= 0:
            overrides['blas_threads'] = args.haf_blas_threads
        if args.haf_precision:
            overrides['svm_precision'] = args.haf_precision
        settings = load_haf_settings(hand_profile=args.haf_hand, roll_count=12,
                                     roll_range_deg=180.0, tilts_deg=tilts,
                                     max_tilt_deg=max(abs(t) for t in tilts),
                                     grid_resolution=args.haf_resolution, time_budget=600.0,
                                     **overrides)
        planner = HafPlanner(settings, model=model)
        region = region_from_pose_and_size(
            region_pose, (args.haf_region[0], args.haf_region[1], UNBOUNDED_HEIGHT))
        request = PlanRequest(points=scene['points'], region=region, basket=scene['basket'])
        planner.plan(request)  # warm-up (BLAS threads, caches)
        runs, result = [], None
        for _ in range(max(1, args.repeats)):
            result = planner.plan(request)
            runs.append(dict(result.stage_times, total=result.planning_time))
        timings = _median_timings(runs)
        entry = {'tilts_deg': tilts, 'grids': len(result.extras['grids']),
                 'blas_threads': settings.blas_threads, 'svm_precision': settings.svm_precision,
                 'classified_vertices': result.extras['evaluated_vertices'],
                 'positive_vertices': result.extras['positive_vertices'],
                 'grasps': len(result.grasps), 'stage_seconds': timings,
                 'best_score': result.grasps[0].score if result.grasps else None}
        if not args.haf_skip_sklearn:
            inputs = np.concatenate([
                planner.evaluator.evaluate(_integral(g), g.vertex_i, g.vertex_j)
                for g in result.extras['grids']])
            classifier = sklearn_classifier(model)
            started = time.perf_counter()
            reference = classifier.decision_function(inputs.astype(np.float64))
            sklearn_seconds = time.perf_counter() - started
            ours = model.decision_function(inputs, dtype=planner.dtype)
            entry['sklearn_decision_function_seconds'] = round(sklearn_seconds, 4)
            entry['sklearn_over_numpy_svm_ratio'] = round(sklearn_seconds / max(
                timings['svm'], 1e-9), 1)
            entry['max_abs_difference_vs_sklearn'] = float(np.max(np.abs(ours - reference)))
            entry['sign_agreement_vs_sklearn'] = float(np.mean((ours > 0) == (reference > 0)))
        results['configurations'][name] = entry
        stages = ', '.join(f'{k} {v * 1000:.0f} ms' for k, v in timings.items())
        print(f'  {name}: {stages}; {entry["classified_vertices"]} vertices classified, '
              f'{entry["grasps"]} grasps')
        if 'sklearn_decision_function_seconds' in entry:
            print(f'    sklearn SVC.decision_function on the same inputs: '
                  f'{entry["sklearn_decision_function_seconds"]:.3f} s = '
                  f'{entry["sklearn_over_numpy_svm_ratio"]}x our svm stage '
                  f'(max |difference| {entry["max_abs_difference_vs_sklearn"]:.2e})')
    return results


def _integral(roll_grid):
    from bin_picking.haf_grasping.height_grid import integral_image
    return integral_image(roll_grid.grid.heights)
