"""``bin-picking bench empty-basket | single-object | pile``: the papers' protocols in simulation.

- ``empty-basket`` (HAF paper, Table II): R runs (default 10) of N objects (default 7) in
  the basket; per run objects removed, basket emptied, grasp failures, first-try successes;
  per object tries and failures (Table III); failure causes (Table IV classes plus
  collisions).
- ``single-object`` (LoCoMo paper, Table I): every object of a set alone on the table (or
  the basket floor) at 5 random poses, one grasp each; success rate per object and overall.
- ``pile`` (VGN's clutter removal): rounds of 5 objects dropped as a pile on the table; a
  round ends after 2 consecutive failures or when nothing is left; grasp success rate
  (successes / attempts) and declutter rate (objects removed / objects).

This module is the command line. The stages of a benchmark are their own modules:
:mod:`.scenes` (scene specs, one scene on the simulated pipeline, many in parallel),
:mod:`.overrides` (``--set``), :mod:`.summaries` (one summary per planner) and
:mod:`.report` (Markdown and PNG). No ROS graph. World frame, metres, seconds.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Dict, Iterable, List, Optional

from bin_picking.benchmarks import report
from bin_picking.benchmarks.overrides import OVERRIDE_SECTIONS, parse_overrides
from bin_picking.benchmarks.overrides import validate_overrides
from bin_picking.planning import PLANNER_NAMES
from bin_picking.benchmarks.scenes import DEFAULTS, run_job, run_job_strict, run_scenes
from bin_picking.benchmarks.scenes import scene_specs, SceneResult
from bin_picking.benchmarks.summaries import machine_description, summarise


def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Options of ``bin-picking bench <command_name>``."""
    defaults = DEFAULTS[command_name]
    parser.description = {
        'empty-basket': "HAF paper's Table II protocol: R runs of N objects in the basket.",
        'single-object': "LoCoMo paper's Table I protocol: each object alone, 5 poses.",
        'pile': 'clutter removal (VGN): rounds of 5 objects as a pile, 2 failures end a round.',
    }[command_name]
    parser.add_argument('--planner', nargs='+', default=['all'],
                        choices=list(PLANNER_NAMES) + ['all'],
                        help='planner(s) to compare; both = HAF and LoCoMo merged and re-ranked '
                             '(default all: ' + ', '.join(PLANNER_NAMES) + ')')
    runs_help = {'single-object': 'poses per object',
                 'pile': 'rounds'}.get(command_name, 'runs')
    parser.add_argument('--runs', type=int, default=defaults['runs'],
                        help=f'{runs_help} (default {defaults["runs"]})')
    objects_help = ('objects of the set to grasp (all when the set is smaller)'
                    if command_name == 'single-object' else 'objects per scene')
    parser.add_argument('--objects', type=int, default=defaults['objects'],
                        help=f'{objects_help} (default {defaults["objects"]})')
    parser.add_argument('--object-set', default='default',
                        help='default, random_urdfs, primitives, cube, household-train, '
                             'household-eval (docs/objects.md) or a folder of URDF/OBJ')
    parser.add_argument('--seed', type=int, default=0, help='first scene seed (default 0)')
    support = parser.add_mutually_exclusive_group()
    support.add_argument('--table', dest='table_top', action='store_true',
                         default=defaults['table_top'], help='objects on the table, no basket')
    support.add_argument('--basket', dest='table_top', action='store_false',
                         help='objects in the basket')
    parser.add_argument('--basket-size', type=float, nargs=3, metavar=('LENGTH', 'WIDTH',
                                                                       'HEIGHT'),
                        help='basket inner length, width and wall height, m '
                             '(default: config/robot_driver.yaml)')
    parser.add_argument('--hand', default='pg70', choices=('pg70', 'sensorhand'),
                        help='hand profile of the cell, the checks and the planners')
    parser.add_argument('--camera', default='kinect', choices=('kinect', 'ensenso'),
                        help='camera profile of the cell')
    parser.add_argument('--max-attempts', type=int, default=40,
                        help='grasp attempts per scene at most (default 40)')
    parser.add_argument('--max-consecutive-failures', type=int,
                        default=defaults['max_consecutive_failures'],
                        help='failures in a row that end a scene')
    parser.add_argument('--time-limit', type=float, default=900.0,
                        help='wall time per scene, s (default 900)')
    parser.add_argument('--planner-time-budget', type=float, default=30.0,
                        help='search time budget of HAF and LoCoMo, s (generous by default '
                             'so results do not depend on the machine load)')
    parser.add_argument('--table-obstacle', action=argparse.BooleanOptionalAction,
                        default=True,
                        help='on a table, add the table top to the executive\'s collision '
                             'check, which otherwise knows only the object cloud and baskets '
                             '(default: on; --no-table-obstacle checks as the executive '
                             'node does)')
    parser.add_argument('--no-reachability', action='store_true',
                        help='skip the arm IK check before executing')
    parser.add_argument('--set', dest='overrides', action='append', default=[],
                        metavar='SECTION.FIELD=VALUE',
                        help='override a setting for this benchmark, e.g. '
                             'executive.hand_padding=0.003 or locomo.max_tilt=0.5 (sections: '
                             + ', '.join(OVERRIDE_SECTIONS) + '); repeatable')
    parser.add_argument('--workers', type=int, default=1,
                        help='scenes run in parallel processes (same results as 1)')
    parser.add_argument('--out', default='',
                        help='output folder (default results/bench/<protocol>)')
    parser.add_argument('--no-plots', action='store_true', help='do not write PNG plots')
    parser.add_argument('--from-results', nargs='+', metavar='DIR', default=None,
                        help='run nothing: merge the <protocol>_<planner>.json summaries '
                             'found in these folders into one report in --out')
    parser.add_argument('--strict', action='store_true',
                        help='a scene that crashes (an exception in a core) aborts the '
                             'benchmark with its traceback; by default it is recorded as a '
                             'crashed scene and counted separately')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')


def _planner_list(requested: Iterable[str]) -> List[str]:
    requested = list(requested)
    if 'all' in requested:
        return list(PLANNER_NAMES)
    return list(dict.fromkeys(requested))


def run(args: argparse.Namespace) -> int:
    """Run the protocol for each planner; write JSON, Markdown and PNG; print the tables."""
    protocol = args.command_name
    out = Path(args.out or os.path.join('results', 'bench', protocol))
    out.mkdir(parents=True, exist_ok=True)
    if args.from_results:
        return _merge_results(protocol, args, out)
    planners = _planner_list(args.planner)
    if args.runs < 1 or args.objects < 1 or args.workers < 1:
        print(f'bench {protocol}: --runs, --objects and --workers must be at least 1',
              file=sys.stderr)
        return 2
    try:
        overrides = parse_overrides(args.overrides)
        validate_overrides(overrides)
    except ValueError as error:
        print(f'bench {protocol}: {error}', file=sys.stderr)
        return 2
    common = dict(hand_profile=args.hand, camera_profile=args.camera, overrides=overrides,
                  basket_size=tuple(args.basket_size or ()), max_attempts=args.max_attempts,
                  max_consecutive_failures=args.max_consecutive_failures,
                  time_limit=args.time_limit, planner_time_budget=args.planner_time_budget,
                  check_reachability=not args.no_reachability,
                  table_obstacle=args.table_obstacle,
                  log_directory=str((out / 'logs').resolve()))
    try:
        specs = {planner: scene_specs(protocol, planner, args.runs, args.objects, args.seed,
                                      args.object_set, args.table_top, **common)
                 for planner in planners}
    except ValueError as error:
        print(f'bench {protocol}: {error}', file=sys.stderr)
        return 2
    all_specs = [spec for planner in planners for spec in specs[planner]]
    bar = None
    if not args.quiet:
        try:
            from tqdm import tqdm
            bar = tqdm(total=len(all_specs), desc=f'{protocol}', unit='scene', file=sys.stderr)
        except ImportError:
            bar = None

    def progress(done: int, total: int, result: Optional[SceneResult]) -> None:
        if bar is not None:
            bar.update(1)
            if result is not None and result.crashed:
                bar.set_postfix_str(f'{result.spec["planner"]} #{result.spec["index"]}: '
                                    'CRASHED')
            elif result is not None:
                bar.set_postfix_str(f'{result.spec["planner"]} #{result.spec["index"]}: '
                                    f'{result.summary["objects_removed"]}/'
                                    f'{len(result.objects_placed)} {result.stop_reason}')
    started = time.perf_counter()
    try:
        outcomes = run_scenes(all_specs, args.workers, progress,
                              run_job_strict if args.strict else run_job)
    except Exception:  # --strict: a crashed scene ends the benchmark
        import traceback
        if bar is not None:
            bar.close()
        traceback.print_exc()
        print(f'bench {protocol}: a scene crashed (--strict): aborted', file=sys.stderr)
        return 1
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - started
    summaries: List[Dict] = []
    unavailable: Dict[str, str] = {}
    position = 0
    for planner in planners:
        chunk = outcomes[position:position + len(specs[planner])]
        position += len(specs[planner])
        results = [result for result, _ in chunk if result is not None]
        errors = [message for result, message in chunk if result is None]
        if errors:
            unavailable[planner] = errors[0]
            print(f'bench {protocol}: {planner}: {errors[0]}', file=sys.stderr)
            continue
        summary = summarise(protocol, planner, results)
        for crash in summary['crashed_scenes']:
            print(f'bench {protocol}: {planner}: scene {crash["index"]} (seed '
                  f'{crash["seed"]}) CRASHED:\n{crash["error"]}', file=sys.stderr)
        summary['command'] = 'bin-picking ' + ' '.join(sys.argv[1:])
        summary['settings'] = dict(runs=args.runs, objects=args.objects,
                                   object_set=args.object_set, seed=args.seed,
                                   table_top=args.table_top, hand=args.hand,
                                   camera=args.camera, workers=args.workers,
                                   **{k: v for k, v in common.items()
                                      if k not in ('log_directory', 'hand_profile',
                                                   'camera_profile')})
        summary['machine'] = machine_description()
        summary['wall_time_s'] = float(sum(r.timings.get('scene_s', 0.0) for r in results))
        summaries.append(summary)
        with open(out / f'{protocol}_{planner}.json', 'w') as stream:
            json.dump(summary, stream, indent=2)
        with open(out / f'{protocol}_{planner}_scenes.json', 'w') as stream:
            json.dump([asdict(r) for r in results], stream, indent=1)
    if not summaries:
        print(f'bench {protocol}: no planner could run', file=sys.stderr)
        return 1
    text = report.markdown_report(protocol, summaries, unavailable, wall)
    (out / f'{protocol}.md').write_text(text)
    if not args.no_plots:
        report.plot_protocol(protocol, summaries, out / f'{protocol}.png')
    print(text)
    print(f'wrote {out}/{protocol}.md, {protocol}_<planner>.json'
          + ('' if args.no_plots else f', {protocol}.png'))
    return 0


def _merge_results(protocol: str, args: argparse.Namespace, out: Path) -> int:
    """Render one report from summaries written by earlier runs (planner order kept)."""
    found: Dict[str, Dict] = {}
    for folder in args.from_results:
        for planner in PLANNER_NAMES:
            path = Path(folder) / f'{protocol}_{planner}.json'
            if not path.is_file():
                continue
            summary = json.loads(path.read_text())
            scenes = Path(folder) / f'{protocol}_{planner}_scenes.json'
            if scenes.is_file():   # summarise again: reports gain what summarise adds later
                results = [SceneResult(**values) for values in json.loads(scenes.read_text())]
                summary = dict(summary, **summarise(protocol, planner, results))
            found[planner] = summary
    wanted = _planner_list(args.planner)
    summaries = [found[name] for name in wanted if name in found]
    if not summaries:
        print(f'bench {protocol}: no {protocol}_<planner>.json in {args.from_results}',
              file=sys.stderr)
        return 1
    missing = {name: 'no results found' for name in wanted if name not in found}
    wall = sum(s.get('wall_time_s', 0.0) for s in summaries)
    text = report.markdown_report(protocol, summaries, missing, wall)
    (out / f'{protocol}.md').write_text(text)
    for summary in summaries:
        with open(out / f'{protocol}_{summary["planner"]}.json', 'w') as stream:
            json.dump(summary, stream, indent=2)
    if not args.no_plots:
        report.plot_protocol(protocol, summaries, out / f'{protocol}.png')
    print(text)
    return 0
