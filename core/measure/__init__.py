"""Measurements of generated or captured data (ridge period, relief, sampling) for evaluations."""
