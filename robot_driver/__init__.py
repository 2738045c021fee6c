"""pybullet robot driver: the simulated cell (arm, hand, camera, basket, objects)."""
