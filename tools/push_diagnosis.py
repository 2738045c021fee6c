"""Why recovery pushes are refused: every designed push of every cluster, checked.

Builds household-train basket scenes in the simulated cell (``--seeds``, 7 objects each),
perceives them as the loop does, designs the recovery pushes of every object cluster
(executive/recovery.py) and checks each one (collisions with the basket and the cloud,
the arm's motion plan); then removes the object nearest the basket centre (ground truth)
and looks again, so that the views end with the objects at the walls, where the loop
needs pushes. Prints the verdicts (counts) and the clusters without a feasible push
(nearest wall, gap m, top m above the floor). ``--set FIELD=VALUE`` overrides executive
settings (e.g. ``recovery_wall_pushes=false`` for the design before session 5).

    python tools/push_diagnosis.py --seeds 400 401 402 403
"""
from __future__ import annotations

import argparse
import collections
import time
from typing import Dict, List

import numpy as np

TRAIN_SEED_LIMIT = 9000     # household-train scene seeds lie below this (docs/objects.md)


def parse_value(text: str):
    """'true'/'false', a number or the text itself."""
    if text.lower() in ('true', 'false'):
        return text.lower() == 'true'
    try:
        return float(text) if '.' in text else int(text)
    except ValueError:
        return text


def main() -> int:
    """Command line; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', type=int, nargs='+', default=[400, 401, 402, 403])
    parser.add_argument('--views', type=int, default=5, help='views per scene (one object '
                        'removed between two)')
    parser.add_argument('--set', action='append', default=[], metavar='FIELD=VALUE')
    args = parser.parse_args()
    if any(seed >= TRAIN_SEED_LIMIT or seed < 0 for seed in args.seeds):
        parser.error(f'household-train scene seeds are 0 .. {TRAIN_SEED_LIMIT - 1}')
    from bin_picking.executive.recovery import recovery_stages
    from bin_picking.executive.settings import load_executive_settings
    from bin_picking.robot_driver.sim_cell import load_cell_settings, SimCell
    from bin_picking.sim_pipeline import SimPipeline
    overrides = dict(recovery_max_clusters=10)
    for item in args.set:
        field, _, value = item.partition('=')
        overrides[field] = parse_value(value)
    settings = load_executive_settings(**overrides)
    verdicts: collections.Counter = collections.Counter()
    views: List[Dict] = []
    check_time = 0.0
    with SimCell(load_cell_settings()) as cell:
        for seed in args.seeds:
            cell.reset(seed, object_count=7, object_set='household-train')
            pipeline = SimPipeline(cell, settings, planners={})
            stages = recovery_stages(settings, cell.hand, pipeline.feasibility(),
                                     pipeline.execute_push, pipeline.push_reachable)
            for view in range(args.views):
                perception = pipeline.perceive()
                by_cluster: Dict[tuple, List] = collections.defaultdict(list)
                started = time.perf_counter()
                for candidate in stages.design(perception, []):
                    verdict = stages.check(candidate, perception)
                    reason = f'feasible {candidate.kind}' if verdict.feasible else \
                        verdict.reason.split(' at ')[0].split(' after ')[0]
                    verdicts[reason] += 1
                    by_cluster[tuple(np.round(candidate.cluster_centroid, 3))].append(
                        (candidate, reason))
                check_time += time.perf_counter() - started
                for items in by_cluster.values():
                    first = items[0][0]
                    views.append(dict(seed=seed, view=view, wall=first.wall,
                                      gap=first.wall_gap,
                                      top=first.details['cluster_height'],
                                      feasible=any(r.startswith('feasible') for _, r in items),
                                      reasons=collections.Counter(r for _, r in items)))
                inside = [b for b in cell.objects if cell.object_in_basket(b)]
                if len(inside) <= 1:
                    break
                centre = cell.basket.pose[:2, 3]
                cell.remove_object(min(inside, key=lambda b: float(np.linalg.norm(
                    cell.object_pose(b)[:2, 3] - centre))))
                for _ in range(120):
                    cell.pb.stepSimulation(physicsClientId=cell.client)
    total = sum(verdicts.values())
    print(f'{total} push candidates checked in {check_time:.1f} s:')
    for reason, count in verdicts.most_common():
        print(f'  {count:5d}  {reason}')
    stuck = [v for v in views if not v['feasible']]
    print(f'cluster views without a feasible push: {len(stuck)} of {len(views)}')
    for v in stuck:
        print(f"  seed {v['seed']} view {v['view']}: {v['wall']} gap {v['gap']:.3f} m, top "
              f"{v['top']:.3f} m: {dict(v['reasons'])}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
