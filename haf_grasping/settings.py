"""Settings of the HAF planner (defaults in config/haf_grasp_planner.yaml). No ROS."""
from __future__ import annotations

from dataclasses import dataclass
from typing import List

from bin_picking.settings import load_settings, setting

NODE_NAME = 'haf_grasp_planner'


@dataclass(frozen=True)
class HafSettings:
    """Tunables of the HAF planner; defaults in config/haf_grasp_planner.yaml."""

    hand_profile: str = setting('hand of bin_picking.hand_geometry', choices=('sensorhand',
                                                                              'pg70'))
    hand_opening: float = setting('m, opening before closing; 0 = the hand\'s stroke', 0.0, 0.5)
    world_frame: str = setting('frame the planner plans in (z up); a cloud or basket in '
                               'another frame is refused (there is no tf here)')
    model_path: str = setting('HAF model .npz; empty = the model shipped in the package')
    grid_resolution: float = setting('m, height grid cell for a hand of reference_opening '
                                     '(scaled with the opening)', 0.002, 0.05)
    reference_opening: float = setting('m, hand opening the 14-cell window was designed for '
                                       '(window = 1.4 openings)', 0.02, 0.5)
    fill_radius: int = setting('cells: unknown cells enclosed by data within this distance '
                               'take the lower bounding height, others the support', 0, 10)
    roll_count: int = setting('number of hand rolls searched', 1, 72, dynamic=True)
    roll_range_deg: float = setting('deg, rolls spread evenly over [0, range)', 1.0, 360.0,
                                    dynamic=True)
    tilts_deg: List[float] = setting('deg, tilts of the approach about the closing axis '
                                     '(0 = along the request\'s approach vector)', -80.0, 80.0,
                                     dynamic=True)
    max_tilt_deg: float = setting('deg, tilts beyond this are skipped (request may lower it)',
                                  0.0, 80.0, dynamic=True)
    default_region_size: List[float] = setting('m, x y z of the search region when the '
                                               'request gives 0 (0 = the cloud\'s extent)',
                                               0.0, 5.0)
    max_region_extent: float = setting('m, largest allowed search region side', 0.05, 5.0)
    support_z: float = setting('m, height of the table/floor in the cloud frame (used without '
                               'a basket)', -10.0, 10.0)
    support_from_lowest_point: bool = setting('true: the support is the lowest point of the '
                                              'search region (clouds that include the floor)')
    min_points: int = setting('fewest cloud points in the search region', 1, 100000, dynamic=True)
    min_object_height: float = setting('m, a grasp centre needs this much above the support',
                                       0.0, 0.2, dynamic=True)
    prefilter_feasible: bool = setting('classify only vertices where the hand can go down '
                                       '(HafGeometry.feasible_windows)')
    svm_threshold: float = setting('SVM decision value above which a vertex is a grasp',
                                   -10.0, 10.0, dynamic=True)
    svm_precision: str = setting('BLAS precision of the SVM decision function',
                                 choices=('float32', 'float64'))
    blas_threads: int = setting('BLAS threads while planning (0 = the library default); '
                                '1 is fastest on a busy machine', 0, 64)
    grasp_depth: float = setting('m, TCP below the top of what lies between the fingers',
                                 0.0, 0.2)
    clearance: float = setting('m, fingertip/palm clearance above obstacles', 0.0, 0.05)
    support_clearance: float = setting(
        'm, fingertip clearance above the bare support (table, basket floor) where nothing '
        'is observed under a finger, for low objects (top between the fingers below '
        'low_object_height; at most clearance): thin objects lying down are grasped below '
        'their widest section', 0.0, 0.05)
    min_pad_overlap: float = setting('m, the pads must reach this far below the object top',
                                     0.0, 0.1)
    min_pad_overlap_fraction: float = setting(
        'fraction of the object height above the support that the pads must reach below its '
        'top when less than min_pad_overlap (thin objects lying down: pens, rings); '
        '0 = always min_pad_overlap', 0.0, 1.0)
    widening_check_depth: float = setting(
        'm, below the fingertips where a grasped part that gets wider than between the pads '
        'refuses the grasp (pads above the widest section); 0 = no check', 0.0, 0.05)
    max_widening_below_pads: float = setting(
        'm per side, widening below the fingertips that is still accepted', 0.0, 0.05)
    closing_margin: float = setting('m, added to the measured object width when closing',
                                    0.0, 0.02)
    tilt_penalty: float = setting('score subtracted per rad of tilt', 0.0, 10.0, dynamic=True)
    width_bonus: float = setting('score added x (1 - closed width / opening): prefer grasps '
                                 'closing across the narrow side', 0.0, 10.0, dynamic=True)
    across_axis_penalty: float = setting(
        'score subtracted x |cos| of the angle between the closing axis and the long axis of '
        'the points between the pads x their elongation (1 - minor / major variance): close '
        'across the axis of elongated objects', 0.0, 10.0, dynamic=True)
    axis_radius: float = setting('m, points within this distance of the TCP along the finger '
                                 'width give the grasped part\'s axis', 0.005, 0.3,
                                 dynamic=True)
    min_axis_points: int = setting('fewest points between the pads for an axis (fewer: no '
                                   'across_axis_penalty)', 3, 100000, dynamic=True)
    low_object_height: float = setting(
        'm, a grasped part whose highest point between the pads is lower than this above '
        'the support is a low object (pens, flat parts): its fingertips may go down to '
        'support_clearance, and tilted grasps on it lose low_object_tilt_penalty', 0.0, 0.3)
    low_object_tilt_penalty: float = setting(
        'score subtracted per rad of tilt on a low object (in addition to tilt_penalty); '
        '0 = off', 0.0, 10.0, dynamic=True)
    com_offset_penalty: float = setting(
        'score subtracted per m that the grasped object\'s estimated centre of mass '
        '(height-weighted centroid of its top view, haf_grasping/segments.py) lies from the '
        'closing line beyond com_free_offset, measured on the support plane; 0 = off',
        0.0, 1000.0, dynamic=True)
    com_free_offset: float = setting(
        'm, distance of the estimated centre of mass from the closing line that costs '
        'nothing', 0.0, 0.2, dynamic=True)
    com_free_offset_per_contact: float = setting(
        'the free distance grows by this times the shorter pad contact length along the '
        'finger width (HafGeometry.contact_length): a long contact holds the torque of an '
        'offset centre of mass, a point contact (corner, rim chord) does not; 0 = off',
        0.0, 10.0, dynamic=True)
    min_contact_length: float = setting(
        'm, a grasp whose shorter pad contact along the finger width '
        '(HafGeometry.contact_length, from the observed points) is shorter than this loses '
        'short_contact_penalty x the missing fraction: a point contact (a corner pinch, the '
        'chord of a rim, the wide end of a lying cone) lets the object swing or squeeze out; '
        '0 = off', 0.0, 0.05, dynamic=True)
    short_contact_penalty: float = setting(
        'score subtracted x (1 - contact length / min_contact_length) for a grasp whose '
        'shorter pad contact is below min_contact_length; 0 = off', 0.0, 10.0, dynamic=True)
    report_contact_length: bool = setting(
        'true: estimate the shorter pad contact (HafGeometry.contact_length) of every refined '
        'grasp for its details (details contact_length; the records\' grasp features that '
        'the feature calibration of both reads, bin-picking merge-calibration '
        '--haf-features contact_*) even when no rule uses it; about 1.3 x the planning time '
        'of the refinement stage (bench speed), so off unless such a fit is planned',
        dynamic=True)
    same_object_contact_penalty: float = setting(
        'score subtracted x (1 - contact length / min_contact_length) from a grasp whose '
        'shorter pad contact (HafGeometry.contact_length) is below min_contact_length while '
        'another refined grasp on the same segmented object (haf_grasping/segments.py) '
        'touches over at least min_contact_length: in clutter a point contact lets the '
        'object squeeze out between the pads, so a face grasp of the same object is '
        'preferred, but objects that offer only point contacts keep their order (a box '
        'wider than the stroke); rim grasps (rim_grasp_margin) and low objects '
        '(low_object_height) are exempt; 0 = off',
        0.0, 10.0, dynamic=True)
    point_contact_rule: str = setting(
        'what happens to a point-contact grasp (shorter estimated pad contact, '
        'HafGeometry.contact_length, at most point_contact_length; low objects '
        '(low_object_height) exempt, rim grasps unless point_contact_rims): off = nothing, '
        'last = returned only after every grasp of the request with a longer contact (a hard '
        'rule, not a penalty: in the basket a point contact on a sloped flank squeezes out), '
        'drop = not returned', choices=('off', 'last', 'drop'), dynamic=True)
    point_contact_length: float = setting(
        'm, a shorter estimated pad contact at most this is a point contact for '
        'point_contact_rule', 0.0, 0.05, dynamic=True)
    point_contact_rims: bool = setting(
        'true: rim grasps (rim_grasp_margin) are judged by point_contact_rule too (their '
        'inner face is seldom observed, so their estimate is often 0; a lying cone merged '
        'with its neighbours by the segmentation can look like one); false: exempt',
        dynamic=True)
    rim_grasp_margin: float = setting(
        'm, a grasp whose grasped object\'s estimated centre lies this much beyond a pad '
        'along the closing line holds one wall between its pads (the rim of a bowl, box or '
        'mug; its inner side is seldom observed): no short_contact_penalty; needs the '
        'segmentation of com_offset_penalty', 0.0, 0.1, dynamic=True)
    contact_tolerance: float = setting(
        'm, observed points within this of a pad\'s first contact count as touching it',
        0.0005, 0.01, dynamic=True)
    segment_cell: float = setting('m, top-view cell of the object segmentation for the '
                                  'centre of mass', 0.001, 0.05)
    segment_min_height: float = setting('m above the support: lower cells are not objects '
                                        '(segmentation)', 0.0, 0.05)
    segment_max_jump: float = setting('m, touching top-view cells whose heights differ by more '
                                      'belong to different objects', 0.001, 0.2)
    segment_crease_depth: float = setting(
        'm, a top-view cell with cells on both sides (within segment_crease_span, along x, y '
        'or a diagonal) at least this much higher is a crease where touching objects meet '
        'without a height jump (clutter): it joins no neighbour until the objects are found, '
        'then the nearest-height one; 0 = off', 0.0, 0.05)
    segment_crease_span: int = setting('cells, widest half-width of a crease '
                                       '(segment_crease_depth)', 0, 10)
    nms_distance: float = setting('m, grasps closer than this to a better one are dropped',
                                  0.0, 0.2, dynamic=True)
    nms_angle_deg: float = setting('deg, ... if their orientations differ by less', 0.0, 180.0,
                                   dynamic=True)
    max_grasps: int = setting('grasps returned at most', 1, 1000, dynamic=True)
    max_refined: int = setting('candidates turned into poses at most (best first)', 1, 100000,
                               dynamic=True)
    refine_per_grid: int = setting('once max_grasps x 5 candidates are refined, each roll/tilt '
                                   'grid still refines up to this many of its best (0 = stop)',
                                   0, 1000, dynamic=True)
    time_budget: float = setting('s, stop starting new roll/tilt grids after this', 0.05, 600.0,
                                 dynamic=True)
    max_grid_cells: int = setting('largest height grid (cells) per roll', 100, 10000000)
    basket_point_spacing: float = setting('m, spacing of obstacle points on basket walls',
                                          0.002, 0.05)
    marker_grasps: int = setting('top grasps drawn as arrows on the node\'s ~/markers', 0, 100,
                                 dynamic=True)
    request_queue_length: int = setting('plan_grasps requests that may wait behind the one being '
                                        'planned; more are refused as busy at once', 0, 8,
                                        dynamic=True)


def load_haf_settings(**overrides) -> HafSettings:
    """HafSettings from config/haf_grasp_planner.yaml with ``overrides`` applied."""
    return load_settings(HafSettings, NODE_NAME, overrides)
