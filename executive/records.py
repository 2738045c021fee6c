"""Records of a run: a JSON Lines attempt log and the HAF paper's Table II / III summary.

Every line is written, flushed and fsync'ed before the call returns, so a crash of any node
(or of the executive itself) loses no line already written. The summary of a run holds the
columns of Table II (objects removed, basket emptied, grasp failures) and Table III
(failures / tries per object); :func:`format_table_ii` and :func:`format_table_iii` print
several runs side by side like the paper.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Dict, IO, List, Optional, Sequence

import numpy as np

from bin_picking.outcomes import REMOVAL_OUTCOMES


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f'not JSON serialisable: {type(value).__name__}')


def default_log_directory(configured: str = '') -> Path:
    """Folder of the run records: ``configured``, else $ROS_LOG_DIR/bin_picking_runs, else
    ~/.ros/log/bin_picking_runs."""
    if configured:
        return Path(os.path.expanduser(configured))
    base = os.environ.get('ROS_LOG_DIR') or os.path.join(os.path.expanduser('~'), '.ros', 'log')
    return Path(base) / 'bin_picking_runs'


class AttemptLog:
    """Append-only JSON Lines file; each :meth:`write` is durable when it returns."""

    def __init__(self, path: os.PathLike) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream: Optional[IO[str]] = open(self.path, 'a', encoding='utf-8')
        self.lines_written = 0

    @classmethod
    def new_run(cls, directory: os.PathLike, prefix: str = 'empty_basket') -> 'AttemptLog':
        """A new log file ``<prefix>_<UTC time>_<pid>.jsonl`` in ``directory``."""
        stamp = time.strftime('%Y%m%dT%H%M%S', time.gmtime())
        name = f'{prefix}_{stamp}_{os.getpid()}_{time.monotonic_ns() % 100000:05d}.jsonl'
        return cls(Path(directory) / name)

    def write(self, record: Dict[str, Any]) -> None:
        """Append one record (a JSON object on one line), flush and fsync it."""
        if self._stream is None:
            raise ValueError(f'attempt log {self.path} is closed')
        line = json.dumps(dict(record, wall_time=time.time()), default=_json_default,
                          allow_nan=False, separators=(',', ':'))
        self._stream.write(line + '\n')
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self.lines_written += 1

    def close(self) -> None:
        """Close the file (further writes raise ValueError)."""
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    def __enter__(self) -> 'AttemptLog':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_log(path: os.PathLike) -> List[Dict[str, Any]]:
    """All records of a JSON Lines log (a truncated last line, from a crash, is skipped)."""
    records = []
    with open(path, encoding='utf-8') as stream:
        for line in stream:
            line = line.strip()
            if not line:
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return records


@dataclass
class RunSummary:
    """One run as a row of Table II and a column of Table III (HAF paper)."""

    run: str
    planner: str
    objects_initial: int
    objects_removed: int
    basket_emptied: bool
    grasp_attempts: int
    grasp_failures: int
    first_try_successes: int
    stop_reason: str
    message: str
    total_time: float
    failures_per_object: Dict[str, int] = field(default_factory=dict)
    tries_per_object: Dict[str, int] = field(default_factory=dict)
    outcomes: Dict[str, int] = field(default_factory=dict)
    ground_truth: bool = False
    log_file: str = ''
    no_grasp_cause: str = ''      # NoGraspCause value when stop_reason is no_grasps

    def to_dict(self) -> Dict[str, Any]:
        """JSON-ready dictionary."""
        return asdict(self)


def summarise_attempts(records: Sequence[Dict[str, Any]], run: str, planner: str,
                       objects_initial: int, basket_emptied: bool, stop_reason: str,
                       message: str, total_time: float, objects_removed: Optional[int] = None,
                       ground_truth: bool = False, log_file: str = '',
                       no_grasp_cause: str = '') -> RunSummary:
    """A RunSummary from the run's ``attempt`` records (other record types are ignored).

    An attempt's object is its ``object_name`` (the held object on success, the object the
    grasp aimed at otherwise when known, else ``'unknown'``). A first-try success is an
    object removed with no failed attempt aimed at it (at its name, since the last removal
    of an object of that name: objects of a set may share a name). ``objects_removed`` defaults to
    the number of objects held in successful attempts.
    """
    failures: Dict[str, int] = {}
    tries: Dict[str, int] = {}
    outcomes: Dict[str, int] = {}
    failed_since_removal: Dict[str, int] = {}   # objects may share a name (a cube set)
    removed = 0
    first_try = 0
    attempts = failures_total = 0
    for record in records:
        if record.get('type') != 'attempt':
            continue
        attempts += 1
        outcome = record.get('outcome', '')
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
        if record.get('kind') == 'push':    # a recovery push: an attempt that removes
            failures_total += 1             # nothing, not a grasp of one object (Table III)
            continue
        held = list(record.get('held_objects') or [])
        names = held if outcome in REMOVAL_OUTCOMES and held else \
            [record.get('object_name') or 'unknown']
        for name in names:
            tries[name] = tries.get(name, 0) + 1
        if outcome in REMOVAL_OUTCOMES:
            removed += max(1, len(held))
            first_try += sum(1 for name in names if failed_since_removal.get(name, 0) == 0)
            for name in names:
                failed_since_removal[name] = 0
        else:
            failures_total += 1
            name = names[0]
            failures[name] = failures.get(name, 0) + 1
            failed_since_removal[name] = failed_since_removal.get(name, 0) + 1
    for name in tries:
        failures.setdefault(name, 0)
    return RunSummary(
        run=run, planner=planner, objects_initial=int(objects_initial),
        objects_removed=int(removed if objects_removed is None else objects_removed),
        basket_emptied=bool(basket_emptied), grasp_attempts=attempts,
        grasp_failures=failures_total, first_try_successes=first_try, stop_reason=stop_reason,
        message=message, total_time=float(total_time), failures_per_object=failures,
        tries_per_object=tries, outcomes=outcomes, ground_truth=ground_truth,
        log_file=log_file, no_grasp_cause=str(no_grasp_cause))


def format_table_ii(summaries: Sequence[RunSummary]) -> str:
    """Table II of the HAF paper: one row per run and a Sum row."""
    header = f'{"Run":<6}{"Objects Removed":>17}{"Basket Emptied":>16}{"Grasp Failures":>16}' \
             f'{"Attempts":>10}{"Time [s]":>10}  Stop reason'
    lines = [header, '-' * len(header)]
    for index, summary in enumerate(summaries, start=1):
        removed = f'{summary.objects_removed}/{summary.objects_initial}'
        lines.append(f'{index:<6}{removed:>17}{"yes" if summary.basket_emptied else "no":>16}'
                     f'{summary.grasp_failures:>16}{summary.grasp_attempts:>10}'
                     f'{summary.total_time:>10.1f}  {summary.stop_reason}')
    if summaries:
        removed = sum(s.objects_removed for s in summaries)
        initial = sum(s.objects_initial for s in summaries)
        emptied = sum(1 for s in summaries if s.basket_emptied)
        lines.append('-' * len(header))
        lines.append(f'{"Sum":<6}{f"{removed}/{initial}":>17}'
                     f'{f"{emptied}/{len(summaries)}":>16}'
                     f'{sum(s.grasp_failures for s in summaries):>16}'
                     f'{sum(s.grasp_attempts for s in summaries):>10}'
                     f'{sum(s.total_time for s in summaries):>10.1f}')
        first = sum(s.first_try_successes for s in summaries)
        lines.append(f'First-try successes: {first}/{removed} objects removed')
    return '\n'.join(lines)


def format_table_iii(summaries: Sequence[RunSummary]) -> str:
    """Table III of the HAF paper: grasp failures per object and run ('-' = not tried),
    last column failures / tries."""
    names = sorted({name for s in summaries for name in s.tries_per_object})
    width = max([12] + [len(name) + 2 for name in names])
    label = 'Obj \\ Run'
    header = f'{label:<{width}}' + ''.join(f'{i:>5}' for i in range(1, len(summaries) + 1)) \
        + '      Sum'
    lines = [header, '-' * len(header)]
    for name in names:
        cells = []
        for summary in summaries:
            cells.append(f'{summary.failures_per_object.get(name, 0):>5}'
                         if name in summary.tries_per_object else f'{"-":>5}')
        failures = sum(s.failures_per_object.get(name, 0) for s in summaries)
        tries = sum(s.tries_per_object.get(name, 0) for s in summaries)
        lines.append(f'{name:<{width}}' + ''.join(cells) + f'{f"{failures}/{tries}":>9}')
    lines.append('-' * len(header))
    failures = sum(s.grasp_failures for s in summaries)
    tries = sum(s.grasp_attempts for s in summaries)
    lines.append(f'{"Sum":<{width}}' + ''.join(f'{s.grasp_failures:>5}' for s in summaries)
                 + f'{f"{failures}/{tries}":>9}')
    return '\n'.join(lines)


def write_summary(summary: RunSummary, directory: os.PathLike, stem: str) -> Dict[str, Path]:
    """Write ``<stem>_summary.json`` and ``<stem>_summary.txt`` (both tables); return paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    json_path = directory / f'{stem}_summary.json'
    text_path = directory / f'{stem}_summary.txt'
    for path, text in ((json_path, json.dumps(summary.to_dict(), indent=2,
                                              default=_json_default)),
                       (text_path, format_summary_text(summary))):
        temporary = path.with_suffix(path.suffix + '.tmp')
        with open(temporary, 'w', encoding='utf-8') as stream:
            stream.write(text + '\n')
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    return {'json': json_path, 'text': text_path}


def format_summary_text(summary: RunSummary) -> str:
    """Both tables for one run, with the stop reason and message."""
    truth = 'ground truth from the simulator' if summary.ground_truth else \
        'estimated from the point cloud'
    return '\n'.join([
        f'Empty the basket: planner {summary.planner}, stopped: {summary.stop_reason} '
        f'({summary.message})',
        f'Objects counted: {truth}. Log: {summary.log_file}',
        '', 'Table II (HAF paper form)', format_table_ii([summary]),
        '', 'Table III (grasp failures per object)', format_table_iii([summary])])
