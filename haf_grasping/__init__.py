"""HAF grasp planner ("Empty the Basket", Fischinger and Vincze): pure core + ROS node."""
