"""Phantom fingers with known ground truth: shape, ridge pattern, simulated sensors."""
