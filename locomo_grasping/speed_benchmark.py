"""``bin-picking bench speed --planner locomo``: LoCoMo planning time per stage on a fixed scene.

The scene (the paper's figure: 13 objects, 31,183 points, 1500 hypotheses in 13.53 s on a
4-core i7-4790K): the simulated cell (``robot_driver.sim_cell``) with a pile of 13 objects
dropped into the basket from a seed, one top Kinect-like capture rendered at
``--locomo-render`` pixels, cropped to the basket's inner volume (walls removed, the visible
floor kept: a flat support, as the table in the paper's heap experiment), then a seeded
uniform subsample of ``--locomo-points`` points. The planner gets no basket model here (the
paper's figure has none either); the cloud alone is the obstacle. The same crop subsampled
to each ``--locomo-scaling`` size gives the scaling curve. Timed (wall and CPU): the whole
plan and each stage (downsample, features, pairing, finger matching, collision, refine),
median of ``--repeats``, collision-checking hypotheses best first until
``--locomo-hypotheses`` are collision-free or none is left.

``--locomo-requests FILE...`` replays saved planning requests instead (pickles of a list
of dicts with ``points`` (N, 3), ``basket`` (BasketModel or None), ``support`` (m or None)
and ``viewpoint``, world frame, as the executive's loop asks them): the CPU time of the
process per call (``time.process_time``, all threads, the best of ``--repeats`` calls),
its median and mean over the requests, the per-stage CPU split (single-threaded replay of
the same requests, each stage's best of ``--repeats``) and the collision counts. Set
OMP_NUM_THREADS=OPENBLAS_NUM_THREADS=1 on a shared machine.

``--locomo-export FILE`` writes the benchmark cloud with the planner's normals in the text
format of the public C++ implementation (``x y z nx ny nz``, one header line), so that
reference can be timed on the same points (it is never part of this project).
"""
from __future__ import annotations

import argparse
import os
import time
from typing import Dict, List

import numpy as np

from bin_picking.planning import PlanRequest

PAPER = {'points': 31183, 'hypotheses': 1500, 'seconds': 13.53,
         'cpu': 'Intel Core i7-4790K, 4 cores, 4.0 GHz',
         'stages_s': {'local contact moment': 1.26, 'finger pairs / kinematics': 6.29,
                      'end-effector pose sampling and IK': 5.98}}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """LoCoMo options of ``bin-picking bench speed``."""
    group = parser.add_argument_group('locomo planner')
    group.add_argument('--locomo-objects', type=int, default=13, help='objects on the table')
    group.add_argument('--locomo-points', type=int, default=31183,
                       help='points of the fixed benchmark cloud')
    group.add_argument('--locomo-hypotheses', type=int, default=1500,
                       help='collision-free ranked hypotheses to collect')
    group.add_argument('--locomo-scaling', type=int, nargs='*',
                       default=[10000, 31183, 100000, 300000],
                       help='cloud sizes of the scaling curve (empty: skip)')
    group.add_argument('--locomo-render', type=int, nargs=2, default=[2000, 1500],
                       metavar=('W', 'H'), help='capture size, px (dense enough for 300k)')
    group.add_argument('--locomo-export', metavar='FILE', default='',
                       help='write the fixed cloud with normals (x y z nx ny nz) to FILE')
    group.add_argument('--locomo-single-depth', action='store_true',
                       help='one finger depth (pad centre on the contact) and 8 finger '
                            'angles, as in the paper, instead of the configured offsets')
    group.add_argument('--locomo-cloud', metavar='FILE', default='',
                       help='use this .npy (N, 3) cloud instead of rendering the scene')
    group.add_argument('--locomo-requests', metavar='FILE', nargs='*', default=[],
                       help='replay saved planning requests (pickles, see the module '
                            'docstring) instead of the scene: CPU time per call')


def benchmark_cloud(seed: int, objects: int, render: List[int]) -> Dict:
    """The dense capture of the pile inside the basket: {'points' (N, 3), 'object' (N,)
    bool, 'basket'}, world frame. Basket walls are removed (as the executive sends clouds);
    the visible basket floor stays (a flat support the planner must leave alone)."""
    from bin_picking.robot_driver.sim_cell import load_cell_settings, SimCell
    with SimCell(load_cell_settings(camera_profile='kinect', camera_width=render[0],
                                    camera_height=render[1])) as cell:
        cell.reset(seed, object_count=objects)
        capture = cell.capture()
        object_ids = np.array(sorted(cell.objects))
        basket = cell.basket
    points = np.asarray(capture.points, dtype=np.float64)
    local = basket.to_local(points)
    keep = (np.abs(local[:, 0]) < basket.inner_length / 2 - 0.003) \
        & (np.abs(local[:, 1]) < basket.inner_width / 2 - 0.003) & (local[:, 2] > -0.005)
    return {'points': points[keep], 'basket': basket,
            'object': np.isin(capture.point_body_ids[keep], object_ids)}


def subsample(points: np.ndarray, count: int, seed: int) -> np.ndarray:
    """A seeded uniform subsample of ``count`` points (all of them if fewer)."""
    if count >= len(points):
        return points
    rng = np.random.default_rng(seed)
    return points[np.sort(rng.choice(len(points), size=count, replace=False))]


def _time_plan(planner, points: np.ndarray, repeats: int) -> Dict:
    runs, cpu, last = [], [], None
    for _ in range(max(1, repeats)):
        started_cpu = time.process_time()
        last = planner.plan(PlanRequest(points))
        cpu.append(time.process_time() - started_cpu)
        runs.append(dict(last.stage_times, total=last.planning_time))
    stages = {key: round(float(np.median([r[key] for r in runs])), 4) for key in runs[0]}
    return {'points': int(len(points)), 'stage_s': stages,
            'cpu_s': round(float(np.median(cpu)), 4), 'stats': last.extras['stats'],
            'grasps': len(last.grasps), 'best_score': round(float(last.grasps[0].score), 4),
            'best': last.grasps[0].to_dict()}


def export_cloud(path: str, planner, points: np.ndarray) -> int:
    """Write ``points`` with this planner's normals in the C++ reference's text format."""
    from bin_picking.locomo_grasping.features import compute_features
    s = planner.settings
    features = compute_features(points, None, s.rho, s.normal_radius,
                                points.mean(axis=0) + np.asarray(s.viewpoint),
                                s.min_neighbours, s.free_space_reach, s.voxel_size)
    valid = features.valid
    with open(path, 'w') as stream:
        stream.write('x y z nx ny nz\n')
        np.savetxt(stream, np.hstack([points[valid], features.normals[valid]]), fmt='%.6f')
    return int(valid.sum())


def replay_requests(paths: List[str], repeats: int) -> Dict:
    """CPU time per planning call on saved requests (see the module docstring), per file:
    {'requests', 'cpu_median_s', 'cpu_mean_s', 'cpu_s' (per request), 'stage_cpu_s'
    (mean over requests of each stage's best single-threaded CPU time), 'collision_checked'
    and 'collision_free' (sums), 'grasps' (sum)}."""
    import pickle
    from bin_picking.hand_geometry import hand_profile
    from bin_picking.planning import make_planner, object_request
    hand = hand_profile('pg70')
    planner = make_planner('locomo', hand, time_budget=600.0)
    single = make_planner('locomo', hand, time_budget=600.0,
                          overrides={'locomo': {'threads': 1}})
    results = {}
    for path in paths:
        with open(path, 'rb') as stream:
            saved = pickle.load(stream)
        cpu, stages, checked, free, grasps = [], {}, 0, 0, 0
        for entry in saved:
            request = object_request(entry['points'], hand, entry['basket'], entry['support'],
                                     entry['viewpoint'])
            best, result = None, None
            for _ in range(max(1, repeats)):
                started = time.process_time()
                result = planner.plan(request)
                spent = time.process_time() - started
                best = spent if best is None else min(best, spent)
            cpu.append(best)
            checked += int(result.extras['stats'].get('collision_checked', 0))
            free += int(result.extras['stats'].get('collision_free', 0))
            grasps += len(result.grasps)
            split: Dict[str, float] = {}
            for _ in range(max(1, repeats)):
                spent = _stage_cpu(single, request)
                split = {key: min(value, split.get(key, value)) for key, value in spent.items()}
            for key, value in split.items():
                stages.setdefault(key, []).append(value)
        results[os.path.basename(path)] = {
            'requests': len(saved), 'cpu_median_s': round(float(np.median(cpu)), 4),
            'cpu_mean_s': round(float(np.mean(cpu)), 4),
            'cpu_s': [round(value, 4) for value in cpu],
            'stage_cpu_s': {key: round(float(np.mean(value)), 4)
                            for key, value in stages.items()},
            'collision_checked': checked, 'collision_free': free, 'grasps': grasps}
    return results


def _stage_cpu(planner, request: PlanRequest) -> Dict[str, float]:
    """CPU seconds of each stage of one single-threaded plan: the planner's stage clock
    (``time.perf_counter``) read as process time for the call."""
    import bin_picking.locomo_grasping.planner as planner_module
    clock = planner_module.time.perf_counter
    planner_module.time.perf_counter = time.process_time
    try:
        result = planner.plan(request)
    finally:
        planner_module.time.perf_counter = clock
    return dict(result.stage_times)


def run(args: argparse.Namespace) -> dict:
    """Time the planner on the fixed scene and the scaling sizes (or replay saved requests
    with ``--locomo-requests``); print; return JSON."""
    from bin_picking.locomo_grasping.planner import LocomoPlanner
    from bin_picking.locomo_grasping.settings import load_locomo_settings
    if args.locomo_requests:
        load = os.getloadavg()
        replay = replay_requests(args.locomo_requests, args.repeats)
        for name, row in replay.items():
            stages = ' '.join(f'{key} {value * 1000:.1f}'
                              for key, value in row['stage_cpu_s'].items())
            print(f'  {name}: {row["requests"]} requests, CPU per call median '
                  f'{row["cpu_median_s"]:.3f} s, mean {row["cpu_mean_s"]:.3f} s | stage CPU '
                  f'(ms, mean, 1 thread): {stages} | checked {row["collision_checked"]}, '
                  f'collision-free {row["collision_free"]}, grasps {row["grasps"]}')
        return {'requests': replay, 'load_average_1min': round(load[0], 2)}
    if args.locomo_cloud:
        dense = {'points': np.load(args.locomo_cloud)}
        dense['object'] = np.ones(len(dense['points']), dtype=bool)
    else:
        dense = benchmark_cloud(args.seed, args.locomo_objects, args.locomo_render)
    overrides = dict(num_hypotheses=args.locomo_hypotheses, time_budget=600.0)
    if args.locomo_single_depth:
        overrides.update(depth_offsets=(0.0,), finger_angles=8)
    planner = LocomoPlanner(load_locomo_settings(**overrides))
    fixed = subsample(dense['points'], args.locomo_points, args.seed)
    load = os.getloadavg()
    print(f'LoCoMo speed (depth offsets {list(planner.settings.depth_offsets)} m, '
          f'{planner.settings.finger_angles} finger angles): '
          f'{args.locomo_objects} objects, dense crop {len(dense["points"])} '
          f'points ({int(dense["object"].sum())} on objects), fixed cloud {len(fixed)} points, '
          f'{args.locomo_hypotheses} hypotheses, load average {load[0]:.2f} on '
          f'{os.cpu_count()} cores')
    planner.plan(PlanRequest(fixed))   # warm-up (imports, caches)
    result = {'scene': {'seed': args.seed, 'objects': args.locomo_objects,
                        'render_px': list(args.locomo_render),
                        'dense_points': int(len(dense['points'])),
                        'object_points_dense': int(dense['object'].sum()),
                        'fixed_points': int(len(fixed))},
              'hypotheses': args.locomo_hypotheses, 'paper': PAPER,
              'depth_offsets': list(planner.settings.depth_offsets),
              'finger_angles': planner.settings.finger_angles,
              'load_average_1min': round(load[0], 2),
              'fixed': _time_plan(planner, fixed, args.repeats), 'scaling': []}
    _print_row('fixed', result['fixed'])
    for size in args.locomo_scaling:
        if size > len(dense['points']):
            print(f'  skip {size}: the dense crop has only {len(dense["points"])} points')
            continue
        row = _time_plan(planner, subsample(dense['points'], size, args.seed), args.repeats)
        result['scaling'].append(row)
        _print_row(f'{size}', row)
    if args.locomo_export:
        count = export_cloud(args.locomo_export, planner, fixed)
        result['exported'] = {'path': args.locomo_export, 'points_with_normals': count}
        print(f'  wrote {count} points with normals to {args.locomo_export}')
    return result


def _print_row(label: str, row: Dict) -> None:
    stages = row['stage_s']
    order = ['downsample', 'features', 'pairing', 'finger_matching', 'collision', 'refine']
    parts = ' '.join(f'{k} {stages.get(k, 0.0):.3f}' for k in order)
    print(f'  {label:>8}: {row["points"]:7d} pts, total {stages["total"]:.3f} s wall '
          f'({row["cpu_s"]:.3f} s cpu) | {parts} | voxels {row["stats"].get("voxels")}, '
          f'collision-free {row["stats"].get("collision_free")}, grasps {row["grasps"]}')
