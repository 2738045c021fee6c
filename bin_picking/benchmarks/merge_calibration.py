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
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Dict, Iterable, List, Sequence, Tuple

from bin_picking.outcomes import GraspOutcome
from bin_picking.planning import calibrated_probability, fit_score_calibration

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
    trials: Dict[str, List[Tuple[float, bool]]] = {name: [] for name in PLANNERS}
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
                trials[attempt['planner']].append((float(attempt['score']),
                                                   outcome in HOLD_OUTCOMES))
    return trials


def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Arguments of ``bin-picking merge-calibration``."""
    parser.description = __doc__.splitlines()[0]
    parser.add_argument('results', nargs='+', metavar='DIR',
                        help='benchmark output folders (--out of bin-picking bench) or '
                             '*_scenes.json files')
    parser.add_argument('--json', action='store_true', help='print the fit as JSON')


def run(args: argparse.Namespace) -> int:
    """Fit and print; exit code 2 when the data cannot be used."""
    try:
        scenes: List[Dict] = []
        for path in scene_files(args.results):
            scenes.extend(json.loads(path.read_text()))
        trials = executed_trials(scenes)
        fits = {}
        for planner, pairs in trials.items():
            scores = [score for score, _ in pairs]
            held = [was_held for _, was_held in pairs]
            try:
                offset, slope = fit_score_calibration(scores, held)
            except ValueError as error:
                raise CalibrationDataError(f'{planner}: {error}') from error
            if slope <= 0:
                raise CalibrationDataError(
                    f'{planner}: higher scores held less often in these trials (slope '
                    f'{slope:.3g}): a calibration would invert the planner\'s ranking')
            if max(abs(offset), abs(slope)) > CALIBRATION_LIMIT:
                raise CalibrationDataError(
                    f'{planner}: the fit (offset {offset:.3g}, slope {slope:.3g}) is outside '
                    f'the settings\' range +-{CALIBRATION_LIMIT:g}: the scores hardly vary '
                    'in these trials')
            fits[planner] = dict(offset=offset, slope=slope, trials=len(pairs),
                                 held=int(sum(held)))
    except (CalibrationDataError, OSError, json.JSONDecodeError) as error:
        print(f'bin-picking merge-calibration: {error}')
        return 2
    if args.json:
        print(json.dumps(fits, indent=2))
        return 0
    for planner, fit in fits.items():
        low = calibrated_probability(min(s for s, _ in trials[planner]), fit['offset'],
                                     fit['slope'])
        high = calibrated_probability(max(s for s, _ in trials[planner]), fit['offset'],
                                      fit['slope'])
        print(f'# {planner}: {fit["held"]} of {fit["trials"]} executed grasps held; '
              f'estimate {low:.2f} at the lowest score, {high:.2f} at the highest')
    for planner, fit in fits.items():
        print(f'    merge_{planner}_calibration: [{fit["offset"]:.4f}, {fit["slope"]:.4f}]')
    return 0
