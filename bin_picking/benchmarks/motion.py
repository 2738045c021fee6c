"""``bin-picking bench motion``: motion-planning time per pick attempt on seeded scenes.

Each scene is the default basket (0.40 x 0.30 m, centre (0.6, 0) m, yaw 90 deg) on the
table with ``--objects`` random boxes (3-8 cm sides, random yaw) resting on the floor or
on each other, observed as a cloud: points on their visible surfaces every 5 mm plus
1 mm Gaussian noise, and the basket's inside as the real camera sees it. Each attempt is a
grasp on one box: top-down (or tilted by up to ``--max-tilt``) at the box's top, closing
across its narrower side with 2 cm of clearance. The planner plans transit, approach,
lift, transfer to the drop-off and return (``ArmMotionPlanner.plan_pick``), and the
benchmark reports the wall time per attempt (median, p95), per stage, the planned motion
time, and how many attempts were feasible or failed for which reason.

Targets (issue 13): median <= 0.2 s, p95 <= 1 s per attempt.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from typing import Dict, List

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.hand_geometry import OrientedBox, hand_profile
from bin_picking.transforms import make_transform, rot_x, rot_y, rot_z


def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Options of ``bench motion``."""
    parser.add_argument('--scenes', type=int, default=10, help='random scenes (default 10)')
    parser.add_argument('--objects', type=int, default=7, help='boxes per scene (default 7)')
    parser.add_argument('--grasps', type=int, default=5,
                        help='grasp attempts per scene (default 5)')
    parser.add_argument('--seed', type=int, default=0, help='first scene seed')
    parser.add_argument('--hand', choices=('pg70', 'sensorhand'), default='pg70')
    parser.add_argument('--max-tilt', type=float, default=0.35,
                        help='largest approach tilt from vertical, rad (default 0.35)')
    parser.add_argument('--no-return', action='store_true',
                        help='plan without the return segment (as the executive checks)')
    parser.add_argument('--json', metavar='FILE', help='write the results to FILE as JSON')
    parser.add_argument('--trajectory-figure', metavar='PNG',
                        help='instead: execute one pick of a cube with the arm in the '
                             'simulated cell and plot its joint positions over time')


def default_basket() -> BasketModel:
    """The driver's default basket (inner floor at z 0.01 on a table at z 0)."""
    return BasketModel(pose=make_transform(rot_z(np.pi / 2), [0.6, 0.0, 0.01]),
                       inner_length=0.40, inner_width=0.30, wall_height=0.10,
                       wall_thickness=0.01)


def _surface(box: OrientedBox, spacing: float) -> np.ndarray:
    """Points on the top and the four sides of ``box`` (its bottom is hidden)."""
    half = np.asarray(box.half_extents)
    points = []
    for axis, sign in ((2, 1), (0, -1), (0, 1), (1, -1), (1, 1)):
        others = [a for a in range(3) if a != axis]
        u = np.arange(-half[others[0]], half[others[0]] + 1e-9, spacing)
        v = np.arange(-half[others[1]], half[others[1]] + 1e-9, spacing)
        grid_u, grid_v = np.meshgrid(u, v, indexing='ij')
        face = np.zeros((grid_u.size, 3))
        face[:, others[0]], face[:, others[1]] = grid_u.ravel(), grid_v.ravel()
        face[:, axis] = sign * half[axis]
        points.append(face)
    local = np.vstack(points)
    return local @ np.asarray(box.rotation).T + np.asarray(box.centre)


def random_scene(rng: np.random.Generator, basket: BasketModel, count: int):
    """(boxes, cloud): ``count`` boxes in the basket (stacked where they overlap) and the
    observed cloud (noisy visible surfaces plus the basket floor around them)."""
    floor_z = float(basket.pose[2, 3])
    boxes: List[OrientedBox] = []
    for index in range(count):
        size = rng.uniform(0.03, 0.08, 3)
        x = rng.uniform(-basket.inner_length / 2 + 0.05, basket.inner_length / 2 - 0.05)
        y = rng.uniform(-basket.inner_width / 2 + 0.05, basket.inner_width / 2 - 0.05)
        centre_xy = (basket.pose[:3, :3] @ np.array([x, y, 0.0]) + basket.pose[:3, 3])[:2]
        base = floor_z
        for other in boxes:       # stack on a box underneath (axis-aligned overlap test)
            if np.all(np.abs(np.asarray(other.centre[:2]) - centre_xy)
                      < (np.asarray(other.half_extents[:2]) + size[:2] / 2) * 0.7):
                base = max(base, other.centre[2] + other.half_extents[2])
        rotation = rot_z(rng.uniform(-np.pi, np.pi))
        boxes.append(OrientedBox(f'box{index}', (centre_xy[0], centre_xy[1],
                                                 base + size[2] / 2), tuple(size / 2),
                                 tuple(map(tuple, rotation))))
    cloud = [_surface(box, 0.005) for box in boxes]
    u = np.arange(-basket.inner_length / 2, basket.inner_length / 2, 0.01)
    v = np.arange(-basket.inner_width / 2, basket.inner_width / 2, 0.01)
    grid_u, grid_v = np.meshgrid(u, v, indexing='ij')
    floor = np.column_stack([grid_u.ravel(), grid_v.ravel(), np.zeros(grid_u.size)])
    cloud.append(floor @ basket.pose[:3, :3].T + basket.pose[:3, 3])
    points = np.vstack(cloud)
    points += rng.normal(0.0, 0.001, points.shape)
    keep = np.ones(len(points), bool)
    for box in boxes:      # points hidden inside another box are not seen
        keep &= ~box.contains(points, -0.002)
    return boxes, points[keep]


def grasp_on(box: OrientedBox, rng: np.random.Generator, max_tilt: float, hand):
    """A grasp on ``box``'s top: TCP 1.5 cm below the top, closing across the narrower
    horizontal side, approach tilted by up to ``max_tilt`` rad; (pose, opening m)."""
    half = np.asarray(box.half_extents)
    rotation = np.asarray(box.rotation)
    across = 0 if half[0] < half[1] else 1
    yaw = float(np.arctan2(rotation[1, across], rotation[0, across])) - np.pi / 2
    tilt = rng.uniform(-max_tilt, max_tilt)
    frame = rot_z(yaw) @ rot_y(tilt) @ rot_x(np.pi)       # closing (+y) across the box
    depth = min(0.015, half[2])
    centre = np.asarray(box.centre) + [0.0, 0.0, half[2] - depth]
    opening = float(min(2 * half[across] + 0.02, hand.max_opening))
    return make_transform(frame, centre), opening


def trajectory_figure(path: str, seed: int = 0) -> dict:
    """Execute one pick of a 5 cm cube in the simulated cell (arm, pg70) and plot the
    recorded joint positions over simulated time with the segments shaded; returns the
    outcome's motion times."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from bin_picking.robot_driver.sim_cell import SimCell, load_cell_settings
    with SimCell(load_cell_settings(floating_hand=False)) as cell:
        cell.reset(seed=seed, object_count=1, object_set='cube')
        floor = cell.basket.pose
        pose = make_transform(floor[:3, :3] @ rot_z(0.3), floor[:3, 3] + floor[:3, 2] * 0.0251)
        cell.set_object_pose('cube_small', pose)
        grasp = make_transform(rot_z(0.3 + np.pi / 2) @ rot_y(np.pi), pose[:3, 3])
        outcome = cell.execute_grasp(grasp, 0.068)
    executed = outcome.executed
    times = np.asarray(executed.times)
    positions = np.degrees(np.asarray(executed.positions))
    figure, axis = plt.subplots(figsize=(10, 4.5))
    colours = {'transit': '#dde8f5', 'approach': '#f7e3cf', 'lift': '#e0f0dc',
               'transfer': '#efdcef', 'retreat': '#f0f0d8', 'return': '#e8e8e8'}
    for name, start, end in executed.segments:
        axis.axvspan(start, end, color=colours.get(name, '#f4f4f4'), zorder=0)
        axis.text((start + end) / 2, 1.0, name, transform=axis.get_xaxis_transform(),
                  ha='center', va='bottom', fontsize=8)
    for joint in range(positions.shape[1]):
        axis.plot(times, positions[:, joint], label=executed.joint_names[joint], lw=1.4)
    axis.set_xlabel('simulated time since the start of the attempt, s')
    axis.set_ylabel('joint position, deg')
    axis.set_title(f'one pick with planned motion: {outcome.outcome} '
                   f'({outcome.simulated_time:.1f} s simulated, motion planning '
                   f'{outcome.motion_times.get("plan", 0.0):.2f} s wall)', fontsize=10,
                   pad=16)
    axis.legend(fontsize=7, ncol=7, loc='lower center', bbox_to_anchor=(0.5, -0.32))
    axis.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return dict(outcome=str(outcome.outcome), motion_times=outcome.motion_times,
                simulated_time=outcome.simulated_time, samples=len(times))


def run(args: argparse.Namespace) -> int:
    """Plan every attempt, print a summary, optionally write JSON."""
    if args.trajectory_figure:
        result = trajectory_figure(args.trajectory_figure, args.seed)
        print(f'wrote {args.trajectory_figure}: {result}')
        return 0
    from bin_picking.motion_planning import (ArmMotionPlanner, MotionSettings, MotionWorld,
                                             table_slab)
    hand = hand_profile(args.hand)
    started = time.perf_counter()
    planner = ArmMotionPlanner(hand, MotionSettings(seed=args.seed))
    load_time = time.perf_counter() - started
    basket = default_basket()
    rows: List[Dict] = []
    world_times = []
    for scene in range(args.scenes):
        rng = np.random.default_rng(args.seed + scene)
        boxes, points = random_scene(rng, basket, args.objects)
        clock = time.perf_counter()
        planner.set_world(MotionWorld(basket=basket, table=table_slab(0.0), points=points))
        world_times.append(time.perf_counter() - clock)
        for attempt in range(args.grasps):
            box = boxes[int(rng.integers(len(boxes)))]
            pose, opening = grasp_on(box, rng, args.max_tilt, hand)
            clock = time.perf_counter()
            cpu = time.process_time()
            plan = planner.plan_pick(pose, opening, 0.07, 0.2, with_return=not args.no_return)
            rows.append({'scene': scene, 'attempt': attempt, 'feasible': plan.feasible,
                         'failure': plan.failure.value, 'reason': plan.reason,
                         'wall': time.perf_counter() - clock,
                         'cpu': time.process_time() - cpu,
                         'stages': plan.stage_times, 'motion_time': plan.motion_time,
                         'points': int(len(points))})
    walls = np.array([row['wall'] for row in rows])
    cpus = np.array([row['cpu'] for row in rows])
    failures: Dict[str, int] = {}
    for row in rows:
        key = row['failure'] or 'planned'
        failures[key] = failures.get(key, 0) + 1
    stages = sorted({name for row in rows for name in row['stages']})
    stage_medians = {name: float(np.median([row['stages'].get(name, 0.0) for row in rows]))
                     for name in stages}
    motion = [row['motion_time'] for row in rows if row['feasible']]
    summary = {
        'attempts': len(rows), 'outcomes': failures,
        'planning_wall_median': float(np.median(walls)),
        'planning_wall_p95': float(np.percentile(walls, 95)),
        'planning_cpu_median': float(np.median(cpus)),
        'planning_cpu_p95': float(np.percentile(cpus, 95)),
        'stage_wall_medians': stage_medians,
        'motion_time_median': float(np.median(motion)) if motion else 0.0,
        'planner_load_time': load_time, 'world_update_median': float(np.median(world_times)),
        'load_average': list(os.getloadavg()),
    }
    print(f'motion planning, {len(rows)} attempts over {args.scenes} scenes '
          f'({args.objects} boxes, cloud median {int(np.median([r["points"] for r in rows]))} '
          f'points), load average {summary["load_average"][0]:.1f}')
    print(f'  outcomes: {failures}')
    print(f'  planning time per attempt: median {summary["planning_wall_median"]:.3f} s, '
          f'p95 {summary["planning_wall_p95"]:.3f} s wall; CPU median '
          f'{summary["planning_cpu_median"]:.3f} s, p95 {summary["planning_cpu_p95"]:.3f} s '
          '(targets: median <= 0.2 s, p95 <= 1 s)')
    print('  stage medians (s): ' + ', '.join(f'{k} {v:.3f}' for k, v in stage_medians.items()))
    print(f'  planned motion per feasible attempt: median {summary["motion_time_median"]:.2f} '
          f's; planner load {load_time:.2f} s, world update median '
          f'{summary["world_update_median"] * 1000:.0f} ms')
    if args.json:
        with open(args.json, 'w') as stream:
            json.dump({'summary': summary, 'attempts': rows}, stream, indent=2)
        print(f'wrote {args.json}')
    return 0
