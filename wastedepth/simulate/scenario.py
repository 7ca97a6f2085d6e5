"""Scenario dicts (the TOML / JSON layout of ``docs/recorded_folder.md``) validated into a
:class:`Scene`.

The layout is declared once, as pydantic models (``extra="forbid"``, numbers strict: no strings,
no booleans, no NaN or infinity), and every rejection becomes one :class:`ScenarioError` naming
the source and the field (``objects[2].class``) in words a scenario author reads: "missing
required field", "expected a number, got 'left'", "must be in [0.1, 3.0], got -1", "unknown
class 'paper', expected one of ...", "unknown field(s) colour; allowed: ...". Pure: dict in,
Scene out; reading files is :mod:`wastedepth.io.scenario`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    Strict,
    ValidationError,
    model_validator,
)

from wastedepth.simulate.build import VARIANTS
from wastedepth.simulate.scene import (
    CLASSES,
    CLUTTER_KINDS,
    GROUNDS,
    POSES,
    SKIES,
    CameraPose,
    Clutter,
    Lighting,
    ScenarioError,
    Scene,
    SceneObject,
)


def _in_range(lo: float | None, hi: float | None) -> Callable[[float], float]:
    def check(v: float) -> float:
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise ValueError(f"must be in [{lo}, {hi}], got {v:g}")
        return v

    return check


def _num(lo: float | None = None, hi: float | None = None):
    """A finite int or float (not a bool, not a string) within [lo, hi]."""
    return Annotated[float, Strict(), Field(allow_inf_nan=False), AfterValidator(_in_range(lo, hi))]


def _vec3(lo: float, hi: float):
    """Three finite numbers (a TOML/JSON array), each within [lo, hi]."""

    def check(v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(lo <= x <= hi for x in v):
            raise ValueError(f"values must be in [{lo}, {hi}], got {list(v)}")
        return v

    item = Annotated[float, Strict(), Field(allow_inf_nan=False)]
    return Annotated[tuple[item, item, item], AfterValidator(check)]


def _ground_material(v: Any) -> Any:
    """``ground = "grass"`` or ``[ground] material = "grass"``."""
    if isinstance(v, dict):
        extra = sorted(set(v) - {"material"})
        if extra:
            raise ValueError(f"unknown field(s) {', '.join(extra)}; allowed: material")
        return v.get("material", "asphalt")
    return v


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


class CameraIn(_Model):
    height_m: _num(0.1, 3.0) = 0.65
    pitch_deg: _num(-30.0, 60.0) = 10.0
    roll_deg: _num(-20.0, 20.0) = 0.0


class LightingIn(_Model):
    sun_elevation_deg: _num(1.0, 90.0) = 45.0
    sun_azimuth_deg: _num(-360.0, 360.0) = 30.0
    sun_intensity: _num(0.0, 3.0) = 1.0
    ambient: _num(0.0, 2.0) = 0.35
    sky: Literal[SKIES] = "clear"
    exposure: _num(0.1, 4.0) = 1.0
    shadows: Annotated[bool, Strict()] = True


class ObjectIn(_Model):
    class_name: Literal[CLASSES] = Field(alias="class")
    x: _num(-100.0, 100.0)
    z: _num(0.05, 100.0)
    yaw_deg: _num() = 0.0
    pose: Literal[POSES] = "standing"
    lift_m: _num() = 0.0
    variant: Annotated[str, Strict()] | None = None
    radius_m: _num(0.003, 0.5) | None = None
    height_m: _num(0.005, 2.0) | None = None
    size_m: _vec3(0.0005, 2.0) | None = None
    color: _vec3(0.0, 1.0) | None = None

    @model_validator(mode="after")
    def _resting_and_known_variant(self) -> ObjectIn:
        if self.lift_m < 0:
            raise _FieldProblem(
                "lift_m", f"object is under the ground (lift_m = {self.lift_m} < 0)"
            )
        if self.variant is not None and self.variant not in VARIANTS[self.class_name]:
            raise _FieldProblem(
                "variant",
                f"unknown variant {self.variant!r} for class {self.class_name!r}, expected one "
                f"of {', '.join(VARIANTS[self.class_name])}",
            )
        return self


class ClutterIn(_Model):
    kind: Literal[CLUTTER_KINDS]
    x: _num(-200.0, 200.0)
    z: _num(-200.0, 200.0)
    yaw_deg: _num() = 0.0
    width_m: _num(0.01, 100.0) | None = None
    height_m: _num(0.01, 30.0) | None = None
    depth_m: _num(0.01, 100.0) | None = None
    radius_m: _num(0.005, 20.0) | None = None
    material: Annotated[str, Strict()] | None = None
    color: _vec3(0.0, 1.0) | None = None


class ScenarioIn(_Model):
    name: Annotated[str, Strict()] | None = None
    seed: Annotated[int, Strict(), Field(ge=0)] = 0
    description: Annotated[str, Strict()] = ""
    ground: Annotated[Literal[GROUNDS], BeforeValidator(_ground_material)] = "asphalt"
    camera: CameraIn = CameraIn()
    lighting: LightingIn = LightingIn()
    objects: tuple[ObjectIn, ...] = ()
    clutter: tuple[ClutterIn, ...] = ()
    start_ns: Annotated[int, Strict(), Field(ge=0)] = Scene.start_ns


class _FieldProblem(ValueError):
    """A model validator's rejection of one named field of its model (not the whole table)."""

    def __init__(self, field: str, problem: str):
        super().__init__(problem)
        self.field = field


def scene_from_dict(d: dict[str, Any], source: str | None = None) -> Scene:
    """Validate a scenario dict (the TOML/JSON layout, see ``docs/recorded_folder.md``) into a
    Scene.

    ``name`` defaults to the source file's stem. Raises:
        ScenarioError: naming ``source`` and the offending field (``objects[2].class`` ...).
    """
    if not isinstance(d, dict):
        raise ScenarioError(f"expected a table at top level, got {type(d).__name__}", source=source)
    try:
        s = ScenarioIn.model_validate(d)
    except ValidationError as e:
        raise _scenario_error(e, d, source) from None
    return Scene(
        name=s.name if s.name is not None else (Path(source).stem if source else "scene"),
        seed=s.seed,
        description=s.description,
        ground=s.ground,
        camera=CameraPose(**s.camera.model_dump()),
        lighting=Lighting(**s.lighting.model_dump()),
        objects=tuple(
            SceneObject(x_m=o.x, z_m=o.z, **o.model_dump(exclude={"x", "z"})) for o in s.objects
        ),
        clutter=tuple(
            Clutter(x_m=c.x, z_m=c.z, **c.model_dump(exclude={"x", "z"})) for c in s.clutter
        ),
        start_ns=s.start_ns,
    )


# ----------------------------------------------------------------------------- error messages

_TABLES: dict[str, type[_Model]] = {
    "camera": CameraIn,
    "lighting": LightingIn,
    "objects": ObjectIn,
    "clutter": ClutterIn,
}
_VECTORS = ("size_m", "color")
_KIND_WORDS = {"float": "a number", "int": "an integer", "bool": "true or false", "string": "text"}


def _path(loc: tuple) -> str:
    """``("objects", 2, "class")`` -> ``"objects[2].class"``."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _allowed(loc: tuple) -> list[str]:
    model = _TABLES.get(loc[0], ScenarioIn) if len(loc) > 1 else ScenarioIn
    return sorted(f.alias or name for name, f in model.model_fields.items())


def _lookup(d: Any, loc: tuple) -> Any:
    """The value at ``loc`` in the scenario dict ``d`` (None when the path does not exist)."""
    for part in loc:
        try:
            d = d[part]
        except (KeyError, IndexError, TypeError):
            return None
    return d


def _scenario_error(exc: ValidationError, d: dict, source: str | None) -> ScenarioError:
    """The first problem of ``exc`` as a ScenarioError (all unknown fields of a table at once)."""
    errors = exc.errors()
    extra = [e for e in errors if e["type"] == "extra_forbidden"]
    if extra:
        parent = extra[0]["loc"][:-1]
        names = [str(e["loc"][-1]) for e in extra if e["loc"][:-1] == parent]
        return ScenarioError(
            f"unknown field(s) {', '.join(names)}; allowed: {', '.join(_allowed(parent))}",
            source=source,
            field=_path(parent) or None,
        )
    e = errors[0]
    loc, kind, got = tuple(e["loc"]), e["type"], e.get("input")
    vec = next((i for i, part in enumerate(loc) if part in _VECTORS), None)
    if vec is not None and kind != "value_error":  # a bad element or length: the whole list
        loc = loc[: vec + 1]
        return ScenarioError(
            f"expected a list of 3 numbers, got {_lookup(d, loc)!r}",
            source=source,
            field=_path(loc),
        )
    err = (e.get("ctx") or {}).get("error")
    if isinstance(err, _FieldProblem):
        return ScenarioError(str(err), source=source, field=_path((*loc, err.field)))
    if kind == "missing":
        problem = "missing required field"
    elif kind == "literal_error":
        name = "value" if not loc or isinstance(loc[-1], int) else str(loc[-1])
        options = e["ctx"]["expected"].replace("'", "").replace(" or ", ", ")
        problem = f"unknown {name} {got!r}, expected one of {options}"
    elif kind == "value_error":
        problem = str(err)
    elif kind == "finite_number":
        problem = f"expected a finite number, got {got!r}"
    elif kind in ("model_type", "model_attributes_type", "dict_type"):
        problem = f"expected a table, got {type(got).__name__}"
    elif (
        kind in ("tuple_type", "too_short", "too_long")
        and loc
        and loc[-1]
        in (
            "size_m",
            "color",
        )
    ):
        problem = f"expected a list of 3 numbers, got {got!r}"
    elif kind in ("tuple_type", "list_type"):
        problem = "expected an array of tables"
    elif kind == "greater_than_equal":
        problem = f"expected a non-negative integer, got {got!r}"
    elif kind.endswith("_type") or kind.endswith("_parsing"):
        want = _KIND_WORDS.get(kind.split("_")[0], kind.split("_")[0])
        problem = f"expected {want}, got {got!r}"
    else:
        problem = e["msg"]
    return ScenarioError(problem, source=source, field=_path(loc) or None)
