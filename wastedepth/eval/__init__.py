"""Evaluation suite: the paper's experiments in simulation and depth accuracy on real data."""
