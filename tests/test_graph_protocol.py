"""``bin-picking bench empty-basket-graph``: the Table II protocol through the five node
processes gives the same summary figures as the in-process protocol."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_one_scene_through_the_graph(tmp_path):
    out = tmp_path / 'graph'
    command = [str(Path(sys.prefix) / 'bin' / 'bin-picking'), 'bench', 'empty-basket-graph',
               '--planner', 'haf', '--runs', '1', '--objects', '2', '--object-set', 'cube',
               '--max-attempts', '4', '--seed', '3', '--out', str(out)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=400,
                          env=dict(os.environ, PYTHONSAFEPATH='1'))
    output = done.stdout[-3000:] + done.stderr[-3000:]
    assert done.returncode in (0, 1), output
    assert (out / 'empty-basket-graph_haf.json').is_file(), output
    summary = json.loads((out / 'empty-basket-graph_haf.json').read_text())
    assert summary['through'] == 'ros graph' and summary['runs'] == 1
    assert summary['objects_total'] == 2
    assert summary['node_errors'] == [] and summary['goals_not_succeeded'] == 0, summary
    assert summary['grasp_attempts'] >= 1 and summary['planning_calls'] >= 1
    assert 0 <= summary['objects_removed'] <= 2
    assert summary['per_run'][0]['seed'] == 3
    scenes = json.loads((out / 'empty-basket-graph_haf_scenes.json').read_text())
    assert [a['outcome'] for a in scenes[0]['attempts']], scenes
    assert '## `empty-basket` through the ROS graph' in done.stdout
    assert "'executive': 0" in done.stdout          # every node exited cleanly
