"""Synthetic flights: scenarios, trajectories, image rendering and detection-level simulation."""
