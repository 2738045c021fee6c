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
    top (not below the basket floor, which is read from ground truth); kept when no cloud
    point lies within ``margin`` m of the palm or finger boxes. Returns (top height m,
    4x4 world_T_grasp, opening m, name) tuples.
    """
    found = []
    points = capture.points
    support = float(state.basket.pose[2, 3]) if state.basket is not None else float(
        np.percentile(points[:, 2], 5))
    for truth in state.objects:
        if not truth.in_basket:
            continue
        own = points[capture.point_body_ids == truth.body_id]
        if len(own) < 50:
            continue
        top = np.percentile(own[:, 2], 97)
        nearby = points[np.abs(points[:, :2] - own[:, :2].mean(axis=0)).max(axis=1) < 0.15]
        candidate = _free_grasp(own, nearby, top, support, hand, rolls, margin)
        if candidate is not None:
            found.append((float(top), candidate[0], candidate[1], truth.name))
    found.sort(key=lambda item: -item[0])
    return found


def _free_grasp(own: np.ndarray, nearby: np.ndarray, top: float, support: float,
                hand: HandGeometry, rolls: int, margin: float
                ) -> Optional[Tuple[np.ndarray, float]]:
    """The first (deepest, then roll by roll) top-down grasp on ``own`` points whose hand
    boxes hold none of the ``nearby`` points: (4x4 pose, opening) or None."""
    for depth in (0.05, 0.035, 0.02):
        tcp_z = max(support + 0.006, top - depth) + hand.pad_length / 2.0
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
            if not any(box.transformed(pose).contains(nearby, margin).any()
                       for box in hand.collision_boxes(width)):
                return pose, width
    return None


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


def naive_top_down_grasp(capture, state, hand: HandGeometry
                         ) -> Optional[Tuple[float, np.ndarray, float, str]]:
    """A top-down grasp at the centre of the highest object still in the basket, closing
    along world y with the full stroke (used when the oracle finds nothing)."""
    best = None
    for truth in state.objects:
        own = capture.points[capture.point_body_ids == truth.body_id]
        if truth.in_basket and len(own) >= 20:
            top = float(np.percentile(own[:, 2], 97))
            if best is None or top > best[0]:
                centre = own[:, :2].mean(axis=0)
                pose = make_transform(rot_y(np.pi), [centre[0], centre[1], top - 0.02])
                best = (top, pose, hand.max_opening, truth.name)
    return best


class _Timer:
    """Wall and CPU (all threads of this process) seconds of a block."""

    def __enter__(self) -> '_Timer':
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu


def bench_pile(cell, scenes: int, seed: int, objects: int, grasps_per_scene: int,
               captures_per_scene: int) -> dict:
    """Reset, capture and grasp timings (wall and CPU) over ``scenes`` seeded piles."""
    times: Dict[str, List[float]] = {k: [] for k in (
        'reset', 'reset_cpu', 'capture', 'capture_cpu', 'grasp', 'grasp_cpu')}
    settle_steps: List[int] = []
    outcome_times: Dict[str, List[float]] = {}
    outcome_cpu: Dict[str, List[float]] = {}
    outcomes: Counter = Counter()
    naive_grasps = 0
    for scene in range(scenes):
        with _Timer() as timer:
            cell.reset(seed=seed + scene, object_count=objects)
        times['reset'].append(timer.wall)
        times['reset_cpu'].append(timer.cpu)
        settle_steps.append(cell.last_settle_steps)
        for _ in range(captures_per_scene):
            with _Timer() as timer:
                capture = cell.capture()
            times['capture'].append(timer.wall)
            times['capture_cpu'].append(timer.cpu)
        for _ in range(grasps_per_scene):
            capture = cell.capture()
            state = cell.scene_state()
            grasps = oracle_top_down_grasps(capture, state, cell.hand)
            if not grasps:
                naive = naive_top_down_grasp(capture, state, cell.hand)
                if naive is None:
                    break
                grasps = [naive]
                naive_grasps += 1
            _, pose, width, _ = grasps[0]
            with _Timer() as timer:
                result = cell.execute_grasp(pose, width)
            times['grasp'].append(timer.wall)
            times['grasp_cpu'].append(timer.cpu)
            outcomes[result.outcome] += 1
            outcome_times.setdefault(result.outcome, []).append(timer.wall)
            outcome_cpu.setdefault(result.outcome, []).append(timer.cpu)
    return {'reset_s': _stats(times['reset']), 'reset_cpu_s': _stats(times['reset_cpu']),
            'settle_steps': _stats(settle_steps),
            'capture_s': _stats(times['capture']),
            'capture_cpu_s': _stats(times['capture_cpu']),
            'grasp_s': _stats(times['grasp']), 'grasp_cpu_s': _stats(times['grasp_cpu']),
            'grasp_s_by_outcome': {k: _stats(v) for k, v in sorted(outcome_times.items())},
            'grasp_cpu_s_by_outcome': {k: _stats(v) for k, v in sorted(outcome_cpu.items())},
            'outcomes': dict(outcomes), 'naive_grasps': naive_grasps}


def bench_single_object(cell, trials: int, seed: int) -> dict:
    """Floating-hand (or arm) trials on one 5 cm cube at random places in the basket."""
    rng = np.random.default_rng(seed)
    times, cpu, simulated, outcomes = [], [], [], Counter()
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
        with _Timer() as timer:
            result = cell.execute_grasp(grasp, cell.hand.max_opening)
        times.append(timer.wall)
        cpu.append(timer.cpu)
        simulated.append(result.simulated_time)
        outcomes[result.outcome] += 1
    return {'grasp_s': _stats(times), 'grasp_cpu_s': _stats(cpu),
            'simulated_s': _stats(simulated),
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
        results['renderer'] = cell.renderer_name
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

    def line(label: str, stats: Optional[dict], cpu: Optional[dict] = None) -> None:
        if not stats or not stats.get('count'):
            print(f'{label:34s} (none)', file=stream)
            return
        text = f'{label:34s} median {stats["median"]:.3f} s  p90 {stats["p90"]:.3f} s'
        if cpu and cpu.get('count'):
            text += f'  (CPU median {cpu["median"]:.3f} s)'
        print(text + f'  n={stats["count"]}', file=stream)

    load = results['machine'].get('load_average')
    print(f'cell benchmark: {results["hand"]} hand, {pile["mode"]}, renderer '
          f'{results["renderer"]}, {results["machine"]["cpu_count"]} cores, load average at '
          f'the start {load[0] if load else float("nan"):.1f}', file=stream)
    line(f'reset ({results["options"]["objects"]} objects, settled)', pile['reset_s'],
         pile['reset_cpu_s'])
    line('capture (primary camera, noise)', pile['capture_s'], pile['capture_cpu_s'])
    line(f'grasp execution ({pile["mode"]})', pile['grasp_s'], pile['grasp_cpu_s'])
    for outcome, stats in pile['grasp_s_by_outcome'].items():
        line(f'  {outcome}', stats, pile['grasp_cpu_s_by_outcome'][outcome])
    print(f'outcomes: {pile["outcomes"]} ({pile["naive_grasps"]} naive grasps where the '
          f'oracle found none)', file=stream)
    single = results.get('single_object_floating')
    if single:
        line('single cube, floating hand', single['grasp_s'], single['grasp_cpu_s'])
        print(f'single cube outcomes: {single["outcomes"]}', file=stream)
