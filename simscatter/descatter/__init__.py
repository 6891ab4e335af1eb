"""Descattering and normal estimation evaluated against the simulator's ground truth."""
