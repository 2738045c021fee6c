"""``bin-picking haf-dataset``: HAF training data from the simulated cell (no ROS).

Each scene seed builds a pile in the cell and captures it with the noisy camera. Candidate
grasps are labelled either from the exact scene geometry (``--labels geometric``, see
``dataset``) or by executing them in the cell (``--labels executed``, see
``dataset_executed``: lift and hold as the benchmarks judge, geometric pre-labels only for
certain empty grasps and collisions). Writes one .npz with the observed windows (n, 14, 14,
metres), labels, outcomes ('reasons', names in the metadata), rolls, scene seeds, for
executed labels the label source of every example, and a JSON metadata string (command
line, seeds, counts, timings).
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time

import numpy as np


def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Options of ``bin-picking haf-dataset``."""
    parser.add_argument('--output', required=True, help='the .npz file to write')
    parser.add_argument('--scenes', type=int, default=300, help='number of scenes (piles)')
    parser.add_argument('--seed', type=int, default=1, help='scene seeds are seed * 100000 + k')
    parser.add_argument('--first-seed', type=int, default=-1,
                        help='scene seeds are first_seed + k instead (household-train: keep '
                             'them below 9000, docs/objects.md)')
    parser.add_argument('--labels', choices=('geometric', 'executed'), default='geometric',
                        help='geometric: exact-geometry rules; executed: grasp trials in the '
                             'cell (floating hand, lift and hold)')
    parser.add_argument('--trials-per-roll', type=int, default=6,
                        help='executed labels: trials per scene and roll at most')
    parser.add_argument('--geometric-per-roll', type=int, default=4,
                        help='executed labels: certain geometric negatives kept per scene and '
                             'roll at most')
    parser.add_argument('--refused-per-roll', type=int, default=8,
                        help='executed labels: classified vertices whose pose the planner '
                             'refuses (its point check), kept per scene and roll as '
                             'negatives at most')
    parser.add_argument('--max-objects', type=int, default=6,
                        help='executed labels: objects per scene drawn from 1..max')
    parser.add_argument('--workers', type=int, default=1, help='processes (one cell each)')
    parser.add_argument('--rolls-per-scene', type=int, default=3,
                        help='hand rolls labelled per scene (of the planner\'s roll_count)')
    parser.add_argument('--per-class', type=int, default=8,
                        help='positives and negatives kept per scene and roll at most')
    parser.add_argument('--hand', default='sensorhand', choices=('sensorhand', 'pg70'),
                        help='hand whose geometry labels the grasps')
    parser.add_argument('--object-set', default='default', help='object set of the cell')
    parser.add_argument('--box-fraction', type=float, default=0.0,
                        help='fraction of scenes with 1-3 static boxes beside a small pile')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')


def _worker(job):
    seeds, args, queue = job
    os.environ.setdefault('OMP_NUM_THREADS', '1')
    from bin_picking.haf_grasping.settings import load_haf_settings
    settings = load_haf_settings(hand_profile=args.hand)
    overrides = {'hand_profile': args.hand, 'object_set': args.object_set}

    def progress(seed, count):
        if queue is not None:
            queue.put(count)
    if args.labels == 'executed':
        from bin_picking.haf_grasping.dataset_executed import generate_executed
        return generate_executed(seeds, settings, args.rolls_per_scene, _trial_rules(args),
                                 overrides, (1, args.max_objects), progress)
    from bin_picking.haf_grasping.dataset import LabelRules, generate_scenes
    return generate_scenes(seeds, settings, args.rolls_per_scene, args.per_class, LabelRules(),
                           overrides, progress, args.box_fraction)


def _trial_rules(args: argparse.Namespace):
    from bin_picking.haf_grasping.dataset_executed import TrialRules
    return TrialRules(trials_per_roll=args.trials_per_roll,
                      geometric_per_roll=args.geometric_per_roll,
                      refused_per_roll=args.refused_per_roll)


def run(args: argparse.Namespace) -> int:
    """Generate the dataset; returns 0 on success."""
    from tqdm import tqdm
    from bin_picking.haf_grasping.dataset import LabelRules, REASONS, summarise
    if args.scenes < 1 or args.workers < 1:
        print('haf-dataset: --scenes and --workers must be at least 1', file=sys.stderr)
        return 2
    if args.labels == 'executed' and (args.trials_per_roll < 0 or args.geometric_per_roll < 0
                                      or args.refused_per_roll < 0 or args.max_objects < 1):
        print('haf-dataset: --trials-per-roll, --geometric-per-roll and --refused-per-roll '
              'must not be negative, '
              '--max-objects at least 1', file=sys.stderr)
        return 2
    if args.first_seed >= 0:
        seeds = [args.first_seed + k for k in range(args.scenes)]
    else:
        seeds = [args.seed * 100000 + k for k in range(args.scenes)]
    chunks = [seeds[k::args.workers] for k in range(args.workers)]
    started = time.perf_counter()
    bar = tqdm(total=args.scenes, unit='scene', disable=args.quiet, desc='haf-dataset')
    if args.workers == 1:
        class _Queue:
            def put(self, count):
                bar.update(1)
                bar.set_postfix(examples=count)
        parts = [_worker((seeds, args, _Queue()))]
    else:
        manager = multiprocessing.Manager()
        queue = manager.Queue()
        with multiprocessing.get_context('spawn').Pool(args.workers) as pool:
            result = pool.map_async(_worker, [(chunk, args, queue) for chunk in chunks])
            done = 0
            while done < args.scenes:
                queue.get()
                done += 1
                bar.update(1)
            parts = result.get()
    bar.close()
    if args.labels == 'executed':
        return _write_executed(args, seeds, parts, started)
    data = {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}
    order = np.argsort(data['scenes'], kind='stable')
    for key in ('windows', 'labels', 'reasons', 'rolls', 'stable', 'scenes'):
        data[key] = data[key][order]
    metadata = {
        'command': 'bin-picking haf-dataset ' + ' '.join(sys.argv[2:]) if len(sys.argv) > 2
        else 'bin-picking haf-dataset',
        'seed': args.seed, 'scenes': args.scenes, 'scene_seeds': [seeds[0], seeds[-1]],
        'hand': args.hand, 'object_set': args.object_set,
        'rolls_per_scene': args.rolls_per_scene, 'per_class': args.per_class,
        'box_fraction': args.box_fraction,
        'label_rules': LabelRules().__dict__, 'reasons': list(REASONS),
        'counts': summarise(data['labels'], data['reasons']),
        'stable_fraction': float(np.mean(data['stable'])),
        'wall_seconds': round(time.perf_counter() - started, 1),
        'median_scene_seconds': float(np.median(data['scene_seconds'])),
        'workers': args.workers,
    }
    np.savez_compressed(args.output, windows=data['windows'], labels=data['labels'],
                        reasons=data['reasons'], rolls=data['rolls'], scenes=data['scenes'],
                        stable=data['stable'],
                        metadata=np.array(json.dumps(metadata)))
    print(json.dumps(metadata, indent=1))
    print(f'wrote {args.output}')
    return 0


def _write_executed(args: argparse.Namespace, seeds, parts, started: float) -> int:
    """Write an executed-label dataset (see the module docstring)."""
    from bin_picking.haf_grasping.dataset_executed import OUTCOMES, SOURCES
    from bin_picking.haf_grasping.dataset_executed import summarise_executed, trial_rules_dict
    keys = ('windows', 'labels', 'outcomes', 'sources', 'rolls', 'scenes')
    data = {key: np.concatenate([part[key] for part in parts]) for key in keys}
    order = np.argsort(data['scenes'], kind='stable')
    data = {key: value[order] for key, value in data.items()}
    trial_seconds = np.concatenate([part['trial_seconds'] for part in parts])
    scene_seconds = np.concatenate([part['scene_seconds'] for part in parts])
    metadata = {
        'command': 'bin-picking haf-dataset ' + ' '.join(sys.argv[2:]) if len(sys.argv) > 2
        else 'bin-picking haf-dataset',
        'labels': 'executed', 'seed': args.seed, 'first_seed': args.first_seed,
        'scenes': args.scenes, 'scene_seeds': [seeds[0], seeds[-1]], 'hand': args.hand,
        'object_set': args.object_set, 'rolls_per_scene': args.rolls_per_scene,
        'max_objects': args.max_objects, 'trial_rules': trial_rules_dict(_trial_rules(args)),
        'reasons': list(OUTCOMES), 'sources': list(SOURCES),
        'counts': summarise_executed(data['labels'], data['outcomes'], data['sources']),
        'trials': int(len(trial_seconds)),
        'median_trial_seconds': float(np.median(trial_seconds)) if len(trial_seconds) else 0.0,
        'median_scene_seconds': float(np.median(scene_seconds)),
        'wall_seconds': round(time.perf_counter() - started, 1),
        'workers': args.workers, 'load_average': list(os.getloadavg()),
    }
    np.savez_compressed(args.output, windows=data['windows'], labels=data['labels'],
                        reasons=data['outcomes'], sources=data['sources'],
                        rolls=data['rolls'], scenes=data['scenes'],
                        metadata=np.array(json.dumps(metadata)))
    print(json.dumps(metadata, indent=1))
    print(f'wrote {args.output}')
    return 0
