"""``bin-picking bench empty-basket-graph``: the HAF paper's Table II protocol through the graph.

``bench empty-basket`` runs the executive's loop core in-process on the cores; a defect that
lives only in a node (a service that stops answering, a logger error after the first no-grasp
reply, a message that does not survive conversion) never shows there. This command starts
the five nodes as processes the way ``scripts/empty_basket.sh`` does
(:class:`~bin_picking.benchmarks.node_graph.NodeGraph`), and for each scene resets the
driver through ``~/reset_scene``, sends the ``EmptyBasket`` goal to the executive and reads
its JSON Lines attempt log. The scene results go through the same
:func:`~bin_picking.benchmarks.summaries.summarise` and report as the in-process protocol,
so the figures (objects removed, baskets emptied, failures, first-try successes, failure
causes) compare one to one; a scene whose goal is rejected, aborted or unanswered counts
as a failed scene with the reason (``node_errors``). World frame, metres, seconds.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path
from types import SimpleNamespace
from typing import Dict, List, Optional, Tuple

GOAL_STATUS_NAMES = {4: 'succeeded', 5: 'canceled', 6: 'aborted'}


def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Options of ``bin-picking bench empty-basket-graph``."""
    parser.description = ("HAF paper's Table II protocol through the five node processes: "
                          'reset_scene, then the EmptyBasket goal, per scene')
    parser.add_argument('--planner', nargs='+', default=['locomo'],
                        choices=('haf', 'locomo', 'both'), help='planner(s) of the goals')
    parser.add_argument('--runs', type=int, default=3, help='scenes per planner (default 3)')
    parser.add_argument('--objects', type=int, default=7, help='objects per scene (default 7)')
    parser.add_argument('--object-set', default='default',
                        help="the driver's object set (default, primitives, cube or a folder)")
    parser.add_argument('--seed', type=int, default=0, help='first scene seed (default 0)')
    parser.add_argument('--max-attempts', type=int, default=40,
                        help='grasp attempts per scene at most (default 40)')
    parser.add_argument('--max-consecutive-failures', type=int, default=8,
                        help='failures in a row that end a scene (default 8)')
    parser.add_argument('--time-limit', type=float, default=900.0,
                        help='wall time per scene, s (default 900)')
    parser.add_argument('--fallback', action='store_true',
                        help='let the executive use the other planner when one is down')
    parser.add_argument('--set', dest='parameters', action='append', default=[],
                        metavar='NODE:NAME:=VALUE',
                        help='a node parameter, e.g. haf_grasp_planner:max_tilt:=0.35 '
                             '(repeatable)')
    parser.add_argument('--out', default='', help='output folder (default '
                        'results/bench/empty-basket-graph)')
    parser.add_argument('--json', default='', metavar='FILE',
                        help='also write the summaries to FILE')


def _node_parameters(texts: List[str]) -> Dict[str, List[str]]:
    """``node:name:=value`` -> {node: ['name:=value', ...]}; ValueError when malformed."""
    from bin_picking.benchmarks.node_graph import NODE_NAMES
    parameters: Dict[str, List[str]] = {}
    for text in texts:
        node, _, assignment = text.partition(':')
        if node not in NODE_NAMES or ':=' not in assignment:
            raise ValueError(f'--set {text!r}: expected NODE:NAME:=VALUE with NODE one of '
                             f'{list(NODE_NAMES)}')
        parameters.setdefault(node, []).append(assignment)
    return parameters


def run_graph_scene(client, spec, time_limit: float) -> Tuple[Optional[object], str]:
    """One scene through the graph: reset, goal, log. Returns (SceneResult, '') or
    (None, why the scene could not be run)."""
    from bin_picking.benchmarks.scenes import scene_result
    from bin_picking.executive.records import RunSummary, read_log
    from bin_picking.hand_geometry import hand_profile
    from bin_picking.ros_conversions import msg_to_basket
    from bin_picking_interfaces.action import EmptyBasket
    from bin_picking_interfaces.srv import ResetScene, SceneState
    started = time.perf_counter()
    reset, seconds = client.call(ResetScene, '/robot_driver/reset_scene', ResetScene.Request(
        seed=spec.seed, object_count=spec.object_count, object_set=spec.object_set), 300.0)
    if reset is None:
        return None, f'reset_scene did not answer within {seconds:.0f} s'
    if not reset.success:
        return None, f'reset_scene refused: {reset.message}'
    reset_s = time.perf_counter() - started
    fallback = EmptyBasket.Goal.FALLBACK_ALLOW if spec.allow_fallback \
        else EmptyBasket.Goal.FALLBACK_FORBID
    goal = EmptyBasket.Goal(planner=spec.planner, fallback=fallback,
                            max_attempts=spec.max_attempts,
                            max_consecutive_failures=spec.max_consecutive_failures,
                            time_limit=time_limit)
    accepted, status, result, _ = client.send_goal(goal, 60.0,
                                                   result_timeout=time_limit + 180.0)
    if accepted is None:
        return None, 'the executive did not answer the goal'
    if not accepted:
        return None, 'the executive rejected the goal'
    if status is None:
        return None, f'no result within {time_limit + 180.0:.0f} s'
    status_name = GOAL_STATUS_NAMES.get(status, str(status))
    records = read_log(result.log_file) if result.log_file and Path(
        result.log_file).is_file() else []
    attempts = [r for r in records if r.get('type') == 'attempt']
    summary_path = Path(result.log_file).with_name(Path(result.log_file).stem
                                                   + '_summary.json') if result.log_file \
        else None
    if summary_path is not None and summary_path.is_file():
        values = json.loads(summary_path.read_text())
        summary = RunSummary(**{k: v for k, v in values.items()
                                if k in RunSummary.__dataclass_fields__})
    else:   # an aborted run may not have written its summary: the action result has it
        summary = RunSummary(run=str(spec.index), planner=spec.planner,
                             objects_initial=result.objects_initial,
                             objects_removed=result.objects_removed,
                             basket_emptied=result.basket_emptied,
                             grasp_attempts=result.grasp_attempts,
                             grasp_failures=result.grasp_failures,
                             first_try_successes=result.first_try_successes,
                             stop_reason=result.stop_reason, message=result.message,
                             total_time=result.total_time, log_file=result.log_file)
    run = SimpleNamespace(summary=summary, stop_reason=result.stop_reason,
                          message=result.message if status_name == 'succeeded'
                          else f'goal {status_name}: {result.message}')
    state, _ = client.call(SceneState, '/robot_driver/scene_state', SceneState.Request(), 30.0)
    basket = None
    if state is not None and state.success and not state.table_top:
        basket = msg_to_basket(state.basket)
    plan_calls = [dict(seconds=float(r.get('timings', {}).get('plan', 0.0)),
                       attempt=r.get('attempt')) for r in attempts]
    timings = dict(scene_s=time.perf_counter() - started, reset_s=reset_s,
                   run_s=float(result.total_time))
    scene = scene_result(spec.scene_spec, list(reset.object_names), run, attempts, plan_calls,
                         timings, hand_profile(spec.hand), basket)
    scene.summary['goal_status'] = status_name
    if state is not None and state.success:
        scene.summary['objects_left_ground_truth'] = int(state.objects_in_basket)
    if status_name != 'succeeded':
        scene.error = f'goal {status_name}: {result.message}'
    return scene, ''


def run(args: argparse.Namespace) -> int:
    """Start the graph, run the scenes of every planner, print and write the summaries."""
    from bin_picking.benchmarks import report
    from bin_picking.benchmarks.node_graph import GraphClient, NODE_NAMES, NodeGraph
    from bin_picking.benchmarks.scenes import SceneSpec
    from bin_picking.benchmarks.summaries import machine_description, summarise
    if args.runs < 1 or args.objects < 1:
        print('bench empty-basket-graph: --runs and --objects must be at least 1',
              file=sys.stderr)
        return 2
    try:
        parameters = _node_parameters(args.parameters)
    except ValueError as error:
        print(f'bench empty-basket-graph: {error}', file=sys.stderr)
        return 2
    out = Path(args.out or 'results/bench/empty-basket-graph')
    out.mkdir(parents=True, exist_ok=True)
    wall_started = time.perf_counter()
    summaries: List[Dict] = []
    unavailable: Dict[str, str] = {}
    with NodeGraph(str(out / 'graph')) as graph:
        for name in NODE_NAMES:
            extra = list(parameters.get(name, []))
            if name == 'executive':
                extra = [f'log_directory:={(out / "logs").resolve()}'] + extra
            graph.start(name, extra)
        print(f'bench empty-basket-graph: ROS_DOMAIN_ID {graph.domain_id}, node logs in '
              f'{graph.run_dir}', file=sys.stderr)
        with GraphClient('empty_basket_graph_bench') as client:
            missing = client.wait_for_nodes(graph, NODE_NAMES, 180.0)
            if missing:
                print(f'bench empty-basket-graph: nodes not up: {missing}', file=sys.stderr)
                for name in missing:
                    print(graph.output(name)[-1500:], file=sys.stderr)
                return 3
            hand = 'pg70'
            for planner in args.planner:
                results, errors = [], []
                for index in range(args.runs):
                    scene_spec = SceneSpec('empty-basket', planner, index, args.seed + index,
                                           args.objects, args.object_set, False,
                                           hand_profile=hand, max_attempts=args.max_attempts,
                                           max_consecutive_failures=args.max_consecutive_failures,
                                           time_limit=args.time_limit)
                    spec = SimpleNamespace(scene_spec=scene_spec, planner=planner, index=index,
                                           seed=args.seed + index, object_count=args.objects,
                                           object_set=args.object_set,
                                           allow_fallback=args.fallback,
                                           max_attempts=args.max_attempts,
                                           max_consecutive_failures=(
                                               args.max_consecutive_failures), hand=hand)
                    scene, why = run_graph_scene(client, spec, args.time_limit)
                    dead = graph.dead_nodes()
                    if scene is None:
                        errors.append(f'scene {index} (seed {spec.seed}): {why}'
                                      + (f'; nodes died: {dead}' if dead else ''))
                        print(f'[{planner} #{index}] not run: {errors[-1]}', file=sys.stderr)
                    else:
                        results.append(scene)
                        s = scene.summary
                        print(f'[{planner} #{index}] seed {spec.seed}: '
                              f'{s["objects_removed"]}/{len(scene.objects_placed)} removed, '
                              f'{s["grasp_attempts"]} attempts, {s["grasp_failures"]} '
                              f'failures, {scene.stop_reason} ({s["goal_status"]}), '
                              f'{scene.timings["scene_s"]:.0f} s', file=sys.stderr, flush=True)
                    if dead:
                        errors.append(f'nodes died: {dead}')
                        break
                if not results:
                    unavailable[planner] = '; '.join(errors) or 'no scene ran'
                    continue
                summary = summarise('empty-basket', planner, results)
                summary.update(
                    command='bin-picking ' + ' '.join(sys.argv[1:]), through='ros graph',
                    node_errors=errors, goals_not_succeeded=sum(
                        r.summary.get('goal_status') != 'succeeded' for r in results),
                    settings=dict(runs=args.runs, objects=args.objects,
                                  object_set=args.object_set, seed=args.seed,
                                  table_top=False, hand=hand, camera='kinect', workers=1,
                                  max_attempts=args.max_attempts,
                                  max_consecutive_failures=args.max_consecutive_failures,
                                  time_limit=args.time_limit, parameters=args.parameters),
                    machine=machine_description(),
                    wall_time_s=float(sum(r.timings.get('scene_s', 0.0) for r in results)))
                summaries.append(summary)
                with open(out / f'empty-basket-graph_{planner}.json', 'w') as stream:
                    json.dump(summary, stream, indent=2)
                with open(out / f'empty-basket-graph_{planner}_scenes.json', 'w') as stream:
                    json.dump([asdict(r) for r in results], stream, indent=1)
        codes = graph.stop()
    if not summaries:
        print('bench empty-basket-graph: no planner could run: ' + '; '.join(
            f'{k}: {v}' for k, v in unavailable.items()), file=sys.stderr)
        return 1
    text = report.markdown_report('empty-basket', summaries, unavailable,
                                  time.perf_counter() - wall_started)
    text = text.replace('## `empty-basket`', '## `empty-basket` through the ROS graph', 1)
    errors = [f'- {s["planner"]}: {e}' for s in summaries for e in s['node_errors']]
    if errors:
        text += '\nNode-level errors:\n\n' + '\n'.join(errors) + '\n'
    text += f'\nNode exit codes: {codes}\n'
    (out / 'empty-basket-graph.md').write_text(text)
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(summaries, indent=2))
    failed = any(s['node_errors'] or s['goals_not_succeeded'] for s in summaries)
    return 1 if failed or unavailable else 0
