"""Object sets for the simulated pile: named sets from pybullet_data or any folder of files.

An object set is a list of :class:`ObjectSource` (a URDF or an OBJ mesh file). Named sets:

- ``default``: pybullet_data's ``random_urdfs`` (without #168, whose mesh has NaN vertices)
  plus cube_small, sphere_small, duck, teddy, mug, lego, jenga and domino;
- ``random_urdfs``: only the random shapes; ``primitives``: only the extras;
- ``cube``: only the 5 cm cube (for tests);
- ``household-train`` / ``household-eval``: the procedural household objects of
  :mod:`bin_picking.object_world` (training and evaluation split, docs/objects.md),
  generated on first use into the object cache and then read as a folder.

Anything else is read as the path of ONE folder (``~`` expanded): the ``*.urdf`` and ``*.obj``
files directly in it, sorted (no recursive scan; a URDF may refer to meshes in subfolders).
A folder written by :mod:`bin_picking.object_world` (it holds ``manifest.json``) has one
subfolder per family: the files directly in those are read too (names ``family/stem``).
An OBJ that a URDF of the folder refers to is loaded through that URDF, not on its own.
The scan is bounded (:data:`MAX_FOLDER_ENTRIES`): a folder with more entries is refused
instead of being read. :func:`check_source` says what is wrong with a URDF or OBJ file
(unparsable XML, a mesh that does not exist, an OBJ without vertices or faces) before
anything is loaded, naming the file.
"""
from __future__ import annotations

import os
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from pathlib import Path
from typing import List, Set

EXCLUDED_RANDOM_URDFS = {'168'}  # NaN vertices in its mesh
EXTRA_URDFS = ('cube_small.urdf', 'sphere_small.urdf', 'duck_vhacd.urdf', 'teddy_vhacd.urdf',
               'objects/mug.urdf', 'lego/lego.urdf', 'jenga/jenga.urdf', 'domino/domino.urdf')
NAMED_SETS = ('default', 'random_urdfs', 'primitives', 'cube', 'household-train',
              'household-eval')
MAX_FOLDER_ENTRIES = 5000     # entries of an object-set folder (and its families) read at most
MAX_OBJ_BYTES = 64 * 2 ** 20  # an OBJ mesh file larger than this is refused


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
    generated = (folder / 'manifest.json').is_file()
    files = _folder_files(folder, generated)
    referenced: Set[Path] = set()
    for path in files:
        if path.suffix.lower() == '.urdf':
            referenced |= {mesh.resolve() for mesh in urdf_mesh_paths(path, strict=False)}
    sources = [ObjectSource(str(path.relative_to(folder).with_suffix('')), str(path),
                            path.suffix.lower()[1:], generated and path.suffix.lower() == '.urdf')
               for path in files if path.suffix.lower() == '.urdf'
               or (path.suffix.lower() == '.obj' and path.resolve() not in referenced)]
    if not sources:
        raise ValueError(f'object set folder {folder} holds no .urdf or .obj files (an object '
                         'set is one folder of them; subfolders are not searched)')
    return sources


def _folder_files(folder: Path, families: bool = False) -> List[Path]:
    """The regular ``.urdf`` / ``.obj`` files directly in ``folder`` (and, for a generated
    set, directly in each of its family subfolders), sorted; ValueError when a folder
    cannot be read or more than MAX_FOLDER_ENTRIES entries would be read in all."""
    files: List[Path] = []
    subfolders: List[Path] = []
    count = 0
    pending = [folder]
    while pending:
        current = pending.pop(0)
        try:
            with os.scandir(current) as entries:
                for entry in entries:
                    count += 1
                    if count > MAX_FOLDER_ENTRIES:
                        raise ValueError(
                            f'object set folder {folder} has more than {MAX_FOLDER_ENTRIES} '
                            'entries: an object set is one folder of URDF/OBJ files, not a '
                            'disk to search')
                    suffix = os.path.splitext(entry.name)[1].lower()
                    if suffix in ('.urdf', '.obj') and entry.is_file():
                        files.append(Path(entry.path))
                    elif families and current == folder and entry.is_dir():
                        subfolders.append(Path(entry.path))
        except OSError as error:
            raise ValueError(f'object set folder {current} cannot be read: {error.strerror}'
                             ) from error
        if current == folder:
            pending.extend(sorted(subfolders))
    return sorted(files)


def urdf_mesh_paths(urdf: Path, strict: bool = True) -> List[Path]:
    """The mesh files a URDF refers to (relative names resolved against its folder).

    ``strict``: raise ValueError naming the file for XML that does not parse or a
    ``package://`` mesh (not resolvable here); otherwise such files give no paths.
    """
    try:
        root = ElementTree.parse(urdf).getroot()
    except (ElementTree.ParseError, OSError) as error:
        if strict:
            raise ValueError(f'URDF {urdf} cannot be read: {error}') from error
        return []
    paths = []
    for mesh in root.iter('mesh'):
        name = mesh.get('filename', '')
        if name.startswith('package://'):
            if strict:
                raise ValueError(f'URDF {urdf} refers to mesh {name!r}: package:// paths '
                                 'cannot be resolved here; give a path relative to the URDF')
            continue
        name = name[len('file://'):] if name.startswith('file://') else name
        paths.append(Path(name) if os.path.isabs(name) else urdf.parent / name)
    return paths


def check_source(source: ObjectSource) -> None:
    """Raise ValueError naming the file when ``source`` cannot be loaded: a missing file,
    a URDF that does not parse or refers to a mesh that does not exist, an OBJ without
    vertices and faces (or over MAX_OBJ_BYTES)."""
    path = Path(source.path)
    if not path.is_file():
        raise ValueError(f'object {source.name!r}: file {path} does not exist')
    if source.kind == 'urdf':
        try:
            root = ElementTree.parse(path).getroot()
        except (ElementTree.ParseError, OSError) as error:
            raise ValueError(f'URDF {path} cannot be read: {error}') from error
        if root.tag != 'robot':
            raise ValueError(f'URDF {path} has no <robot> root element (found <{root.tag}>)')
        for mesh in urdf_mesh_paths(path):
            if not mesh.is_file():
                raise ValueError(f'URDF {path} refers to mesh {mesh.name!r}, which does not '
                                 f'exist (looked for {mesh})')
            if mesh.suffix.lower() == '.obj':
                _check_obj(mesh, f'mesh {mesh} of URDF {path}')
    elif source.kind == 'obj':
        _check_obj(path, f'OBJ {path}')
    else:
        raise ValueError(f'object {source.name!r}: unknown kind {source.kind!r}')


def _check_obj(path: Path, label: str) -> None:
    """ValueError when the OBJ file has no vertex or no face line (or is too big)."""
    size = path.stat().st_size
    if size > MAX_OBJ_BYTES:
        raise ValueError(f'{label} is {size / 2 ** 20:.0f} MB, more than the '
                         f'{MAX_OBJ_BYTES // 2 ** 20} MB an object mesh may have')
    vertices = faces = False
    with open(path, 'rb') as stream:
        for line in stream:
            head = line.lstrip()[:2]
            vertices = vertices or head == b'v '
            faces = faces or head == b'f '
            if vertices and faces:
                return
    raise ValueError(f'{label} holds no mesh: '
                     + ('no vertex lines (v x y z)' if not vertices else 'no face lines (f ...)'))
