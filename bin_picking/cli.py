"""``bin-picking``: the offline command line (no ROS graph needed).

Subcommands live in the modules named below; each module defines
``configure(parser, command_name)`` and ``run(args) -> int`` and is imported only when its
subcommand runs, so ``bin-picking --help`` stays fast. ``bin-picking bench <what>``
dispatches the same way.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Dict, Optional, Sequence, Tuple

# name -> (module, one-line help)
COMMANDS: Dict[str, Tuple[str, str]] = {
    'plan': ('bin_picking.offline_plan',
             'plan grasps on a .pcd/.ply/.npy cloud, write JSON + PNG'),
    'haf-dataset': ('bin_picking.haf_grasping.dataset_cli',
                    'generate HAF training data in the simulated cell'),
    'haf-train': ('bin_picking.haf_grasping.train_cli',
                  'select HAF features and train the RBF SVM'),
    'haf-score': ('bin_picking.haf_grasping.score_cli',
                  'balanced accuracy of a HAF model on labelled haf-dataset files'),
    'merge-calibration': ('bin_picking.benchmarks.merge_calibration',
                          "fit the score calibration of `both` on benchmark results"),
    'objects': ('bin_picking.object_world_cli',
                'generate, list and picture the procedural household objects'),
}
BENCH_COMMANDS: Dict[str, Tuple[str, str]] = {
    'basket': ('bin_picking.basket_detector.benchmark',
               'basket detection accuracy and speed over random scenes'),
    'speed': ('bin_picking.benchmarks.speed', 'planning time per stage against cloud size'),
    'cell': ('bin_picking.robot_driver.benchmark', 'simulated cell: reset, capture, grasp times'),
    'motion': ('bin_picking.benchmarks.motion', 'arm motion-planning time per pick attempt'),
    'feasibility': ('bin_picking.executive.benchmark',
                    "executive's collision sweeps, variations, failure memory"),
    'empty-basket': ('bin_picking.benchmarks.protocols', "HAF paper's Table II protocol"),
    'single-object': ('bin_picking.benchmarks.protocols', "LoCoMo paper's Table I protocol"),
    'pile': ('bin_picking.benchmarks.protocols', 'clutter removal protocol (VGN)'),
    'robustness': ('bin_picking.benchmarks.robustness',
                   'hostile-input corpus against the real node processes'),
    'empty-basket-graph': ('bin_picking.benchmarks.graph_protocol',
                           "Table II protocol through the five node processes (ROS graph)"),
}


def _add_lazy(subparsers, name: str, module: str, help_text: str) -> None:
    sub = subparsers.add_parser(name, help=help_text, add_help=False)
    sub.set_defaults(_module=module, _name=name)


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='bin-picking', description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name, (module, help_text) in COMMANDS.items():
        _add_lazy(subparsers, name, module, help_text)
    bench = subparsers.add_parser('bench', help='benchmarks (see bin-picking bench -h)')
    bench_sub = bench.add_subparsers(dest='bench_command', metavar='WHAT')
    for name, (module, help_text) in BENCH_COMMANDS.items():
        _add_lazy(bench_sub, name, module, help_text)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``bin-picking``; returns the process exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _build_parser()
    known, rest = parser.parse_known_args(argv)
    module_name = getattr(known, '_module', None)
    if module_name is None:
        parser.print_help()
        return 0 if not argv or argv[0] in ('-h', '--help') else 2
    prog = 'bin-picking ' + ('bench ' if known.command == 'bench' else '') + known._name
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        print(f'{prog}: not available in this installation ({error})', file=sys.stderr)
        return 2
    sub_parser = argparse.ArgumentParser(prog=prog)
    module.configure(sub_parser, known._name)
    args = sub_parser.parse_args(rest)
    args.command_name = known._name
    return int(module.run(args) or 0)


if __name__ == '__main__':
    sys.exit(main())
