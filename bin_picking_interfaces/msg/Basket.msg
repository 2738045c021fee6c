# A rectangular basket (bin): a floor and four walls.
# pose: centre of the inner floor surface; x along the long inner side, y along the short
# one, z up out of the basket. All lengths in metres.
std_msgs/Header header
geometry_msgs/Pose pose
float64 inner_length    # m, inner extent along x
float64 inner_width     # m, inner extent along y
float64 wall_height     # m, from the inner floor to the rim
float64 wall_thickness  # m
