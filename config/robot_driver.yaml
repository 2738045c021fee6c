# Parameters of the robot_driver node (the simulated bin-picking cell) and of
# bin_picking.robot_driver.sim_cell.load_cell_settings(). SI units: m, rad, s, N.
# World frame: z up, origin at the arm base; the table top is at z = table_height.
robot_driver:
  ros__parameters:
    frame_id: world
    gui: false
    renderer: auto                 # auto (EGL if it loads, else tiny), egl, tiny
    time_step: 0.004166666666666667   # s (240 Hz)
    solver_iterations: 50

    # hand
    floating_hand: false           # true: no arm, the hand alone (fast data generation)
    hand_profile: pg70             # pg70 or sensorhand
    hand_max_opening: 0.0          # m, 0 = the profile's stroke
    hand_finger_length: 0.0        # m, 0 = profile
    hand_finger_width: 0.0         # m, 0 = profile
    hand_finger_thickness: 0.0     # m, 0 = profile
    hand_pad_length: 0.0           # m, 0 = profile
    hand_grip_force: 0.0           # N per finger, 0 = profile
    hand_friction: 0.0             # pad friction coefficient, 0 = profile

    # scene
    table_height: 0.0
    table_top: false               # true: no basket, objects on the table
    basket_position: [0.6, 0.0]    # m, x y of the inner floor centre
    basket_yaw: 1.5707963267948966 # rad about world z: the long side across, in reach
    basket_tilt: [0.0, 0.0]        # rad, roll and pitch of the basket
    basket_inner_length: 0.40
    basket_inner_width: 0.30
    basket_wall_height: 0.10
    basket_wall_thickness: 0.01
    basket_floor_thickness: 0.01
    removed_objects_position: [0.6, -0.75]   # m, x y where taken objects are put down

    # objects
    object_set: default            # default, random_urdfs, primitives, cube, household-train,
                                   # household-eval (docs/objects.md) or a folder
    object_count: 7
    object_mass: 0.1               # kg, for OBJ files (URDFs keep their own)
    object_mesh_scale: 1.0         # scale of OBJ files
    drop_height: 0.06              # m above the rim of the lowest dropped object
    drop_spacing: 0.07             # m, extra height per further object
    settle_max_steps: 2400
    settle_linear_speed: 0.01      # m/s, the pile is settled below this
    settle_angular_speed: 0.1      # rad/s

    # cameras
    camera_profile: kinect         # kinect or ensenso
    camera_width: 0                # px, 0 = the profile's
    camera_height: 0               # px, 0 = the profile's
    camera_position: [0.6, 0.0, 1.0]
    camera_target: [0.6, 0.0, 0.0]
    camera_noise: true
    ensenso_views: 3               # stitched views of the ensenso profile (1 = top view only)
    ensenso_view_tilt: 0.45        # rad from the vertical of the extra views
    ensenso_view_distance: 0.7     # m from the target of the extra views
    second_camera: false           # add a second (kinect-like) camera, stitched into clouds
    second_camera_position: [1.25, 0.0, 0.85]
    second_camera_target: [0.6, 0.0, 0.05]

    # grasp execution
    pre_grasp_distance: 0.07       # m back along the approach (HAF paper)
    approach_speed: 0.1            # m/s
    lift_height: 0.2               # m
    lift_speed: 0.2                # m/s
    hold_time: 2.0                 # s
    held_lift_fraction: 0.75       # an object is lifted when it rose by this x lift_height
    collision_force: 5.0           # N, summed contact force that stops an approach
    max_push_distance: 0.3         # m, longest push of a recovery push request
    hand_drive_force: 300.0        # N, floating-hand constraint strength
    reach_position_tolerance: 0.005    # m, IK / reached pose check
    reach_orientation_tolerance: 0.05  # rad

    # planned arm motion (bin_picking.motion_planning: mplib RRT-Connect + FCL)
    motion_velocity_scale: 0.5         # of the iiwa 14 rated joint speeds (85-135 deg/s)
    motion_acceleration_limit: 3.0     # rad/s^2 per joint
    motion_planning_time: 1.0          # s per joint-space segment
    motion_obstacle_margin: 0.01       # m, arm links keep this from the basket and table
    motion_cloud_resolution: 0.01      # m, octree of the objects' surfaces
    motion_drop_off_position: [0.15, -0.55, 0.25]   # m, TCP where objects are released
    motion_seed: 0
