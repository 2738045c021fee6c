"""Basket detection: fit the basket, delete its points, keep it as an obstacle."""
