"""Across engines: transfer matrices, robustness to perturbations, learning curves, gait."""
