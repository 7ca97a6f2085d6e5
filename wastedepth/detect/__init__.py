"""Detector runtime: pre-processing, ONNX inference and post-processing for real model families.

``Detector.load(path)`` opens any Ultralytics YOLOv5 / YOLOv8 / YOLO11 (detect or segment),
YOLOX or NanoDet ONNX export; ``detect(rgb)`` returns :class:`~wastedepth.types.Detections` in
original-image pixels. onnxruntime is imported only when a model is loaded, and OpenCV only when
an image is pre- or post-processed: ``wastedepth up`` takes the detector's flags from here (and
checks its model in a forked child), and neither library would leave its memory again (cv2:
15 MB of RSS, measured by ``benchmarks/bench_memory.py``).
"""

from wastedepth.detect.detector import BUNDLED_MODEL, Detector, default_model_path, file_model_id
from wastedepth.detect.families import FAMILIES

__all__ = ["BUNDLED_MODEL", "FAMILIES", "Detector", "default_model_path", "file_model_id"]
