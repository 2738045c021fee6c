# Parameters of the haf_grasp_planner node and of
# bin_picking.haf_grasping.settings.load_haf_settings(). SI units: m, s; angles in degrees
# where the name says _deg. Clouds arrive with z up (world frame, basket points removed).
haf_grasp_planner:
  ros__parameters:
    # hand: the HAF window (14 x 14 cells) spans 1.4 hand openings
    hand_profile: pg70              # pg70 or sensorhand (HAF paper); one hand per cell: the driver's
    world_frame: world              # clouds in another frame are refused
    hand_opening: 0.0               # m, 0 = the hand's stroke
    model_path: ''                  # '' = haf_grasping/data/haf_model.npz (shipped)
    grid_resolution: 0.01           # m per cell for a hand of reference_opening (1 cm: original)
    reference_opening: 0.10         # m; cells scale with opening / reference_opening
    fill_radius: 2                  # cells; unknown cells enclosed by data are filled
    # search space
    roll_count: 12                  # 15 degree steps ...
    roll_range_deg: 180.0           # ... over 180 degrees (beta and beta + 180 are the same grasp)
    tilts_deg: [0.0, 20.0, 40.0]
    max_tilt_deg: 40.0
    default_region_size: [0.0, 0.0, 0.0]   # m; 0 = the cloud's extent
    max_region_extent: 1.5          # m
    support_z: 0.0                  # m, table/floor height without a basket
    support_from_lowest_point: false
    min_points: 30
    min_object_height: 0.01         # m (6 mm also took noise by the basket walls: docs/haf.md)
    prefilter_feasible: true        # SVM only where the hand can go down geometrically
    # classification and selection
    svm_threshold: 0.0
    svm_precision: float32
    blas_threads: 1                 # 1 is fastest here (small products; a shared machine); 0 = library default
    grasp_depth: 0.025              # m, TCP below the top between the fingers
    clearance: 0.004                # m, fingertips and palm above anything observed
    support_clearance: 0.002        # m, fingertips above the bare table / floor, low objects only
    min_pad_overlap: 0.01           # m
    min_pad_overlap_fraction: 0.6   # of the object height, when less than min_pad_overlap (thin objects)
    widening_check_depth: 0.02      # m below the fingertips: wider there than between the pads = refused
    max_widening_below_pads: 0.003  # m per side
    closing_margin: 0.002           # m
    tilt_penalty: 0.1               # per rad
    width_bonus: 0.2                # x (1 - closed width / opening)
    across_axis_penalty: 0.6        # x |cos(closing, long axis)| x elongation of the grasped part
    axis_radius: 0.04               # m, along the finger width: the grasped part's points
    min_axis_points: 20
    low_object_height: 0.02         # m, lower grasped parts are low objects (pens, flat parts):
    low_object_tilt_penalty: 0.6    # support_clearance below them; tilted grasps lose this per rad
    com_offset_penalty: 10.0        # per m of the estimated centre of mass beyond com_free_offset
    com_free_offset: 0.02           # m from the closing line (on the support plane)
    com_free_offset_per_contact: 0.0   # + this x the shorter pad contact length (m per m)
    min_contact_length: 0.006       # m, shorter pad contacts (points: corners, rim chords) lose ...
    short_contact_penalty: 0.0      # ... this x the missing fraction; 0 = off (no gain on household-train: docs/haf.md)
    report_contact_length: false    # true: the pad-contact estimate of every grasp in its details (for merge-calibration --haf-features contact_*); costs planning time
    same_object_contact_penalty: 0.0   # ... this x the missing fraction, only when the same segmented object has a grasp touching over min_contact_length; 0 = off
    point_contact_rule: 'off'      # off | last | drop: grasps with a point contact (<= point_contact_length; not rims, low objects) go after all others / are dropped
    point_contact_length: 0.002     # m, shorter estimated pad contact that counts as a point contact
    point_contact_rims: false       # true: rim grasps are judged by point_contact_rule too
    rim_grasp_margin: 0.005         # m, centre beyond a pad along the closing line: a rim grasp, no short-contact penalty
    contact_tolerance: 0.002        # m, points this close to a pad's first contact touch it
    segment_cell: 0.004             # m, top view of the objects for the centre of mass
    segment_min_height: 0.003       # m above the support
    segment_max_jump: 0.012         # m, touching cells higher/lower than this: another object
    segment_crease_depth: 0.0       # m, cells with both sides this much higher: a crease between touching objects; 0 = off
    segment_crease_span: 3          # cells, half-width of a crease at most
    nms_distance: 0.02              # m
    nms_angle_deg: 20.0
    max_grasps: 10
    max_refined: 400
    refine_per_grid: 3              # each roll/tilt grid's best 3 are refined too
    time_budget: 3.0                # s
    max_grid_cells: 1000000
    basket_point_spacing: 0.005     # m
    marker_grasps: 5                # top grasps shown as arrows on ~/markers
    request_queue_length: 3         # requests waiting behind the one planned; more: busy
