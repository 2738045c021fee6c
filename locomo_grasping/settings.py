"""Settings of the LoCoMo planner (defaults in config/locomo_grasp_planner.yaml). No ROS."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

from bin_picking.settings import load_settings, setting, SettingsError

NODE_NAME = 'locomo_grasp_planner'


@dataclass(frozen=True)
class LocomoSettings:
    """Tunables of the LoCoMo planner; defaults in config/locomo_grasp_planner.yaml."""

    hand_profile: str = setting('hand model from bin_picking.hand_geometry',
                                choices=('pg70', 'sensorhand'))
    world_frame: str = setting('frame the planner plans in (z up); a cloud or basket in '
                               'another frame is refused (there is no tf here)')
    voxel_size: float = setting('m, voxel grid the cloud is reduced to before features',
                                0.001, 0.05)
    normal_radius: float = setting('m, radius of the PCA neighbourhood for normals',
                                   0.002, 0.1)
    rho: float = setting('m, radius of the zero-moment shift ball (rho, eq. 1)', 0.002, 0.1)
    sigma_normal: float = setting('m, Gaussian standard deviation of the shift error along '
                                  'the normal (sqrt of Sigma[0,0], eq. 4)', 1e-5, 0.1)
    sigma_tangential: float = setting('m, Gaussian standard deviation of the shift error in '
                                      'the tangent plane (sqrt of Sigma[1,1], eq. 4)',
                                      1e-5, 0.1)
    finger_distance: float = setting('m, object points within this distance of the pad face '
                                     'count for C_i (d in Algorithm 1)', 0.0005, 0.05)
    contact_spacing: float = setting('m, spacing of the contact points finger poses are '
                                     'sampled around (sampling density)', 0.001, 0.05)
    min_contacts: int = setting('contact points wanted at least: on objects that give fewer '
                                'at contact_spacing, the spacing shrinks (down to the voxel '
                                'size) until this many are sampled', 0, 100000)
    finger_angles: int = setting('finger poses per contact point (approach angles about the '
                                 'normal over 180 deg, 360 deg with depth offsets)', 1, 64)
    depth_offsets: Tuple[float, ...] = setting(
        'm, contact positions along the pad from its centre towards the fingertip that are '
        'tried (0 = pad centre on the contact)', -0.05, 0.05)
    approach_step: float = setting('rad, step of the approach directions sampled about the '
                                   'closing axis', 0.01, 3.2)
    friction_angle: float = setting('rad, half angle of the friction cone the contact '
                                    'normals must lie in', 0.0, 1.5)
    contact_offset: float = setting(
        'm, largest offset across the closing axis of two contacts paired by their normals '
        '(axis = bisector of the opposing normals, both within the friction cone; what flat '
        'pads do on smooth convex surfaces); 0 = only pairs whose joining line lies in both '
        'cones', 0.0, 0.03)
    wall_pairing: bool = setting(
        'pair a contact left without a partner with the far face of the thin wall it lies '
        'on (rims and walls of bowls, cups, tubs, tape rolls: one finger inside); its normal '
        'is the closing axis, the wall at most max_wall_thickness thick along it, free '
        'beyond for a finger (finger_clearance + finger thickness), and where that finger '
        'goes the camera saw only points lower than the contact (needs z up)')
    max_wall_thickness: float = setting('m, thickest wall the wall pairing grasps', 0.0, 0.05)
    max_wall_incline: float = setting('rad, largest angle of a wall pair\'s closing axis '
                                      'from the horizontal', 0.0, 1.5708)
    min_wall_width: float = setting('m, smallest width the exact check accepts for a wall '
                                    'pair (min_grasp_width for the others)', 0.0, 0.05)
    support_obstacle: bool = setting('the request\'s support height (table or basket floor) '
                                     'is an obstacle plane in the collision check')
    support_clearance: float = setting('m, smallest height of fingers and palm (swept to the '
                                       'pre-grasp) above the support plane', 0.0, 0.05)
    fit_depth_to_support: bool = setting(
        'move each hypothesis back along its approach until fingers and palm are '
        'fitted_fingertip_height above the support (a finger depth per hypothesis; the '
        'contact stays min_pad_engagement from the fingertip)')
    fitted_fingertip_height: float = setting('m, height above the support the lowest corner '
                                             'of fingers and palm is raised to when the '
                                             'depth is fitted (at least support_clearance)',
                                             0.0, 0.05)
    min_pad_engagement: float = setting('m, smallest distance from the fingertip to the '
                                        'contact along the pad when the depth is fitted',
                                        0.0, 0.05)
    fallback_closing_tilts: Tuple[float, ...] = setting(
        'rad, when no hypothesis survives the collision and exact checks, the pairs are tried '
        'again with their closing axes turned by each of these (both signs) in the vertical '
        'plane: one finger higher, the palm leaning away from a basket wall next to the '
        'object; kept where the contact normals stay in the friction cone; 0 values are '
        'skipped ([0.0]: off)',
        0.0, 1.5)
    fallback_fit_depth: bool = setting(
        'in that fallback, the finger depth of every hypothesis (axes turned or not) is '
        'fitted to the support as fit_depth_to_support does (fingertips '
        'fitted_fingertip_height above the floor)')
    min_finger_probability: float = setting('C_i below which a finger pose is not paired',
                                            0.0, 1.0, dynamic=True)
    finger_weights: Tuple[float, ...] = setting('w_i of eq. 6 (two values, summing to 1)',
                                                0.0, 1.0, size=2)
    tilt_exponent: float = setting('k = cos(tilt)^tilt_exponent in eq. 6 (0: the paper\'s '
                                   'pure ranking)', 0.0, 20.0, dynamic=True)
    antipodal_exponent: float = setting('k also has (cos a_1 cos a_2)^antipodal_exponent, a_i '
                                        'the angle between contact normal and closing axis',
                                        0.0, 20.0, dynamic=True)
    max_tilt: float = setting('rad, largest angle between approach and the requested '
                              'direction when the request does not say', 0.0, 3.1416, dynamic=True)
    finger_clearance: float = setting('m, added on each side of the contact width to get '
                                      'the opening before closing', 0.0, 0.03)
    min_finger_clearance: float = setting('m, smallest clearance on each side the exact check '
                                          'of a returned grasp accepts when the raw points are '
                                          'wider than the contacts (the hand then opens its '
                                          'full stroke); finger_clearance or more: off',
                                          0.0, 0.03)
    pairing_clearance: float = setting(
        'm, clearance per side the kinematic pairing reserves: contacts up to the stroke less '
        'twice this apart are paired (the hand opens to the width plus finger_clearance, at '
        'most its stroke, and the exact check needs min_finger_clearance); finger_clearance: '
        'pairs only as wide as the opening with the full clearance', 0.0, 0.03)
    balance_scale: float = setting(
        'm, the score of a returned grasp is multiplied by exp(-0.5 (b / balance_scale)^2), '
        'b = |mean position along the pads\' width| of the points between the fingers up to '
        '4 x this from the TCP (the lever arm of a rod or cone held off its middle); 0: off',
        0.0, 0.2)
    min_grasp_width: float = setting('m, smallest contact width considered', 0.0, 0.1)
    pre_grasp_distance: float = setting('m, pre-grasp pose back along the approach (the '
                                        'swept volume checked for collisions)', 0.0, 0.3)
    check_approach_sweep: bool = setting('check the hand swept from pre-grasp to grasp')
    finger_margin: float = setting(
        'm, the open fingers (swept to the pre-grasp) are checked against the observed cloud '
        'and its hidden walls as boxes grown by this across (grasp frame x and y: finger '
        'width and thickness, not their length; the support plane and the basket boxes keep '
        'the exact boxes): the simulated Kinect drops the pixels next to depth edges, so the '
        'top edges the fingertips pass on the approach are missing from the cloud by a few '
        'mm; 0: off', 0.0, 0.02)
    finger_margin_hypotheses: int = setting(
        'the grown fingers are checked on this many of the best hypotheses free with the '
        'exact fingers (the returned grasps are refined from those they clear, best first; '
        'from all the exact fingers\' free ones when these give none)', 1, 100000)
    finger_margin_pad_side: bool = setting(
        'finger_margin also grows the pad faces towards the object, on the hypotheses whose '
        'pads then keep min_finger_clearance from the contacts (the others, opened to the '
        'stroke, and all when false: only the outer faces and the sides)')
    collision_voxel: float = setting('m, occupancy grid cube of the observed cloud for '
                                     'collision checks', 0.001, 0.05)
    palm_sample_spacing: float = setting('m, sample spacing of the palm volume (checked on '
                                         'a grid dilated by one cube)', 0.002, 0.05)
    hypothesis_bin: float = setting('m, hypotheses with the TCP in the same cube and similar '
                                    'axes are one (the best is kept; 0: keep all)', 0.0, 0.05)
    threads: int = setting('threads for the collision checks (2 on a 2-core machine)', 1, 64)
    num_hypotheses: int = setting('collision-free hypotheses to rank before stopping',
                                  1, 100000, dynamic=True)
    max_grasps: int = setting('grasps returned when the request does not say', 1, 1000,
                              dynamic=True)
    nms_distance: float = setting('m, returned grasps closer than this (TCP) with a similar '
                                  'approach are suppressed (0: off)', 0.0, 0.2, dynamic=True)
    time_budget: float = setting('s, planning time when the request does not say: past it '
                                 'the collision checks stop once a grasp is found', 0.01,
                                 600.0, dynamic=True)
    viewpoint: Tuple[float, ...] = setting('m, camera position normals face (x, y, z)',
                                           -100.0, 100.0, size=3)
    viewpoint_relative: bool = setting('viewpoint is an offset from the cloud centroid')
    free_space_reach: float = setting('m, flip normals whose ray meets the object\'s far side '
                                      'within this distance while the opposite ray is free '
                                      '(complete/stitched clouds; 0: viewpoint only)',
                                      0.0, 0.5)
    min_neighbours: int = setting('points in the normal ball for a valid normal', 3, 1000)
    complete_hidden_walls: bool = setting('add the side walls a height map implies below '
                                          'observed tops (single views; needs z up)')
    level_wall_normals: bool = setting('normals of voxels holding hidden-wall points only '
                                       'are made horizontal (the walls are vertical; a PCA '
                                       'ball on a thin rod or bar also holds its top)')
    wall_min_step: float = setting('m, height step between neighbouring cells that makes a '
                                   'hidden wall', 0.001, 0.5)
    request_queue_length: int = setting('plan_grasps requests that may wait behind the one being '
                                        'planned; more are refused as busy at once', 0, 8,
                                        dynamic=True)

    def check(self) -> None:
        """Cross-field checks (``settings_from_mapping`` calls this): SettingsError."""
        if abs(sum(self.finger_weights) - 1) > 1e-6:
            raise SettingsError('finger_weights must sum to 1, got '
                                f'{list(self.finger_weights)}')
        if not self.depth_offsets:
            raise SettingsError('depth_offsets needs at least one value (0.0: pad centre)')


def load_locomo_settings(**overrides) -> LocomoSettings:
    """Settings from config/locomo_grasp_planner.yaml with ``overrides`` applied."""
    return load_settings(LocomoSettings, NODE_NAME, overrides)
