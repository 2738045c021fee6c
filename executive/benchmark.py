"""``bin-picking bench feasibility``: cost of the executive's checks on a seeded pile.

A basket with a pile of boxes sampled as an observed cloud (about 20k points, world frame);
random grasp hypotheses on the pile. Times: octree build, one collision sweep (hand boxes
at the grasp and along the 7 cm approach), a full feasibility check (with the paper's
approach/roll variations), the failure-memory query and the object count. Pure core, no ROS.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Dict, List

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.executive.failure_memory import FailureMemory
from bin_picking.executive.feasibility import CollisionScene, octree_from_points
from bin_picking.executive.scene_analysis import count_objects
from bin_picking.executive.settings import load_executive_settings
from bin_picking.grasp import finger_points_of, grasp_pose, GraspCandidate
from bin_picking.hand_geometry import hand_profile
from bin_picking.outcomes import GraspOutcome
from bin_picking.transforms import make_transform, rot_z


def pile_cloud(rng: np.random.Generator, objects: int, spacing: float = 0.0015):
    """(basket, (N, 3) points of box tops and sides, list of box centres) - world frame."""
    basket = BasketModel(make_transform(rot_z(0.2), (0.6, 0.0, 0.01)), 0.40, 0.30, 0.10, 0.01)
    clouds, centres = [], []
    for _ in range(objects):
        size = rng.uniform([0.03, 0.03, 0.03], [0.09, 0.06, 0.08])
        local = np.array([rng.uniform(-0.14, 0.14), rng.uniform(-0.09, 0.09), size[2] / 2])
        yaw = rng.uniform(0, np.pi)
        gx, gy = np.meshgrid(np.arange(-size[0] / 2, size[0] / 2, spacing),
                             np.arange(-size[1] / 2, size[1] / 2, spacing))
        top = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, size[2] / 2)])
        sx, sz = np.meshgrid(np.arange(-size[0] / 2, size[0] / 2, spacing),
                             np.arange(-size[2] / 2, size[2] / 2, spacing))
        side = np.column_stack([sx.ravel(), np.full(sx.size, -size[1] / 2), sz.ravel()])
        box = np.concatenate([top, side]) @ rot_z(yaw).T + local
        world = box @ basket.pose[:3, :3].T + basket.pose[:3, 3]
        clouds.append(world + rng.normal(0, 0.001, world.shape))
        centres.append(basket.pose[:3, :3] @ (local + [0, 0, size[2] / 2 - 0.015])
                       + basket.pose[:3, 3])
    return basket, np.concatenate(clouds), centres


def _median_time(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return float(np.median(times))


def run_benchmark(seed: int, objects: int, hypotheses: int, repeats: int) -> Dict:
    """Timings (s) of every check on one seeded scene; JSON-ready."""
    from bin_picking.executive.feasibility import feasibility_from_settings
    rng = np.random.default_rng(seed)
    settings = load_executive_settings(check_reachability=False)
    hand = hand_profile(settings.hand_profile)
    basket, points, centres = pile_cloud(rng, objects)
    grasps: List[GraspCandidate] = []
    for index in range(hypotheses):
        centre = centres[index % len(centres)] + rng.normal(0, 0.01, 3)
        angle = rng.uniform(0, np.pi)
        tilt = rng.uniform(0, 0.3)
        approach = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])
        pose = grasp_pose(centre, approach, (np.cos(angle), np.sin(angle), 0.0))
        grasps.append(GraspCandidate(pose=pose, opening_width=0.06, score=1.0, planner='bench',
                                     finger_points=finger_points_of(pose, 0.05)))
    octree_time = _median_time(lambda: octree_from_points(points, settings.octree_resolution),
                               repeats)
    scene = CollisionScene(hand, basket, points, settings.octree_resolution,
                           settings.hand_padding, settings.cloud_contact_tolerance)
    distance = settings.pre_grasp_distance
    sweeps = [scene.sweep(g.pose, 0.06, distance) for g in grasps]
    stepped = [scene.sweep(g.pose, 0.06, distance, 0.01) for g in grasps]
    sweep_time = _median_time(lambda: [scene.sweep(g.pose, 0.06, distance) for g in grasps],
                              repeats) / hypotheses
    stepped_time = _median_time(lambda: [scene.sweep(g.pose, 0.06, distance, 0.01)
                                         for g in grasps], repeats) / hypotheses
    free = [g for g, report in zip(grasps, sweeps) if not report.collides] or grasps[:1]
    free_swept_time = _median_time(lambda: [scene.sweep(g.pose, 0.06, distance)
                                            for g in free], repeats) / len(free)
    free_stepped_time = _median_time(lambda: [scene.sweep(g.pose, 0.06, distance, 0.01)
                                              for g in free], repeats) / len(free)
    check = feasibility_from_settings(settings, hand, None)

    class _Perception:
        object_points, basket = points, None

    perception = _Perception()
    perception.basket = basket
    results = [check(g, perception) for g in grasps]
    check_time = _median_time(lambda: [check(g, perception) for g in grasps],
                              repeats) / hypotheses
    memory = FailureMemory(settings.failure_radius, settings.failure_angle)
    for grasp in grasps[:50]:
        memory.remember(grasp.pose, GraspOutcome.SLIPPED, 0)
    poses = np.stack([g.pose for g in grasps])
    memory_time = _median_time(lambda: memory.blocked(poses), repeats)
    count_time = _median_time(lambda: count_objects(points, settings.cluster_voxel,
                                                    settings.cluster_min_points), repeats)
    return {
        'machine': {'cpu_count': os.cpu_count(), 'machine': platform.machine(),
                    'python': platform.python_version()},
        'scene': {'seed': seed, 'objects': objects, 'points': int(points.shape[0]),
                  'hypotheses': hypotheses, 'pre_grasp_distance': distance},
        'times_s': {'octree_build': octree_time, 'sweep_per_hypothesis': sweep_time,
                    'sweep_1cm_steps_per_hypothesis': stepped_time,
                    'sweep_per_collision_free_hypothesis': free_swept_time,
                    'sweep_1cm_steps_per_collision_free_hypothesis': free_stepped_time,
                    'check_per_hypothesis': check_time,
                    'memory_query_all_hypotheses': memory_time, 'count_objects': count_time},
        'collision_free_fraction': float(np.mean([not s.collides for s in sweeps])),
        'swept_and_stepped_agree': float(np.mean([a.collides == b.collides
                                                  for a, b in zip(sweeps, stepped)])),
        'feasible_fraction': float(np.mean([r.feasible for r in results])),
        'mean_variations_checked': float(np.mean([r.variations_checked for r in results])),
        'objects_counted': count_objects(points, settings.cluster_voxel,
                                         settings.cluster_min_points),
    }


def configure(parser: argparse.ArgumentParser, command_name: str = 'feasibility') -> None:
    """Options of ``bin-picking bench feasibility``."""
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--objects', type=int, default=7)
    parser.add_argument('--hypotheses', type=int, default=200)
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--json', metavar='FILE', help='also write the results to FILE')


def run(args: argparse.Namespace) -> int:
    """Run, print and optionally save the benchmark."""
    results = run_benchmark(args.seed, args.objects, args.hypotheses, args.repeats)
    text = json.dumps(results, indent=2)
    print(text)
    if args.json:
        with open(args.json, 'w') as stream:
            stream.write(text + '\n')
    return 0


if __name__ == '__main__':
    _parser = argparse.ArgumentParser(prog='bin_picking.executive.benchmark')
    configure(_parser)
    raise SystemExit(run(_parser.parse_args()))
