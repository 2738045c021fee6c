# One parallel-jaw grasp hypothesis.
#
# Grasp frame convention (the same in every bin_picking node, core and message):
#   origin  the tool centre point: midway between the two finger pads, at the depth where
#           the pads' centres close on the object;
#   +z      the approach direction: the hand moves along +z towards the object;
#   +y      the closing direction: the fingers move towards each other along +y / -y;
#   +x      = y cross z (right-handed).
# A top-down grasp therefore has +z of the grasp frame pointing down (-z of the world).
std_msgs/Header header                # frame of pose, pre_grasp_pose, approach and finger points

geometry_msgs/Pose pose               # grasp (TCP) frame in header.frame_id
geometry_msgs/Pose pre_grasp_pose     # the same orientation, moved back along -z (approach)
geometry_msgs/Vector3 approach        # unit vector, +z axis of pose
float64 roll                          # rad, rotation of the closing axis about the approach
float64 tilt                          # rad, angle between approach and straight down (world -z)

geometry_msgs/Point[2] finger_points  # m, centre of each finger pad at contact, header frame
float64 opening_width                 # m, distance between the pads before closing
float64 score                         # planner's ranking value; larger is better
float64[] finger_contact_probability  # LoCoMo: C_i of each finger; empty for other planners
string planner                        # "haf", "locomo" or "baseline"
