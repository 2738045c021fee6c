# Parameters of the executive node (the empty-the-basket loop). Units: m, rad, s.
# The one source of defaults: the node reads it through --params-file and declare_settings,
# tools and tests through bin_picking.executive.settings.load_executive_settings().
executive:
  ros__parameters:
    planner: both                  # haf and locomo asked concurrently, merged and re-ranked
    allow_fallback: true
    max_attempts: 40
    max_consecutive_failures: 8
    time_limit: 900.0
    empty_height: 0.01
    empty_point_tolerance: 30
    empty_confirmations: 1
    drop_off_ignore_radius: 0.2    # m around motion_drop_off_position: removed objects
    cluster_voxel: 0.01
    cluster_min_points: 30
    capture_service: /robot_driver/capture
    execute_service: /robot_driver/execute_grasp
    scene_state_service: /robot_driver/scene_state
    detect_basket_service: /basket_detector/detect_basket
    haf_service: /haf_grasp_planner/plan_grasps
    locomo_service: /locomo_grasp_planner/plan_grasps
    service_wait: 5.0
    driver_timeout: 30.0
    execute_timeout: 120.0
    detect_timeout: 30.0
    planner_timeout: 60.0
    max_grasps: 20
    max_tilt: -1.0
    replan_captures: 2
    max_candidates: 20
    hand_profile: pg70
    pre_grasp_distance: 0.07
    path_step: 0.0                 # exact swept boxes; > 0: discrete steps (slower)
    octree_resolution: 0.004
    hand_padding: -0.002
    cloud_contact_tolerance: 2
    table_obstacle: false          # true: table-top scenes keep the fingers above the table
    check_reachability: true
    reachability: plan             # plan: the executive's own motion plan; driver: check_only
    motion_lift_height: 0.2        # m, the driver's lift_height
    motion_planning_time: 1.0      # s per joint-space segment
    motion_obstacle_margin: 0.01   # m, arm links from the basket and table
    motion_cloud_resolution: 0.01  # m, octree of the observed cloud for the arm
    motion_drop_off_position: [0.15, -0.55, 0.25]   # m, the driver's drop-off
    perturbation_approach_angle: 0.17453292519943295   # 10 degrees (HAF paper)
    perturbation_roll_angle: 0.1308996938995747        # 7.5 degrees (HAF paper)
    perturbation_steps: 2
    max_variations: 25
    max_reachability_checks: 6
    min_points_between_fingers: 10   # fewer observed points between the pads: refused
    failure_radius: 0.015
    failure_angle: 0.35
    max_failures_per_grasp: 1
    failure_near_radius: 0.04        # m: near a recent failure = on the object that failed
    failure_retry_angle: 0.5         # rad: same roll/approach + planner = near-identical retry
    failure_recent_attempts: 3       # failures of the last 3 attempts order the next (0 = off)
    # `both`: rank HAF's and LoCoMo's grasps by an estimated chance of holding in the basket,
    # a logistic of each planner's score and named grasp features (bin-picking
    # merge-calibration) fitted on the executed grasps of empty-basket 3 x 7, --planner haf
    # and locomo, main fb2142a (LoCoMo's finger margin on): household-train seeds 200, 300,
    # 400, 600 (+ 700 LoCoMo) and default-set seeds 200, 300 (158 HAF, 151 LoCoMo;
    # docs/executive.md, session 9): HAF's score alone, LoCoMo's score and contact width
    # (its misses are narrow grasps of rods). A slope of 0 = rank by relative score and rank.
    # Before: session 7's [-0.4894, 1.7832], [-1.6215, 26.1226], no features.
    merge_haf_calibration: [-0.4183, 2.4561]
    merge_locomo_calibration: [-1.6429, 11.6822, 0.0700]
    # names of the grasp features whose weights follow offset and slope above (none: the score)
    merge_haf_features: []
    merge_locomo_features: [contact_width_mm]
    focus_max_clusters: 4            # clusters planned alone when nothing is feasible (0 = off)
    max_failures_per_object: 3       # failures near one spot since the last removal: skip it
    focus_before_failed_object: false   # the chosen grasp's object failed 3 times: plan the others alone first
    retry_after_removal: true        # failures before the latest removal may be retried once
    max_recoveries: 3                # recovery pushes per run (0 = off)
    recoveries_per_removal: 0        # pushes used up: this many more after each removal (0 = off)
    recovery_push_distance: 0.06     # m past the pushed cluster's near edge
    recovery_push_clearance: 0.006   # m, closed fingers to the cluster at the push start
    recovery_push_height: 0.03       # m, highest fingertip height above the floor
    recovery_min_push_height: 0.008  # m, lowest fingertip height above the floor
    recovery_max_clusters: 6         # clusters a recovery designs pushes for
    recovery_max_tilt: 0.6           # rad, push approach tilted away from the wall
    recovery_max_candidates: 60      # push candidates checked per recovery
    recovery_wall_pushes: true       # also corner (diagonal) and along-the-wall edge pushes
    recovery_high_pushes: true       # also tall clusters with the palm over the wall tops
    recovery_flat_height: 0.025      # m: a flat cluster wider than the stroke is not pushed
    push_after_object_failures: 3    # the only feasible grasp's object failed 3 times: push it
    max_pushes_per_object: 1         # an object a push moved and that fails again: not pushed again
    failure_other_planner_first: true   # both: the other planner's grasp on a failed object
    log_directory: ''
    record_file: ''                # FILE.mcap: record each run (see executive/recorder.py)
