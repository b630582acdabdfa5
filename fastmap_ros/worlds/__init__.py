"""Worlds a robot can be in: generated homes and houses, simulated robots exploring them, and
the exploration states made from them (data for training and benchmarks, not model)."""
