"""Settings of the basket detector: every parameter of the ``basket_detector`` node, declared
once (description and range), defaulted from config/basket_detector.yaml and validated into a
frozen object. Lengths in metres, angles in radians."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from bin_picking.settings import load_settings, setting

NODE_NAME = 'basket_detector'


@dataclass(frozen=True)
class BasketDetectorSettings:
    """Every parameter of the ``basket_detector`` node (defaults: config/basket_detector.yaml).

    Lengths in metres, angles in radians.
    """

    frame_id: str = setting('frame the input cloud must be in (world frame, z up)')
    table_top: bool = setting('no basket: remove only the support plane (table-top mode)')
    known_dimensions: bool = setting('true: the inner_length, inner_width, wall_height and '
                                     'wall_thickness below are known, fit only the pose')
    inner_length: float = setting('known inner length of the basket, m', 0.05, 3.0)
    inner_width: float = setting('known inner width of the basket, m', 0.05, 3.0)
    wall_height: float = setting('known wall height (inner floor to rim), m', 0.01, 1.0)
    wall_thickness: float = setting('known wall thickness (also the first guess when '
                                    'the dimensions are estimated), m', 0.001, 0.1)
    floor_thickness: float = setting('thickness of the basket floor (not observable from '
                                     'above), m', 0.0, 0.1)
    min_inner_size: float = setting('smallest inner width accepted as a basket, m', 0.02, 3.0)
    max_inner_size: float = setting('largest inner length accepted as a basket, m', 0.05, 5.0)
    min_wall_height: float = setting('lowest wall height accepted as a basket, m', 0.005, 1.0)
    max_wall_thickness: float = setting('thickest wall searched for, m', 0.002, 0.2)
    max_tilt: float = setting('largest basket tilt from world z accepted, rad', 0.0, 1.0)
    max_support_tilt: float = setting('largest tilt of a support plane (floor, table) from '
                                      'world z, rad', 0.0, 1.0)
    fit_points: int = setting('points kept (strided subsample) for the fit', 1000, 10000000)
    refine_points: int = setting('points used by the least-squares refinement', 200, 1000000)
    grid_cell: float = setting('cell size of the top-view occupancy grid, m', 0.001, 0.05)
    support_band: float = setting('half thickness of a support plane, m', 0.001, 0.05)
    min_plane_fraction: float = setting('smallest share of the points that makes a support '
                                        'plane', 0.001, 1.0)
    min_rim_coverage: float = setting('share of the rim border that must be seen', 0.0, 1.0)
    min_cavity_fraction: float = setting('share of the inner area that must lie well below the '
                                         'rim (tells a basket from a box top)', 0.0, 1.0)
    fit_scale: float = setting('scale of the robust (Cauchy) loss of the refinement, m',
                               0.0005, 0.05)
    wall_margin: float = setting('object points keep this distance from the inner walls, m',
                                 0.0, 0.1)
    floor_margin: float = setting('object points lie at least this far above the basket '
                                  'floor, m', 0.0, 0.1)
    noise_factor: float = setting('object points lie this many robust standard deviations '
                                  'of the floor (wall) points away from the floor (wall) '
                                  'when that is more than floor_margin (wall_margin)',
                                  0.0, 10.0)
    max_floor_margin: float = setting('largest floor margin the noise may ask for, m',
                                      0.0, 0.1)
    max_wall_margin: float = setting('largest wall margin the noise may ask for, m',
                                     0.0, 0.1)
    table_margin: float = setting('table-top mode: object points lie this far above the '
                                  'table plane, m', 0.0, 0.1)
    min_points: int = setting('fewest finite points accepted in a cloud', 1, 10000000)
    max_points: int = setting('most points accepted in a cloud (a larger one is refused; '
                              'the fit always runs on fit_points of them)', 1000, 100000000)
    max_extent: float = setting('largest span of the finite points along x, y or z accepted, '
                                'm (a cloud in millimetres or with garbage values spans more)',
                                0.1, 1000.0)
    min_extent: float = setting('smallest span of the finite points in x or y accepted, m '
                                '(a smaller cloud is one point or not in metres)',
                                0.0, 1.0)
    max_grid_cells: int = setting('most cells of the top-view occupancy grid (the cloud\'s '
                                  'x-y span over grid_cell, squared) accepted', 10000,
                                  1000000000)


def load_detector_settings(**overrides: Any) -> BasketDetectorSettings:
    """Settings with defaults from config/basket_detector.yaml and ``overrides`` applied."""
    return load_settings(BasketDetectorSettings, NODE_NAME, overrides)
