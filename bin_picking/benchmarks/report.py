"""Markdown tables and PNG plots of the protocol benchmarks (planners side by side).

Input: the summary objects of :func:`bin_picking.benchmarks.summaries.summarise`, one per
planner. Tables follow the papers: HAF Table II (runs), III (failures per object), IV
(failure causes); LoCoMo Table I (single objects); the clutter-removal rates of VGN.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Sequence

import numpy as np

from bin_picking.benchmarks.summaries import FAILURE_CLASS_ORDER, machine_description
from bin_picking.benchmarks.summaries import PAPER_FIGURES


# the aims beyond the papers: grasp success (single-object success) per protocol
TARGETS = {'empty-basket': 0.90, 'pile': 0.90, 'single-object': 0.97}


def _percent(value: float) -> str:
    return f'{100.0 * value:.1f} %'


def _row(cells: Sequence[str]) -> str:
    return '| ' + ' | '.join(str(c) for c in cells) + ' |'


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> List[str]:
    lines = [_row(header), _row(['---'] * len(header))]
    lines += [_row(row) for row in rows]
    return lines


def headline_rows(protocol: str, summaries: Sequence[Dict]) -> List[List[str]]:
    """The main comparison rows (metric, one value per planner, the paper's figure)."""
    paper = PAPER_FIGURES.get(protocol, {})
    rows: List[List[str]] = []

    def add(label: str, values: List[str], paper_value: str = '') -> None:
        rows.append([label] + values + [paper_value])

    def each(function) -> List[str]:
        return [function(s) for s in summaries]

    if protocol == 'single-object':
        add('success rate (1st grasp)',
            each(lambda s: f'{_percent(s["success_rate"])} '
                           f'({s["objects_removed"]}/{s["runs"]})'),
            _percent(paper.get('success_rate', 0.0)) + ' (96/105)')
        add('objects x poses', each(lambda s: f'{len(s["per_object_success"])} x '
                                              f'{s["settings"]["runs"]}'), '21 x 5')
    else:
        add('objects removed', each(lambda s: f'{s["objects_removed"]}/{s["objects_total"]}'),
            paper.get('objects_removed', ''))
        if protocol == 'empty-basket':
            add('baskets emptied', each(lambda s: f'{s["baskets_emptied"]}/{s["runs"]}'),
                paper.get('baskets_emptied', ''))
        else:
            add('declutter rate', each(lambda s: _percent(s['declutter_rate'])), '')
            add('rounds cleared', each(lambda s: f'{s["baskets_emptied"]}/{s["runs"]}'), '')
    add('grasp failures / attempts',
        each(lambda s: f'{s["grasp_failures"]}/{s["grasp_attempts"]}'),
        paper.get('grasp_failures', ''))
    add('grasp success rate', each(lambda s: _percent(s['grasp_success_rate'])),
        _percent(paper['grasp_success_rate']) if 'grasp_success_rate' in paper else '')
    if any(s.get('recovery_pushes', 0) for s in summaries):
        add('recovery pushes (in the attempts and failures above) / followed by a removal',
            each(lambda s: f'{s.get("recovery_pushes", 0)} / '
                           f'{s.get("pushes_followed_by_a_removal", 0)}'), '')
        add('grasp success rate, pushes left out',
            each(lambda s: _percent(s.get('grasp_success_rate_without_pushes', 0.0))), '')
    if protocol != 'single-object':
        add('first-try successes',
            each(lambda s: f'{s["first_try_successes"]}/{s["objects_removed"]}'),
            paper.get('first_try_successes', paper.get('first_attempts', '')))
    add('runs ended with objects left, no grasp',
        each(lambda s: str(s['runs_ended_without_grasp'])), '')
    if any(s.get('scenes_crashed', 0) for s in summaries):
        add('scenes crashed (exception in a core; not counted above)',
            each(lambda s: str(s.get('scenes_crashed', 0))), '')
    add('mean / median planning time',
        each(lambda s: f'{s["mean_planning_s"]:.2f} / {s["median_planning_s"]:.2f} s'),
        {'empty-basket': '2-3 s', 'single-object': '13.5 s (1500 hypotheses)'}.get(
            protocol, ''))
    if any('picks_per_hour_simulated' in s for s in summaries):
        add('time per attempt: simulated (robot) / wall',
            each(lambda s: f'{s.get("simulated_s_per_attempt", 0.0):.1f} / '
                           f'{s.get("wall_s_per_attempt", 0.0):.1f} s'), '')
        add('picks per hour of simulated time',
            each(lambda s: f'{s.get("picks_per_hour_simulated", 0.0):.0f}'), '')
        add("driver's motion planning per attempt (median / p95)",
            each(lambda s: f'{s.get("driver_motion_planning_s_median", 0.0):.2f} / '
                           f'{s.get("driver_motion_planning_s_p95", 0.0):.2f} s'), '')
        add('grasps chosen but not planned (motion-plan check)',
            each(lambda s: str(s.get('grasps_not_planned', 0))), '')
        add('collisions in transit', each(lambda s: str(s.get('collisions_in_transit', 0))),
            '')
    return rows


def failure_rows(summaries: Sequence[Dict]) -> List[List[str]]:
    """Failure causes (Table IV classes plus collisions): count and share per planner."""
    rows = []
    for name in FAILURE_CLASS_ORDER:
        cells = []
        for s in summaries:
            count = int(s['failure_causes'].get(name, 0))
            # grasps chosen but not planned count too (they are no executed attempt)
            total = max(1, int(s['grasp_failures']) + int(s.get('grasps_not_planned', 0)))
            cells.append(f'{count} ({100.0 * count / total:.0f} %)' if count else '0')
        rows.append([name] + cells)
    kinds = sorted({kind for s in summaries for kind in s.get('collisions_with', {})})
    for kind in kinds:
        rows.append([f'... collision with {kind}' if kind != 'robot in collision at the '
                     'pre-grasp pose' else f'... {kind}']
                    + [str(s.get('collisions_with', {}).get(kind, 0)) for s in summaries])
    outcomes = sorted({o for s in summaries for o in s.get('failed_grasps_on_basket', {})})
    for outcome in outcomes:
        rows.append([f'... {outcome} with the basket between the pads']
                    + [str(s.get('failed_grasps_on_basket', {}).get(outcome, 0))
                       for s in summaries])
    rows.append(['sum'] + [str(s['grasp_failures'] + s.get('grasps_not_planned', 0))
                           if s.get('grasps_not_planned') else str(s['grasp_failures'])
                           for s in summaries])
    if any(s.get('grasps_not_planned') for s in summaries):
        rows.append(['... of which chosen but not planned (no attempt)']
                    + [str(s.get('grasps_not_planned', 0)) for s in summaries])
    return rows


def per_object_rows(summaries: Sequence[Dict], single: bool) -> List[List[str]]:
    """Table III (failures / tries per object) or Table I (successes / trials)."""
    key = 'per_object_success' if single else 'per_object'
    names = sorted({name for s in summaries for name in s.get(key, {})})
    rows = []
    for name in names:
        cells = []
        for s in summaries:
            entry = s.get(key, {}).get(name)
            if entry is None:
                cells.append('-')
            elif single:
                cells.append(f'{entry["successes"]}/{entry["trials"]}')
            else:
                cells.append(f'{entry["failures"]}/{entry["tries"]}' if entry['tries']
                             else '-')
        rows.append([name] + cells)
    return rows


def run_rows(summary: Dict) -> List[List[str]]:
    """Table II of the HAF paper for one planner: one row per run."""
    rows = []
    for run in summary['per_run']:
        rows.append([str(run['index'] + 1), str(run['seed']),
                     f'{run["objects_removed"]}/{run["objects_placed"]}',
                     'yes' if run['basket_emptied'] else 'no', str(run['grasp_failures']),
                     str(run['grasp_attempts']), str(run['first_try_successes']),
                     run['stop_reason']])
    return rows


def _scenes_text(settings: Dict) -> str:
    support = 'basket'
    if settings['table_top']:
        support = ('table, table top an obstacle of the checks'
                   if settings.get('table_obstacle', False) else 'table, not in the checks')
    extra = ''.join(f', {section}.{name}={value}'
                    for section, name, value in settings.get('overrides', []))
    return (f'{settings["runs"]} x {settings["objects"]} ({settings["object_set"]} objects, '
            f'{support}{extra}, hand {settings["hand"]}, '
            f'camera {settings["camera"]}, seed {settings["seed"]})')


def markdown_report(protocol: str, summaries: Sequence[Dict], unavailable: Dict[str, str],
                    wall_time: float) -> str:
    """The whole Markdown report of one protocol run."""
    planners = [s['planner'] for s in summaries]
    paper = PAPER_FIGURES.get(protocol, {})
    machine = summaries[0].get('machine') or machine_description()
    lines = [f'## `{protocol}`: ' + ', '.join(planners), '',
             'Command: ' + ', '.join(sorted({f'`{s.get("command", "")}`'
                                             for s in summaries})) + '  ',
             f'Machine: {machine["cpu_count"]} cores ({machine["cpu"]}), Python '
             f'{machine["python"]}; wall time {wall_time:.0f} s; worker processes: '
             + ', '.join(f'{s["planner"]} {s["settings"]["workers"]}' for s in summaries)
             + '.  ',
             'Scenes: ' + '; '.join(sorted({_scenes_text(s['settings'])
                                           for s in summaries})) + '.', '']
    lines += _table(['metric'] + planners + [f'paper ({paper.get("source", "-")})'],
                    headline_rows(protocol, summaries))
    lines += ['', 'Failure causes (classes of the HAF paper\'s Table IV, plus collisions):', '']
    lines += _table(['cause'] + planners, failure_rows(summaries))
    causes = sorted({c for s in summaries for c in s.get('scenes_left_unfinished', {})})
    if causes:
        lines += ['', 'Why scenes ended with objects left (scenes):', '']
        lines += _table(['cause'] + planners,
                        [[cause] + [str(s.get('scenes_left_unfinished', {}).get(cause, 0))
                                    for s in summaries] for cause in causes])
    lines += ['', 'How scenes ended: ' + '; '.join(
        f'{s["planner"]}: ' + ', '.join(f'{k} {v}' for k, v in sorted(s['stop_reasons'].items()))
        for s in summaries), '']
    single = protocol == 'single-object'
    if any(s.get('per_family') for s in summaries):
        from bin_picking.benchmarks.families import family_rows
        lines += [('Per family, first-grasp success (successes / trials):' if single else
                   'Per family, objects removed, grasp success (failures / attempts aimed at '
                   'the family):'), '']
        lines += _table(['family'] + planners, family_rows(summaries, single)) + ['']
    lines += [('Per object, successes / trials (LoCoMo Table I):' if single else
               'Per object, failures / tries (HAF Table III):'), '']
    lines += _table(['object'] + planners, per_object_rows(summaries, single))
    if not single:
        for s in summaries:
            lines += ['', f'Runs of {s["planner"]} (HAF Table II form):', '']
            lines += _table(['run', 'seed', 'removed', 'emptied', 'failures', 'attempts',
                             'first tries', 'stop'], run_rows(s))
    if unavailable:
        lines += [''] + [f'- {name}: not run ({why})' for name, why in unavailable.items()]
    return '\n'.join(lines) + '\n'


def plot_protocol(protocol: str, summaries: Sequence[Dict], path: Path) -> Path:
    """PNG with three panels: success rates, failure causes (stacked), planning times."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    planners = [s['planner'] for s in summaries]
    x = np.arange(len(planners))
    figure, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    rates = [('grasp success', [s['grasp_success_rate'] for s in summaries])]
    if protocol == 'single-object':
        rates.append(('single-object success', [s['success_rate'] for s in summaries]))
    else:
        rates.append(('objects removed', [s['removal_rate'] for s in summaries]))
        rates.append(('scenes cleared', [s['baskets_emptied'] / max(1, s['runs'])
                                         for s in summaries]))
    width = 0.8 / len(rates)
    for k, (label, values) in enumerate(rates):
        bars = axes[0].bar(x + (k - (len(rates) - 1) / 2) * width, 100 * np.asarray(values),
                           width, label=label)
        axes[0].bar_label(bars, fmt='%.0f', fontsize=7)
    paper = PAPER_FIGURES.get(protocol, {})
    reference = paper.get('success_rate', paper.get('grasp_success_rate'))
    if reference:
        axes[0].axhline(100 * reference, color='k', linestyle='--', linewidth=1.0,
                        label=f'paper {100 * reference:.1f} %')
    target = TARGETS.get(protocol)
    if target:
        axes[0].axhline(100 * target, color='tab:red', linestyle=':', linewidth=1.0,
                        label=f'target {100 * target:.0f} %')
    axes[0].set_xticks(x, planners)
    axes[0].set_ylim(0, 135)
    axes[0].set_yticks(range(0, 101, 20))
    axes[0].set_ylabel('%')
    axes[0].set_title(f'{protocol}: rates')
    axes[0].legend(fontsize=7, loc='upper center', ncol=3)
    bottom = np.zeros(len(planners))
    for name in FAILURE_CLASS_ORDER:
        values = np.array([s['failure_causes'].get(name, 0) for s in summaries], dtype=float)
        axes[1].bar(x, values, 0.6, bottom=bottom, label=name)
        bottom += values
    axes[1].set_xticks(x, planners)
    axes[1].set_ylim(0, max(1.0, float(bottom.max()) * 1.15))
    axes[1].set_ylabel('failed grasps')
    axes[1].set_title('failure causes')
    axes[1].legend(fontsize=7)
    axes[2].bar(x, [s['mean_planning_s'] for s in summaries], 0.6, color='tab:gray',
                label='mean')
    axes[2].scatter(x, [s['median_planning_s'] for s in summaries], color='k', zorder=3,
                    label='median')
    axes[2].set_xticks(x, planners)
    axes[2].set_ylabel('s per planning call')
    axes[2].set_title('planning time')
    axes[2].legend(fontsize=7)
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
