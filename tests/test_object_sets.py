"""Object sets (issue 12.8 and 12.2): a known name or ONE folder, a bounded scan, and files
that cannot be loaded refused with their names before anything is built."""
from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from bin_picking.robot_driver import object_sets
from bin_picking.robot_driver.object_sets import ObjectSource, check_source, resolve_object_set

WEDGE = (''.join(f'v {x} {y} {z}\n' for x, y, z in [
    (0, 0, 0), (0.06, 0, 0), (0, 0.05, 0), (0.06, 0.05, 0), (0, 0, 0.04), (0, 0.05, 0.04)])
    + ''.join(f'f {a} {b} {c}\n' for a, b, c in [
        (1, 3, 2), (2, 3, 4), (1, 2, 5), (2, 6, 5), (1, 5, 3), (3, 5, 6), (3, 6, 4),
        (2, 4, 6)]))


def urdf_text(mesh: str) -> str:
    return ('<?xml version="1.0"?>\n<robot name="thing"><link name="base">'
            '<inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" '
            'iyz="0" izz="1e-4"/></inertial>'
            f'<collision><geometry><mesh filename="{mesh}"/></geometry></collision>'
            '</link></robot>\n')


def test_the_root_and_home_folders_are_one_folder_each_and_answer_at_once():
    for name in ('/', '~'):
        started = time.monotonic()
        try:
            sources = resolve_object_set(name)
        except ValueError as error:
            assert 'holds no .urdf or .obj' in str(error) or 'more than' in str(error)
        else:   # only files directly in the folder
            folder = Path(os.path.expanduser(name))
            assert all(Path(s.path).parent == folder for s in sources)
        assert time.monotonic() - started < 1.0, name


def test_subfolders_are_not_searched(tmp_path):
    (tmp_path / 'deep' / 'deeper').mkdir(parents=True)
    (tmp_path / 'deep' / 'deeper' / 'wedge.obj').write_text(WEDGE)
    with pytest.raises(ValueError, match='subfolders are not searched'):
        resolve_object_set(str(tmp_path))
    (tmp_path / 'wedge.obj').write_text(WEDGE)
    assert [s.name for s in resolve_object_set(str(tmp_path))] == ['wedge']


def test_an_obj_a_urdf_refers_to_is_loaded_through_the_urdf(tmp_path):
    (tmp_path / 'meshes').mkdir()
    (tmp_path / 'meshes' / 'wedge.obj').write_text(WEDGE)
    (tmp_path / 'wedge.urdf').write_text(urdf_text('meshes/wedge.obj'))
    (tmp_path / 'inline.obj').write_text(WEDGE)
    (tmp_path / 'shared.urdf').write_text(urdf_text('inline.obj'))
    (tmp_path / 'loose.obj').write_text(WEDGE)
    sources = resolve_object_set(str(tmp_path))
    assert [(s.name, s.kind) for s in sources] == [('loose', 'obj'), ('shared', 'urdf'),
                                                   ('wedge', 'urdf')]


def test_the_scan_is_bounded(tmp_path, monkeypatch):
    monkeypatch.setattr(object_sets, 'MAX_FOLDER_ENTRIES', 20)
    for index in range(21):
        (tmp_path / f'note_{index}.txt').write_text('')
    with pytest.raises(ValueError, match='more than 20 entries'):
        resolve_object_set(str(tmp_path))


def test_a_urdf_with_a_missing_mesh_is_refused_naming_both_files(tmp_path):
    (tmp_path / 'broken.urdf').write_text(urdf_text('nope.obj'))
    source = resolve_object_set(str(tmp_path))[0]
    with pytest.raises(ValueError, match=r'broken\.urdf refers to mesh .nope\.obj., which '
                                         r'does not exist'):
        check_source(source)


@pytest.mark.parametrize('text, message', [
    ('<robot><link name="a">', r'bad\.urdf cannot be read'),
    ('<sdf version="1.6"/>', r'bad\.urdf has no <robot> root element'),
    (urdf_text('package://thing/mesh.obj'), r'package://'),
])
def test_unreadable_urdfs_are_refused_with_their_names(tmp_path, text, message):
    (tmp_path / 'bad.urdf').write_text(text)
    with pytest.raises(ValueError, match=message):
        check_source(ObjectSource('bad', str(tmp_path / 'bad.urdf'), 'urdf'))


@pytest.mark.parametrize('text, message', [
    ('this is not a mesh\n', 'no vertex lines'),
    ('v 0 0 0\nv 1 0 0\nv 0 1 0\n', 'no face lines'),
])
def test_an_obj_without_a_mesh_is_refused_with_its_name(tmp_path, text, message):
    (tmp_path / 'garbage.obj').write_text(text)
    with pytest.raises(ValueError, match=rf'garbage\.obj holds no mesh: {message}'):
        check_source(resolve_object_set(str(tmp_path))[0])


def test_the_named_sets_and_good_files_pass_the_check(tmp_path):
    (tmp_path / 'wedge.obj').write_text(WEDGE)
    for source in resolve_object_set('primitives') + resolve_object_set(str(tmp_path)):
        check_source(source)


def test_a_generated_set_reads_its_family_folders_one_level_deep(tmp_path):
    (tmp_path / 'manifest.json').write_text('{}')
    for family in ('box', 'mug'):
        (tmp_path / family).mkdir()
        (tmp_path / family / f'{family}_000_part00.obj').write_text(WEDGE)
        (tmp_path / family / f'{family}_000.urdf').write_text(
            urdf_text(f'{family}_000_part00.obj'))
    (tmp_path / 'box' / 'deeper').mkdir()
    (tmp_path / 'box' / 'deeper' / 'hidden.obj').write_text(WEDGE)
    sources = resolve_object_set(str(tmp_path))
    assert [s.name for s in sources] == ['box/box_000', 'mug/mug_000']
    assert all(s.kind == 'urdf' and s.inertia_from_file for s in sources)
