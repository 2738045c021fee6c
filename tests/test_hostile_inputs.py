"""The hostile-input corpus (issue 12) against the five real node processes.

Each node is started once for the module (its installed executable and config file) and
reused by every case; a case sends its hostile request, asserts a reply within the case's
bound, ``success=false`` with a message that names what is wrong (the case's patterns), and
a good request served afterwards (:mod:`bin_picking.benchmarks.robustness`). The long cases
(3 million points, 16 concurrent clients) run in ``bin-picking bench robustness``; cases
whose fix has not landed yet (``PENDING`` below) are skipped with the item they wait for.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from bin_picking.benchmarks.robustness import CorpusContext, default_cases, run_case
from conftest import NodeProcess

pytestmark = pytest.mark.ros

CONFIG = Path(sys.prefix) / 'share' / 'bin_picking' / 'config'
NODES = ('robot_driver', 'basket_detector', 'haf_grasp_planner', 'locomo_grasp_planner',
         'executive')
# items of issue 12 whose fix is not on main yet, and the nodes they wait for: their cases
# are skipped, never weakened. Every fix has landed: nothing is pending.
PENDING: dict = {}
# single cases still failing once their item landed: name -> what they wait for
PENDING_CASES: dict = {}
CASES = {case.name: case for case in default_cases()}


@pytest.fixture(scope='module')
def corpus(tmp_path_factory):
    """The five nodes as processes and a client; every process is stopped afterwards."""
    from bin_picking.benchmarks.node_graph import GraphClient
    runs = tmp_path_factory.mktemp('executive_runs')
    processes = {}
    for name in NODES:
        arguments = ['--ros-args', '--params-file', str(CONFIG / f'{name}.yaml')]
        if name == 'executive':
            arguments += ['-p', f'log_directory:={runs}', '-p', 'service_wait:=5.0']
        processes[name] = NodeProcess(name, arguments)
    client = GraphClient('hostile_corpus_client')

    class _Graph:   # what GraphClient.wait_for_nodes needs
        @staticmethod
        def dead_nodes():
            return [n for n, p in processes.items() if p.process.poll() is not None]
    try:
        missing = client.wait_for_nodes(_Graph, NODES, 120.0)
        assert not missing, {name: processes[name].output()[-2000:] for name in missing}
        yield CorpusContext(client, tmp_path_factory.mktemp('corpus'),
                            lambda node: processes[node].output()), processes
    finally:
        client.close()
        for process in processes.values():
            process.stop()


@pytest.mark.parametrize('name', sorted(CASES))
def test_hostile_case(corpus, name):
    context, processes = corpus
    case = CASES[name]
    if case.target in PENDING.get(case.issue, ()):
        pytest.skip(f'waits for the fix of issue {case.issue} ({case.target})')
    if name in PENDING_CASES:
        pytest.skip(f'waits for {PENDING_CASES[name]}')
    started = time.monotonic()
    result = run_case(context, case)
    alive = {n: p.process.poll() is None for n, p in processes.items()}
    assert all(alive.values()), f'a node died during {name}: {alive}'
    assert result.passed, result.describe() + f' ({time.monotonic() - started:.1f} s)'
