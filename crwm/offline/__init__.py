"""Offline evaluation of reward code on recorded trajectories: R̄(τ), AUC, bootstrap, the picture."""
