"""``bin-picking bench cell``: wall times of the simulated cell on this machine.

Measures, over seeded scenes: ``reset`` with N objects dropped and settled, one ``capture``
(primary camera, noise model on), grasp executions with the arm (or the floating hand) and
single-object trials with the floating hand. Grasps come from a ground-truth oracle (the
capture's per-point body ids): top-down grasps on the objects whose hand boxes hold no
cloud point. It is an instrument for timing the cell and checking its physics, not a
planner. Prints a summary and writes JSON with ``--json``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections import Counter
from typing import Dict, List, Optional, Tuple

import numpy as np

from bin_picking.hand_geometry import HandGeometry
from bin_picking.transforms import make_transform, rot_y, rot_z


def oracle_top_down_grasps(capture, state, hand: HandGeometry, rolls: int = 8,
                           margin: float = 0.002) -> List[Tuple[float, np.ndarray, float, str]]:
    """Collision-free top-down grasps from ground truth, highest object first.

    For each object still in the basket: its cloud points (by body id); for ``rolls`` closing
    directions, the pads just outside the object's extent, the fingertips 5 cm below its
    top (not below its bottom); kept when no cloud point lies within ``margin`` m of the
    palm or finger boxes. Returns (top height m, 4x4 world_T_grasp, opening m, name).
    """
    found = []
    points = capture.points
    for truth in state.objects:
        if not truth.in_basket:
            continue
        own = points[capture.point_body_ids == truth.body_id]
        if len(own) < 50:
            continue
        top, bottom = np.percentile(own[:, 2], 97), np.percentile(own[:, 2], 1)
        tcp_z = max(bottom + 0.006, top - 0.05) + hand.pad_length / 2.0
        nearby = points[np.abs(points[:, :2] - own[:, :2].mean(axis=0)).max(axis=1) < 0.15]
        for k in range(rolls):
            angle = np.pi * k / rolls
            closing = np.array([np.cos(angle), np.sin(angle), 0.0])
            approach = np.array([0.0, 0.0, -1.0])
            across = np.cross(closing, approach)
            along_closing = own[:, :2] @ closing[:2]
            along_across = own[:, :2] @ across[:2]
            extent = float(np.ptp(along_closing))
            if extent > hand.max_opening - 0.01:
                continue
            width = min(extent + 0.02, hand.max_opening)
            centre = (along_closing.max() + along_closing.min()) / 2.0 * closing[:2] \
                + (along_across.max() + along_across.min()) / 2.0 * across[:2]
            pose = make_transform(np.column_stack([across, closing, approach]),
                                  [centre[0], centre[1], tcp_z])
            if any(box.transformed(pose).contains(nearby, margin).any()
                   for box in hand.collision_boxes(width)):
                continue
            found.append((float(top), pose, width, truth.name))
            break
    found.sort(key=lambda item: -item[0])
    return found


def _stats(values: List[float]) -> Dict[str, float]:
    if not values:
        return {'count': 0}
    values = np.asarray(values, dtype=float)
    return {'count': int(len(values)), 'median': float(np.median(values)),
            'p90': float(np.percentile(values, 90)), 'min': float(values.min()),
            'max': float(values.max())}


def _machine() -> dict:
    return {'cpu_count': os.cpu_count(), 'machine': platform.machine(),
            'python': sys.version.split()[0],
            'load_average': list(os.getloadavg()) if hasattr(os, 'getloadavg') else None}


def bench_pile(cell, scenes: int, seed: int, objects: int, grasps_per_scene: int,
               captures_per_scene: int) -> dict:
    """Reset, capture and oracle-grasp timings over ``scenes`` seeded piles."""
    reset_times, capture_times, grasp_times, settle_steps = [], [], [], []
    outcome_times: Dict[str, List[float]] = {}
    outcomes: Counter = Counter()
    no_grasp_scenes = 0
    for scene in range(scenes):
        started = time.perf_counter()
        cell.reset(seed=seed + scene, object_count=objects)
        reset_times.append(time.perf_counter() - started)
        settle_steps.append(cell.last_settle_steps)
        for _ in range(captures_per_scene):
            started = time.perf_counter()
            capture = cell.capture()
            capture_times.append(time.perf_counter() - started)
        for _ in range(grasps_per_scene):
            capture = cell.capture()
            grasps = oracle_top_down_grasps(capture, cell.scene_state(), cell.hand)
            if not grasps:
                no_grasp_scenes += 1
                break
            _, pose, width, _ = grasps[0]
            result = cell.execute_grasp(pose, width)
            grasp_times.append(result.duration)
            outcomes[result.outcome] += 1
            outcome_times.setdefault(result.outcome, []).append(result.duration)
    return {'reset_s': _stats(reset_times), 'settle_steps': _stats(settle_steps),
            'capture_s': _stats(capture_times), 'grasp_s': _stats(grasp_times),
            'grasp_s_by_outcome': {k: _stats(v) for k, v in sorted(outcome_times.items())},
            'outcomes': dict(outcomes), 'scenes_without_oracle_grasp': no_grasp_scenes}


def bench_single_object(cell, trials: int, seed: int) -> dict:
    """Floating-hand (or arm) trials on one 5 cm cube at random places in the basket."""
    rng = np.random.default_rng(seed)
    times, simulated, outcomes = [], [], Counter()
    for trial in range(trials):
        cell.reset(seed=seed + trial, object_count=1, object_set='cube')
        basket = cell.basket
        local = [rng.uniform(-0.1, 0.1), rng.uniform(-0.07, 0.07), 0.0251]
        yaw = rng.uniform(-np.pi / 2, np.pi / 2)
        rotation = basket.pose[:3, :3] @ rot_z(yaw)
        centre = basket.pose[:3, :3] @ local + basket.pose[:3, 3]
        cell.set_object_pose('cube_small', make_transform(rotation, centre))
        cube = cell.object_pose(cell.body_of('cube_small'))
        grasp = make_transform(rotation @ rot_y(np.pi), cube[:3, 3])
        result = cell.execute_grasp(grasp, cell.hand.max_opening)
        times.append(result.duration)
        simulated.append(result.simulated_time)
        outcomes[result.outcome] += 1
    return {'grasp_s': _stats(times), 'simulated_s': _stats(simulated),
            'outcomes': dict(outcomes)}


def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Options of ``bin-picking bench cell``."""
    parser.add_argument('--scenes', type=int, default=10, help='seeded piles (default 10)')
    parser.add_argument('--seed', type=int, default=0, help='first scene seed')
    parser.add_argument('--objects', type=int, default=7, help='objects per pile (default 7)')
    parser.add_argument('--grasps', type=int, default=3, help='oracle grasps per pile')
    parser.add_argument('--captures', type=int, default=2, help='timed captures per pile')
    parser.add_argument('--single-trials', type=int, default=10,
                        help='floating-hand single-cube trials (0 = skip)')
    parser.add_argument('--floating', action='store_true',
                        help='pile grasps with the floating hand instead of the arm')
    parser.add_argument('--hand', choices=['pg70', 'sensorhand'], default=None,
                        help='hand profile (default: config/robot_driver.yaml)')
    parser.add_argument('--camera', choices=['kinect', 'ensenso'], default=None,
                        help='camera profile (default: config/robot_driver.yaml)')
    parser.add_argument('--json', metavar='FILE', help='write the results as JSON')


def run(args: argparse.Namespace) -> int:
    """Run the cell benchmark; print a summary, optionally write JSON."""
    from bin_picking.robot_driver.sim_cell import SimCell, load_cell_settings
    overrides = {}
    if args.hand:
        overrides['hand_profile'] = args.hand
    if args.camera:
        overrides['camera_profile'] = args.camera
    results: dict = {'benchmark': 'cell', 'machine': _machine(),
                     'options': {k: v for k, v in vars(args).items()
                                 if not k.startswith('_') and k != 'command_name'}}
    started = time.perf_counter()
    with SimCell(load_cell_settings(floating_hand=args.floating, **overrides)) as cell:
        results['pile'] = bench_pile(cell, args.scenes, args.seed, args.objects, args.grasps,
                                     args.captures)
        results['pile']['mode'] = 'floating_hand' if args.floating else 'arm'
        results['hand'] = cell.hand.name
        results['renderer'] = 'egl' if cell.renderer == cell.pb.ER_BULLET_HARDWARE_OPENGL \
            else 'tiny'
    if args.single_trials > 0:
        with SimCell(load_cell_settings(floating_hand=True, **overrides)) as cell:
            results['single_object_floating'] = bench_single_object(cell, args.single_trials,
                                                                    args.seed)
    results['total_s'] = time.perf_counter() - started
    _print_summary(results)
    if args.json:
        with open(args.json, 'w') as stream:
            json.dump(results, stream, indent=2)
        print(f'wrote {args.json}')
    return 0


def _print_summary(results: dict, stream=None) -> None:
    stream = stream or sys.stdout
    pile = results['pile']

    def line(label: str, stats: Optional[dict]) -> None:
        if not stats or not stats.get('count'):
            print(f'{label:34s} (none)', file=stream)
            return
        print(f'{label:34s} median {stats["median"]:.3f} s  p90 {stats["p90"]:.3f} s  '
              f'(n={stats["count"]})', file=stream)

    print(f'cell benchmark: {results["hand"]} hand, {pile["mode"]}, renderer '
          f'{results["renderer"]}, {results["machine"]["cpu_count"]} cores', file=stream)
    line(f'reset ({results["options"]["objects"]} objects, settled)', pile['reset_s'])
    line('capture (primary camera, noise)', pile['capture_s'])
    line(f'grasp execution ({pile["mode"]})', pile['grasp_s'])
    for outcome, stats in pile['grasp_s_by_outcome'].items():
        line(f'  {outcome}', stats)
    print(f'outcomes: {pile["outcomes"]}', file=stream)
    single = results.get('single_object_floating')
    if single:
        line('single cube, floating hand', single['grasp_s'])
        print(f'single cube outcomes: {single["outcomes"]}', file=stream)
