"""Scene descriptions: what stands where, under which light, seen from which camera height.

A :class:`Scene` is plain data (frozen dataclasses), built from a scenario dict by
:func:`wastedepth.simulate.scenario.scene_from_dict` (the TOML or JSON layout, see
``scenarios/*.toml`` and ``docs/recorded_folder.md``; files are read by
:mod:`wastedepth.io.scenario`)
or by :func:`random_scene`.

Positions are given in the *level camera frame*: origin at the camera centre, ``x`` right,
``y`` down (gravity), ``z`` forward, i.e. the camera's optical frame with the pitch and roll
removed. An object's ``x_m`` / ``z_m`` place the centre of its footprint on the ground plane,
which lies at ``y = camera.height_m``. ``yaw_deg`` turns it about the vertical (positive turns
+x towards +z); a lying object's axis points along +x rotated by ``yaw_deg``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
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


def scene_to_dict(scene: Scene) -> dict[str, Any]:
    """The scenario layout of ``scene`` (what ``scene_from_dict`` reads), for ``scene.json``."""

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
