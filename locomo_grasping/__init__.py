"""LoCoMo grasp planner (Adjigble et al.): pure core + ROS node."""
