"""``bin-picking haf-dataset``: HAF training data from the simulated cell (no ROS).

Each scene seed builds a pile in the cell, captures it with the noisy camera and labels
candidate grasps from the exact scene geometry (see ``dataset``). Writes one .npz with the
observed windows (n, 14, 14, metres), labels, labeller outcomes, rolls, scene seeds and a
JSON metadata string (command line, seeds, counts, timings).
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
    seeds, hand, object_set, rolls, per_class, box_fraction, queue = job
    os.environ.setdefault('OMP_NUM_THREADS', '1')
    from bin_picking.haf_grasping.dataset import LabelRules, generate_scenes
    from bin_picking.haf_grasping.settings import load_haf_settings
    settings = load_haf_settings(hand_profile=hand)
    overrides = {'hand_profile': hand, 'object_set': object_set}

    def progress(seed, count):
        if queue is not None:
            queue.put(count)
    return generate_scenes(seeds, settings, rolls, per_class, LabelRules(), overrides, progress,
                           box_fraction)


def run(args: argparse.Namespace) -> int:
    """Generate the dataset; returns 0 on success."""
    from tqdm import tqdm
    from bin_picking.haf_grasping.dataset import LabelRules, REASONS, summarise
    if args.scenes < 1 or args.workers < 1:
        print('haf-dataset: --scenes and --workers must be at least 1', file=sys.stderr)
        return 2
    seeds = [args.seed * 100000 + k for k in range(args.scenes)]
    chunks = [seeds[k::args.workers] for k in range(args.workers)]
    started = time.perf_counter()
    bar = tqdm(total=args.scenes, unit='scene', disable=args.quiet, desc='haf-dataset')
    if args.workers == 1:
        class _Queue:
            def put(self, count):
                bar.update(1)
                bar.set_postfix(examples=count)
        parts = [_worker((seeds, args.hand, args.object_set, args.rolls_per_scene,
                          args.per_class, args.box_fraction, _Queue()))]
    else:
        manager = multiprocessing.Manager()
        queue = manager.Queue()
        with multiprocessing.get_context('spawn').Pool(args.workers) as pool:
            result = pool.map_async(_worker, [(chunk, args.hand, args.object_set,
                                               args.rolls_per_scene, args.per_class,
                                               args.box_fraction, queue)
                                              for chunk in chunks])
            done = 0
            while done < args.scenes:
                queue.get()
                done += 1
                bar.update(1)
            parts = result.get()
    bar.close()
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
