"""``bin-picking merge-calibration``: fit the score calibration that ``both`` merges with.

HAF's scores (weighted SVM votes) and LoCoMo's (products of contact probabilities) are on
different scales. The executive's ``merge_haf_calibration`` / ``merge_locomo_calibration``
map each planner's score to an estimated chance that the grasp holds (a logistic, see
:func:`bin_picking.planning.fit_score_calibration`). This command fits them on the executed
grasps of benchmark runs (``*_scenes.json`` written by ``bin-picking bench ... --out DIR``)
and prints the lines for config/executive.yaml.

Only grasps that were executed at the object count as trials: a hold (``success``,
``multiple_objects``) or a miss of the hand (``slipped``, ``empty_grasp``,
``collision_on_approach``). Arm paths that could not be planned or hit something in
transit, refused requests and recovery pushes say nothing about the grasp and are left out.
Runs on the evaluation split (``household-eval``) are refused: no parameter of the package
may be chosen on it (docs/objects.md); a folder made with the evaluation's sizes or seeds is
not recognised, keep to the split yourself. A fit whose slope is not positive (higher scores
holding less often) or that lies outside the settings' range is refused with the reason.

``--haf-features`` / ``--locomo-features`` add named grasp features
(:data:`bin_picking.planning.GRASP_FEATURES`, recorded in each attempt's ``features`` since
session 8) to a planner's logistic; the command then also prints the ``merge_*_features``
lines. ``--hold-out DIR...`` judges the fit on other runs (log-loss, Brier score, AUC of the
score-only fit and of the fit with features, each fitted on the DIR arguments only).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from bin_picking.outcomes import GraspOutcome
from bin_picking.planning import (as_feature_calibration, calibration_quality,
                                  FeatureCalibration, fit_feature_calibration, GRASP_FEATURES,
                                  LONG_CONTACT)

EVALUATION_SETS = ('household-eval',)
HOLD_OUTCOMES = (GraspOutcome.SUCCESS, GraspOutcome.MULTIPLE_OBJECTS)
MISS_OUTCOMES = (GraspOutcome.SLIPPED, GraspOutcome.EMPTY_GRASP,
                 GraspOutcome.COLLISION_ON_APPROACH)
PLANNERS = ('haf', 'locomo')
CALIBRATION_LIMIT = 1000.0      # the range of merge_*_calibration in executive/settings.py


class CalibrationDataError(ValueError):
    """The benchmark results cannot be used for a calibration (missing, eval split, ...)."""


def scene_files(paths: Sequence[str]) -> List[Path]:
    """The ``*_scenes.json`` files under the given folders (or the files themselves)."""
    files: List[Path] = []
    for name in paths:
        path = Path(name)
        if path.is_file():
            files.append(path)
        elif path.is_dir():
            files.extend(sorted(path.rglob('*_scenes.json')))
        else:
            raise CalibrationDataError(f'{name}: no such file or folder')
    if not files:
        raise CalibrationDataError(f'no *_scenes.json under {list(paths)}')
    return files


def executed_trials(scenes: Iterable[Dict]) -> Dict[str, List[Tuple[float, bool]]]:
    """planner -> [(score, held)] of the executed grasps of benchmark scenes (the records of
    ``*_scenes.json``). Raises CalibrationDataError for a scene of the evaluation split."""
    return {planner: [(score, held) for score, _, held in trials]
            for planner, trials in executed_feature_trials(scenes).items()}


def executed_feature_trials(scenes: Iterable[Dict]
                            ) -> Dict[str, List[Tuple[float, Dict[str, float], bool]]]:
    """planner -> [(score, features, held)] of the executed grasps of benchmark scenes; the
    features are the attempt's recorded ``features`` (None as NaN; an attempt recorded before
    session 8 has none: every feature NaN). Raises CalibrationDataError for a scene of the
    evaluation split."""
    trials: Dict[str, List[Tuple[float, Dict[str, float], bool]]] = {
        name: [] for name in PLANNERS}
    for scene in scenes:
        object_set = str(scene.get('spec', {}).get('object_set', ''))
        if object_set in EVALUATION_SETS:
            raise CalibrationDataError(
                f'a scene of {object_set!r}: the evaluation split must not choose parameters '
                '(docs/objects.md); fit on household-train or the default sets')
        for attempt in scene.get('attempts', []):
            if attempt.get('kind', 'grasp') != 'grasp' or attempt.get('planner') not in trials:
                continue
            outcome = attempt.get('outcome')
            if outcome in HOLD_OUTCOMES or outcome in MISS_OUTCOMES:
                features = {name: float('nan') if value is None else float(value)
                            for name, value in (attempt.get('features') or {}).items()}
                if 'contact_shortfall_mm' not in features and 'contact_length_mm' in features:
                    # recorded before the feature existed: derived as grasp_features does
                    features['contact_shortfall_mm'] = max(
                        0.0, 1e3 * LONG_CONTACT - features['contact_length_mm']) \
                        if np.isfinite(features['contact_length_mm']) else float('nan')
                trials[attempt['planner']].append((float(attempt['score']), features,
                                                   outcome in HOLD_OUTCOMES))
    return trials


def feature_matrix(trials: Sequence[Tuple[float, Dict[str, float], bool]],
                   names: Sequence[str]) -> np.ndarray:
    """(N, K) array of the named features of the trials (NaN where a trial lacks one)."""
    rows = [[features.get(name, np.nan) for name in names] for _, features, _ in trials]
    return np.array(rows, dtype=float).reshape(len(trials), len(names))


def fit_planner(planner: str, trials: Sequence[Tuple[float, Dict[str, float], bool]],
                names: Sequence[str] = ()) -> FeatureCalibration:
    """The calibration of one planner on its trials, with the named features (may be
    none); CalibrationDataError for too few or uniform trials, a slope that is not positive
    or values outside the settings' range."""
    scores = [score for score, _, _ in trials]
    held = [was_held for _, _, was_held in trials]
    try:
        offset, slope, weights = fit_feature_calibration(
            scores, feature_matrix(trials, names), held)
    except ValueError as error:
        raise CalibrationDataError(f'{planner}: {error}') from error
    if slope <= 0:
        raise CalibrationDataError(
            f'{planner}: higher scores held less often in these trials (slope '
            f'{slope:.3g}): a calibration would invert the planner\'s ranking')
    if max(abs(v) for v in (offset, slope) + tuple(weights)) > CALIBRATION_LIMIT:
        raise CalibrationDataError(
            f'{planner}: the fit (offset {offset:.3g}, slope {slope:.3g}, weights '
            f'{[round(w, 3) for w in weights]}) is outside the settings\' range '
            f'+-{CALIBRATION_LIMIT:g}: the scores or features hardly vary in these trials')
    return FeatureCalibration(offset, slope, tuple(names), tuple(weights))


def quality(model: FeatureCalibration,
            trials: Sequence[Tuple[float, Dict[str, float], bool]]) -> Dict[str, float]:
    """:func:`bin_picking.planning.calibration_quality` of ``model`` on ``trials``."""
    model = as_feature_calibration(model)
    return calibration_quality([model.probability(score, features)
                                for score, features, _ in trials],
                               [held for _, _, held in trials])


def _load(paths: Sequence[str]) -> List[Dict]:
    scenes: List[Dict] = []
    for path in scene_files(paths):
        scenes.extend(json.loads(path.read_text()))
    return scenes


def _names(text: Optional[str]) -> Tuple[str, ...]:
    names = tuple(name.strip() for name in (text or '').split(',') if name.strip())
    unknown = [name for name in names if name not in GRASP_FEATURES]
    if unknown:
        raise CalibrationDataError(f'unknown features {unknown}; known: {list(GRASP_FEATURES)}')
    return names


def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Arguments of ``bin-picking merge-calibration``."""
    parser.description = __doc__.splitlines()[0]
    parser.add_argument('results', nargs='+', metavar='DIR',
                        help='benchmark output folders (--out of bin-picking bench) or '
                             '*_scenes.json files')
    parser.add_argument('--json', action='store_true', help='print the fit as JSON')
    parser.add_argument('--haf-features', default='', metavar='NAMES',
                        help='comma-separated grasp features added to HAF\'s logistic (of '
                             + ', '.join(GRASP_FEATURES) + '); default: the score alone')
    parser.add_argument('--locomo-features', default='', metavar='NAMES',
                        help='the same for LoCoMo')
    parser.add_argument('--hold-out', nargs='+', default=[], metavar='DIR',
                        help='benchmark folders not fitted on: print log-loss, Brier score '
                             'and AUC of the score-only fit and of this fit on them')


def run(args: argparse.Namespace) -> int:
    """Fit and print; exit code 2 when the data cannot be used."""
    try:
        trials = executed_feature_trials(_load(args.results))
        names = {'haf': _names(getattr(args, 'haf_features', '')),
                 'locomo': _names(getattr(args, 'locomo_features', ''))}
        fits = {planner: fit_planner(planner, pairs, names[planner])
                for planner, pairs in trials.items()}
        held_out = executed_feature_trials(_load(args.hold_out)) \
            if getattr(args, 'hold_out', None) else None
        plain = {planner: fit_planner(planner, pairs) for planner, pairs in trials.items()} \
            if held_out is not None else {}
    except (CalibrationDataError, OSError, json.JSONDecodeError) as error:
        print(f'bin-picking merge-calibration: {error}')
        return 2
    if args.json:
        out = {planner: dict(offset=fit.offset, slope=fit.slope, features=list(fit.features),
                             weights=list(fit.weights), trials=len(trials[planner]),
                             held=int(sum(h for _, _, h in trials[planner])))
               for planner, fit in fits.items()}
        if held_out is not None:
            for planner in fits:
                out[planner]['held_out'] = dict(
                    score_only=quality(plain[planner], held_out[planner]),
                    with_features=quality(fits[planner], held_out[planner]))
        print(json.dumps(out, indent=2))
        return 0
    for planner, fit in fits.items():
        estimates = [fit.probability(score, features)
                     for score, features, _ in trials[planner]]
        held = int(sum(h for _, _, h in trials[planner]))
        print(f'# {planner}: {held} of {len(trials[planner])} executed grasps held; '
              f'estimates {min(estimates):.2f} to {max(estimates):.2f}')
        if held_out is not None:
            for label, model in (('score only', plain[planner]), ('this fit', fit)):
                q = quality(model, held_out[planner])
                print(f'#   held out ({q["trials"]} grasps), {label}: log-loss '
                      f'{q["log_loss"]:.3f}, Brier {q["brier"]:.3f}, AUC {q["auc"]:.3f}')
    for planner, fit in fits.items():
        values = ', '.join(f'{v:.4f}' for v in (fit.offset, fit.slope) + tuple(fit.weights))
        print(f'    merge_{planner}_calibration: [{values}]')
    for planner, fit in fits.items():
        if fit.features:
            print(f'    merge_{planner}_features: [{", ".join(fit.features)}]')
    return 0
