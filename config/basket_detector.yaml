# Parameters of the basket_detector node (find the basket, keep it as an obstacle, cut out the
# object points). Units: m, rad. The one source of defaults: the node reads it through
# declare_settings (and --params-file), tools and tests through
# bin_picking.basket_detector.detection.load_detector_settings().
basket_detector:
  ros__parameters:
    frame_id: world
    table_top: false
    known_dimensions: false
    # used when known_dimensions is true (wall_thickness also seeds the estimate)
    inner_length: 0.40
    inner_width: 0.30
    wall_height: 0.10               # the simulated cell's default basket: 0.40 x 0.30 x 0.10 m
    wall_thickness: 0.01
    floor_thickness: 0.01
    # plausibility of a basket
    min_inner_size: 0.10
    max_inner_size: 1.20
    min_wall_height: 0.03
    max_wall_thickness: 0.04
    max_tilt: 0.2618                # 15 deg
    max_support_tilt: 0.0873        # 5 deg (floor, table)
    min_rim_coverage: 0.25
    min_cavity_fraction: 0.10
    # fit
    fit_points: 40000
    refine_points: 2000
    grid_cell: 0.005
    support_band: 0.008
    min_plane_fraction: 0.05
    fit_scale: 0.003
    # cut
    wall_margin: 0.003
    floor_margin: 0.005
    noise_factor: 2.5
    max_floor_margin: 0.012
    max_wall_margin: 0.008
    table_margin: 0.008
    # input bounds: a cloud outside them is refused up front with the reason
    min_points: 500
    max_points: 10000000
    max_extent: 20.0                # m, along x, y or z (a room; a cloud in mm spans 1000x)
    min_extent: 0.02                # m, in x or y
    max_grid_cells: 16000000        # 20 x 20 m at the 5 mm grid_cell
