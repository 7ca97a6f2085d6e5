"""Class maps: a model's class names renamed into the classes a user wants, the rest dropped.

A COCO detector knows ``bottle``, ``cup``, ``wine glass`` but not ``plastic`` or ``carton``: with
``--class-map bottle=plastic,cup=carton,wine glass=glass,can=metal`` it reports the waste classes,
and what the map does not name (people, chairs) is dropped, so that the rest of the pipeline sees
only what the user asked for. Several model classes may map to one class; the output names are
the map's targets in the order they first appear.

The map acts on a box's class *scores*, before its top class is taken and before NMS
(:class:`ScoreMap`, which the decoders of :mod:`wastedepth.detect.decode` apply): each output
class scores the max (or the sum, clipped to 1) of its model classes' scores, and the unmapped
classes' scores are left out. So a COCO model's box on a bottle lying in grass, whose top class
is ``bird`` at 0.5 but whose ``bottle`` score is 0.3, is kept as ``plastic`` at 0.3, where
renaming the top class (:meth:`ClassMap.apply`, what an NMS-free model's one class per box
allows) drops it.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

import numpy as np

from wastedepth.errors import ConfigError
from wastedepth.types import Detections


@dataclass(frozen=True)
class ClassMap:
    """``source name -> target name`` pairs, in the order given.

    >>> m = ClassMap.parse("bottle=plastic, cup=carton, wine glass=glass, vase=glass")
    >>> m.names
    ('plastic', 'carton', 'glass')
    >>> m.lookup(("person", "bottle", "cup", "wine glass", "vase")).tolist()
    [-1, 0, 1, 2, 2]
    """

    pairs: tuple[tuple[str, str], ...]
    combine: str = "max"

    def __post_init__(self):
        if self.combine not in COMBINE:
            raise ConfigError(f"class map combine: expected one of {COMBINE}, got {self.combine!r}")

    @classmethod
    def parse(cls, text: str, combine: str = "max") -> ClassMap:
        """``"a=x,b=y"`` (spaces around names ignored; a name may hold spaces) -> ClassMap."""
        pairs = []
        for item in str(text).split(","):
            src, sep, dst = item.partition("=")
            src, dst = src.strip(), dst.strip()
            if not sep or not src or not dst:
                raise ConfigError(
                    f"--class-map: expected MODEL_CLASS=CLASS pairs separated by commas, "
                    f"got {item.strip()[:80]!r}"
                )
            if any(s == src for s, _ in pairs):
                raise ConfigError(f"--class-map: {src!r} is mapped twice")
            pairs.append((src, dst))
        return cls(tuple(pairs), combine)

    @property
    def names(self) -> tuple[str, ...]:
        """The output class names: the targets, in the order they first appear."""
        return tuple(dict.fromkeys(dst for _, dst in self.pairs))

    def lookup(self, model_names: tuple[str, ...]) -> np.ndarray:
        """(len(model_names),) int32: the output class id of each model class, -1 = dropped."""
        out_id = {n: i for i, n in enumerate(self.names)}
        target = dict(self.pairs)
        return np.array([out_id.get(target.get(n, ""), -1) for n in model_names], np.int32)

    def check(self, model_names: tuple[str, ...]) -> None:
        """ConfigError when the map names a class the model does not have, or a target that
        is a near miss of a waste class (``plastik``; a typo): any other target is taken as the
        user's own class name."""
        unknown = [s for s, _ in self.pairs if s not in model_names]
        if unknown:
            shown = ", ".join(model_names[:12]) + (", ..." if len(model_names) > 12 else "")
            raise ConfigError(
                f"--class-map: the model has no class {', '.join(map(repr, unknown))} "
                f"(its classes: {shown})"
            )
        from wastedepth.simulate.scene import CLASSES  # the waste classes

        for target in self.names:
            near = difflib.get_close_matches(target, CLASSES, n=1, cutoff=0.75)
            if target not in CLASSES and target not in model_names and near:
                raise ConfigError(
                    f"--class-map: target {target!r} is not a waste class; did you mean "
                    f"{near[0]!r}? (the waste classes: {', '.join(CLASSES)})"
                )

    def score_map(self, model_names: tuple[str, ...]) -> ScoreMap:
        """The map over the scores of a model with classes ``model_names``."""
        return ScoreMap(self.lookup(model_names), len(self.names), self.combine)

    def apply(self, dets: Detections) -> Detections:
        """The detections of mapped classes, renamed; the others dropped (masks follow).

        This renames each box's top class, so a box whose top class is unmapped is lost: the
        decoders use :meth:`score_map` instead, and this is for outputs that hold one class a box
        (NMS-free models) and for measuring what the score map changes."""
        ids = self.lookup(dets.names)[dets.class_id] if len(dets) else np.zeros(0, np.int32)
        keep = ids >= 0
        kept = dets[keep]
        return Detections(kept.xyxy, kept.score, ids[keep], self.names, kept.masks)


COMBINE = ("max", "sum")


@dataclass(frozen=True, eq=False)
class ScoreMap:
    """Class scores of a model's C classes -> scores of a class map's K classes.

    Attributes:
        ids: (C,) int32 output class of each model class, -1 = left out.
        num_out: K.
        combine: ``"max"`` (an output class scores its best model class) or ``"sum"`` (the sum
            of its model classes' scores, clipped to 1: for classes a model splits one kind of
            object between, each with part of the score).

    >>> m = ClassMap.parse("bottle=plastic,cup=plastic,can=metal").score_map(
    ...     ("bird", "bottle", "cup", "can"))
    >>> m.reduce(np.array([[0.9, 0.3, 0.2, 0.1]], np.float32), axis=1).tolist()
    [[0.30000001192092896, 0.10000000149011612]]
    """

    ids: np.ndarray
    num_out: int
    combine: str = "max"

    def reduce(self, scores: np.ndarray, axis: int) -> np.ndarray:
        """``scores`` with its C classes along ``axis`` -> the same array with K classes there
        (float32)."""
        out = []
        for k in range(self.num_out):
            g = np.take(scores, np.flatnonzero(self.ids == k), axis)
            if g.shape[axis] == 0:  # none of its classes in this model: it never scores
                out.append(np.zeros_like(np.take(scores, [0], axis)))
            elif self.combine == "sum":
                out.append(np.minimum(g.sum(axis, keepdims=True), 1.0))
            else:
                out.append(g.max(axis, keepdims=True))
        return np.concatenate(out, axis).astype(np.float32, copy=False)

    def classes(self, class_id: np.ndarray) -> np.ndarray:
        """(N,) model class ids -> (N,) output class ids (-1 = left out)."""
        return self.ids[class_id] if len(class_id) else np.zeros(0, np.int32)
