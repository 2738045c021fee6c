"""Benchmarks run by ``bin-picking bench ...`` (cores and the simulated cell, no ROS graph)."""
