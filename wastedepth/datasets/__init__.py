"""Labelled image sets for detection: the Ultralytics / YOLO layout and COCO json, read into one
shape (:class:`LabelledSet`) that training (``wastedepth train``) and the detector's evaluation
(``wastedepth eval --part detector``) both take.

>>> from wastedepth.datasets import load_labelled   # data.yaml, a COCO .json, or a folder
"""

from wastedepth.datasets.core import DatasetError, LabelledImage, LabelledSet, load_labelled

__all__ = ["DatasetError", "LabelledImage", "LabelledSet", "load_labelled"]
