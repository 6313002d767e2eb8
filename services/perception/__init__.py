"""Perception service: semantic point clouds and localisation on likely-static structure."""
