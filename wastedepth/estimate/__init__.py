"""Per-object depth from a fused depth image and a box or a mask (paper section 2.3).

This is the public face of the estimators: :func:`estimate_depths` and :func:`estimate_methods`,
the method names and the defaults. The pieces, one job each:

- :mod:`~wastedepth.estimate.regions`: the region of an object (its box shrunk about its centre,
  or its mask; exclusive right/bottom edges) and its 3D position (the box centre or mask
  centroid back-projected at the estimated depth, camera frame, metres);
- :mod:`~wastedepth.estimate.paper`: the paper's ``average``, ``median``, ``nearest``,
  ``centre`` (eq. 3-7), zero pixels ignored;
- :mod:`~wastedepth.estimate.robust`: the project's ``centre_cluster``,
  ``nearest_cluster``, ``histogram_peak``, ``trimmed``, ``frustum`` (its 3D clustering in
  :mod:`~wastedepth.estimate.frustum`) and ``segment3d`` (the default: ground out, then 3D
  clusters, :mod:`~wastedepth.estimate.segment`), and their :class:`RobustParams`;
- :mod:`~wastedepth.estimate.ground`: a scan's ground (robust plane + patches, LiDAR frame),
  which the pipeline attaches to the fused depth;
- :mod:`~wastedepth.estimate.occlusion`: how the project's methods read a frame's objects
  together (``occluded``, ``confidence``);
- :mod:`~wastedepth.estimate.result`: :class:`ObjectDepths` and the :class:`Status` codes;
- :mod:`~wastedepth.estimate.core`: :func:`estimate_methods`, the steps that run them;
- :mod:`~wastedepth.estimate.kept`: :func:`kept_points`, which depth pixels an object's first
  reading kept (for pictures and audits).

Every method reports its *support* (``n_points``, ``spread_m``, the population standard
deviation of the support's depths, and ``frac_camera``/``frac_lidar``): the pixels it rests on.
"""

from __future__ import annotations

from wastedepth.estimate.core import METHODS, canonical_method, estimate_depths, estimate_methods
from wastedepth.estimate.kept import kept_points
from wastedepth.estimate.paper import PAPER_METHODS
from wastedepth.estimate.regions import DEFAULT_SHRINK, shrink_boxes
from wastedepth.estimate.result import REASONS, ObjectDepths, Status
from wastedepth.estimate.robust import DEFAULT_METHOD, ROBUST_METHODS, RobustParams

__all__ = [
    "DEFAULT_METHOD",
    "DEFAULT_SHRINK",
    "METHODS",
    "PAPER_METHODS",
    "REASONS",
    "ROBUST_METHODS",
    "ObjectDepths",
    "RobustParams",
    "Status",
    "canonical_method",
    "estimate_depths",
    "estimate_methods",
    "kept_points",
    "shrink_boxes",
]
