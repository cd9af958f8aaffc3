"""Scenario documents (JSON, `"schema": 1`): the boundary between users and the solver.

Strict pydantic models: unknown keys and non-finite numbers are refused with the field named.
Lengths in metres, E in pascals, angles in degrees.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

SCHEMA_VERSION = 1

PositiveLength = Annotated[float, Field(gt=0.0)]
Point2 = tuple[float, float]


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names the offending field."""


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
    schema_: Literal[1] = Field(alias="schema")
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


def parse_scenario(document: dict | str | bytes) -> Scenario:
    """Validate a scenario given as a dict or JSON text; raise ScenarioError naming the field."""
    try:
        if isinstance(document, (str, bytes)):
            document = json.loads(document)
        return Scenario.model_validate(document)
    except json.JSONDecodeError as error:
        raise ScenarioError(f"scenario is not valid JSON: {error}") from None
    except ValidationError as error:
        raise ScenarioError(describe_validation_error(error)) from None


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ScenarioError(f"cannot read scenario {path}: {error.strerror}") from None
    return parse_scenario(text)


def describe_validation_error(error: ValidationError) -> str:
    """One line per problem: `fingers.F1.mu: Input should be greater than or equal to 0`."""
    lines = []
    for problem in error.errors():
        location = ".".join(str(part) for part in problem["loc"] if not str(part).startswith(("function-", "tagged-")))
        message = problem["msg"].removeprefix("Value error, ")
        lines.append(f"{location or 'scenario'}: {message}")
    return "; ".join(lines)
