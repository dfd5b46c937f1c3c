"""Simulators: a herd around a robot recorded as a bag with ground truth, and synthetic scenes as batches."""
