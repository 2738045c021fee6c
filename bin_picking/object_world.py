"""A procedural world of household objects: families of shapes written as URDF + OBJ.

Every object is a union of convex parts (each part its own OBJ file and its own
``<collision>`` element of one URDF link, so pybullet collides each convex part; the
visual is all parts in one OBJ). Shapes that are not convex (L/T/U compounds, mugs, bowls,
open containers, rings, bumpy blobs) are built from convex parts by construction, so no
decomposition is needed. Units: metres, kilograms; the object frame has its origin at the
centre of mass, z up as generated (the cell drops objects in random orientations).

Mass is ``density * volume`` clipped to 20-500 g (density drawn per object from the
family's range); the inertia tensor comes from the parts' meshes at uniform density
(exact sums of the convex parts where they do not overlap, a regular grid over their union
where they do), written in the principal frame. Lateral friction is drawn from
``FRICTION_RANGE`` (pybullet multiplies it with the pads' 1.0).

Determinism: an object depends only on (family, seed, index, size band), through its own
``numpy`` generator seeded from those; adding a family or changing ``count`` leaves the
other objects as they were.

Sizes: each family maps a size factor ``u`` in [0, 1] to its main dimensions. The
``train`` split draws ``u`` from ``TRAIN_SIZE_BANDS``, the ``eval`` split from
``EVAL_SIZE_BANDS`` (the gaps between the training bands and the largest sizes), so an
evaluation object is never of a training size. See docs/objects.md.

Pure core: no ROS, no pybullet (``trimesh``, ``scipy``, ``numpy``). ``generate_set`` writes
a folder that ``bin_picking.robot_driver.object_sets.resolve_object_set`` loads like any
folder set; ``named_set_folder`` generates the named sets ``household-train`` and
``household-eval`` on demand into a cache folder.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import tempfile
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

GENERATOR_VERSION = 1
MASS_RANGE = (0.020, 0.500)            # kg
FRICTION_RANGE = (0.4, 0.9)            # lateral friction of the object (pads: 1.0)
ROLLING_FRICTION = 0.0005              # pybullet rolling friction (m): a slow roll stops
SPINNING_FRICTION = 0.001
TRAIN_SIZE_BANDS = ((0.00, 0.15), (0.25, 0.45), (0.55, 0.75))
EVAL_SIZE_BANDS = ((0.15, 0.25), (0.45, 0.55), (0.75, 1.00))
SIZE_BANDS = {'train': TRAIN_SIZE_BANDS, 'eval': EVAL_SIZE_BANDS, 'all': ((0.0, 1.0),)}


def _lerp(low: float, high: float, u: float) -> float:
    return float(low + (high - low) * u)


# ----------------------------------------------------------------------------------------
# convex point sets (each part is the convex hull of its points)
# ----------------------------------------------------------------------------------------
def _circle(radius: float, z: float, segments: int, phase: float = 0.0) -> np.ndarray:
    angles = phase + np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    return np.column_stack([radius * np.cos(angles), radius * np.sin(angles),
                            np.full(segments, z)])


def _unit_sphere(rings: int = 8, segments: int = 16) -> np.ndarray:
    points = [np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, -1.0]])]
    for ring in range(1, rings):
        polar = np.pi * ring / rings
        points.append(_circle(np.sin(polar), np.cos(polar), segments, phase=0.5 * ring))
    return np.vstack(points)


def _box_points(size: Sequence[float], centre: Sequence[float] = (0, 0, 0)) -> np.ndarray:
    half = np.asarray(size, dtype=float) / 2.0
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)],
                       dtype=float)
    return corners * half + np.asarray(centre, dtype=float)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    quaternion = rng.normal(size=4)
    w, x, y, z = quaternion / np.linalg.norm(quaternion)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _annulus_sectors(r_inner: float, r_outer: float, z0: float, z1: float, segments: int,
                     r_inner_top: Optional[float] = None,
                     r_outer_top: Optional[float] = None) -> List[np.ndarray]:
    """Convex sectors of a (possibly tapered) tube wall between heights z0 and z1."""
    r_inner_top = r_inner if r_inner_top is None else r_inner_top
    r_outer_top = r_outer if r_outer_top is None else r_outer_top
    parts = []
    for k in range(segments):
        a0, a1 = 2.0 * np.pi * k / segments, 2.0 * np.pi * (k + 1) / segments
        points = []
        for angle in (a0, a1):
            c, s = np.cos(angle), np.sin(angle)
            for radius, z in ((r_inner, z0), (r_outer, z0), (r_inner_top, z1),
                              (r_outer_top, z1)):
                points.append((radius * c, radius * s, z))
        parts.append(np.array(points))
    return parts


def _torus_segments(major: float, section: Callable[[float], np.ndarray], start: float,
                    stop: float, segments: int, plane: str = 'xy',
                    centre: Sequence[float] = (0, 0, 0)) -> List[np.ndarray]:
    """Convex pieces of a swept ring: ``section(angle)`` gives the cross-section points
    (radial offset, out-of-plane offset) at that angle; arc from ``start`` to ``stop`` rad."""
    parts = []
    angles = np.linspace(start, stop, segments + 1)
    for a0, a1 in zip(angles[:-1], angles[1:]):
        points = []
        for angle in (a0, a1):
            radial = np.array([np.cos(angle), np.sin(angle)])
            for dr, dz in section(angle):
                u, v = (major + dr) * radial
                points.append((u, v, dz) if plane == 'xy' else (u, dz, v))
        parts.append(np.array(points) + np.asarray(centre, dtype=float))
    return parts


def _round_section(radius: float, count: int = 8) -> Callable[[float], np.ndarray]:
    angles = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    profile = np.column_stack([radius * np.cos(angles), radius * np.sin(angles)])
    return lambda angle: profile


def _rect_section(width: float, height: float) -> Callable[[float], np.ndarray]:
    profile = np.array([[-width / 2, -height / 2], [width / 2, -height / 2],
                        [width / 2, height / 2], [-width / 2, height / 2]])
    return lambda angle: profile


# ----------------------------------------------------------------------------------------
# families: (rng, u) -> parts (point sets), parameters, overlapping
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Shape:
    """Convex parts (each the hull of its points, object frame, m) and what made them."""

    parts: List[np.ndarray]
    parameters: Dict[str, float]
    overlapping: bool = False      # parts intersect (mass properties from a grid)


def _box(rng, u):
    a = _lerp(0.020, 0.062, u)                       # grip width
    b = rng.uniform(max(a, 0.03), 0.09)
    c = rng.uniform(0.025, 0.13) if rng.random() < 0.7 else rng.uniform(0.012, 0.025)
    return Shape([_box_points((a, b, c))], dict(width=a, depth=b, height=c))


def _cylinder(rng, u):
    radius = _lerp(0.012, 0.032, u)
    height = rng.uniform(0.04, 0.15)
    segments = 28
    points = np.vstack([_circle(radius, -height / 2, segments),
                        _circle(radius, height / 2, segments)])
    return Shape([points], dict(radius=radius, height=height))


def _capsule(rng, u):
    radius = _lerp(0.010, 0.030, u)
    length = rng.uniform(0.01, 0.10)                 # of the straight part
    sphere = _unit_sphere() * radius
    top, bottom = sphere[sphere[:, 2] >= 0], sphere[sphere[:, 2] <= 0]
    points = np.vstack([top + (0, 0, length / 2), bottom - (0, 0, length / 2)])
    return Shape([points], dict(radius=radius, length=length))


def _cone(rng, u):
    bottom = _lerp(0.015, 0.034, u)
    top = bottom * (rng.uniform(0.25, 0.8) if rng.random() < 0.7 else 0.0)
    height = rng.uniform(0.035, 0.12)
    points = [_circle(bottom, 0.0, 28)]
    points.append(_circle(top, height, 28) if top > 0 else np.array([[0.0, 0.0, height]]))
    return Shape([np.vstack(points)], dict(bottom_radius=bottom, top_radius=top,
                                           height=height))


def _sphere(rng, u):
    radius = _lerp(0.014, 0.034, u)
    return Shape([_unit_sphere(10, 20) * radius], dict(radius=radius))


def _ellipsoid(rng, u):
    a = _lerp(0.012, 0.032, u)                       # smallest semi-axis
    b = rng.uniform(a, 0.034)
    c = rng.uniform(b, min(3.0 * b, 0.07))
    return Shape([_unit_sphere(10, 20) * (a, b, c)], dict(semi_a=a, semi_b=b, semi_c=c))


def _convex_hull(rng, u):
    scale = _lerp(0.015, 0.032, u)
    axes = scale * np.array([1.0, rng.uniform(1.0, 1.6), rng.uniform(1.0, 2.2)])
    count = int(rng.integers(10, 30))
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    points = directions * axes * rng.uniform(0.7, 1.0, size=(count, 1))
    return Shape([points], dict(scale=scale, points=count))


def _bumpy(rng, u):
    scale = _lerp(0.014, 0.030, u)
    blobs = int(rng.integers(3, 7))
    parts = []
    for k in range(blobs):
        axes = scale * rng.uniform(0.55, 1.0, size=3)
        centre = (np.zeros(3) if k == 0 else
                  rng.normal(size=3) * scale * np.array([0.7, 0.7, 0.5]))
        parts.append(_unit_sphere(6, 12) * axes @ _random_rotation(rng).T + centre)
    return Shape(parts, dict(scale=scale, blobs=blobs), overlapping=True)


def _compound(rng, u):
    """L, T or U of disjoint boxes (a thickness t, bars of width w)."""
    kind = ('L', 'T', 'U')[int(rng.integers(0, 3))]
    width = _lerp(0.018, 0.045, u)                   # bar width (a grip across it)
    thickness = rng.uniform(0.015, 0.04)
    length = rng.uniform(0.06, 0.12)
    leg = rng.uniform(0.04, 0.09)
    parts = [_box_points((length, width, thickness))]   # the base bar along x
    y_leg = width / 2 + leg / 2
    if kind == 'L':
        parts.append(_box_points((width, leg, thickness), (-length / 2 + width / 2, y_leg, 0)))
    elif kind == 'T':
        parts.append(_box_points((width, leg, thickness), (0.0, y_leg, 0)))
    else:
        for x in (-length / 2 + width / 2, length / 2 - width / 2):
            parts.append(_box_points((width, leg, thickness), (x, y_leg, 0)))
    return Shape(parts, dict(kind={'L': 0, 'T': 1, 'U': 2}[kind], bar_width=width,
                             thickness=thickness, length=length, leg=leg))


def _mug(rng, u):
    """A cup (open top, thin wall, floor) with a handle on 60 % of them."""
    radius = _lerp(0.022, 0.042, u)                  # outer radius at the rim
    wall = rng.uniform(0.002, 0.005)
    floor = rng.uniform(0.003, 0.007)
    height = rng.uniform(0.05, 0.11)
    taper = rng.uniform(0.75, 1.0)                   # bottom radius / rim radius
    segments = 14
    bottom = radius * taper
    parts = [np.vstack([_circle(bottom, 0.0, 28), _circle(bottom, floor, 28)])]
    parts += _annulus_sectors(bottom - wall, bottom, floor, height, segments,
                              radius - wall, radius)
    handle = rng.random() < 0.6
    if handle:
        grip = rng.uniform(0.004, 0.007)             # handle bar radius
        span = rng.uniform(0.3, 0.5) * height        # handle ring radius
        mean_radius = (radius + bottom) / 2
        parts += _torus_segments(span, _round_section(grip), -np.pi / 2, np.pi / 2, 6,
                                 plane='xz', centre=(mean_radius - wall, 0.0, height / 2))
    return Shape(parts, dict(radius=radius, wall=wall, height=height, taper=taper,
                             handle=float(handle)))


def _bowl(rng, u):
    """A round bowl: a wall flaring out from a floor (two height bands of sectors)."""
    rim = _lerp(0.040, 0.075, u)
    height = rng.uniform(0.03, 0.06)
    base = rim * rng.uniform(0.45, 0.65)
    wall = rng.uniform(0.003, 0.006)
    floor = rng.uniform(0.003, 0.006)
    segments = 16
    middle_z = height * 0.45
    middle = base + (rim - base) * 0.7               # a curved profile in two bands
    parts = [np.vstack([_circle(base, 0.0, 32), _circle(base, floor, 32)])]
    parts += _annulus_sectors(base - wall, base, floor, middle_z, segments,
                              middle - wall, middle)
    parts += _annulus_sectors(middle - wall, middle, middle_z, height, segments,
                              rim - wall, rim)
    return Shape(parts, dict(rim_radius=rim, height=height, base_radius=base, wall=wall))


def _container(rng, u):
    """An open rectangular tub: floor and four disjoint walls."""
    width = _lerp(0.045, 0.09, u)
    length = rng.uniform(width, 0.13)
    height = rng.uniform(0.03, 0.07)
    wall = rng.uniform(0.002, 0.005)
    floor = rng.uniform(0.002, 0.005)
    z = floor + (height - floor) / 2
    inner_h = height - floor
    parts = [_box_points((length, width, floor), (0, 0, floor / 2)),
             _box_points((length, wall, inner_h), (0, width / 2 - wall / 2, z)),
             _box_points((length, wall, inner_h), (0, -width / 2 + wall / 2, z)),
             _box_points((wall, width - 2 * wall, inner_h), (length / 2 - wall / 2, 0, z)),
             _box_points((wall, width - 2 * wall, inner_h), (-length / 2 + wall / 2, 0, z))]
    return Shape(parts, dict(width=width, length=length, height=height, wall=wall))


def _plate(rng, u):
    """A flat disc (coaster, lid, saucer): thickness 4-20 mm, chamfered edge on some."""
    radius = _lerp(0.025, 0.07, u)
    thickness = rng.uniform(0.004, 0.02)
    chamfer = rng.uniform(0.0, 0.3) * radius if rng.random() < 0.5 else 0.0
    points = np.vstack([_circle(radius - chamfer, 0.0, 36), _circle(radius, thickness, 36)])
    return Shape([points], dict(radius=radius, thickness=thickness, chamfer=chamfer))


def _rod(rng, u):
    """A pen, pencil or rod: a round or hexagonal bar, a pointed tip on some."""
    radius = _lerp(0.004, 0.010, u)
    length = rng.uniform(0.08, 0.17)
    sides = 6 if rng.random() < 0.4 else 16
    tip = rng.uniform(0.01, 0.025) if rng.random() < 0.5 else 0.0
    body = length - tip
    points = [_circle(radius, -length / 2, sides), _circle(radius, -length / 2 + body, sides)]
    if tip > 0:
        points.append(np.array([[0.0, 0.0, length / 2]]))
    return Shape([np.vstack(points)], dict(radius=radius, length=length, sides=sides, tip=tip))


def _ring(rng, u):
    """A ring: round section (bangle, ring toy) or rectangular (roll of tape)."""
    outer = _lerp(0.020, 0.045, u)
    if rng.random() < 0.5:
        section_radius = rng.uniform(0.004, 0.010)
        major = outer - section_radius
        parts = _torus_segments(major, _round_section(section_radius), 0.0, 2 * np.pi, 14)
        parameters = dict(outer_radius=outer, section_radius=section_radius, tape=0.0)
    else:
        width = rng.uniform(0.006, 0.018)            # radial
        height = rng.uniform(0.01, 0.03)
        major = outer - width / 2
        parts = _torus_segments(major, _rect_section(width, height), 0.0, 2 * np.pi, 16)
        parameters = dict(outer_radius=outer, section_width=width, section_height=height,
                          tape=1.0)
    return Shape(parts, parameters)


@dataclass(frozen=True)
class Family:
    """A family of shapes: name, what it stands for, its builder and density range."""

    name: str
    description: str
    build: Callable[[np.random.Generator, float], Shape]
    density: Tuple[float, float]                    # kg/m^3 of the solid model
    colour: Tuple[float, float, float]


FAMILIES: Dict[str, Family] = {f.name: f for f in (
    Family('box', 'boxes: tea, cereal, soap, dice', _box, (150, 900), (0.85, 0.55, 0.25)),
    Family('cylinder', 'cylinders: cans, bottles, jars', _cylinder, (300, 1100),
           (0.75, 0.75, 0.80)),
    Family('capsule', 'capsules: pill boxes, rounded bottles', _capsule, (300, 1000),
           (0.95, 0.80, 0.30)),
    Family('cone', 'cones and frusta: cups, funnels, caps', _cone, (200, 900),
           (0.90, 0.45, 0.15)),
    Family('sphere', 'spheres: balls, fruit', _sphere, (100, 1000), (0.30, 0.70, 0.30)),
    Family('ellipsoid', 'ellipsoids: eggs, lemons, potatoes', _ellipsoid, (300, 1100),
           (0.95, 0.90, 0.45)),
    Family('convex_hull', 'convex hulls of random points: rocks, soap bars', _convex_hull,
           (300, 1500), (0.55, 0.55, 0.55)),
    Family('bumpy', 'bumpy irregular unions of blobs: ginger, toys, sponges', _bumpy,
           (150, 900), (0.65, 0.45, 0.30)),
    Family('compound', 'L, T and U compounds of boxes: brackets, toy bricks', _compound,
           (200, 900), (0.25, 0.45, 0.85)),
    Family('mug', 'cups and mugs with handles (open top, thin wall)', _mug, (900, 2400),
           (0.90, 0.90, 0.95)),
    Family('bowl', 'round bowls', _bowl, (900, 2400), (0.85, 0.35, 0.35)),
    Family('container', 'open rectangular containers: tubs, trays', _container, (900, 1400),
           (0.40, 0.75, 0.85)),
    Family('plate', 'flat discs and plates: coasters, lids, saucers', _plate, (300, 2400),
           (0.80, 0.80, 0.70)),
    Family('rod', 'thin rods and pens, pencils', _rod, (500, 1400), (0.20, 0.30, 0.70)),
    Family('ring', 'rings: bangles, tape rolls, ring toys', _ring, (300, 1400),
           (0.70, 0.30, 0.70)),
)}


# ----------------------------------------------------------------------------------------
# meshes, mass properties
# ----------------------------------------------------------------------------------------
def _hull(points: np.ndarray):
    import trimesh
    mesh = trimesh.convex.convex_hull(np.asarray(points, dtype=float))
    if not (mesh.is_watertight and mesh.volume > 0):
        raise ValueError('a convex part is degenerate')
    return mesh


def _grid_mass_properties(meshes, cells: int = 56) -> Tuple[float, np.ndarray, np.ndarray]:
    """Volume (m^3), centre (3,) and inertia per unit density (3x3, about the centre) of the
    union of convex ``meshes``, on a regular grid of ``cells`` along the longest side."""
    from scipy.spatial import ConvexHull
    low = np.min([m.bounds[0] for m in meshes], axis=0)
    high = np.max([m.bounds[1] for m in meshes], axis=0)
    step = float(np.max(high - low)) / cells
    axes = [np.arange(lo + step / 2, hi, step) for lo, hi in zip(low, high)]
    grid = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)
    inside = np.zeros(len(grid), dtype=bool)
    for mesh in meshes:
        candidates = np.flatnonzero(~inside & np.all(grid >= mesh.bounds[0], axis=1)
                                    & np.all(grid <= mesh.bounds[1], axis=1))
        equations = ConvexHull(mesh.vertices).equations
        inside[candidates] = np.all(grid[candidates] @ equations[:, :3].T
                                    + equations[:, 3] <= 1e-12, axis=1)
    points = grid[inside]
    cell_volume = step ** 3
    volume = len(points) * cell_volume
    centre = points.mean(axis=0)
    r = points - centre
    second = r.T @ r * cell_volume
    inertia = np.trace(second) * np.eye(3) - second
    inertia += np.eye(3) * volume * step ** 2 / 6.0      # each cell's own inertia
    return volume, centre, inertia


def mass_properties(meshes, overlapping: bool) -> Tuple[float, np.ndarray, np.ndarray]:
    """Volume (m^3), centre of volume (3,) and inertia per unit density (3x3 about the
    centre, object frame) of the union of convex part ``meshes``."""
    if overlapping:
        return _grid_mass_properties(meshes)
    volume = sum(m.volume for m in meshes)
    centre = sum(m.volume * m.center_mass for m in meshes) / volume
    inertia = np.zeros((3, 3))
    for m in meshes:
        # trimesh: moment_inertia at density 1 about the part's own centre of mass
        d = m.center_mass - centre
        inertia += m.moment_inertia + m.volume * (d @ d * np.eye(3) - np.outer(d, d))
    return float(volume), centre, inertia


@dataclass
class GeneratedObject:
    """One object of the world: meshes (object frame, centre of mass at the origin) and
    its physical properties (SI)."""

    name: str
    family: str
    split: str
    seed: int
    index: int
    size_factor: float
    parameters: Dict[str, float]
    parts: list = field(repr=False)           # trimesh.Trimesh, convex, watertight
    mass: float = 0.0
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)), repr=False)
    friction: float = 0.0
    density: float = 0.0
    extents: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    overlapping: bool = False                 # parts intersect each other

    def manifest(self) -> Dict:
        """JSON-ready description (no meshes)."""
        return dict(name=self.name, family=self.family, split=self.split, seed=self.seed,
                    index=self.index, size_factor=round(self.size_factor, 6),
                    parameters={k: round(float(v), 6) for k, v in self.parameters.items()},
                    mass_kg=round(self.mass, 6), friction=round(self.friction, 4),
                    density=round(self.density, 2),
                    extents_m=[round(float(e), 5) for e in self.extents],
                    parts=len(self.parts),
                    inertia_kg_m2=[[float(f'{v:.6e}') for v in row] for row in self.inertia])


def _object_rng(family: str, seed: int, index: int, split: str) -> np.random.Generator:
    entropy = [int(seed), zlib.crc32(family.encode()), int(index), zlib.crc32(split.encode())]
    return np.random.default_rng(np.random.SeedSequence(entropy))


def _size_factor(rng: np.random.Generator, split: str) -> float:
    bands = SIZE_BANDS[split]
    widths = np.array([hi - lo for lo, hi in bands])
    band = bands[int(rng.choice(len(bands), p=widths / widths.sum()))]
    return float(rng.uniform(*band))


def make_object(family: str, seed: int, index: int, split: str = 'all') -> GeneratedObject:
    """Build object ``index`` of ``family`` for ``seed`` and size split ``split`` ('train',
    'eval' or 'all'). Raises ValueError for an unknown family or split."""
    if family not in FAMILIES:
        raise ValueError(f'unknown object family {family!r}: use some of {list(FAMILIES)}')
    if split not in SIZE_BANDS:
        raise ValueError(f'unknown size split {split!r}: use one of {list(SIZE_BANDS)}')
    spec = FAMILIES[family]
    rng = _object_rng(family, seed, index, split)
    u = _size_factor(rng, split)
    shape = spec.build(rng, u)
    meshes = [_hull(points) for points in shape.parts]
    volume, centre, unit_inertia = mass_properties(meshes, shape.overlapping)
    for mesh in meshes:
        mesh.apply_translation(-centre)
    density = float(rng.uniform(*spec.density))
    mass = float(np.clip(density * volume, *MASS_RANGE))
    inertia = unit_inertia * (mass / volume)
    friction = float(rng.uniform(*FRICTION_RANGE))
    vertices = np.vstack([m.vertices for m in meshes])
    extents = tuple(float(e) for e in vertices.max(axis=0) - vertices.min(axis=0))
    return GeneratedObject(name=f'{family}/{family}_{index:03d}', family=family, split=split,
                           seed=int(seed), index=int(index), size_factor=u,
                           parameters=dict(shape.parameters), parts=meshes, mass=mass,
                           inertia=inertia, friction=friction, density=mass / volume,
                           extents=extents, overlapping=shape.overlapping)


# ----------------------------------------------------------------------------------------
# files
# ----------------------------------------------------------------------------------------
def _obj_text(meshes, comment: str) -> str:
    lines = [f'# {comment}']
    offset = 1
    for k, mesh in enumerate(meshes):
        lines.append(f'o part{k}')
        lines += [f'v {x:.6f} {y:.6f} {z:.6f}' for x, y, z in mesh.vertices]
        lines += [f'f {a + offset} {b + offset} {c + offset}' for a, b, c in mesh.faces]
        offset += len(mesh.vertices)
    return '\n'.join(lines) + '\n'


def _rpy(rotation: np.ndarray) -> Tuple[float, float, float]:
    """URDF roll, pitch, yaw (rad) of a rotation matrix (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = float(np.arcsin(-np.clip(rotation[2, 0], -1.0, 1.0)))
    if abs(np.cos(pitch)) > 1e-9:
        roll = float(np.arctan2(rotation[2, 1], rotation[2, 2]))
        yaw = float(np.arctan2(rotation[1, 0], rotation[0, 0]))
    else:
        roll, yaw = float(np.arctan2(-rotation[1, 2], rotation[1, 1])), 0.0
    return roll, pitch, yaw


def principal_inertia(inertia: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Principal moments (3,) and a right-handed rotation (columns: principal axes in the
    object frame) of a symmetric inertia tensor."""
    moments, axes = np.linalg.eigh(0.5 * (inertia + inertia.T))
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1.0
    return moments, axes


def urdf_text(obj: GeneratedObject, stem: str) -> str:
    """The URDF of ``obj`` whose files are ``<stem>_visual.obj`` and ``<stem>_partK.obj``
    next to it: one link, one <collision> per convex part, inertia in the principal frame."""
    moments, axes = principal_inertia(obj.inertia)
    roll, pitch, yaw = _rpy(axes)
    r, g, b = FAMILIES[obj.family].colour
    collisions = '\n'.join(
        f'    <collision>\n      <origin xyz="0 0 0" rpy="0 0 0"/>\n      <geometry>'
        f'<mesh filename="{stem}_part{k:02d}.obj" scale="1 1 1"/></geometry>\n'
        f'    </collision>' for k in range(len(obj.parts)))
    return (
        f'<?xml version="1.0"?>\n'
        f'<!-- bin_picking object world v{GENERATOR_VERSION}: {obj.name}, split {obj.split}, '
        f'seed {obj.seed} -->\n'
        f'<robot name="{obj.family}_{obj.index:03d}">\n'
        f'  <link name="base_link">\n'
        f'    <contact>\n'
        f'      <lateral_friction value="{obj.friction:.4f}"/>\n'
        f'      <rolling_friction value="{ROLLING_FRICTION}"/>\n'
        f'      <spinning_friction value="{SPINNING_FRICTION}"/>\n'
        f'    </contact>\n'
        f'    <inertial>\n'
        f'      <origin xyz="0 0 0" rpy="{roll:.6f} {pitch:.6f} {yaw:.6f}"/>\n'
        f'      <mass value="{obj.mass:.6f}"/>\n'
        f'      <inertia ixx="{moments[0]:.6e}" ixy="0" ixz="0" iyy="{moments[1]:.6e}" '
        f'iyz="0" izz="{moments[2]:.6e}"/>\n'
        f'    </inertial>\n'
        f'    <visual>\n'
        f'      <origin xyz="0 0 0" rpy="0 0 0"/>\n'
        f'      <geometry><mesh filename="{stem}_visual.obj" scale="1 1 1"/></geometry>\n'
        f'      <material name="{obj.family}"><color rgba="{r} {g} {b} 1"/></material>\n'
        f'    </visual>\n'
        f'{collisions}\n'
        f'  </link>\n'
        f'</robot>\n')


def write_object(obj: GeneratedObject, folder: Path) -> Path:
    """Write ``obj`` into ``folder/<family>/``: URDF, visual OBJ and one OBJ per convex part
    (all next to the URDF, as object_sets expects); returns the URDF path."""
    family_folder = Path(folder) / obj.family
    family_folder.mkdir(parents=True, exist_ok=True)
    stem = f'{obj.family}_{obj.index:03d}'
    (family_folder / f'{stem}_visual.obj').write_text(_obj_text(obj.parts, obj.name))
    for k, part in enumerate(obj.parts):
        (family_folder / f'{stem}_part{k:02d}.obj').write_text(
            _obj_text([part], f'{obj.name} convex part {k}'))
    urdf = family_folder / f'{stem}.urdf'
    urdf.write_text(urdf_text(obj, stem))
    return urdf


def _family_list(families: Optional[Sequence[str]]) -> List[str]:
    names = list(FAMILIES) if not families or 'all' in families else list(families)
    unknown = [name for name in names if name not in FAMILIES]
    if unknown:
        raise ValueError(f'unknown object families {unknown}: use some of {list(FAMILIES)} '
                         'or all')
    return list(dict.fromkeys(names))


def generate_objects(families: Optional[Sequence[str]], count: int, seed: int,
                     split: str = 'all') -> List[GeneratedObject]:
    """``count`` objects of each family (None or 'all': every family) for ``seed``."""
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ValueError(f'count must be a positive integer, got {count!r}')
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f'seed must be a non-negative integer, got {seed!r}')
    return [make_object(family, seed, index, split)
            for family in _family_list(families) for index in range(count)]


def generate_set(out: Path, families: Optional[Sequence[str]], count: int, seed: int,
                 split: str = 'all') -> Dict:
    """Write the objects into ``out`` (created; existing object files overwritten) and
    ``out/manifest.json``; returns the manifest (generator version, arguments, objects)."""
    objects = generate_objects(families, count, seed, split)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for obj in objects:
        write_object(obj, out)
    manifest = dict(generator_version=GENERATOR_VERSION, seed=int(seed), count=int(count),
                    split=split, size_bands=[list(b) for b in SIZE_BANDS[split]],
                    families=_family_list(families), mass_range_kg=list(MASS_RANGE),
                    friction_range=list(FRICTION_RANGE),
                    objects=[obj.manifest() for obj in objects])
    (out / 'manifest.json').write_text(json.dumps(manifest, indent=1))
    return manifest


# ----------------------------------------------------------------------------------------
# named sets
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class NamedSet:
    """A named, generated object set: families, objects per family, seed, size split."""

    name: str
    count: int
    seed: int
    split: str
    families: Tuple[str, ...] = tuple(FAMILIES)


NAMED_OBJECT_SETS: Dict[str, NamedSet] = {s.name: s for s in (
    NamedSet('household-train', count=10, seed=1, split='train'),
    NamedSet('household-eval', count=3, seed=900001, split='eval'),
)}


def object_cache_root() -> Path:
    """Where named sets are generated: $BIN_PICKING_OBJECT_CACHE, else
    <python prefix (the venv)>/share/bin_picking/object_cache, else ~/.cache/bin_picking."""
    configured = os.environ.get('BIN_PICKING_OBJECT_CACHE', '').strip()
    if configured:
        return Path(os.path.expanduser(configured))
    prefix = Path(sys.prefix) / 'share' / 'bin_picking' / 'object_cache'
    try:
        prefix.mkdir(parents=True, exist_ok=True)
        if os.access(prefix, os.W_OK):
            return prefix
    except OSError:
        pass
    return Path.home() / '.cache' / 'bin_picking' / 'object_cache'


def named_set_key(spec: NamedSet) -> str:
    """Folder name of a named set: name, generator version and a hash of its definition
    (so a changed generator or definition never reuses stale files)."""
    definition = json.dumps(dict(asdict(spec), version=GENERATOR_VERSION,
                                 train=TRAIN_SIZE_BANDS, eval=EVAL_SIZE_BANDS,
                                 mass=MASS_RANGE, friction=FRICTION_RANGE), sort_keys=True)
    digest = hashlib.sha256(definition.encode()).hexdigest()[:10]
    return f'{spec.name}-v{GENERATOR_VERSION}-{digest}'


def named_set_folder(name: str, cache_root: Optional[Path] = None) -> Path:
    """The folder of the named set ``name``, generated on first use (atomically: parallel
    processes may ask at once). Raises ValueError for an unknown name."""
    if name not in NAMED_OBJECT_SETS:
        raise ValueError(f'unknown named object set {name!r}: use one of '
                         f'{list(NAMED_OBJECT_SETS)}')
    spec = NAMED_OBJECT_SETS[name]
    root = Path(cache_root) if cache_root is not None else object_cache_root()
    folder = root / named_set_key(spec)
    if (folder / 'manifest.json').is_file():
        return folder
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f'.{spec.name}-', dir=root))
    try:
        generate_set(staging, spec.families, spec.count, spec.seed, spec.split)
        try:
            os.rename(staging, folder)
        except OSError:
            if not (folder / 'manifest.json').is_file():
                raise
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return folder


def object_family(name: str) -> str:
    """The family of an object of a set, from its name: the first folder of its path in a
    folder set ('mug/mug_002' -> 'mug', 'random_urdfs/017' -> 'random_urdfs'), else the
    name itself ('duck')."""
    return name.split('/', 1)[0] if '/' in name else name
