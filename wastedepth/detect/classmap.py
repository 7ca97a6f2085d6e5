"""Class maps: a model's class names renamed into the classes a user wants, the rest dropped.

A COCO detector knows ``bottle``, ``cup``, ``wine glass`` but not ``plastic`` or ``carton``: with
``--class-map bottle=plastic,cup=carton,wine glass=glass,can=metal`` it reports the waste classes,
and its detections of any class the map does not name (people, chairs) are dropped, so that the
rest of the pipeline sees only what the user asked for. Several model classes may map to one
class; the output names are the map's targets in the order they first appear.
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

    @classmethod
    def parse(cls, text: str) -> ClassMap:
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
        return cls(tuple(pairs))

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

    def apply(self, dets: Detections) -> Detections:
        """The detections of mapped classes, renamed; the others dropped (masks follow)."""
        ids = self.lookup(dets.names)[dets.class_id] if len(dets) else np.zeros(0, np.int32)
        keep = ids >= 0
        kept = dets[keep]
        return Detections(kept.xyxy, kept.score, ids[keep], self.names, kept.masks)
