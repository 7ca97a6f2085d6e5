"""Detector runtime: pre-processing, ONNX inference and post-processing for real model families."""
