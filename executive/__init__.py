"""Executive: the empty-the-basket loop (HAF paper, Algorithm 1) and its ROS node."""
