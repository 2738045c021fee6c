"""``bin-picking bench speed``: planning time per stage against cloud size, for each planner.

Each planner package provides ``speed_benchmark.py`` with
``add_arguments(parser)`` (its own, uniquely named options) and
``run(args) -> dict`` (a JSON-ready result that includes per-stage times in seconds).
This module only dispatches and writes the JSON.
"""
from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys

PLANNER_MODULES = {
    'haf': 'bin_picking.haf_grasping.speed_benchmark',
    'locomo': 'bin_picking.locomo_grasping.speed_benchmark',
}


def _machine() -> dict:
    import os
    return {'cpu_count': os.cpu_count(), 'machine': platform.machine(),
            'processor': platform.processor() or platform.machine(),
            'python': sys.version.split()[0]}


def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Options common to every planner, then each available planner's own."""
    parser.add_argument('--planner', choices=sorted(PLANNER_MODULES) + ['all'], default='all',
                        help='which planner to time (default: all)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the benchmark scene')
    parser.add_argument('--repeats', type=int, default=3, help='timed repetitions (median kept)')
    parser.add_argument('--json', metavar='FILE', help='write the results to FILE as JSON')
    for module_name in PLANNER_MODULES.values():
        try:
            importlib.import_module(module_name).add_arguments(parser)
        except ModuleNotFoundError:
            continue


def run(args: argparse.Namespace) -> int:
    """Run the chosen planners' speed benchmarks; print and optionally save the results."""
    names = sorted(PLANNER_MODULES) if args.planner == 'all' else [args.planner]
    results = {'machine': _machine(), 'planners': {}}
    for name in names:
        try:
            module = importlib.import_module(PLANNER_MODULES[name])
        except ModuleNotFoundError as error:
            print(f'bench speed: planner {name} is not available ({error})', file=sys.stderr)
            return 2
        results['planners'][name] = module.run(args)
    if args.json:
        with open(args.json, 'w') as stream:
            json.dump(results, stream, indent=2)
        print(f'wrote {args.json}')
    return 0
