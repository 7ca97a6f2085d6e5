"""Scene descriptions: what stands where, under which light, seen from which camera height.

A :class:`Scene` is plain data (frozen dataclasses), built from a scenario file (TOML or JSON,
see ``scenarios/*.toml`` and ``docs/recording.md``) or by :func:`random_scene`.

Positions are given in the *level camera frame*: origin at the camera centre, ``x`` right,
``y`` down (gravity), ``z`` forward, i.e. the camera's optical frame with the pitch and roll
removed. An object's ``x_m`` / ``z_m`` place the centre of its footprint on the ground plane,
which lies at ``y = camera.height_m``. ``yaw_deg`` turns it about the vertical (positive turns
+x towards +z); a lying object's axis points along +x rotated by ``yaw_deg``.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import asdict, dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

from wastedepth.errors import InputError

CLASSES: tuple[str, ...] = ("plastic", "carton", "glass", "metal")
"""The paper's four waste classes; the class id is the index."""

GROUNDS = ("asphalt", "grass", "pavement", "gravel", "dirt")
CLUTTER_KINDS = ("wall", "kerb", "bush", "pole", "bench", "bin", "tree", "crate", "rock")
POSES = ("standing", "lying")
SKIES = ("clear", "overcast", "hazy")
SCENARIO_NAMES: tuple[str, ...] = ("paper_exp1", "paper_exp2", "paper_exp3", "park", "street")


class ScenarioError(InputError):
    """A scenario file or dict is malformed; the message names the file and the field."""

    def __init__(self, problem: str, *, source: str | None = None, field: str | None = None):
        self.source, self.field, self.problem = source, field, problem
        where = ": ".join(p for p in (source, field) if p)
        super().__init__(f"{where}: {problem}" if where else problem)


@dataclass(frozen=True)
class CameraPose:
    """Where the camera sits over the ground: height of its centre (m), pitch down, roll (deg)."""

    height_m: float = 0.65
    pitch_deg: float = 10.0
    roll_deg: float = 0.0


@dataclass(frozen=True)
class Lighting:
    """Sun and sky. Azimuth 0 = sun straight ahead, +90 = to the right; elevation above horizon."""

    sun_elevation_deg: float = 45.0
    sun_azimuth_deg: float = 30.0
    sun_intensity: float = 1.0
    ambient: float = 0.35
    sky: str = "clear"
    exposure: float = 1.0
    shadows: bool = True


@dataclass(frozen=True)
class SceneObject:
    """One waste item. Unset shape fields take the defaults of its ``variant`` (see ``build.py``).

    Attributes:
        class_name: one of :data:`CLASSES`.
        x_m, z_m: footprint centre on the ground, level camera frame (m).
        yaw_deg: turn about the vertical (deg).
        pose: ``"standing"`` (axis vertical) or ``"lying"`` (axis horizontal).
        lift_m: height of the resting point above the ground (m, >= 0; e.g. on a kerb).
        variant: shape family of the class (``bottle``, ``big_bottle``, ``milk``, ``juice``,
            ``wine``,
            ``beer``, ``can``, ``tall_can``, ``tin``), or None for the class default.
        radius_m, height_m: cylinder radius and full length (bottles, cans), or None.
        size_m: (width, depth, height) of a carton (m), or None.
        color: body albedo (r, g, b) in [0, 1], or None for a seeded colour.
    """

    class_name: str
    x_m: float
    z_m: float
    yaw_deg: float = 0.0
    pose: str = "standing"
    lift_m: float = 0.0
    variant: str | None = None
    radius_m: float | None = None
    height_m: float | None = None
    size_m: tuple[float, float, float] | None = None
    color: tuple[float, float, float] | None = None

    @property
    def class_id(self) -> int:
        return CLASSES.index(self.class_name)


@dataclass(frozen=True)
class Clutter:
    """A background item that is not waste (walls, kerbs, bushes, poles, benches, bins, trees)."""

    kind: str
    x_m: float
    z_m: float
    yaw_deg: float = 0.0
    width_m: float | None = None
    height_m: float | None = None
    depth_m: float | None = None
    radius_m: float | None = None
    material: str | None = None
    color: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Scene:
    """A whole static scene; ``seed`` drives every random choice (textures, colours, noise)."""

    name: str = "scene"
    seed: int = 0
    description: str = ""
    ground: str = "asphalt"
    camera: CameraPose = field(default_factory=CameraPose)
    lighting: Lighting = field(default_factory=Lighting)
    objects: tuple[SceneObject, ...] = ()
    clutter: tuple[Clutter, ...] = ()
    start_ns: int = 1_700_000_000_000_000_000


# ----------------------------------------------------------------------------- parsing


def _num(d: dict, key: str, where: str, src: str | None, default=None, lo=None, hi=None):
    if key not in d:
        if default is ...:
            raise ScenarioError("missing required field", source=src, field=f"{where}{key}")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ScenarioError(f"expected a number, got {v!r}", source=src, field=f"{where}{key}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ScenarioError(f"must be in [{lo}, {hi}], got {v}", source=src, field=f"{where}{key}")
    return float(v)


def _choice(d: dict, key: str, where: str, src: str | None, options, default):
    v = d.get(key, default)
    if v is not default and v not in options:
        raise ScenarioError(
            f"unknown value {v!r}, expected one of {', '.join(options)}",
            source=src,
            field=f"{where}{key}",
        )
    return v


def _required_choice(d: dict, key: str, where: str, src: str | None, options) -> None:
    """Raise unless ``d[key]`` is present and one of ``options``."""
    if key not in d:
        raise ScenarioError("missing required field", source=src, field=f"{where}{key}")
    if d[key] not in options:
        raise ScenarioError(
            f"unknown {key} {d[key]!r}, expected one of {', '.join(options)}",
            source=src,
            field=f"{where}{key}",
        )


def _vec(d: dict, key: str, where: str, src: str | None, n: int, lo: float, hi: float):
    if d.get(key) is None:
        return None
    v = d[key]
    if (
        not isinstance(v, list | tuple)
        or len(v) != n
        or not all(isinstance(x, int | float) for x in v)
    ):
        raise ScenarioError(
            f"expected a list of {n} numbers, got {v!r}", source=src, field=f"{where}{key}"
        )
    if not all(lo <= x <= hi for x in v):
        raise ScenarioError(
            f"values must be in [{lo}, {hi}], got {v}", source=src, field=f"{where}{key}"
        )
    return tuple(float(x) for x in v)


def _unknown(d: dict, allowed, where: str, src: str | None) -> None:
    extra = sorted(set(d) - set(allowed))
    if extra:
        raise ScenarioError(
            f"unknown field(s) {', '.join(extra)}; allowed: {', '.join(sorted(allowed))}",
            source=src,
            field=where.rstrip(".") or None,
        )


def _table(d: dict, key: str, src: str | None) -> dict:
    v = d.get(key, {})
    if not isinstance(v, dict):
        raise ScenarioError(f"expected a table, got {type(v).__name__}", source=src, field=key)
    return v


def scene_from_dict(d: dict[str, Any], source: str | None = None) -> Scene:
    """Validate a scenario dict (the TOML/JSON layout, see ``docs/recording.md``) into a Scene.

    Raises:
        ScenarioError: naming ``source`` and the offending field (``objects[2].class`` ...).
    """
    if not isinstance(d, dict):
        raise ScenarioError(f"expected a table at top level, got {type(d).__name__}", source=source)
    _unknown(
        d,
        {
            "name",
            "seed",
            "description",
            "ground",
            "camera",
            "lighting",
            "objects",
            "clutter",
            "start_ns",
        },
        "",
        source,
    )
    cam, light = _table(d, "camera", source), _table(d, "lighting", source)
    _unknown(cam, {f.name for f in fields(CameraPose)}, "camera.", source)
    _unknown(light, {f.name for f in fields(Lighting)}, "lighting.", source)
    ground = d.get("ground", "asphalt")
    if isinstance(ground, dict):
        _unknown(ground, {"material"}, "ground.", source)
        ground = ground.get("material", "asphalt")
    if ground not in GROUNDS:
        raise ScenarioError(
            f"unknown ground {ground!r}, expected one of {', '.join(GROUNDS)}",
            source=source,
            field="ground",
        )
    camera = CameraPose(
        height_m=_num(cam, "height_m", "camera.", source, 0.65, 0.1, 3.0),
        pitch_deg=_num(cam, "pitch_deg", "camera.", source, 10.0, -30.0, 60.0),
        roll_deg=_num(cam, "roll_deg", "camera.", source, 0.0, -20.0, 20.0),
    )
    lighting = Lighting(
        sun_elevation_deg=_num(light, "sun_elevation_deg", "lighting.", source, 45.0, 1.0, 90.0),
        sun_azimuth_deg=_num(light, "sun_azimuth_deg", "lighting.", source, 30.0, -360.0, 360.0),
        sun_intensity=_num(light, "sun_intensity", "lighting.", source, 1.0, 0.0, 3.0),
        ambient=_num(light, "ambient", "lighting.", source, 0.35, 0.0, 2.0),
        sky=_choice(light, "sky", "lighting.", source, SKIES, "clear"),
        exposure=_num(light, "exposure", "lighting.", source, 1.0, 0.1, 4.0),
        shadows=bool(light.get("shadows", True)),
    )
    objects = tuple(_object(o, i, source) for i, o in enumerate(_list(d, "objects", source)))
    clutter = tuple(_clutter(o, i, source) for i, o in enumerate(_list(d, "clutter", source)))
    seed = d.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ScenarioError(
            f"expected a non-negative integer, got {seed!r}", source=source, field="seed"
        )
    return Scene(
        name=str(d.get("name", Path(source).stem if source else "scene")),
        seed=seed,
        description=str(d.get("description", "")),
        ground=ground,
        camera=camera,
        lighting=lighting,
        objects=objects,
        clutter=clutter,
        start_ns=int(d.get("start_ns", Scene.start_ns)),
    )


def _list(d: dict, key: str, src: str | None) -> list:
    v = d.get(key, [])
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise ScenarioError("expected an array of tables", source=src, field=key)
    return v


_OBJ_FIELDS = {
    "class",
    "x",
    "z",
    "yaw_deg",
    "pose",
    "lift_m",
    "variant",
    "radius_m",
    "height_m",
    "size_m",
    "color",
}


def _object(o: dict, i: int, src: str | None) -> SceneObject:
    w = f"objects[{i}]."
    _unknown(o, _OBJ_FIELDS, w, src)
    _required_choice(o, "class", w, src, CLASSES)
    lift = _num(o, "lift_m", w, src, 0.0)
    if lift < 0:
        raise ScenarioError(
            f"object is under the ground (lift_m = {lift} < 0)", source=src, field=f"{w}lift_m"
        )
    z = _num(o, "z", w, src, ..., 0.05, 100.0)
    return SceneObject(
        class_name=o["class"],
        x_m=_num(o, "x", w, src, ..., -100.0, 100.0),
        z_m=z,
        yaw_deg=_num(o, "yaw_deg", w, src, 0.0),
        pose=_choice(o, "pose", w, src, POSES, "standing"),
        lift_m=lift,
        variant=o.get("variant"),
        radius_m=_num(o, "radius_m", w, src, None, 0.003, 0.5),
        height_m=_num(o, "height_m", w, src, None, 0.005, 2.0),
        size_m=_vec(o, "size_m", w, src, 3, 0.0005, 2.0),
        color=_vec(o, "color", w, src, 3, 0.0, 1.0),
    )


_CLUTTER_FIELDS = {
    "kind",
    "x",
    "z",
    "yaw_deg",
    "width_m",
    "height_m",
    "depth_m",
    "radius_m",
    "material",
    "color",
}


def _clutter(o: dict, i: int, src: str | None) -> Clutter:
    w = f"clutter[{i}]."
    _unknown(o, _CLUTTER_FIELDS, w, src)
    _required_choice(o, "kind", w, src, CLUTTER_KINDS)
    return Clutter(
        kind=o["kind"],
        x_m=_num(o, "x", w, src, ..., -200.0, 200.0),
        z_m=_num(o, "z", w, src, ..., -200.0, 200.0),
        yaw_deg=_num(o, "yaw_deg", w, src, 0.0),
        width_m=_num(o, "width_m", w, src, None, 0.01, 100.0),
        height_m=_num(o, "height_m", w, src, None, 0.01, 30.0),
        depth_m=_num(o, "depth_m", w, src, None, 0.01, 100.0),
        radius_m=_num(o, "radius_m", w, src, None, 0.005, 20.0),
        material=o.get("material"),
        color=_vec(o, "color", w, src, 3, 0.0, 1.0),
    )


def scene_to_dict(scene: Scene) -> dict[str, Any]:
    """The scenario layout of ``scene`` (what :func:`scene_from_dict` reads), for ``scene.json``."""

    def clean(d: dict) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items() if v is not None}

    objs = []
    for o in scene.objects:
        d = clean(asdict(o))
        d["class"] = d.pop("class_name")
        d["x"], d["z"] = d.pop("x_m"), d.pop("z_m")
        objs.append(d)
    clut = []
    for c in scene.clutter:
        d = clean(asdict(c))
        d["x"], d["z"] = d.pop("x_m"), d.pop("z_m")
        clut.append(d)
    return {
        "name": scene.name,
        "seed": scene.seed,
        "description": scene.description,
        "ground": scene.ground,
        "start_ns": scene.start_ns,
        "camera": asdict(scene.camera),
        "lighting": asdict(scene.lighting),
        "objects": objs,
        "clutter": clut,
    }


def load_scenario(name_or_path: str | Path) -> Scene:
    """A shipped scenario by name (:data:`SCENARIO_NAMES`) or a ``.toml`` / ``.json`` file.

    Raises:
        ScenarioError: unknown name, unreadable file, or an invalid field (file and field named).
    """
    s = str(name_or_path)
    if s in SCENARIO_NAMES:
        text = resources.files("wastedepth.simulate").joinpath(f"scenarios/{s}.toml").read_text()
        return _parse(text, f"{s}.toml", toml=True)
    p = Path(s)
    if p.suffix.lower() not in (".toml", ".json"):
        raise ScenarioError(
            f"not a scenario name ({', '.join(SCENARIO_NAMES)}) nor a .toml/.json file", source=s
        )
    try:
        text = p.read_text()
    except OSError as e:
        raise ScenarioError(f"cannot read: {e.strerror}", source=s) from e
    return _parse(text, s, toml=p.suffix.lower() == ".toml")


def _parse(text: str, source: str, *, toml: bool) -> Scene:
    try:
        d = tomllib.loads(text) if toml else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
        raise ScenarioError(f"not valid {'TOML' if toml else 'JSON'}: {e}", source=source) from e
    return scene_from_dict(d, source)
