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
    translation: Point2
    kind: Literal["stable", "pure"] = "stable"


class Scenario(Strict):
    schema_: Literal[1] = Field(alias="schema")
    name: str = ""
    description: str = ""
    analysis: Literal["fixed_contacts"] = "fixed_contacts"
    object: ObjectSpec
    material: Material
    fingers: Fingers
    adversary: Adversary | None = None

    @model_validator(mode="after")
    def _adversary_needs_finger(self) -> "Scenario":
        if self.adversary is not None and self.fingers.A is None:
            raise ValueError("an adversary translation needs fingers.A")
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
        lines.append(f"{location or 'scenario'}: {problem['msg']}")
    return "; ".join(lines)
