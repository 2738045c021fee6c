"""Object sets for the simulated pile: named sets from pybullet_data or any folder of files.

An object set is a list of :class:`ObjectSource` (a URDF or an OBJ mesh file). Named sets:

- ``default``: pybullet_data's ``random_urdfs`` (without #168, whose mesh has NaN vertices)
  plus cube_small, sphere_small, duck, teddy, mug, lego, jenga and domino;
- ``random_urdfs``: only the random shapes; ``primitives``: only the extras;
- ``cube``: only the 5 cm cube (for tests);
- ``household-train`` / ``household-eval``: the procedural household objects of
  :mod:`bin_picking.object_world` (training and evaluation split, docs/objects.md),
  generated on first use into the object cache and then read as a folder.

Anything else is read as a folder path: every ``*.urdf`` and ``*.obj`` below it (sorted).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import List

EXCLUDED_RANDOM_URDFS = {'168'}  # NaN vertices in its mesh
EXTRA_URDFS = ('cube_small.urdf', 'sphere_small.urdf', 'duck_vhacd.urdf', 'teddy_vhacd.urdf',
               'objects/mug.urdf', 'lego/lego.urdf', 'jenga/jenga.urdf', 'domino/domino.urdf')
NAMED_SETS = ('default', 'random_urdfs', 'primitives', 'cube', 'household-train',
              'household-eval')


@dataclass(frozen=True)
class ObjectSource:
    """One loadable object: ``name`` (stable, e.g. 'random_urdfs/017'), file path, kind.

    pybullet's own URDFs carry placeholder inertia (ixx = 1), so pybullet's inertia from
    the collision shapes is used unless ``inertia_from_file`` (sets written by
    ``bin_picking.object_world``, which computes it from the meshes)."""

    name: str
    path: str
    kind: str  # 'urdf' or 'obj'
    inertia_from_file: bool = False   # the URDF's inertia is real (object world sets)


def pybullet_data_path() -> Path:
    """Folder of pybullet_data."""
    import pybullet_data
    return Path(pybullet_data.getDataPath())


def _random_urdfs(data: Path) -> List[ObjectSource]:
    sources = []
    for folder in sorted((data / 'random_urdfs').iterdir()):
        urdf = folder / f'{folder.name}.urdf'
        if folder.name in EXCLUDED_RANDOM_URDFS or not urdf.is_file():
            continue
        sources.append(ObjectSource(f'random_urdfs/{folder.name}', str(urdf), 'urdf'))
    return sources


def _extras(data: Path) -> List[ObjectSource]:
    return [ObjectSource(Path(rel).stem.replace('_vhacd', ''), str(data / rel), 'urdf')
            for rel in EXTRA_URDFS if (data / rel).is_file()]


def resolve_object_set(object_set: str) -> List[ObjectSource]:
    """The objects of a named set or of a folder of URDF/OBJ files.

    Raises ValueError for an unknown name, a missing folder or a folder without objects.
    """
    if not isinstance(object_set, str) or not object_set.strip():
        raise ValueError('object set name is empty')
    data = pybullet_data_path()
    if object_set == 'default':
        return _random_urdfs(data) + _extras(data)
    if object_set == 'random_urdfs':
        return _random_urdfs(data)
    if object_set == 'primitives':
        return _extras(data)
    if object_set == 'cube':
        return [ObjectSource('cube_small', str(data / 'cube_small.urdf'), 'urdf')]
    if object_set in ('household-train', 'household-eval'):
        from bin_picking.object_world import named_set_folder
        object_set = str(named_set_folder(object_set))
    folder = Path(os.path.expanduser(object_set))
    if not folder.is_dir():
        raise ValueError(f'unknown object set {object_set!r}: neither one of {list(NAMED_SETS)} '
                         'nor an existing folder')
    sources = []
    object_world_set = (folder / 'manifest.json').is_file()
    for path in sorted(folder.rglob('*')):
        suffix = path.suffix.lower()
        if suffix not in ('.urdf', '.obj') or not path.is_file():
            continue
        # an OBJ referenced by a URDF next to it is loaded through the URDF
        if suffix == '.obj' and any(path.parent.glob('*.urdf')):
            continue
        name = str(path.relative_to(folder).with_suffix(''))
        sources.append(ObjectSource(name, str(path), suffix[1:],
                                    object_world_set and suffix == '.urdf'))
    if not sources:
        raise ValueError(f'object set folder {folder} holds no .urdf or .obj files')
    return sources
