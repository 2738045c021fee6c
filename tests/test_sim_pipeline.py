"""The simulated pipeline (bin_picking.sim_pipeline): the loop's stages on the SimCell."""
import ast
import logging
from pathlib import Path

import pytest

from bin_picking.executive.records import AttemptLog
from bin_picking.executive.settings import load_executive_settings
from bin_picking.outcomes import GraspOutcome, GraspPhase, StopReason

REPO = Path(__file__).resolve().parent.parent


def _imports(path: Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.module
        elif isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)


def test_the_executive_does_not_know_the_simulator():
    for path in sorted((REPO / 'executive').glob('*.py')):
        for module in _imports(path):
            assert 'robot_driver' not in module and 'sim_pipeline' not in module, \
                f'{path.name} imports {module}'


@pytest.fixture(scope='module')
def cube_cell():
    from bin_picking.robot_driver.sim_cell import load_cell_settings, SimCell
    with SimCell(load_cell_settings(object_count=1, object_set='cube')) as cell:
        yield cell


@pytest.mark.parametrize('planner', ['baseline', 'haf'])
def test_one_run_on_a_cube_records_structured_fields(cube_cell, tmp_path, planner):
    """Outcome and phase of every attempt are enum values; the planner's core time is the
    wall time of its call, not more (HAF's stage times were once summed with their total,
    counting HAF twice)."""
    from bin_picking.planning import make_planner
    from bin_picking.sim_pipeline import run_request, SimPipeline
    cube_cell.reset(3, object_count=1, object_set='cube')
    settings = load_executive_settings(hand_profile=cube_cell.hand.name, max_attempts=2)
    pipeline = SimPipeline(cube_cell, settings, {planner: make_planner(planner, cube_cell.hand)})
    perception = pipeline.perceive()
    assert perception.viewpoint is not None and perception.viewpoint.shape == (3,)
    assert perception.basket is not None and len(perception.object_points) > 100
    with AttemptLog(tmp_path / 'run.jsonl') as log:
        result = pipeline.run(run_request(planner, 2, 2, 300.0), log)
    assert isinstance(result.stop_reason, StopReason)
    assert pipeline.plan_calls and pipeline.plan_calls[0]['planner'] == planner
    assert pipeline.attempt_records, result.message
    for record in pipeline.attempt_records:
        assert GraspOutcome(record['outcome']) in GraspOutcome
        assert GraspPhase(record['phase']) in GraspPhase
        core = record['timings']['planner_core'][planner]
        assert 0.0 < core <= record['timings']['plan'] + 1e-6   # not counted twice


def test_a_planner_not_given_is_unavailable_and_the_run_says_so(cube_cell, tmp_path):
    from bin_picking.sim_pipeline import run_request, SimPipeline
    cube_cell.reset(4, object_count=1, object_set='cube')
    settings = load_executive_settings(hand_profile=cube_cell.hand.name)
    pipeline = SimPipeline(cube_cell, settings, {})
    with AttemptLog(tmp_path / 'run.jsonl') as log:
        result = pipeline.run(run_request('haf', 2, 2, 300.0), log)
    assert result.stop_reason is StopReason.ERROR
    assert 'haf' in result.message


def test_start_planners_logs_a_planner_that_cannot_start(caplog):
    from bin_picking.hand_geometry import hand_profile
    from bin_picking.sim_pipeline import start_planners
    hand = hand_profile('pg70')
    with caplog.at_level(logging.WARNING, logger='bin_picking.sim_pipeline'):
        planners = start_planners(['baseline', 'haf'], hand,
                                  overrides={'haf': {'model_path': '/no/such/model.npz'}})
    assert list(planners) == ['baseline']
    assert any('planner haf is not available' in r.getMessage() for r in caplog.records)
    with pytest.raises(RuntimeError, match='planner haf is not available'):
        start_planners(['haf'], hand, required=['haf'],
                       overrides={'haf': {'model_path': '/no/such/model.npz'}})
