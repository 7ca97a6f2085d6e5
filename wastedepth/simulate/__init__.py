"""Seeded outdoor-scene simulator: RGB, RealSense-like depth, VLP-16-like scans and exact ground truth."""
