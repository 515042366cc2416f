"""Simulated lab: exercise motions and the Kinect v2 sensor model."""
