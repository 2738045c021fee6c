"""The outcome vocabulary (bin_picking.outcomes) and the checks in settings declarations."""
from dataclasses import dataclass
from pathlib import Path
from typing import Tuple

import pytest

from bin_picking.outcomes import FailureClass, FeasibilityRejection, GraspOutcome
from bin_picking.outcomes import no_grasp_cause, NoGraspCause, REMOVAL_OUTCOMES, StopReason
from bin_picking.settings import settings_from_mapping, SettingsError, setting

INTERFACES = Path(__file__).resolve().parent.parent / 'bin_picking_interfaces'


def _srv_constants(path: Path, prefix: str) -> dict:
    constants = {}
    for line in path.read_text().split('---')[0].splitlines():
        line = line.split('#', 1)[0].strip()
        if line.startswith('string ') and '=' in line:
            name, value = line[len('string '):].split('=', 1)
            if name.startswith(prefix):
                constants[name.strip()] = value.strip()
    return constants


def test_execute_grasp_srv_constants_match_the_outcome_enum():
    constants = _srv_constants(INTERFACES / 'srv' / 'ExecuteGrasp.srv', 'OUTCOME_')
    assert constants == {f'OUTCOME_{member.name}': member.value for member in GraspOutcome}


@pytest.mark.ros
def test_generated_execute_grasp_constants_match_the_outcome_enum():
    from bin_picking_interfaces.srv import ExecuteGrasp
    for member in GraspOutcome:
        assert getattr(ExecuteGrasp.Request, f'OUTCOME_{member.name}') == member.value


def test_empty_basket_action_lists_every_stop_reason():
    text = (INTERFACES / 'action' / 'EmptyBasket.action').read_text()
    line = next(line for line in text.splitlines() if line.startswith('string stop_reason'))
    listed = [word.strip() for word in line.split('#', 1)[1].split(',')]
    assert listed == [member.value for member in StopReason]


def test_outcomes_are_strings_in_records_and_classes_follow_table_iv():
    import json
    assert json.dumps({'outcome': GraspOutcome.SLIPPED}) == '{"outcome": "slipped"}'
    assert f'{GraspOutcome.EMPTY_GRASP}' == 'empty_grasp'
    assert GraspOutcome('success') is GraspOutcome.SUCCESS
    assert 'multiple_objects' in REMOVAL_OUTCOMES
    assert GraspOutcome.SUCCESS.failure_class is None
    assert GraspOutcome.UNREACHABLE.failure_class is FailureClass.PATH_PLANNING
    assert GraspOutcome.COLLISION_ON_APPROACH.failure_class is FailureClass.COLLISION
    assert all(member.failure_class is not None for member in GraspOutcome
               if member not in REMOVAL_OUTCOMES)


def test_no_grasp_cause_is_decided_by_the_first_checked_hypothesis():
    unreachable, cloud = FeasibilityRejection.UNREACHABLE, FeasibilityRejection.COLLISION_CLOUD
    assert no_grasp_cause([], blocked=3) is NoGraspCause.ONLY_REPEATS
    assert no_grasp_cause([], blocked=0) is NoGraspCause.INFEASIBLE
    assert no_grasp_cause([[cloud, unreachable], [cloud]], 0) is NoGraspCause.UNREACHABLE
    assert no_grasp_cause([[cloud], [unreachable]], 0) is NoGraspCause.COLLISION
    assert no_grasp_cause([[FeasibilityRejection.CLOSES_ON_BASKET]], 1) is \
        NoGraspCause.COLLISION
    assert no_grasp_cause([[FeasibilityRejection.INVALID_HYPOTHESIS]], 0) is \
        NoGraspCause.INFEASIBLE


@dataclass(frozen=True)
class _Limits:
    low: float = setting('lower limit, m', 0.0, 1.0)
    high: float = setting('upper limit, m', 0.0, 1.0)
    point: Tuple[float, ...] = setting('a point, m', -1.0, 1.0, size=3)

    def check(self) -> None:
        if self.low > self.high:
            raise SettingsError(f'low ({self.low}) must not exceed high ({self.high})')


def test_settings_declaration_checks_list_sizes_and_cross_field_rules():
    assert settings_from_mapping(_Limits, dict(low=0.1, high=0.2, point=[0, 0, 1])).point \
        == (0.0, 0.0, 1.0)
    with pytest.raises(SettingsError, match="'point' must have 3 values, got 2"):
        settings_from_mapping(_Limits, dict(low=0.1, high=0.2, point=[0, 0]))
    with pytest.raises(SettingsError, match='must not exceed'):
        settings_from_mapping(_Limits, dict(low=0.3, high=0.2, point=[0, 0, 0]))


def test_cell_settings_refuse_a_basket_position_of_the_wrong_size():
    from bin_picking.robot_driver.cell_settings import load_cell_settings
    with pytest.raises(SettingsError, match='basket_position'):
        load_cell_settings(basket_position=[0.6, 0.0, 0.1])
    with pytest.raises(SettingsError, match='camera_target'):
        load_cell_settings(camera_target=[0.6, 0.0])


def test_execute_grasp_srv_phase_constants_match_the_phase_enum():
    from bin_picking.outcomes import GraspPhase
    constants = _srv_constants(INTERFACES / 'srv' / 'ExecuteGrasp.srv', 'PHASE_')
    assert constants == {f'PHASE_{member.name}': member.value for member in GraspPhase}


def test_cell_settings_check_rules_across_fields():
    from bin_picking.robot_driver.cell_settings import load_cell_settings
    with pytest.raises(SettingsError, match='camera_position and camera_target coincide'):
        load_cell_settings(camera_position=[0.6, 0.0, 1.0], camera_target=[0.6, 0.0, 1.0])
    with pytest.raises(SettingsError, match='valid pg70 hand'):
        load_cell_settings(hand_pad_length=0.2, hand_finger_length=0.05)
    load_cell_settings(second_camera=False, second_camera_position=[0.0, 0.0, 0.0],
                       second_camera_target=[0.0, 0.0, 0.0])
