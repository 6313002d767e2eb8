"""Simulator service: a PyBullet indoor scene, an omnidirectional robot and its RGB-D camera."""
