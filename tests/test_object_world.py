"""The procedural object world: shapes, mass properties, files, determinism, the split, and
every family loaded by pybullet and at rest in a basket (no ROS)."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from bin_picking import object_world
from bin_picking.object_world import FAMILIES, MASS_RANGE, FRICTION_RANGE
from bin_picking.robot_driver.object_sets import resolve_object_set

SAMPLES = [(family, index, split) for family in FAMILIES for index, split in
           ((0, 'train'), (1, 'eval'))]


@pytest.fixture(scope='module')
def generated(tmp_path_factory) -> Path:
    """Two objects of every family (sizes of both splits) written as a folder set."""
    folder = tmp_path_factory.mktemp('object_world')
    object_world.generate_set(folder, None, 2, seed=11, split='all')
    return folder


def test_at_least_twelve_families_of_household_shapes():
    assert len(FAMILIES) >= 12
    for needed in ('box', 'cylinder', 'capsule', 'cone', 'sphere', 'ellipsoid', 'convex_hull',
                   'bumpy', 'compound', 'mug', 'bowl', 'plate', 'rod', 'ring'):
        assert needed in FAMILIES


@pytest.mark.parametrize('family,index,split', SAMPLES)
def test_parts_watertight_convex_mass_and_inertia(family, index, split):
    obj = object_world.make_object(family, seed=5, index=index, split=split)
    for part in obj.parts:
        assert part.is_watertight and part.is_volume
        assert part.is_convex
    assert MASS_RANGE[0] - 1e-9 <= obj.mass <= MASS_RANGE[1] + 1e-9
    assert FRICTION_RANGE[0] <= obj.friction <= FRICTION_RANGE[1]
    moments = np.linalg.eigvalsh(obj.inertia)
    assert np.allclose(obj.inertia, obj.inertia.T, atol=1e-12)
    assert moments.min() > 0.0                          # positive definite
    a, b, c = moments
    assert a + b >= c * (1 - 1e-6)                      # triangle inequality of a real body
    # the centre of mass is the origin of the object frame
    _, centre, _ = object_world.mass_properties(obj.parts, obj.overlapping)
    assert np.linalg.norm(centre) < 0.002
    # household sizes: no side above 16 cm, none below 5 mm
    assert 0.005 <= min(obj.extents) and max(obj.extents) <= 0.16


def test_mass_properties_of_a_solid_box_are_exact_and_the_grid_agrees():
    box = object_world._hull(object_world._box_points((0.02, 0.04, 0.06)))
    volume, centre, inertia = object_world.mass_properties([box], overlapping=False)
    assert volume == pytest.approx(0.02 * 0.04 * 0.06, rel=1e-9)
    expected = volume / 12 * np.diag([0.04 ** 2 + 0.06 ** 2, 0.02 ** 2 + 0.06 ** 2,
                                      0.02 ** 2 + 0.04 ** 2])
    np.testing.assert_allclose(inertia, expected, rtol=1e-6, atol=1e-15)
    grid_volume, grid_centre, grid_inertia = object_world.mass_properties([box], True)
    assert grid_volume == pytest.approx(volume, rel=0.03)
    np.testing.assert_allclose(grid_centre, centre, atol=5e-4)
    np.testing.assert_allclose(np.diag(grid_inertia), np.diag(expected), rtol=0.05)


def test_overlapping_parts_are_not_counted_twice():
    a = object_world._hull(object_world._box_points((0.04, 0.04, 0.04)))
    b = object_world._hull(object_world._box_points((0.04, 0.04, 0.04), (0.02, 0, 0)))
    volume, centre, _ = object_world.mass_properties([a, b], overlapping=True)
    assert volume == pytest.approx(0.06 * 0.04 * 0.04, rel=0.03)   # not 2 x 0.04^3
    assert centre[0] == pytest.approx(0.01, abs=5e-4)


def test_deterministic_for_a_seed_and_independent_of_the_other_families():
    first = object_world.make_object('mug', seed=3, index=2, split='eval')
    again = object_world.generate_objects(['box', 'mug'], 3, seed=3, split='eval')[-1]
    assert again.name == first.name
    np.testing.assert_array_equal(np.vstack([p.vertices for p in first.parts]),
                                  np.vstack([p.vertices for p in again.parts]))
    assert (first.mass, first.friction) == (again.mass, again.friction)
    other = object_world.make_object('mug', seed=4, index=2, split='eval')
    assert other.mass != first.mass


def test_the_split_never_shares_a_size():
    for family in FAMILIES:
        for index in range(20):
            train = object_world.make_object(family, 1, index, 'train').size_factor
            evaluation = object_world.make_object(family, 900001, index, 'eval').size_factor
            assert any(lo <= train <= hi for lo, hi in object_world.TRAIN_SIZE_BANDS)
            assert any(lo <= evaluation <= hi for lo, hi in object_world.EVAL_SIZE_BANDS)
    for lo, hi in object_world.TRAIN_SIZE_BANDS:
        for elo, ehi in object_world.EVAL_SIZE_BANDS:
            assert hi <= elo or ehi <= lo                      # bands touch at most
    train_sets = object_world.NAMED_OBJECT_SETS['household-train']
    eval_sets = object_world.NAMED_OBJECT_SETS['household-eval']
    assert (train_sets.split, eval_sets.split) == ('train', 'eval')
    assert train_sets.seed != eval_sets.seed


def test_bad_arguments_raise_precise_errors(tmp_path):
    with pytest.raises(ValueError, match='unknown object families'):
        object_world.generate_set(tmp_path, ['teapot'], 1, 0)
    with pytest.raises(ValueError, match='count'):
        object_world.generate_objects(None, 0, 0)
    with pytest.raises(ValueError, match='seed'):
        object_world.generate_objects(None, 1, -1)
    with pytest.raises(ValueError, match='size split'):
        object_world.make_object('box', 0, 0, 'test')
    with pytest.raises(ValueError, match='named object set'):
        object_world.named_set_folder('household-test', tmp_path)


def test_files_load_as_a_folder_set_with_one_collision_per_part(generated):
    manifest = json.loads((generated / 'manifest.json').read_text())
    sources = resolve_object_set(str(generated))
    assert len(sources) == 2 * len(FAMILIES) == len(manifest['objects'])
    assert all(source.kind == 'urdf' for source in sources)  # parts are not objects
    assert all(source.inertia_from_file for source in sources)
    names = {source.name for source in sources}
    assert names == {obj['name'] for obj in manifest['objects']}
    for obj in manifest['objects']:
        family, stem = obj['name'].split('/')
        urdf = (generated / family / f'{stem}.urdf').read_text()
        assert len(re.findall('<collision>', urdf)) == obj['parts']
        assert object_world.object_family(obj['name']) == family


def test_named_set_generated_once_into_the_cache(tmp_path, monkeypatch):
    small = object_world.NamedSet('household-eval', count=1, seed=900001, split='eval',
                                  families=('box', 'ring'))
    monkeypatch.setitem(object_world.NAMED_OBJECT_SETS, 'household-eval', small)
    monkeypatch.setenv('BIN_PICKING_OBJECT_CACHE', str(tmp_path))
    folder = object_world.named_set_folder('household-eval')
    assert folder.parent == tmp_path and (folder / 'manifest.json').is_file()
    stamp = (folder / 'manifest.json').stat().st_mtime_ns
    assert object_world.named_set_folder('household-eval') == folder
    assert (folder / 'manifest.json').stat().st_mtime_ns == stamp   # not generated again
    sources = resolve_object_set('household-eval')
    assert sorted(s.name for s in sources) == ['box/box_000', 'ring/ring_000']
    assert [p.name for p in tmp_path.iterdir()] == [folder.name]      # no staging left


def test_every_family_loads_in_pybullet_and_comes_to_rest_in_a_basket(generated):
    import pybullet as pb
    client = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=client)
        pb.setTimeStep(1.0 / 240.0, physicsClientId=client)
        half = (0.15, 0.12)
        floor = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[half[0], half[1], 0.005],
                                        physicsClientId=client)
        pb.createMultiBody(0, floor, basePosition=[0, 0, -0.005], physicsClientId=client)
        for x, y, hx, hy in ((half[0], 0, 0.005, half[1]), (-half[0], 0, 0.005, half[1]),
                             (0, half[1], half[0], 0.005), (0, -half[1], half[0], 0.005)):
            wall = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[hx, hy, 0.06],
                                           physicsClientId=client)
            pb.createMultiBody(0, wall, basePosition=[x, y, 0.06], physicsClientId=client)
        manifest = json.loads((generated / 'manifest.json').read_text())
        for obj in manifest['objects']:
            family, stem = obj['name'].split('/')
            body = pb.loadURDF(str(generated / family / f'{stem}.urdf'), [0, 0, 0.12],
                               pb.getQuaternionFromEuler([0.4, 0.3, 0.2]),
                               flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
            assert body >= 0
            dynamics = pb.getDynamicsInfo(body, -1, physicsClientId=client)
            assert dynamics[0] == pytest.approx(obj['mass_kg'], rel=1e-4)
            assert dynamics[1] == pytest.approx(obj['friction'], abs=1e-4)
            np.testing.assert_allclose(sorted(dynamics[2]),
                                       sorted(np.linalg.eigvalsh(obj['inertia_kg_m2'])),
                                       rtol=1e-3)
            shapes = pb.getCollisionShapeData(body, -1, physicsClientId=client)
            assert len(shapes) == obj['parts']
            for _ in range(240 * 3):
                pb.stepSimulation(physicsClientId=client)
            position, _ = pb.getBasePositionAndOrientation(body, physicsClientId=client)
            linear, angular = pb.getBaseVelocity(body, physicsClientId=client)
            assert np.linalg.norm(linear) < 0.01, obj['name']
            assert np.linalg.norm(angular) < 0.2, obj['name']
            assert abs(position[0]) < half[0] and abs(position[1]) < half[1], obj['name']
            assert 0.0 < position[2] < 0.1, obj['name']
            pb.removeBody(body, physicsClientId=client)
    finally:
        pb.disconnect(client)


def test_command_line_generates_lists_and_pictures(tmp_path, capsys):
    from bin_picking.cli import main
    out = tmp_path / 'set'
    assert main(['objects', 'generate', '--families', 'cone', 'rod', '--count', '2',
                 '--seed', '7', '--sizes', 'eval', '--out', str(out)]) == 0
    assert sorted(s.name for s in resolve_object_set(str(out))) == [
        'cone/cone_000', 'cone/cone_001', 'rod/rod_000', 'rod/rod_001']
    assert main(['objects', 'list', str(out)]) == 0
    assert 'rod/rod_001' in capsys.readouterr().out
    png = tmp_path / 'samples.png'
    assert main(['objects', 'picture', str(out), '--out', str(png)]) == 0
    assert png.stat().st_size > 10000
    assert main(['objects', 'generate', '--families', 'teapot', '--out', str(out)]) == 2
    assert 'unknown object families' in capsys.readouterr().err
