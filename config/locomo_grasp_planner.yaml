# LoCoMo grasp planner (locomo_grasping/settings.py: LocomoSettings documents every field).
# Lengths in metres, angles in radians, times in seconds.
locomo_grasp_planner:
  ros__parameters:
    hand_profile: pg70
    world_frame: world              # clouds in another frame are refused
    voxel_size: 0.004
    normal_radius: 0.012
    rho: 0.012
    sigma_normal: 0.0015
    sigma_tangential: 0.003
    finger_distance: 0.004
    contact_spacing: 0.008
    min_contacts: 150
    finger_angles: 12
    depth_offsets: [0.0, 0.01, 0.017]
    approach_step: 0.2618
    friction_angle: 0.35
    contact_offset: 0.006
    wall_pairing: true
    max_wall_thickness: 0.012
    max_wall_incline: 0.7854
    min_wall_width: 0.0015
    support_obstacle: true
    support_clearance: 0.002
    fit_depth_to_support: false
    fitted_fingertip_height: 0.003
    min_pad_engagement: 0.003
    fallback_closing_tilts: [0.0]   # off: no gain on household-train (docs/locomo.md, 4th round);
    fallback_fit_depth: false       # measured with [0.15, 0.3] and true
    min_finger_probability: 0.04
    finger_weights: [0.5, 0.5]
    tilt_exponent: 1.0
    antipodal_exponent: 2.0
    max_tilt: 1.5708
    finger_clearance: 0.008
    min_finger_clearance: 0.005
    pairing_clearance: 0.005
    balance_scale: 0.0              # off: no measured gain (docs/locomo.md, third round)
    min_grasp_width: 0.005
    pre_grasp_distance: 0.07
    check_approach_sweep: true
    finger_margin: 0.003            # session 8: fingertips met top edges missing from the cloud
    finger_margin_hypotheses: 256
    finger_margin_pad_side: true
    collision_voxel: 0.004
    palm_sample_spacing: 0.016
    hypothesis_bin: 0.004
    threads: 2
    num_hypotheses: 1500
    max_grasps: 10
    nms_distance: 0.01
    time_budget: 5.0
    viewpoint: [0.0, 0.0, 1.0]
    viewpoint_relative: true
    free_space_reach: 0.07
    min_neighbours: 5
    complete_hidden_walls: true
    wall_min_step: 0.01
    level_wall_normals: true
    request_queue_length: 3         # requests waiting behind the one planned; more: busy
