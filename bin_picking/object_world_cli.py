"""``bin-picking objects``: generate, list and picture the procedural object world.

    bin-picking objects generate --families box mug --count 5 --seed 3 --out DIR
    bin-picking objects generate --named household-eval        # into the cache, print path
    bin-picking objects list [DIR | household-train | household-eval]
    bin-picking objects picture DIR --out objects.png [--per-family 2]

A generated folder is an object set: ``--object-set DIR`` in ``bin-picking bench ...`` and
the robot driver's ``object_set`` parameter load it (so do the named sets by name).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Dict, List

from bin_picking import object_world


def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Options of ``bin-picking objects``."""
    parser.description = 'The procedural household object world (URDF + OBJ).'
    sub = parser.add_subparsers(dest='action', metavar='ACTION', required=True)
    generate = sub.add_parser('generate', help='write objects as URDF + OBJ into a folder')
    generate.add_argument('--families', nargs='+', default=['all'],
                          help='families to generate (default all): '
                               + ', '.join(object_world.FAMILIES))
    generate.add_argument('--count', type=int, default=5, help='objects per family')
    generate.add_argument('--seed', type=int, default=0, help='generator seed (>= 0)')
    generate.add_argument('--sizes', default='all', choices=list(object_world.SIZE_BANDS),
                          help="size bands: 'train', 'eval' (sizes no training set has) or "
                               "'all' (default)")
    generate.add_argument('--out', help='output folder (created)')
    generate.add_argument('--named', choices=list(object_world.NAMED_OBJECT_SETS),
                          help='generate a named set into the object cache instead '
                               '(ignores the other options) and print its folder')
    listing = sub.add_parser('list', help='families, or the objects of a set')
    listing.add_argument('set', nargs='?', default='',
                         help='a generated folder or a named set (default: the families)')
    picture = sub.add_parser('picture', help='render samples of a set to a PNG')
    picture.add_argument('set', help='a generated folder or a named set')
    picture.add_argument('--out', required=True, help='PNG path')
    picture.add_argument('--per-family', type=int, default=2,
                         help='samples per family (default 2)')


def _set_folder(name: str) -> Path:
    if name in object_world.NAMED_OBJECT_SETS:
        return object_world.named_set_folder(name)
    folder = Path(name).expanduser()
    if not (folder / 'manifest.json').is_file():
        named = list(object_world.NAMED_OBJECT_SETS)
        raise ValueError(f'{name!r} is neither a named set ({named}) nor a folder written by '
                         'bin-picking objects generate')
    return folder


def _manifest(folder: Path) -> Dict:
    return json.loads((folder / 'manifest.json').read_text())


def run(args: argparse.Namespace) -> int:
    """Run one action; returns the exit code (2 for bad arguments)."""
    try:
        if args.action == 'generate':
            return _generate(args)
        if args.action == 'list':
            return _list(args)
        return _picture(args)
    except ValueError as error:
        print(f'bin-picking objects {args.action}: {error}', file=sys.stderr)
        return 2


def _generate(args: argparse.Namespace) -> int:
    if args.named:
        print(object_world.named_set_folder(args.named))
        return 0
    if not args.out:
        raise ValueError('--out DIR is required (or --named NAME)')
    manifest = object_world.generate_set(Path(args.out), args.families, args.count, args.seed,
                                         args.sizes)
    masses = [o['mass_kg'] for o in manifest['objects']]
    print(f'wrote {len(manifest["objects"])} objects of {len(manifest["families"])} families '
          f'to {args.out} (masses {min(masses) * 1000:.0f}-{max(masses) * 1000:.0f} g); use '
          f'--object-set {args.out}')
    return 0


def _list(args: argparse.Namespace) -> int:
    if not args.set:
        for name, family in object_world.FAMILIES.items():
            print(f'{name:12s} {family.description}')
        for name, spec in object_world.NAMED_OBJECT_SETS.items():
            print(f'named set {name}: {spec.count} per family, seed {spec.seed}, '
                  f'{spec.split} sizes')
        return 0
    folder = _set_folder(args.set)
    manifest = _manifest(folder)
    print(f'{folder}: {len(manifest["objects"])} objects, seed {manifest["seed"]}, '
          f'sizes {manifest["split"]}')
    for obj in manifest['objects']:
        extents = ' x '.join(f'{e * 1000:.0f}' for e in obj['extents_m'])
        print(f'{obj["name"]:24s} {obj["mass_kg"] * 1000:6.1f} g  {extents:>16s} mm  '
              f'mu {obj["friction"]:.2f}  parts {obj["parts"]}')
    return 0


def _picture(args: argparse.Namespace) -> int:
    if args.per_family < 1:
        raise ValueError('--per-family must be at least 1')
    folder = _set_folder(args.set)
    path = render_samples(folder, Path(args.out), args.per_family)
    print(f'wrote {path}')
    return 0


def _read_obj(path: Path):
    import numpy as np
    vertices: List[List[float]] = []
    faces: List[List[int]] = []
    for line in path.read_text().splitlines():
        if line.startswith('v '):
            vertices.append([float(v) for v in line.split()[1:4]])
        elif line.startswith('f '):
            faces.append([int(v.split('/')[0]) - 1 for v in line.split()[1:4]])
    return np.asarray(vertices), np.asarray(faces, dtype=int)


def render_samples(folder: Path, out: Path, per_family: int = 2) -> Path:
    """A PNG of the first ``per_family`` objects of each family of a generated set: the
    visual meshes shaded by face normal, to scale within each picture (axes in mm)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    manifest = _manifest(folder)
    by_family: Dict[str, List[Dict]] = {}
    for obj in manifest['objects']:
        by_family.setdefault(obj['family'], []).append(obj)
    chosen = [obj for family in manifest['families'] for obj in by_family.get(family, [])[
        :per_family]]
    columns = min(6, max(1, len(chosen)))
    rows = int(np.ceil(len(chosen) / columns))
    figure = plt.figure(figsize=(2.6 * columns, 2.8 * rows))
    light = np.array([0.4, -0.5, 0.77])
    light /= np.linalg.norm(light)
    for k, obj in enumerate(chosen):
        family, stem = obj['name'].split('/')
        vertices, faces = _read_obj(folder / family / f'{stem}_visual.obj')
        vertices = vertices * 1000.0
        triangles = vertices[faces]
        normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        shade = 0.35 + 0.65 * np.clip(normals @ light, 0.0, 1.0)
        base = np.array(object_world.FAMILIES[family].colour)
        colours = np.clip(shade[:, None] * base[None, :], 0.0, 1.0)
        ax = figure.add_subplot(rows, columns, k + 1, projection='3d')
        ax.add_collection3d(Poly3DCollection(triangles, facecolors=colours, edgecolor='none'))
        centre = (vertices.max(axis=0) + vertices.min(axis=0)) / 2
        half = max(float(np.max(vertices.max(axis=0) - vertices.min(axis=0))) / 2, 5.0)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=25, azim=-60)
        ax.tick_params(labelsize=6, pad=0)
        extents = ' x '.join(f'{e * 1000:.0f}' for e in obj['extents_m'])
        ax.set_title(f'{obj["name"]}\n{extents} mm, {obj["mass_kg"] * 1000:.0f} g',
                     fontsize=7)
    figure.suptitle(f'{folder.name}: {len(manifest["objects"])} objects, seed '
                    f'{manifest["seed"]}, {manifest["split"]} sizes (axes in mm)', fontsize=9)
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=90)
    plt.close(figure)
    return out
