"""``bin-picking haf-score``: balanced accuracy of a HAF model on labelled datasets.

Reads one or more .npz datasets written by ``bin-picking haf-dataset`` (executed or
geometric labels), keeps the windows the planner would classify (the geometric prefilter
``HafGeometry.feasible_windows``, as ``haf-train`` does; executed datasets hold only
those), evaluates the model's decision function as the planner does (float32) and prints
one JSON object: balanced accuracy, true-positive and true-negative rates, counts, and the
accuracy per label source and per outcome. No ROS, no simulation.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import List

import numpy as np


def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Options of ``bin-picking haf-score``."""
    parser.add_argument('--model', default='',
                        help='HAF model .npz (default: the model shipped in the package)')
    parser.add_argument('--dataset', required=True, nargs='+',
                        help='.npz file(s) written by haf-dataset')
    parser.add_argument('--hand', default='',
                        help='hand of the prefilter (default: the first dataset\'s hand)')
    parser.add_argument('--all-candidates', action='store_true',
                        help='also score windows the planner never classifies')
    parser.add_argument('--json', default='', help='also write the result to this file')


def load_datasets(paths: List[str]) -> dict:
    """Concatenated windows, labels, reasons (outcome index), sources (-1 = geometric
    dataset), scenes, and the per-file metadata (list) of haf-dataset files."""
    columns = {k: [] for k in ('windows', 'labels', 'reasons', 'sources', 'scenes')}
    metadata, names = [], None
    for path in paths:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data['metadata']))
            count = len(data['labels'])
            columns['windows'].append(data['windows'].astype(np.float32))
            columns['labels'].append(data['labels'].astype(np.int64))
            columns['reasons'].append(data['reasons'].astype(np.int64))
            columns['sources'].append(data['sources'].astype(np.int64) if 'sources' in data
                                      else np.full(count, -1, np.int64))
            columns['scenes'].append(data['scenes'].astype(np.int64))
        reasons = meta.get('reasons') or []
        shorter, longer = sorted((reasons, names or []), key=len)
        if longer[:len(shorter)] != shorter:
            raise ValueError(f'{path}: its outcome names {reasons} differ from the first '
                             f'dataset\'s {names}; score them separately')
        names = longer
        metadata.append(meta)
    out = {k: np.concatenate(v) for k, v in columns.items()}
    out['metadata'] = metadata
    out['reason_names'] = names or []
    return out


def score(model, windows: np.ndarray, labels: np.ndarray, reasons: np.ndarray,
          sources: np.ndarray, reason_names: List[str], source_names: List[str]) -> dict:
    """Balanced accuracy and its parts of ``model`` on windows (n, 14, 14; m) with 0/1
    labels; accuracy per outcome (names ``reason_names``) and per label source."""
    from bin_picking.haf_grasping.svm import balanced_accuracy
    matrix = model.features.window_matrix().astype(np.float32)
    inputs = model.scaled(windows.reshape(len(windows), -1) @ matrix)
    decision = model.decision_function(inputs, dtype=np.float32)
    predicted = decision > 0
    positives = labels == 1
    result = {
        'examples': int(len(labels)), 'positive': int(positives.sum()),
        'negative': int((~positives).sum()),
        'balanced_accuracy': balanced_accuracy(labels, predicted),
        'true_positive_rate': float(np.mean(predicted[positives])) if positives.any() else None,
        'true_negative_rate': float(np.mean(~predicted[~positives]))
        if (~positives).any() else None,
        'accuracy': float(np.mean(predicted == positives)),
    }
    per_outcome = {}
    for k, name in enumerate(reason_names):
        mask = reasons == k
        if mask.any():
            per_outcome[name] = {'count': int(mask.sum()),
                                 'accuracy': float(np.mean(predicted[mask] == positives[mask]))}
    result['accuracy_per_outcome'] = per_outcome
    per_source = {}
    for k, name in enumerate(source_names):
        mask = sources == k
        if mask.any():
            per_source[name] = {'count': int(mask.sum()),
                                'balanced_accuracy': balanced_accuracy(labels[mask],
                                                                       predicted[mask]),
                                'positive': int(positives[mask].sum())}
    result['per_label_source'] = per_source
    return result


def run(args: argparse.Namespace) -> int:
    """Score the model; returns 0 on success, 2 for unusable input."""
    from bin_picking.haf_grasping.dataset_executed import SOURCES
    from bin_picking.haf_grasping.geometry import HafGeometry
    from bin_picking.haf_grasping.settings import load_haf_settings
    from bin_picking.haf_grasping.svm import HafModel, default_model_path
    model_path = Path(args.model) if args.model else default_model_path()
    try:
        model = HafModel.load(model_path)
        data = load_datasets(args.dataset)
    except (ValueError, OSError, KeyError) as error:
        print(f'haf-score: {error}', file=sys.stderr)
        return 2
    hand = args.hand or data['metadata'][0].get('hand', 'sensorhand')
    geometry = HafGeometry(load_haf_settings(hand_profile=hand))
    opening = geometry.opening_for(0.0)
    keep = np.ones(len(data['labels']), bool) if args.all_candidates else \
        geometry.feasible_windows(data['windows'], opening, geometry.cell_size_for(opening))
    if not keep.any():
        print('haf-score: no window of the dataset(s) is one the planner would classify',
              file=sys.stderr)
        return 2
    result = score(model, data['windows'][keep], data['labels'][keep], data['reasons'][keep],
                   data['sources'][keep], data['reason_names'], list(SOURCES))
    result.update({'model': str(model_path), 'datasets': list(args.dataset),
                   'scenes': int(len(np.unique(data['scenes'][keep]))),
                   'prefilter_kept': float(keep.mean()), 'hand': hand,
                   'object_sets': sorted({str(m.get('object_set')) for m in data['metadata']})})
    text = json.dumps(result, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + '\n')
    return 0
