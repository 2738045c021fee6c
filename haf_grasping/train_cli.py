"""``bin-picking haf-train``: select HA-Features by F-score and train the RBF SVM.

1. Split the dataset's scenes into training and held-out test scenes (seeded).
2. Augment the training scenes' windows (mirrors, inverted positives; ``dataset.augment``).
3. Generate the candidate features (35,000 random 2-region + hand-designed 2-4 region ones),
   keep ``--features`` of them by F-score (near-duplicates skipped).
4. Scale the selected features to [-1, 1] on the training data.
5. Choose C and gamma by cross-validation grouped by scene (GroupKFold), fit the final SVC.
6. Report balanced accuracy on the held-out scenes (never seen in training or selection)
   and the numpy decision function's agreement with scikit-learn's; write the model (.npz,
   no pickle) and the selected feature definitions (.json) with all of it as metadata.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Options of ``bin-picking haf-train``."""
    parser.add_argument('--dataset', required=True, nargs='+',
                        help='.npz file(s) written by haf-dataset (scene seeds must differ)')
    parser.add_argument('--output', required=True, help='model .npz to write')
    parser.add_argument('--features-json', default='',
                        help='also write the selected feature definitions here '
                             '(default: <output stem>_features.json)')
    parser.add_argument('--seed', type=int, default=0, help='seed of split, features, CV')
    parser.add_argument('--features', type=int, default=300, help='features kept')
    parser.add_argument('--random-features', type=int, default=35000)
    parser.add_argument('--designed-features', type=int, default=600)
    parser.add_argument('--test-fraction', type=float, default=0.2,
                        help='fraction of scenes held out for the test (ignored with '
                             '--test-dataset)')
    parser.add_argument('--test-dataset', nargs='+', default=[],
                        help='held-out .npz file(s) of other scene seeds: the test scenes '
                             'instead of a random fraction of --dataset (every --dataset '
                             'scene is then used for training)')
    parser.add_argument('--mirrors', type=int, default=3, choices=(0, 1, 2, 3),
                        help='mirror images per training window')
    parser.add_argument('--invert-fraction', type=float, default=0.5,
                        help='fraction of positives inverted into extra negatives')
    parser.add_argument('--c-values', type=float, nargs='+', default=[1.0, 10.0, 100.0])
    parser.add_argument('--gamma-values', type=float, nargs='+',
                        default=[0.003, 0.01, 0.03])
    parser.add_argument('--cv-folds', type=int, default=3)
    parser.add_argument('--class-weight', choices=('none', 'balanced'), default='none',
                        help='balanced: C per class inversely to its frequency (for a '
                             'balanced-accuracy target on unbalanced labels)')
    parser.add_argument('--cv-samples', type=int, default=6000,
                        help='examples (whole scenes) used by the CV grid search')
    parser.add_argument('--max-train', type=int, default=0,
                        help='cap on training examples after augmentation (0 = all)')
    parser.add_argument('--max-positive', type=int, default=0,
                        help='cap on positive training examples after augmentation (0 = all)')
    parser.add_argument('--max-negative', type=int, default=0,
                        help='cap on negative training examples after augmentation (0 = all)')
    parser.add_argument('--train-on', choices=('all', 'stable'), default='all',
                        help='stable: train only on windows whose label does not flip when '
                             'the grasp moves by one cell (the held-out test reports both)')
    parser.add_argument('--all-candidates', action='store_true',
                        help='also train on windows the planner never classifies (where the '
                             'hand cannot go down: HafGeometry.feasible_windows)')
    parser.add_argument('--check-scenes', type=int, default=30,
                        help='held-out scenes rebuilt in the cell to judge the planner\'s top '
                             'grasps with the ground-truth geometry (0 = skip)')
    parser.add_argument('--quiet', action='store_true', help='no progress bars')


def run(args: argparse.Namespace) -> int:
    """Train and write the model; returns 0 on success."""
    from tqdm import tqdm
    from bin_picking.haf_grasping.dataset import augment, summarise
    from bin_picking.haf_grasping.features import generate_candidate_features, select_features
    from bin_picking.haf_grasping.svm import balanced_accuracy, cross_validate, fit_svm
    from bin_picking.haf_grasping.svm import model_from_sklearn, scaling_to_unit_range
    started = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    parts, metadata_list = [], []
    test_files = list(args.test_dataset)
    for path in list(args.dataset) + test_files:
        with np.load(path, allow_pickle=False) as data:
            count = len(data['labels'])
            parts.append((data['windows'].astype(np.float32), data['labels'].astype(np.int64),
                          data['scenes'].astype(np.int64), data['reasons'].astype(np.int64),
                          data['stable'].astype(bool) if 'stable' in data
                          else np.ones(count, bool)))
            metadata_list.append(json.loads(str(data['metadata'])))
    if any(meta.get('object_set') == 'household-eval' for meta in metadata_list):
        print('haf-train: household-eval is the evaluation split (docs/objects.md): no '
              'training or model choice may look at it; score a trained model on it with '
              'bin-picking haf-score', file=sys.stderr)
        return 2
    reason_names = max((meta.get('reasons') or [] for meta in metadata_list), key=len)
    if any(meta.get('reasons') != reason_names[:len(meta.get('reasons') or [])]
           for meta in metadata_list):
        print('haf-train: the datasets have different outcome names (geometric and executed '
              'labels cannot be mixed)', file=sys.stderr)
        return 2
    test_seeds = (np.unique(np.concatenate([part[2] for part in parts[len(args.dataset):]]))
                  if test_files else np.zeros(0, np.int64))
    train_seeds = np.unique(np.concatenate([part[2] for part in parts[:len(args.dataset)]]))
    if np.isin(test_seeds, train_seeds).any():
        print('haf-train: --test-dataset shares scene seeds with --dataset', file=sys.stderr)
        return 2
    windows, labels, scenes, reasons, stable = (np.concatenate(column) for column in zip(*parts))
    box_fractions = {int(seed): float(meta.get('box_fraction', 0.0))
                     for part, meta in zip(parts, metadata_list) for seed in np.unique(part[2])}
    dataset_metadata = metadata_list[0]
    from bin_picking.haf_grasping.geometry import HafGeometry
    from bin_picking.haf_grasping.settings import load_haf_settings
    geometry = HafGeometry(load_haf_settings(hand_profile=dataset_metadata.get('hand',
                                                                               'sensorhand')))
    opening = geometry.opening_for(0.0)
    feasible = geometry.feasible_windows(windows, opening, geometry.cell_size_for(opening))
    prefilter = {'feasible_fraction': float(feasible.mean()),
                 'positives_lost': int(((labels == 1) & ~feasible).sum()),
                 'negatives_removed': int(((labels == 0) & ~feasible).sum()),
                 'applied': not args.all_candidates}
    print(f'haf-train: geometric prefilter keeps {feasible.mean():.1%} of the windows '
          f'({prefilter["positives_lost"]} positives lost, {prefilter["negatives_removed"]} '
          f'negatives removed)', flush=True)
    if not args.all_candidates:
        windows, labels, scenes = windows[feasible], labels[feasible], scenes[feasible]
        stable, reasons = stable[feasible], reasons[feasible]
    if len(np.unique(labels)) < 2:
        print('haf-train: the dataset needs positives and negatives', file=sys.stderr)
        return 2
    unique_scenes = np.unique(scenes)
    rng.shuffle(unique_scenes)
    if test_files:
        test_scenes = np.sort(unique_scenes[np.isin(unique_scenes, test_seeds)])
    else:
        test_count = max(1, int(round(len(unique_scenes) * args.test_fraction)))
        test_scenes = np.sort(unique_scenes[:test_count])
    is_test = np.isin(scenes, test_scenes)
    use = ~is_test & (stable if args.train_on == 'stable' else True)
    train_w, train_y, train_g, _ = augment(windows[use], labels[use], scenes[use], rng,
                                           args.invert_fraction, args.mirrors)
    augmented_counts = summarise(train_y)
    if args.max_train and len(train_y) > args.max_train:
        keep = np.sort(rng.choice(len(train_y), size=args.max_train, replace=False))
        train_w, train_y, train_g = train_w[keep], train_y[keep], train_g[keep]
    class_caps = {1: args.max_positive, 0: args.max_negative}
    if any(class_caps.values()):
        keep_parts = []
        for label, cap in class_caps.items():
            members = np.flatnonzero((train_y > 0) == bool(label))
            if cap and len(members) > cap:
                members = rng.choice(members, size=cap, replace=False)
            keep_parts.append(members)
        keep = np.sort(np.concatenate(keep_parts))
        train_w, train_y, train_g = train_w[keep], train_y[keep], train_g[keep]
    test_w, test_y = windows[is_test], labels[is_test]
    test_stable = stable[is_test]
    test_reasons = reasons[is_test]
    test_aug_w, test_aug_y, _, _ = augment(test_w, test_y, scenes[is_test],
                                           np.random.default_rng(args.seed + 1),
                                           args.invert_fraction, 3)
    print(f'haf-train: {len(unique_scenes)} scenes, {len(test_scenes)} held out; training '
          f'examples after augmentation {augmented_counts}, used {summarise(train_y)}, '
          f'held-out {summarise(test_y)}', flush=True)

    timings = {}
    t0 = time.perf_counter()
    candidates = generate_candidate_features(args.seed, args.random_features,
                                             args.designed_features)
    with tqdm(total=len(candidates), unit='feature', desc='F-score', disable=args.quiet) as bar:
        chosen, scores = select_features(train_w, train_y, candidates, args.features,
                                         progress=bar.update)
    features = candidates.subset(chosen)
    timings['feature_selection'] = round(time.perf_counter() - t0, 1)
    kinds = {kind: int((features.kinds == kind).sum()) for kind in np.unique(features.kinds)}
    print(f'haf-train: selected {len(features)} features {kinds}, F-scores '
          f'{scores[chosen].max():.3f} ... {scores[chosen].min():.3f}', flush=True)

    matrix = features.window_matrix().astype(np.float32)
    train_raw = train_w.reshape(len(train_w), -1) @ matrix
    scale, offset = scaling_to_unit_range(train_raw.astype(np.float64))
    train_x = train_raw * scale + offset
    class_weight = None if args.class_weight == 'none' else args.class_weight
    t0 = time.perf_counter()
    grid_size = len(args.c_values) * len(args.gamma_values)
    with tqdm(total=grid_size, unit='fit', desc='CV (C, gamma)', disable=args.quiet) as bar:
        cv = cross_validate(train_x, train_y, train_g, args.c_values, args.gamma_values,
                            args.cv_folds, args.cv_samples, args.seed, progress=bar.update,
                            class_weight=class_weight)
    timings['cross_validation'] = round(time.perf_counter() - t0, 1)
    best = max(cv, key=lambda r: (round(r['balanced_accuracy'], 3), -r['support_vectors']))
    print(f'haf-train: CV best C={best["C"]} gamma={best["gamma"]} balanced accuracy '
          f'{best["balanced_accuracy"]:.4f}', flush=True)
    t0 = time.perf_counter()
    classifier = fit_svm(train_x, train_y, best['C'], best['gamma'], class_weight)
    timings['final_fit'] = round(time.perf_counter() - t0, 1)

    def evaluate(w, y):
        x = (w.reshape(len(w), -1) @ matrix) * scale + offset
        sk = classifier.decision_function(x)
        return x, sk, balanced_accuracy(y, sk > 0)
    test_x, test_sk, test_bacc = evaluate(test_w, test_y)
    _, _, test_aug_bacc = evaluate(test_aug_w, test_aug_y)
    test_stable_bacc = balanced_accuracy(test_y[test_stable], test_sk[test_stable] > 0)
    from bin_picking.haf_grasping.dataset import REASONS
    per_outcome = {name: {'count': int((test_reasons == k).sum()),
                          'accuracy': float(np.mean((test_sk[test_reasons == k] > 0)
                                                    == (test_y[test_reasons == k] == 1)))}
                   for k, name in enumerate(reason_names or REASONS)
                   if (test_reasons == k).any()}
    _, _, train_bacc = evaluate(train_w[:20000], train_y[:20000])
    model = model_from_sklearn(classifier, features, scale, offset)
    numpy64 = model.decision_function(test_x, dtype=np.float64)
    numpy32 = model.decision_function(test_x, dtype=np.float32)
    t0 = time.perf_counter()
    classifier.decision_function(test_x)
    sklearn_seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    model.decision_function(test_x, dtype=np.float32)
    numpy_seconds = time.perf_counter() - t0
    positives = test_y == 1
    model.metadata = {
        'command': 'bin-picking haf-train ' + ' '.join(sys.argv[2:]),
        'seed': args.seed, 'trained_on': args.train_on, 'geometric_prefilter': prefilter,
        'datasets': [{'path': str(path), 'command': meta.get('command'),
                      'role': 'test' if path in test_files else 'train',
                      'labels': meta.get('labels', 'geometric'),
                      'object_set': meta.get('object_set'),
                      'seed': meta.get('seed'), 'scenes': meta.get('scenes'),
                      'scene_seeds': meta.get('scene_seeds'),
                      'hand': meta.get('hand'), 'box_fraction': meta.get('box_fraction', 0.0),
                      'counts': meta.get('counts'), 'wall_seconds': meta.get('wall_seconds')}
                     for path, meta in zip(list(args.dataset) + test_files, metadata_list)],
        'scenes': int(len(unique_scenes)),
        'train': {'scenes': int(len(unique_scenes) - len(test_scenes)),
                  'counts_after_augmentation': augmented_counts,
                  'counts_used_for_fitting': summarise(train_y),
                  'balanced_accuracy': train_bacc},
        'held_out_test': {
            'scenes': int(len(test_scenes)), 'counts': summarise(test_y),
            'balanced_accuracy': test_bacc,
            'true_positive_rate': float(np.mean(test_sk[positives] > 0)),
            'true_negative_rate': float(np.mean(test_sk[~positives] <= 0)),
            'balanced_accuracy_with_augmentations': test_aug_bacc,
            'balanced_accuracy_stable_labels': test_stable_bacc,
            'stable_label_count': int(test_stable.sum()),
            'accuracy_per_labeller_outcome': per_outcome,
            'counts_with_augmentations': summarise(test_aug_y)},
        'features': {'count': len(features), 'kinds': kinds,
                     'candidates': {'random2': args.random_features,
                                    'designed': args.designed_features},
                     'scaled_to_unit_range': True},
        'svm': {'C': best['C'], 'gamma': best['gamma'],
                'support_vectors': int(len(classifier.support_)),
                'class_weight': args.class_weight,
                'cross_validation': cv, 'cv_grouped_by': 'scene', 'cv_folds': args.cv_folds},
        'numpy_vs_sklearn': {
            'max_abs_difference_float64': float(np.max(np.abs(numpy64 - test_sk))),
            'max_abs_difference_float32': float(np.max(np.abs(numpy32 - test_sk))),
            'sign_agreement_float32': float(np.mean((numpy32 > 0) == (test_sk > 0))),
            'sklearn_seconds': round(sklearn_seconds, 4),
            'numpy_float32_seconds': round(numpy_seconds, 4),
            'examples': int(len(test_x))},
        'timings_seconds': dict(timings, total=round(time.perf_counter() - started, 1)),
        'created': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
    }
    if args.check_scenes > 0:
        from bin_picking.haf_grasping.dataset import check_planner_on_scenes
        from bin_picking.haf_grasping.planner import HafPlanner
        t0 = time.perf_counter()
        planner = HafPlanner(load_haf_settings(hand_profile=dataset_metadata.get(
            'hand', 'sensorhand'), tilts_deg=[0.0], time_budget=600.0), model=model)
        seeds = [int(s) for s in test_scenes[:args.check_scenes]]
        with tqdm(total=len(seeds), unit='scene', desc='planner check',
                  disable=args.quiet) as bar:
            check = check_planner_on_scenes(
                planner, seeds, {'hand_profile': dataset_metadata.get('hand', 'sensorhand'),
                                 'object_set': dataset_metadata.get('object_set', 'default')},
                progress=bar.update, box_fractions=box_fractions)
        check['seconds'] = round(time.perf_counter() - t0, 1)
        model.metadata['held_out_planner_check'] = check
        print(f'haf-train: planner on {len(seeds)} held-out scenes: best grasp ground-truth '
              f'success {check["best_grasp_success_rate"]:.1%}', flush=True)
    output = Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    model.save(output)
    features_json = Path(args.features_json) if args.features_json else \
        output.with_name(output.stem + '_features.json')
    definitions = [{'kind': str(features.kinds[f]),
                    'regions': [[int(v) for v in features.regions[f, k]]
                                for k in range(4) if features.weights[f, k] != 0],
                    'weights': [float(w) for w in features.weights[f] if w != 0],
                    'f_score': float(scores[chosen[f]])} for f in range(len(features))]
    with open(features_json, 'w') as stream:
        json.dump({'window': 14, 'region_format': '[i0, j0, i1, j1) half-open window cells, '
                   'i along the finger width, j along the closing direction',
                   'selected_by': 'F-score (Chen and Lin), near-duplicates (|r| > 0.98) '
                   'skipped', 'features': definitions}, stream, indent=1)
    print(json.dumps({k: model.metadata[k] for k in ('held_out_test', 'svm',
                                                     'numpy_vs_sklearn')}, indent=1)[:3000])
    print(f'wrote {output} and {features_json}')
    return 0
