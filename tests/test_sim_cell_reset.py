"""SimCell.reset refusals keep the scene (issue 12.2) and resets say what is where (12.9).

A refused reset (a file that cannot be loaded, a build that fails half-way, a pile of which
nothing stays in the basket) must leave the previous scene exactly as it was: the same
objects at the same poses. A reset whose objects partly fell out of the basket keeps only
the objects in the basket and reports the others.
"""
from __future__ import annotations

import numpy as np
import pytest

from bin_picking.basket_model import BasketModel
from bin_picking.robot_driver.cell_settings import load_cell_settings
from bin_picking.robot_driver.sim_cell import SimCell
from bin_picking.transforms import make_transform
from test_object_sets import urdf_text, WEDGE


@pytest.fixture(scope='module')
def cell():
    with SimCell(load_cell_settings(floating_hand=True)) as sim_cell:
        yield sim_cell


def scene_of(cell: SimCell):
    state = cell.scene_state()
    return [(o.name, o.in_basket, o.removed) for o in state.objects], \
        np.array([o.pose for o in state.objects])


def assert_scene_is(cell: SimCell, expected) -> None:
    names, poses = scene_of(cell)
    assert names == expected[0]
    np.testing.assert_allclose(poses, expected[1], atol=1e-9)


def test_a_urdf_with_a_missing_mesh_is_refused_by_name_and_the_scene_stays(cell, tmp_path):
    cell.reset(seed=4, object_count=3, object_set='primitives')
    cell.remove_object(cell.body_of(cell.scene_state().objects[0].name))   # a grasped one
    before = scene_of(cell)
    (tmp_path / 'broken.urdf').write_text(urdf_text('nope.obj'))
    with pytest.raises(ValueError, match=r'broken\.urdf refers to mesh .nope\.obj.'):
        cell.reset(seed=5, object_count=2, object_set=str(tmp_path))
    assert_scene_is(cell, before)
    assert cell.scene_state().objects_removed == 1


def test_an_obj_that_is_no_mesh_is_refused_by_name_and_the_scene_stays(cell, tmp_path):
    cell.reset(seed=6, object_count=2, object_set='cube')
    before = scene_of(cell)
    (tmp_path / 'garbage.obj').write_text('this is not a mesh\n')
    with pytest.raises(ValueError, match=r'garbage\.obj holds no mesh'):
        cell.reset(seed=7, object_count=2, object_set=str(tmp_path))
    assert_scene_is(cell, before)


def test_a_build_that_fails_half_way_restores_the_previous_scene(cell, tmp_path,
                                                                 monkeypatch):
    cell.reset(seed=8, object_count=3, object_set='primitives')
    box = cell.add_box('crate', (0.05, 0.04, 0.03), (0.5, 0.1, 0.2), mass=0.1)
    cell.settle()
    before = scene_of(cell)
    (tmp_path / 'wedge.obj').write_text(WEDGE)
    load = cell._load_object_file
    calls = []

    def fail_on_second(source, position, orientation):
        calls.append(source.name)
        if len(calls) == 2:
            raise cell.pb.error('Cannot load URDF file.')   # what pybullet raises
        return load(source, position, orientation)
    monkeypatch.setattr(cell, '_load_object_file', fail_on_second)
    with pytest.raises(ValueError, match=r'wedge\.obj .* could not be loaded by pybullet.*'
                                         r'previous scene is kept'):
        cell.reset(seed=9, object_count=3, object_set=str(tmp_path))
    monkeypatch.undo()
    assert_scene_is(cell, before)
    assert cell.body_of('crate') == box
    names = cell.reset(seed=9, object_count=2, object_set=str(tmp_path))   # serves on
    assert names == ['wedge', 'wedge'] and cell.scene_state().objects_in_basket == 2


def test_objects_that_fall_out_of_a_small_basket_are_reported_not_counted(cell):
    tiny = BasketModel(pose=make_transform(np.eye(3), [0.55, 0.0, 0.0]), inner_length=0.05,
                       inner_width=0.05, wall_height=0.08, wall_thickness=0.01,
                       floor_thickness=0.01)
    names = cell.reset(seed=5, object_count=5, object_set='primitives', basket=tiny)
    state = cell.scene_state()
    report = cell.last_reset
    assert report.requested == 5
    assert len(names) == len(state.objects) == state.objects_in_basket == len(report.placed)
    assert 1 <= len(names) < 5
    assert len(report.fell_outside) == 5 - len(names)
    assert f'{len(names)} of 5 objects came to rest in the basket' in report.describe()
    assert 'fell outside it' in report.describe()


def test_a_pile_of_which_nothing_stays_in_the_basket_is_refused(cell):
    cell.reset(seed=1, object_count=2, object_set='cube')
    before = scene_of(cell)
    # a basket lower than the cubes are tall, far too narrow for the 5 cm cube
    slot = BasketModel(pose=make_transform(np.eye(3), [0.55, 0.0, 0.0]), inner_length=0.02,
                       inner_width=0.02, wall_height=0.01, wall_thickness=0.01,
                       floor_thickness=0.01)
    with pytest.raises(ValueError, match=r'none of the 3 objects came to rest in the basket'
                                         r'.*too small.*previous scene is kept'):
        cell.reset(seed=2, object_count=3, object_set='cube', basket=slot)
    assert_scene_is(cell, before)


def test_the_default_pile_is_unchanged_by_the_report(cell):
    names = cell.reset(seed=0, object_count=7)
    assert cell.last_reset.requested == 7 and cell.last_reset.placed == names
    assert cell.scene_state().objects_in_basket == len(names)
