"""``bin-picking plan``: plan grasps on a cloud file offline (no ROS) and write JSON + PNG.

Reads ``.pcd`` and ``.ply`` (open3d) or ``.npy`` ((N, 3) or (H, W, 3) float, metres, z up),
optionally removes the basket (basket detector core: the basket becomes the obstacle and
the search region) or the table plane first, runs one planner (``haf``, ``locomo``,
``baseline`` or ``both``: HAF and LoCoMo merged) and writes the ranked grasps as JSON and a
picture: for HAF the height grid and the grasp classification grid (the paper's Figs. 3
and 7), for LoCoMo the cloud coloured by contact probability (its Fig. 1), otherwise the
cloud by height; the top grasps are drawn with their finger positions. The cloud's frame
is the output frame.

    bin-picking plan ../shared/data/haf_grasping_pcd/table1_mult_obj.pcd --planner locomo \
        --remove table --out-dir plan_out
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.planning import PLANNER_NAMES as PLANNER_CHOICES

CLOUD_SUFFIXES = ('.pcd', '.ply', '.npy')
REMOVE_MODES = ('none', 'table', 'basket')


def load_cloud(path: Path) -> np.ndarray:
    """(N, 3) float64 finite points of a .pcd, .ply or .npy file (metres).

    Raises ValueError for an unknown suffix, a missing or unreadable file, a wrong array
    shape or a cloud without finite points.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise ValueError(f'{path}: unknown cloud format {suffix!r}; use one of '
                         f'{list(CLOUD_SUFFIXES)}')
    if not path.is_file():
        raise ValueError(f'{path}: no such file')
    if suffix == '.npy':
        try:
            array = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as error:
            raise ValueError(f'{path}: not a numpy array file ({error})') from error
        if array.ndim < 2 or array.shape[-1] < 3:
            raise ValueError(f'{path}: expected an (N, 3) or (H, W, 3) array, got shape '
                             f'{array.shape}')
        points = np.asarray(array[..., :3], dtype=np.float64).reshape(-1, 3)
    else:
        import open3d
        cloud = open3d.io.read_point_cloud(str(path))
        points = np.asarray(cloud.points, dtype=np.float64)
    points = points[np.isfinite(points).all(axis=1)]
    if points.shape[0] == 0:
        raise ValueError(f'{path}: the cloud holds no finite points')
    return points


def prepare_cloud(points: np.ndarray, remove: str, support_z: Optional[float] = None,
                  region: Optional[Sequence[float]] = None
                  ) -> Tuple[np.ndarray, Optional[BasketModel], float, str]:
    """(object points, basket or None, support height, message) after ``remove``.

    ``basket``: the basket detector core finds the basket (obstacle, search region) and
    cuts out the objects inside; ``table``: the table plane is removed: the plane the
    objects stand on, or the plane nearest to ``support_z`` (m), or the one under the objects
    in ``region`` ((x_min, x_max, y_min, y_max), m; only those objects are kept), the message
    says which plane was chosen; ``none``: the cloud as it is, on a support at ``support_z``
    (default: the 1st percentile of the cloud's z). Raises ValueError when the detection
    fails.
    """
    if remove not in REMOVE_MODES:
        raise ValueError(f'unknown removal {remove!r}; use one of {list(REMOVE_MODES)}')
    if remove == 'none':
        support = float(np.percentile(points[:, 2], 1.0)) if support_z is None \
            else float(support_z)
        return points, None, support, f'no removal; support at z = {support:.3f} m'
    from bin_picking.basket_detector.detection import detect_basket, load_detector_settings
    table = remove == 'table'
    try:
        detection = detect_basket(points, load_detector_settings(table_top=table),
                                  support_z=support_z if table else None,
                                  region=region if table else None)
    except ValueError as error:
        if table and 'no table in view' in str(error):
            raise ValueError(f'{error} (--remove none)') from error
        if table and 'could be the table' in str(error):
            raise ValueError(f'{error} (--support-z Z or --region X0 X1 Y0 Y1)') from error
        raise
    objects = points[detection.object_mask]
    if objects.shape[0] == 0:
        raise ValueError(f'nothing left after removing the {remove}: {detection.message}')
    return objects, detection.basket, float(detection.support_height), detection.message


def plan_file(path: Path, planner_name: str, remove: str = 'none', hand_name: str = 'pg70',
              support_z: Optional[float] = None, max_grasps: int = 10,
              time_budget: float = 0.0, region: Optional[Sequence[float]] = None) -> Dict:
    """Plan on the cloud file; returns a dict with the JSON-ready ``report`` and the
    ``output`` (a bin_picking.planning.PlanResult), ``points`` and ``basket`` for the picture.

    Raises ValueError (PlanningError included) for unusable files and clouds, and
    PlannerNotAvailable when the planner cannot be built here.
    """
    from bin_picking.hand_geometry import hand_profile
    from bin_picking.planning import make_planner, object_request
    started = time.perf_counter()
    raw = load_cloud(path)
    load_time = time.perf_counter() - started
    tick = time.perf_counter()
    points, basket, support, message = prepare_cloud(raw, remove, support_z, region)
    prepare_time = time.perf_counter() - tick
    hand = hand_profile(hand_name)
    planner = make_planner(planner_name, hand, time_budget)
    output = planner.plan(object_request(points, hand, basket, support))
    grasps = output.grasps[:max_grasps]
    report = {
        'input': str(path), 'input_points': int(raw.shape[0]),
        'object_points': int(points.shape[0]), 'planner': planner_name, 'hand': hand.name,
        'removal': remove, 'removal_message': message, 'support_height': support,
        'basket': None if basket is None else {
            'pose': basket.pose.tolist(), 'inner_length': basket.inner_length,
            'inner_width': basket.inner_width, 'wall_height': basket.wall_height,
            'wall_thickness': basket.wall_thickness},
        'timings_s': dict({'load': load_time, 'removal': prepare_time,
                           'planning': output.planning_time},
                          **{f'planner_{k}': float(v) for k, v in output.stage_times.items()}),
        'message': output.message,
        'grasps': [dict(rank=rank + 1, **grasp.to_dict()) for rank, grasp in enumerate(grasps)],
    }
    return {'report': report, 'output': output, 'points': points, 'grasps': grasps,
            'basket': basket,
            'svm_threshold': float(getattr(getattr(planner, 'settings', None), 'svm_threshold',
                                           0.0))}


def write_picture(result: Dict, path: Path, title: str) -> Path:
    """The planner's picture (HAF grids, LoCoMo probabilities, or the cloud by height)."""
    from bin_picking import pictures
    output, grasps = result['output'], result['grasps']
    name = result['report']['planner']
    if name == 'haf' and output.extras.get('grids'):
        return pictures.plot_haf(output.extras['grids'], grasps, result['points'], path,
                                 title, result['svm_threshold'])
    if name == 'locomo' and len(output.extras.get('points', ())):
        return pictures.plot_locomo(output.extras['points'], output.extras['point_probability'],
                                    grasps, path, title)
    return pictures.plot_cloud_grasps(result['points'], grasps, path, title)


def configure(parser: argparse.ArgumentParser, command_name: str = 'plan') -> None:
    """Options of ``bin-picking plan``."""
    parser.description = ('Plan grasps on a .pcd/.ply/.npy cloud (z up, metres) and write '
                          'the ranked grasps as JSON and a PNG.')
    parser.add_argument('cloud', help='.pcd, .ply or .npy file')
    parser.add_argument('--planner', default='locomo', choices=PLANNER_CHOICES,
                        help='planner core (default locomo)')
    parser.add_argument('--remove', default='none', choices=REMOVE_MODES,
                        help='remove the basket (detector core) or the table plane first')
    parser.add_argument('--support-z', type=float, default=None,
                        help='support height, m: with --remove none the support (default: '
                             'the cloud\'s 1st percentile z), with --remove table the table '
                             'plane nearest to it (default: the plane the objects stand on)')
    parser.add_argument('--region', type=float, nargs=4, default=None,
                        metavar=('X_MIN', 'X_MAX', 'Y_MIN', 'Y_MAX'),
                        help='with --remove table: the objects of interest are in this x-y '
                             'box, m (picks their table, keeps only them)')
    parser.add_argument('--hand', default='pg70', choices=('pg70', 'sensorhand'))
    parser.add_argument('--max-grasps', type=int, default=10, help='grasps written')
    parser.add_argument('--time-budget', type=float, default=0.0,
                        help='planner search budget, s (0 = its setting)')
    parser.add_argument('--out-dir', default='.', help='folder of the outputs')
    parser.add_argument('--json', default='', help='JSON file (default <out-dir>/'
                                                   '<cloud>_<planner>.json)')
    parser.add_argument('--png', default='', help='PNG file (default <out-dir>/'
                                                  '<cloud>_<planner>.png)')


def run(args: argparse.Namespace) -> int:
    """Plan, write JSON and PNG, print a one-line summary per grasp. 0 on success, 1 when
    the planner found nothing or the input is unusable (with the reason), 2 when the
    planner is not available."""
    from bin_picking.planning import PlannerNotAvailable
    path = Path(args.cloud)
    out_dir = Path(args.out_dir)
    stem = f'{path.stem}_{args.planner}'
    json_path = Path(args.json) if args.json else out_dir / f'{stem}.json'
    png_path = Path(args.png) if args.png else out_dir / f'{stem}.png'
    try:
        result = plan_file(path, args.planner, args.remove, args.hand, args.support_z,
                           max(1, args.max_grasps), args.time_budget, args.region)
    except PlannerNotAvailable as error:
        print(f'plan: {error}', file=sys.stderr)
        return 2
    except ValueError as error:
        print(f'plan: {error}', file=sys.stderr)
        return 1
    report = result['report']
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(report, indent=2) + '\n')
    title = (f'{path.name}: {args.planner}, {len(result["grasps"])} grasps, '
             f'{report["object_points"]} object points, planned in '
             f'{report["timings_s"]["planning"]:.2f} s')
    write_picture(result, png_path, title)
    print(f'{path.name}: {report["removal_message"]}')
    print(f'{args.planner}: {report["message"]} ({report["timings_s"]["planning"]:.2f} s)')
    for grasp in report['grasps']:
        position = ', '.join(f'{v:.3f}' for v in grasp['position'])
        print(f'  #{grasp["rank"]}: score {grasp["score"]:.3f}, TCP ({position}) m, tilt '
              f'{np.degrees(grasp["tilt"]):.0f} deg, opening {grasp["opening_width"] * 1000:.0f}'
              ' mm')
    print(f'wrote {json_path} and {png_path}')
    return 0 if report['grasps'] else 1
