"""HAF training data from the simulated cell: observed height windows + ground-truth labels.

For every scene (``SimCell.reset(seed)``, a pile in the basket) the cell's noisy depth camera
gives the observed cloud; only object points are kept (the basket is removed, as the planner
receives it). For a few hand rolls the planner's own height grid is built from that cloud and
every grid vertex with something under it becomes a candidate top grasp. Its label comes from
the *exact* simulated geometry, never from HAF: the collision shapes of every object (meshes,
boxes, spheres, cylinders from ``getCollisionShapeData``) are sampled densely with surface
normals, the basket walls are obstacles, and the hand of ``bin_picking.hand_geometry`` is moved
down at the candidate (TCP ``grasp_depth`` below the true top between the fingers, raised until
the fingertips clear the true heights under both finger footprints and the palm clears
everything). A candidate is positive when

- something lies between the pads (the pad band overlaps an object by ``min_pad_overlap``);
- exactly one object lies between the fingers (else 'multiple_objects');
- the true width of that object between the pads fits the opening;
- both contact patches (the object's samples nearest to each pad) have surface normals within
  the friction cone (``cone_deg``) of the closing axis (no slipping off a rounded top);
- the object's centre of mass lies within ``max_com_offset`` of the grasp line along the
  finger width (no tipping out).

Augmentations (paper, Section III-B): mirroring the window about x, y and xy keeps the label
(the hand is symmetric); inverting the heights of a positive window (object -> pit) gives a
negative. Cutting heights is not used: with geometric labels it changes the scene without a
known label.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np

from bin_picking.haf_grasping.features import extract_windows
from bin_picking.haf_grasping.geometry import G_R_GRASP, HafGeometry, RollGrid
from bin_picking.haf_grasping.geometry import basket_wall_points, grid_frame_rotation
from bin_picking.haf_grasping.geometry import make_region_frame
from bin_picking.haf_grasping.settings import HafSettings
from bin_picking.transforms import make_transform, quaternion_to_matrix

WALL_ID = -2
REASONS = ('success', 'empty', 'collision', 'multiple_objects', 'too_wide', 'slip', 'tip')


@dataclass(frozen=True)
class LabelRules:
    """Thresholds of the ground-truth labeller (m, degrees)."""

    sample_spacing: float = 0.003      # m between surface samples
    cone_deg: float = 40.0             # friction cone half-angle used for the contact normals
    contact_band: float = 0.003        # m: samples this close to the extreme form the patch
    max_com_offset: float = 0.035      # m along the finger width


# ---------------------------------------------------------------------------------------------
# ground-truth geometry
# ---------------------------------------------------------------------------------------------
_MESH_CACHE: Dict[Tuple[str, Tuple[float, ...]], object] = {}


def _shape_mesh(pb, geometry_type: int, dimensions, filename: bytes):
    """A trimesh of one pybullet collision shape in its local frame (m)."""
    import trimesh
    if geometry_type == pb.GEOM_MESH:
        key = (filename.decode(), tuple(float(v) for v in dimensions))
        if key not in _MESH_CACHE:
            mesh = trimesh.load(key[0], force='mesh', process=False)
            mesh.apply_scale(np.asarray(dimensions, dtype=float))
            _MESH_CACHE[key] = mesh
        return _MESH_CACHE[key]
    if geometry_type == pb.GEOM_BOX:
        return trimesh.creation.box(extents=np.asarray(dimensions, dtype=float))
    if geometry_type == pb.GEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=3, radius=float(dimensions[0]))
    if geometry_type == pb.GEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=float(dimensions[1]),
                                         height=float(dimensions[0]), sections=32)
    if geometry_type == pb.GEOM_CAPSULE:
        return trimesh.creation.capsule(height=float(dimensions[0]),
                                        radius=float(dimensions[1]))
    raise ValueError(f'unsupported pybullet geometry type {geometry_type}')


def body_surface_samples(pb, client: int, body: int, spacing: float,
                         rng: np.random.Generator) -> Tuple[np.ndarray, np.ndarray]:
    """(M, 3) world surface samples of a body's collision shapes and their unit normals."""
    position, orientation = pb.getBasePositionAndOrientation(body, physicsClientId=client)
    world_t_com = make_transform(quaternion_to_matrix(orientation), position)
    points, normals = [], []
    for shape in pb.getCollisionShapeData(body, -1, physicsClientId=client):
        geometry_type, dimensions, filename = shape[2], shape[3], shape[4]
        local = make_transform(quaternion_to_matrix(shape[6]), shape[5])
        mesh = _shape_mesh(pb, geometry_type, dimensions, filename)
        count = int(np.clip(mesh.area / spacing ** 2, 200, 60000))
        samples, faces = _sample_surface(mesh, count, rng)
        transform = world_t_com @ local
        points.append(samples @ transform[:3, :3].T + transform[:3, 3])
        normals.append(mesh.face_normals[faces] @ transform[:3, :3].T)
    return np.concatenate(points), np.concatenate(normals)


def _sample_surface(mesh, count: int, rng: np.random.Generator):
    """Area-weighted random surface samples (seeded) and their face indices."""
    areas = mesh.area_faces
    faces = rng.choice(len(areas), size=count, p=areas / areas.sum())
    triangles = mesh.triangles[faces]
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    samples = (triangles[:, 0] + u[:, None] * (triangles[:, 1] - triangles[:, 0])
               + v[:, None] * (triangles[:, 2] - triangles[:, 0]))
    return samples, faces


@dataclass
class SceneTruth:
    """Dense ground-truth surface samples of a scene (world frame)."""

    points: np.ndarray     # (M, 3)
    normals: np.ndarray    # (M, 3)
    body: np.ndarray       # (M,) body id, WALL_ID for the basket walls
    centres_of_mass: Dict[int, np.ndarray]


def scene_truth(cell, rules: LabelRules, rng: np.random.Generator) -> SceneTruth:
    """Surface samples of every object still in the basket plus the basket walls."""
    pb, client = cell.pb, cell.client
    points, normals, bodies, centres = [], [], [], {}
    for body in sorted(cell.objects):
        if cell.removed.get(body):
            continue
        samples, sample_normals = body_surface_samples(pb, client, body, rules.sample_spacing,
                                                       rng)
        points.append(samples)
        normals.append(sample_normals)
        bodies.append(np.full(len(samples), body, dtype=np.int32))
        centres[body] = np.asarray(pb.getBasePositionAndOrientation(
            body, physicsClientId=client)[0])
    if cell.basket is not None:
        walls = basket_wall_points(cell.basket, rules.sample_spacing * 1.5)
        points.append(walls)
        normals.append(np.zeros_like(walls))
        bodies.append(np.full(len(walls), WALL_ID, dtype=np.int32))
    return SceneTruth(np.concatenate(points), np.concatenate(normals),
                      np.concatenate(bodies), centres)


# ---------------------------------------------------------------------------------------------
# labels
# ---------------------------------------------------------------------------------------------
def label_vertices(geometry: HafGeometry, grid: RollGrid, truth: SceneTruth, opening: float,
                   rules: LabelRules) -> np.ndarray:
    """Ground-truth outcome index into REASONS for every vertex of ``grid`` (0 = success)."""
    hand, settings = geometry.hand, geometry.settings
    points_g = (truth.points - grid.pivot) @ grid.world_r_g
    normals_g = truth.normals @ grid.world_r_g
    order = np.argsort(points_g[:, 0], kind='stable')
    points_g, normals_g, body = points_g[order], normals_g[order], truth.body[order]
    xs = points_g[:, 0]
    com_g = {b: (c - grid.pivot) @ grid.world_r_g for b, c in truth.centres_of_mass.items()}
    vertex_xy = grid.grid.vertex_xy(grid.vertex_i, grid.vertex_j)
    cell = grid.grid.cell_size
    half_x = max(hand.palm_width, hand.finger_width) / 2
    fw, half_open, thick = hand.finger_width / 2, opening / 2, hand.finger_thickness
    half_y = max(hand.palm_depth / 2, half_open + thick)
    pad_half = hand.pad_length / 2
    cos_cone = np.cos(np.radians(rules.cone_deg))
    out = np.zeros(len(vertex_xy), dtype=np.int8)
    for n, (xv, yv) in enumerate(vertex_xy):
        lo, hi = np.searchsorted(xs, [xv - half_x, xv + half_x])
        local = points_g[lo:hi] - (xv, yv, 0.0)
        near = np.abs(local[:, 1]) <= half_y
        local, ids, nrm = local[near], body[lo:hi][near], normals_g[lo:hi][near]
        ci = min(max(int(round((xv - grid.grid.origin[0]) / cell)), 0), grid.grid.shape[0] - 1)
        cj = min(max(int(round((yv - grid.grid.origin[1]) / cell)), 0), grid.grid.shape[1] - 1)
        support = float(grid.support_g[ci, cj])
        across = np.abs(local[:, 0]) <= fw
        ay = np.abs(local[:, 1])
        centre = across & (ay < half_open) & (ids != WALL_ID)
        if not centre.any():
            out[n] = 1
            continue
        top = float(local[centre, 2].max())
        fingers = across & (ay >= half_open) & (ay <= half_open + thick)
        finger_top = float(local[fingers, 2].max()) if fingers.any() else support
        palm_top = float(local[:, 2].max())  # everything within the palm footprint
        fingertip = max(top - settings.grasp_depth - pad_half, finger_top + settings.clearance,
                        support + settings.clearance,
                        palm_top + settings.clearance - hand.finger_length)
        if fingertip > top - settings.min_pad_overlap:
            out[n] = 2
            continue
        palm_face = fingertip + hand.finger_length
        between = across & (ay < half_open) & (local[:, 2] >= fingertip) & \
            (local[:, 2] <= palm_face)
        objects = np.unique(ids[between])
        if len(objects) > 1:
            out[n] = 3
            continue
        if len(objects) == 0 or objects[0] == WALL_ID:
            out[n] = 1
            continue
        band = between & (local[:, 2] <= fingertip + hand.pad_length)
        if not band.any():
            out[n] = 1
            continue
        y_band = local[band, 1]
        if y_band.max() - y_band.min() > opening - 0.004:
            out[n] = 4
            continue
        # contact patches: the samples nearest to each pad within the band
        stable = True
        for side, extreme in ((-1.0, y_band.min()), (1.0, y_band.max())):
            patch = band & (np.abs(local[:, 1] - extreme) <= rules.contact_band)
            mean_normal = nrm[patch].mean(axis=0)
            norm = np.linalg.norm(mean_normal)
            if norm < 1e-6 or side * mean_normal[1] / norm < cos_cone:
                stable = False
                break
        if not stable:
            out[n] = 5
            continue
        com = com_g.get(int(objects[0]))
        if com is not None and abs(com[0] - xv) > rules.max_com_offset:
            out[n] = 6
            continue
        out[n] = 0
    return out


# ---------------------------------------------------------------------------------------------
# scenes -> examples
# ---------------------------------------------------------------------------------------------
def _setup_scene(cell, seed: int, rules: LabelRules, object_count_range=(1, 9),
                 table_top_fraction: float = 0.2, box_fraction: float = 0.0):
    """Reset the cell for ``seed`` (pile, viewpoint, table or basket, optional static boxes),
    capture it; returns (rng, observed object points, ground truth, camera target)."""
    from bin_picking.robot_driver.camera import look_at
    rng = np.random.default_rng([seed, 1])
    count = int(rng.integers(object_count_range[0], object_count_range[1] + 1))
    # vary the viewpoint: camera 0.8-1.1 m above the basket, up to 0.15 m off its centre
    target = np.array([cell.settings.basket_position[0], cell.settings.basket_position[1],
                       cell.settings.table_height])
    position = target + np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15),
                                  rng.uniform(0.8, 1.1)])
    table_top = bool(rng.random() < table_top_fraction)
    box_rng = np.random.default_rng([seed, 2])   # separate stream: box_fraction 0 = as before
    with_boxes = box_fraction > 0 and bool(box_rng.random() < box_fraction)
    if with_boxes:
        count = int(box_rng.integers(1, 4))
    cell.reset(seed, object_count=count, camera_pose=look_at(position, target),
               table_top=table_top)
    if with_boxes:
        _add_boxes(cell, box_rng, target)
    capture = cell.capture()
    object_ids = np.array(sorted(cell.objects), dtype=np.int32)
    observed = capture.points[np.isin(capture.point_body_ids, object_ids)].astype(np.float64)
    truth = scene_truth(cell, rules, rng)
    return rng, observed, truth, target


def _add_boxes(cell, rng: np.random.Generator, target: np.ndarray) -> None:
    """1-3 static boxes (3-9 x 6-15 x 3-10 cm) standing on the basket floor or table, placed
    where their footprint does not overlap the pile (axis-aligned bounds)."""
    pb, client = cell.pb, cell.client
    if cell.basket is not None:
        floor = float(cell.basket.pose[2, 3])
        half = (cell.basket.inner_length / 2, cell.basket.inner_width / 2)
        centre = cell.basket.pose[:2, 3]
    else:
        floor, half, centre = float(target[2]), (0.18, 0.18), target[:2]
    taken = []
    for body in cell.objects:
        low, high = pb.getAABB(body, physicsClientId=client)
        taken.append((np.array(low[:2]), np.array(high[:2])))
    for index in range(int(rng.integers(1, 4))):
        size = np.array([rng.uniform(0.03, 0.09), rng.uniform(0.06, 0.15),
                         rng.uniform(0.03, 0.10)])
        yaw = rng.uniform(0, np.pi)
        reach = 0.5 * float(np.hypot(size[0], size[1]))
        for _ in range(30):
            xy = centre + np.array([rng.uniform(-half[0] + reach, half[0] - reach),
                                    rng.uniform(-half[1] + reach, half[1] - reach)])
            if all(np.any(xy + reach < low) or np.any(xy - reach > high)
                   for low, high in taken):
                cell.add_box(f'box_{index}', size, [xy[0], xy[1], floor + size[2] / 2 + 1e-4],
                             yaw=yaw)
                taken.append((xy - reach, xy + reach))
                break


def scene_examples(cell, geometry: HafGeometry, seed: int, rolls_per_scene: int,
                   per_class_per_roll: int, rules: LabelRules, object_count_range=(1, 9),
                   table_top_fraction: float = 0.2, box_fraction: float = 0.0
                   ) -> Dict[str, np.ndarray]:
    """Windows (n, 14, 14) float32 m, labels (n,) uint8, reasons, rolls for one scene."""
    rng, observed, truth, target = _setup_scene(cell, seed, rules, object_count_range,
                                                table_top_fraction, box_fraction)
    opening = geometry.opening_for(0.0)
    cell_size = geometry.cell_size_for(opening)
    if cell.basket is not None:
        basket = cell.basket
        walls = basket_wall_points(basket, geometry.settings.basket_point_spacing)
        obstacle = np.concatenate([observed, walls])
        region_pose = basket.pose
        region_size = np.array([basket.inner_length, basket.inner_width, 0.0])
    else:  # objects on the table around the basket position
        obstacle = observed
        region_pose = make_transform(None, [target[0], target[1], cell.settings.table_height])
        region_size = np.array([0.4, 0.4, 0.0])
    base = make_region_frame(region_pose, np.array([0.0, 0.0, -1.0]))
    pivot = region_pose[:3, 3]
    support_normal = region_pose[:3, 2]
    settings = geometry.settings
    rolls = rng.choice(settings.roll_count, size=min(rolls_per_scene, settings.roll_count),
                       replace=False)
    windows, labels, reasons, roll_values, stable = [], [], [], [], []
    for roll_index in rolls:
        roll = np.radians(settings.roll_range_deg) * roll_index / settings.roll_count
        world_r_g = grid_frame_rotation(base, roll, 0.0)
        built = geometry.build_grid(obstacle, pivot, world_r_g, region_size, cell_size,
                                    pivot, support_normal, base)
        grid, support_g, vi, vj = built
        heights = grid.heights
        vi, vj = geometry.occupied_vertices(heights, vi, vj)
        if not len(vi):
            continue
        roll_grid = RollGrid(0.0, roll, world_r_g, pivot, grid, support_g, vi, vj,
                             np.zeros(len(vi)), np.zeros(len(vi)))
        outcome = label_vertices(geometry, roll_grid, truth, opening, rules)
        chosen = []
        for positive in (True, False):
            members = np.nonzero((outcome == 0) == positive)[0]
            take = min(len(members), per_class_per_roll)
            chosen.append(rng.choice(members, size=take, replace=False))
        chosen = np.concatenate(chosen)
        windows.append(extract_windows(heights, vi[chosen], vj[chosen]))
        labels.append((outcome[chosen] == 0).astype(np.uint8))
        reasons.append(outcome[chosen])
        roll_values.append(np.full(len(chosen), roll))
        stable.append(_label_is_stable(outcome == 0, vi, vj, chosen))
    if not windows:
        empty = np.zeros((0,))
        return {'windows': np.zeros((0, 14, 14), np.float32), 'labels': empty.astype(np.uint8),
                'reasons': empty.astype(np.int8), 'rolls': empty, 'stable': empty.astype(bool)}
    return {'windows': np.concatenate(windows).astype(np.float32),
            'labels': np.concatenate(labels), 'reasons': np.concatenate(reasons),
            'rolls': np.concatenate(roll_values), 'stable': np.concatenate(stable)}


def _label_is_stable(positive: np.ndarray, vi: np.ndarray, vj: np.ndarray,
                     chosen: np.ndarray) -> np.ndarray:
    """True for chosen vertices whose 4-neighbours (those labelled) share their label: the
    label does not flip when the grasp moves by one cell (not a borderline case)."""
    lookup = {(int(i), int(j)): bool(p) for i, j, p in zip(vi, vj, positive)}
    out = np.ones(len(chosen), dtype=bool)
    for n, index in enumerate(chosen):
        i, j, label = int(vi[index]), int(vj[index]), bool(positive[index])
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            other = lookup.get((i + di, j + dj))
            if other is not None and other != label:
                out[n] = False
                break
    return out


def augment(windows: np.ndarray, labels: np.ndarray, groups: np.ndarray,
            rng: np.random.Generator, invert_fraction: float = 0.5, mirrors: int = 3):
    """Mirror windows about x, y and xy (labels kept) and add inverted positives as
    negatives (heights h -> max(h) - h of the window).

    ``mirrors``: how many of the three mirror images each window gets (3 = all, fewer = a
    seeded random choice per window). Returns windows, labels, groups and the augmentation
    code (0 original, 1 mirror x, 2 mirror y, 3 mirror xy, 4 inverted).
    """
    out_w, out_l, out_g = [windows], [labels], [groups]
    out_a = [np.zeros(len(labels), dtype=np.int8)]
    if mirrors > 0:
        choice = np.argsort(rng.random((len(labels), 3)), axis=1)[:, :mirrors]
        for code, flipped in ((1, windows[:, ::-1, :]), (2, windows[:, :, ::-1]),
                              (3, windows[:, ::-1, ::-1])):
            take = np.any(choice == code - 1, axis=1)
            out_w.append(flipped[take])
            out_l.append(labels[take])
            out_g.append(groups[take])
            out_a.append(np.full(int(take.sum()), code, dtype=np.int8))
    positives = np.nonzero(labels == 1)[0]
    pick = rng.choice(positives, size=int(len(positives) * invert_fraction), replace=False)
    if len(pick):
        chosen = windows[pick]
        inverted = chosen.max(axis=(1, 2), keepdims=True) - chosen
        out_w.append(inverted)
        out_l.append(np.zeros(len(pick), dtype=labels.dtype))
        out_g.append(groups[pick])
        out_a.append(np.full(len(pick), 4, dtype=np.int8))
    return (np.ascontiguousarray(np.concatenate(out_w)), np.concatenate(out_l),
            np.concatenate(out_g), np.concatenate(out_a))


def generate_scenes(seeds: List[int], settings: HafSettings, rolls_per_scene: int,
                    per_class_per_roll: int, rules: LabelRules, cell_overrides: dict,
                    progress=None, box_fraction: float = 0.0) -> Dict[str, np.ndarray]:
    """Examples of every scene seed (one SimCell for all); 'scenes' holds each example's seed."""
    from bin_picking.robot_driver.sim_cell import SimCell, load_cell_settings
    geometry = HafGeometry(settings)
    parts: Dict[str, list] = {'windows': [], 'labels': [], 'reasons': [], 'rolls': [],
                              'stable': [], 'scenes': []}
    timings = []
    with SimCell(load_cell_settings(**cell_overrides)) as cell:
        for seed in seeds:
            started = time.perf_counter()
            examples = scene_examples(cell, geometry, seed, rolls_per_scene,
                                      per_class_per_roll, rules, box_fraction=box_fraction)
            for key in ('windows', 'labels', 'reasons', 'rolls', 'stable'):
                parts[key].append(examples[key])
            parts['scenes'].append(np.full(len(examples['labels']), seed, dtype=np.int32))
            timings.append(time.perf_counter() - started)
            if progress is not None:
                progress(seed, len(examples['labels']))
    result = {key: np.concatenate(values) for key, values in parts.items()}
    result['scene_seconds'] = np.asarray(timings)
    return result


def summarise(labels: np.ndarray, reasons: Optional[np.ndarray] = None) -> dict:
    """Counts of positives/negatives (and of each labeller outcome)."""
    summary = {'positive': int((labels == 1).sum()), 'negative': int((labels == 0).sum())}
    if reasons is not None:
        summary['outcomes'] = {name: int((reasons == k).sum()) for k, name in enumerate(REASONS)}
    return summary


# ---------------------------------------------------------------------------------------------
# end-to-end check: the planner's top grasps on a scene, judged by the same geometry
# ---------------------------------------------------------------------------------------------
def rebuild_scene(cell, seed: int, rules: LabelRules, object_count_range=(1, 9),
                  table_top_fraction: float = 0.2, box_fraction: float = 0.0):
    """The scene ``scene_examples(seed)`` labelled: (observed object points, basket or None,
    region pose, region size, ground truth). Deterministic in ``seed``."""
    _, observed, truth, target = _setup_scene(cell, seed, rules, object_count_range,
                                              table_top_fraction, box_fraction)
    if cell.basket is not None:
        region_pose = cell.basket.pose
        region_size = (cell.basket.inner_length, cell.basket.inner_width, 0.0)
    else:
        region_pose = make_transform(None, [target[0], target[1], cell.settings.table_height])
        region_size = (0.4, 0.4, 0.0)
    return observed, cell.basket, region_pose, region_size, truth


def label_grasps(geometry: HafGeometry, grasps, truth: SceneTruth, support_point: np.ndarray,
                 rules: LabelRules) -> List[str]:
    """Ground-truth outcome (a REASONS name) of top-down grasps (GraspCandidate list)."""
    from bin_picking.haf_grasping.height_grid import HeightGrid
    outcomes = []
    for grasp in grasps:
        if abs(grasp.tilt) > 1e-6:
            outcomes.append('not_checked_tilted')
            continue
        pivot = np.array([grasp.position[0], grasp.position[1], support_point[2]])
        grid = HeightGrid(np.zeros((1, 1), np.float32), np.ones((1, 1), bool),
                          np.zeros((1, 1), np.float32), (0.0, 0.0), 1.0)
        roll_grid = RollGrid(0.0, grasp.roll, grasp.pose[:3, :3] @ G_R_GRASP, pivot, grid,
                             np.zeros((1, 1)), np.array([0]), np.array([0]), np.zeros(1),
                             np.zeros(1))
        outcome = label_vertices(geometry, roll_grid, truth, grasp.opening_width, rules)[0]
        outcomes.append(REASONS[int(outcome)])
    return outcomes


def check_planner_on_scenes(planner, seeds: List[int], cell_overrides: dict,
                            rules: LabelRules = LabelRules(), top: int = 5,
                            progress=None, box_fractions: Optional[Dict[int, float]] = None
                            ) -> dict:
    """Plan on each scene (tilt 0) and judge the top grasps with the exact geometry:
    fraction of scenes whose best grasp is a ground-truth success, and of the top ``top``."""
    from bin_picking.planning import PlanRequest, UNBOUNDED_HEIGHT, region_from_pose_and_size
    from bin_picking.robot_driver.sim_cell import SimCell, load_cell_settings
    best, top_k, no_grasp, outcomes = [], [], 0, {}
    with SimCell(load_cell_settings(**cell_overrides)) as cell:
        for seed in seeds:
            observed, basket, region_pose, region_size, truth = rebuild_scene(
                cell, seed, rules, box_fraction=(box_fractions or {}).get(seed, 0.0))
            region = region_from_pose_and_size(
                region_pose, (region_size[0], region_size[1], region_size[2] or UNBOUNDED_HEIGHT))
            request = PlanRequest(points=observed, region=region, basket=basket, max_tilt=0.0,
                                  max_grasps=top)
            try:
                result = planner.plan(request)
            except ValueError:
                result = None
            if progress is not None:
                progress(1)
            if result is None or not result.grasps:
                no_grasp += 1
                continue
            labels = label_grasps(planner, result.grasps, truth, region_pose[:3, 3], rules)
            best.append(labels[0] == 'success')
            top_k.extend(label == 'success' for label in labels)
            for label in labels[:1]:
                outcomes[label] = outcomes.get(label, 0) + 1
    return {'scenes': len(seeds), 'scenes_without_grasp': no_grasp,
            'best_grasp_success_rate': float(np.mean(best)) if best else 0.0,
            f'top{top}_success_rate': float(np.mean(top_k)) if top_k else 0.0,
            'best_grasp_outcomes': outcomes}
