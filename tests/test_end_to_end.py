"""End to end: the start script runs all five nodes as processes and empties a basket.

``scripts/empty_basket.sh`` (the installed copy) on a 3-object basket (cube set) with the
LoCoMo planner: the basket must be emptied (ground truth from the driver), the JSON Lines log must
hold one record per attempt with its timings, the summary must be printed, and no process of
the run may be left behind. A second test interrupts a run like Ctrl-C does.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bin_picking.executive.records import read_log

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SCRIPT = Path(sys.prefix) / 'share' / 'bin_picking' / 'scripts' / 'empty_basket.sh'


def _haf_model_installed() -> bool:
    try:
        from bin_picking.haf_grasping.svm import default_model_path
    except ImportError:
        return False
    return default_model_path().is_file()


# the HAF planner needs a trained model; LoCoMo needs none: both planners (merged and
# re-ranked) when the model is installed, else LoCoMo alone
E2E_PLANNER = 'both' if _haf_model_installed() else 'locomo'
# the cube set: graspable by any planner from the top view, so the test checks the graph,
# not the planner's quality (the default set is measured by the benchmarks, see the docs)
E2E_OBJECT_SET = 'cube'
E2E_SEED = 1


def _env() -> dict:
    env = dict(os.environ)
    env.pop('ROS_DOMAIN_ID', None)        # the script picks a free one
    return env


def _stop_group(process: subprocess.Popen) -> None:
    if process.poll() is None:
        try:
            os.killpg(process.pid, signal.SIGTERM)
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=10)
        except ProcessLookupError:
            pass


def _assert_no_process_left(run_dir: Path) -> None:
    groups = list(run_dir.glob('*.pgid'))
    assert len(groups) == 5, f'expected five node process groups, got {groups}'
    deadline = time.monotonic() + 10.0
    for pgid_file in groups:
        pgid = int(pgid_file.read_text())
        while True:
            try:
                os.killpg(pgid, 0)
            except ProcessLookupError:
                break
            assert time.monotonic() < deadline, f'{pgid_file.stem} (group {pgid}) still runs'
            time.sleep(0.2)


def test_start_script_empties_a_three_object_basket(tmp_path):
    assert SCRIPT.is_file(), f'{SCRIPT} is not installed'
    run_dir = tmp_path / 'run'
    process = subprocess.Popen(
        ['bash', str(SCRIPT), '--planner', E2E_PLANNER, '--objects', '3', '--object-set',
         E2E_OBJECT_SET, '--seed', str(E2E_SEED), '--run-dir', str(run_dir), '--wait', '120',
         '--max-attempts', '12'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env(),
        start_new_session=True)
    try:
        output, _ = process.communicate(timeout=170)
    except subprocess.TimeoutExpired:
        _stop_group(process)
        logs = '\n'.join(f'--- {p.name}\n{p.read_text()[-2000:]}' for p in run_dir.glob('*.log'))
        pytest.fail(f'the start script did not finish within 170 s\n{logs}')
    assert process.returncode == 0, output[-4000:]
    assert 'Table II' in output and 'Table III' in output
    _assert_no_process_left(run_dir)

    logs = sorted(run_dir.glob('empty_basket_*.jsonl'))
    assert len(logs) == 1, logs
    lines = [line for line in logs[0].read_text().splitlines() if line.strip()]
    records = read_log(logs[0])
    assert len(records) == len(lines)
    assert records[0]['type'] == 'run_start' and records[-1]['type'] == 'run_end'
    attempts = [r for r in records if r['type'] == 'attempt']
    summary = json.loads(logs[0].with_name(logs[0].stem + '_summary.json').read_text())
    assert summary['ground_truth'] and summary['basket_emptied'], summary
    assert summary['objects_initial'] == 3 and summary['objects_removed'] == 3
    assert summary['stop_reason'] == 'emptied'
    assert len(attempts) == summary['grasp_attempts'] >= 3
    for number, record in enumerate(attempts, start=1):
        assert record['attempt'] == number
        assert record['planner'] in (('haf', 'locomo') if E2E_PLANNER == 'both'
                                     else (E2E_PLANNER,))
        assert set(record['timings']) >= {'perceive', 'plan', 'check', 'execute', 'verify'}
        assert record['outcome'] and 'pose' in record['grasp']
        assert 'objects_seen_left' in record
    removed = [name for r in attempts for name in r['held_objects']]
    assert len(removed) == 3          # (the cube set's objects share one name)


def test_ctrl_c_stops_every_process(tmp_path):
    run_dir = tmp_path / 'run'
    process = subprocess.Popen(
        ['bash', str(SCRIPT), '--planner', E2E_PLANNER, '--objects', '5', '--object-set',
         E2E_OBJECT_SET, '--seed', '2', '--run-dir', str(run_dir), '--wait', '120'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env(),
        start_new_session=True)
    output = []
    try:
        deadline = time.monotonic() + 150
        for line in process.stdout:            # until the first attempt is reported
            output.append(line)
            if line.startswith('[feedback] attempt 1 '):
                break
            assert time.monotonic() < deadline, ''.join(output)
        os.killpg(process.pid, signal.SIGINT)   # what Ctrl-C in a terminal does
        rest, _ = process.communicate(timeout=60)
        output.append(rest)
    finally:
        _stop_group(process)
    text = ''.join(output)
    assert process.returncode == 130, text[-3000:]
    assert 'interrupted' in text
    _assert_no_process_left(run_dir)
    logs = sorted(run_dir.glob('empty_basket_*.jsonl'))
    assert len(logs) == 1
    lines = [line for line in logs[0].read_text().splitlines() if line.strip()]
    records = read_log(logs[0])
    assert len(records) == len(lines) and records[0]['type'] == 'run_start'
    assert any(r['type'] == 'attempt' and r['attempt'] == 1 for r in records)


def test_a_graph_that_does_not_come_up_is_an_error_and_leaves_nothing(tmp_path):
    run_dir = tmp_path / 'run'
    process = subprocess.run(
        ['bash', str(SCRIPT), '--planner', E2E_PLANNER, '--run-dir', str(run_dir),
         '--wait', '0.01'], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=_env(), timeout=120, start_new_session=True)
    # 10 ms: no graph comes up that fast (with 1 s an idle machine sometimes made it, and
    # the run went on)
    assert process.returncode == 3, process.stdout[-3000:]
    assert 'the graph is not complete after 0 s; missing:' in process.stdout
    _assert_no_process_left(run_dir)
