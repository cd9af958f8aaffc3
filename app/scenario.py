"""Scenario documents (JSON, `"schema": 1`): the boundary between users and the solver.

Strict pydantic models: unknown keys and non-finite numbers are refused with the field named.
Lengths in metres, E in pascals, angles in degrees.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

SCHEMA_VERSION = 1
"""The version of the scenario format: its `"schema"` (results have their own, `app.results`)."""

PositiveLength = Annotated[float, Field(gt=0.0)]
Point2 = tuple[float, float]


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names the offending field."""


PLACEMENT_ROUNDING = 1e-9
"""A finger `point` is accepted up to tip_radius·(1 + PLACEMENT_ROUNDING) from the object: the slack
only absorbs the round-off of computing the distance, so that a point exactly tip_radius away is accepted."""


def check_placement(name: str, distance: float, tip_radius: float, boundary: str = "boundary") -> None:
    """Refuse a finger `point` farther than its tip radius from the object (ScenarioError naming the field)."""
    if distance > tip_radius * (1.0 + PLACEMENT_ROUNDING):
        raise ScenarioError(
            f"fingers.{name}.point: {distance:.3g} m from the object's {boundary} (tolerance: tip_radius {tip_radius:.6g} m)"
        )


# JSON Schema of the cross-field rules the model validators below enforce, so that the published
# schema (``scenario_json_schema``, the API's ``ScenarioDocument``) accepts exactly what validates.
# They only describe; validation is the validators' job.
def _absent_or_null(*names: str) -> dict:
    return {name: {"type": "null"} for name in names}


def _non_zero(length: int) -> dict:
    """A vector with a component other than 0 (spelled without ``not``, which generators do not model)."""
    non_zero = {"anyOf": [{"type": "number", "exclusiveMinimum": 0}, {"type": "number", "exclusiveMaximum": 0}]}
    return {"anyOf": [{"prefixItems": [*([{}] * i), non_zero]} for i in range(length)]}


def _extend_schema(extra: dict) -> Callable[[dict], None]:
    """``json_schema_extra`` that adds ``extra``: its ``properties`` into the fields' own schemas, the rest beside them."""

    def extend(schema: dict) -> None:
        for key, value in extra.items():
            if key == "properties":
                for name, constraints in value.items():
                    schema["properties"][name].update(constraints)
            else:
                schema[key] = value

    return extend


# Exactly one of ``node`` and ``point`` given (a ``null`` counts as not given).
ONE_PLACEMENT = _extend_schema(
    {
        "anyOf": [
            {"required": ["node"], "properties": {"node": {"type": "integer"}, **_absent_or_null("point")}},
            {"required": ["point"], "properties": {"point": {"type": "array"}, **_absent_or_null("node")}},
        ]
    }
)


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class EllipseObject(Strict):
    shape: Literal["ellipse"]
    semi_axes: tuple[PositiveLength, PositiveLength]
    center: Point2 = (0.0, 0.0)
    rotation_deg: float = 0.0
    edge_length: PositiveLength


class PolygonObject(Strict):
    shape: Literal["polygon"]
    vertices: list[Point2] = Field(min_length=3)
    edge_length: PositiveLength


class MeshObject(Strict):
    shape: Literal["mesh"]
    nodes: list[Point2] = Field(min_length=3)
    triangles: list[tuple[int, int, int]] = Field(min_length=1)


ObjectSpec = Annotated[Union[EllipseObject, PolygonObject, MeshObject], Field(discriminator="shape")]


class Material(Strict):
    E: float = Field(gt=0.0, description="Young's modulus, Pa")
    nu: float = Field(gt=-1.0, lt=0.5, description="Poisson's ratio")
    thickness: PositiveLength


class Finger(Strict):
    """A fingertip's first contact: a boundary `node` id, or a `point` snapped to the nearest boundary node."""

    model_config = ConfigDict(json_schema_extra=ONE_PLACEMENT)

    node: int | None = Field(default=None, ge=0)
    point: Point2 | None = None
    tip_radius: PositiveLength = 0.02
    mu: float = Field(default=0.4, ge=0.0)

    @model_validator(mode="after")
    def _one_placement(self) -> "Finger":
        if (self.node is None) == (self.point is None):
            raise ValueError("give exactly one of 'node' or 'point'")
        return self


class Fingers(Strict):
    F1: Finger
    F2: Finger
    A: Finger | None = None


class Adversary(Strict):
    """A's translation a (m) and how F1, F2 resist it: optimal stable or pure (Algorithm 1), or `arbitrary`
    (F2 along `f2_direction`, F1 from the stable condition, §4.4 Table 4.2)."""

    model_config = ConfigDict(
        json_schema_extra=_extend_schema(
            {
                "properties": {"translation": _non_zero(2)},
                "anyOf": [
                    {
                        "required": ["kind", "f2_direction"],
                        "properties": {"kind": {"const": "arbitrary"}, "f2_direction": {"type": "array", **_non_zero(2)}},
                    },
                    {"properties": {"kind": {"enum": ["stable", "pure"]}, **_absent_or_null("f2_direction")}},
                ],
            }
        )
    )

    translation: Point2
    kind: Literal["stable", "pure", "arbitrary"] = "stable"
    f2_direction: Point2 | None = None

    @model_validator(mode="after")
    def _direction_for_arbitrary(self) -> "Adversary":
        if self.translation[0] == 0.0 and self.translation[1] == 0.0:
            raise ValueError("translation must be non-zero")
        if (self.kind == "arbitrary") != (self.f2_direction is not None):
            raise ValueError("f2_direction is required for kind 'arbitrary' and only allowed there")
        if self.f2_direction is not None and self.f2_direction == (0.0, 0.0):
            raise ValueError("f2_direction must be non-zero")
        return self


class Squeeze(Strict):
    """The pre-grasp (§4.3): F1, F2 translate along the `stable` (3.14) or `pure` squeeze of their first
    contacts by `depth` (m, the norm of (δ1, δ2)), or by the `given` translations F1, F2 (m)."""

    model_config = ConfigDict(
        json_schema_extra={
            "anyOf": [
                {
                    "required": ["kind", "F1", "F2"],
                    "properties": {
                        "kind": {"const": "given"},
                        "F1": {"type": "array"},
                        "F2": {"type": "array"},
                        **_absent_or_null("depth"),
                    },
                    "anyOf": [{"properties": {"F1": _non_zero(2)}}, {"properties": {"F2": _non_zero(2)}}],
                },
                {
                    "required": ["kind", "depth"],
                    "properties": {"kind": {"enum": ["stable", "pure"]}, "depth": {"type": "number"}, **_absent_or_null("F1", "F2")},
                },
            ]
        }
    )

    kind: Literal["stable", "pure", "given"]
    depth: PositiveLength | None = None
    F1: Point2 | None = None
    F2: Point2 | None = None

    @model_validator(mode="after")
    def _consistent(self) -> "Squeeze":
        if self.kind == "given":
            if self.F1 is None or self.F2 is None or self.depth is not None:
                raise ValueError("a 'given' squeeze takes the translations F1 and F2 (m) and no depth")
            if self.F1 == (0.0, 0.0) and self.F2 == (0.0, 0.0):
                raise ValueError("a 'given' squeeze needs a non-zero translation")
        elif self.depth is None or self.F1 is not None or self.F2 is not None:
            raise ValueError(f"a '{self.kind}' squeeze takes a depth (m) and no translations")
        return self


class SolverSettings(Strict):
    step_fraction: float = Field(default=0.02, gt=0.0, le=1.0, description="sampling step while nodes slide, per parameter range")
    max_events: int = Field(default=5000, ge=1)


class Scenario(Strict):
    model_config = ConfigDict(
        json_schema_extra={
            "allOf": [
                # an adversary needs fingers.A
                {
                    "anyOf": [
                        {"properties": _absent_or_null("adversary")},
                        {"properties": {"fingers": {"required": ["A"], "properties": {"A": {"type": "object"}}}}},
                    ]
                },
                # fixed contacts: no squeeze, no 'arbitrary' adversary; frictional: a squeeze, an adversary or both
                {
                    "anyOf": [
                        {
                            "required": ["analysis"],
                            "properties": {
                                "analysis": {"const": "fixed_contacts"},
                                **_absent_or_null("squeeze"),
                                "adversary": {"anyOf": [{"type": "null"}, {"properties": {"kind": {"enum": ["stable", "pure"]}}}]},
                            },
                        },
                        {
                            "properties": {"analysis": {"const": "frictional"}},
                            "anyOf": [
                                {"required": ["squeeze"], "properties": {"squeeze": {"type": "object"}}},
                                {"required": ["adversary"], "properties": {"adversary": {"type": "object"}}},
                            ],
                        },
                    ]
                },
            ]
        }
    )

    schema_: Literal[SCHEMA_VERSION] = Field(alias="schema")
    name: str = ""
    description: str = ""
    analysis: Literal["frictional", "fixed_contacts"] = "frictional"
    object: ObjectSpec
    material: Material
    fingers: Fingers
    squeeze: Squeeze | None = None
    adversary: Adversary | None = None
    solver: SolverSettings = SolverSettings()

    @model_validator(mode="after")
    def _consistent(self) -> "Scenario":
        if self.adversary is not None and self.fingers.A is None:
            raise ValueError("an adversary translation needs fingers.A")
        if self.analysis == "fixed_contacts":
            if self.squeeze is not None:
                raise ValueError("squeeze: fixed point contacts take no squeeze")
            if self.adversary is not None and self.adversary.kind == "arbitrary":
                raise ValueError("adversary.kind: 'arbitrary' needs the frictional analysis")
        elif self.squeeze is None and self.adversary is None:
            raise ValueError("a frictional analysis needs a squeeze, an adversary or both")
        return self


# --------------------------------------------------------------------------- 3D pickup (thesis Chapter 5)
Point3 = tuple[float, float, float]
Length3 = tuple[PositiveLength, PositiveLength, PositiveLength]


class SphereSolid(Strict):
    """A ball meshed with `resolution` surface vertices (328: the thesis' §5.5 mesh size)."""

    shape: Literal["sphere"]
    radius: PositiveLength
    resolution: int = Field(default=328, ge=12)
    center: Point3 = (0.0, 0.0, 0.0)


class BoxSolid(Strict):
    shape: Literal["box"]
    size: Length3
    edge_length: PositiveLength
    center: Point3 = (0.0, 0.0, 0.0)


class EllipsoidSolid(Strict):
    shape: Literal["ellipsoid"]
    semi_axes: Length3
    edge_length: PositiveLength
    center: Point3 = (0.0, 0.0, 0.0)


class SurfaceSolid(Strict):
    """A watertight STL/OBJ/PLY/OFF surface file (path relative to the scenario file), tetrahedralised by Gmsh."""

    shape: Literal["surface"]
    path: str = Field(min_length=1)
    edge_length: PositiveLength | None = None
    scale: PositiveLength = 1.0


SolidSpec = Annotated[Union[SphereSolid, BoxSolid, EllipsoidSolid, SurfaceSolid], Field(discriminator="shape")]


class SolidMaterial(Strict):
    E: float = Field(gt=0.0, description="Young's modulus, Pa")
    nu: float = Field(gt=-1.0, lt=0.5, description="Poisson's ratio")
    mass: PositiveLength = Field(description="mass, kg (uniform density)")


class Fingertip(Strict):
    """A fingertip's first contact: a surface `node` id or a `point` (placed by `PickupFingers.placement`)."""

    model_config = ConfigDict(json_schema_extra=ONE_PLACEMENT)

    node: int | None = Field(default=None, ge=0)
    point: Point3 | None = None

    @model_validator(mode="after")
    def _one_placement(self) -> "Fingertip":
        if (self.node is None) == (self.point is None):
            raise ValueError("give exactly one of 'node' or 'point'")
        return self


class PickupFingers(Strict):
    F1: Fingertip
    F2: Fingertip
    tip_radius: PositiveLength = Field(description="radius of both hemispherical tips, m")
    mu: float = Field(gt=0.0, description="μ_F, object–fingertip")
    placement: Literal["surface", "node"] = Field(
        default="surface",
        description="where the tips first touch the rested solid: 'surface', at the surface point nearest to each "
        "finger's point or node (the same grasp on every mesh), or 'node', at the nearest surface node (the thesis' "
        "p_i, p_j: the grasp moves with the mesh by up to half a surface spacing)",
    )


class PickupPlan(Strict):
    """Algorithm 2's squeeze ρ(d̂₁, s·d̂₂) up to `max_depth` (m), the lift test threshold η, the lift height (m)."""

    model_config = ConfigDict(json_schema_extra=_extend_schema({"properties": {"d1": _non_zero(3), "d2": _non_zero(3)}}))

    d1: Point3
    d2: Point3
    s: float = Field(default=1.0, ge=0.0)
    max_depth: PositiveLength
    eta: float = Field(default=0.2, gt=0.0, le=1.0, description="area and count lift tests pass when the sliding fraction < eta")
    lift_criterion: Literal["trial", "area", "count"] = Field(
        default="trial",
        description="lift test: 'trial' (lifting from the configuration succeeds), 'area' (sliding fraction of the "
        "contact area < eta) or 'count' (the thesis' |P|/|C| < eta)",
    )
    lift_height: PositiveLength
    table_mu: float = Field(ge=0.0, description="μ_P, object–table")

    @model_validator(mode="after")
    def _directions(self) -> "PickupPlan":
        for name in ("d1", "d2"):
            if getattr(self, name) == (0.0, 0.0, 0.0):
                raise ValueError(f"{name} must be non-zero")
        return self


class PickupScenario(Strict):
    """Thesis Chapter 5: rest on the table, squeeze with lift tests, lift (Algorithm 2)."""

    schema_: Literal[SCHEMA_VERSION] = Field(alias="schema")
    name: str = ""
    description: str = ""
    analysis: Literal["pickup"]
    object: SolidSpec
    material: SolidMaterial
    fingers: PickupFingers
    pickup: PickupPlan
    solver: SolverSettings = SolverSettings()
    base_dir: str | None = Field(default=None, exclude=True, description="set by load_scenario: where relative paths start")


AnyScenario = Union[Scenario, PickupScenario]


def scenario_json_schema(ref_template: str = "#/$defs/{model}") -> tuple[dict, dict[str, dict]]:
    """The JSON Schema of a scenario document (a 2D ``Scenario`` or a 3D ``PickupScenario``, told apart by
    ``analysis``), cross-field rules included: ``(schema, definitions)``, the schema referring to the
    definitions through ``ref_template``. ``base_dir`` is left out (set by ``load_scenario``, not by documents)."""
    schema = TypeAdapter(AnyScenario).json_schema(ref_template=ref_template)
    definitions = schema.pop("$defs")
    definitions["PickupScenario"]["properties"].pop("base_dir", None)
    return schema, definitions


def parse_scenario(document: dict | str | bytes) -> AnyScenario:
    """Validate a scenario given as a dict or JSON text; raise ScenarioError naming the field."""
    try:
        if isinstance(document, (str, bytes)):
            document = json.loads(document)
        if isinstance(document, dict) and document.get("analysis") == "pickup":
            return PickupScenario.model_validate(document)
        return Scenario.model_validate(document)
    except json.JSONDecodeError as error:
        raise ScenarioError(f"scenario is not valid JSON: {error}") from None
    except UnicodeDecodeError as error:
        raise ScenarioError(f"scenario is not UTF-8/16/32 text: {error.reason} at byte {error.start}") from None
    except RecursionError:
        raise ScenarioError("scenario JSON is nested too deeply") from None
    except ValidationError as error:
        raise ScenarioError(describe_validation_error(error)) from None


def load_scenario(path: str | Path) -> AnyScenario:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ScenarioError(f"cannot read scenario {path}: {error.strerror}") from None
    scenario = parse_scenario(text)
    if isinstance(scenario, PickupScenario):
        return scenario.model_copy(update={"base_dir": str(path.resolve().parent)})
    return scenario


def describe_validation_error(error: ValidationError) -> str:
    """One line per problem: `fingers.F1.mu: Input should be greater than or equal to 0`."""
    lines = []
    for problem in error.errors():
        location = ".".join(str(part) for part in problem["loc"] if not str(part).startswith(("function-", "tagged-")))
        message = problem["msg"].removeprefix("Value error, ")
        lines.append(f"{location or 'scenario'}: {message}")
    return "; ".join(lines)
