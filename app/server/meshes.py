"""Mesh intake (STL, OBJ) from bytes with an explicit file type: sizes, face cap, finite values.

trimesh is handed a ``BytesIO`` and the whitelisted ``file_type`` only (no archives, no paths, no
URLs). A binary STL must be exactly 84 + 50·n bytes for its header's n, checked before parsing.
"""

from __future__ import annotations

import hashlib
import io
import logging
import struct
from dataclasses import dataclass
from typing import Literal

import numpy as np

log = logging.getLogger(__name__)

MeshFileType = Literal["stl", "obj"]
STL_HEADER_BYTES = 80
STL_FACE_BYTES = 50


class MeshError(ValueError):
    """The mesh file is malformed, too large or not finite; the message says which."""


@dataclass(frozen=True)
class ParsedMesh:
    file_type: MeshFileType
    sha256: str
    vertices: np.ndarray
    faces: np.ndarray

    @property
    def bounds_m(self) -> list[list[float]]:
        return [self.vertices.min(axis=0).tolist(), self.vertices.max(axis=0).tolist()]


def _check_stl(data: bytes, max_faces: int) -> None:
    if data[:5].lower() == b"solid" and b"facet" in data[:1024].lower():
        facets = data.lower().count(b"facet normal")
        if facets > max_faces:
            raise MeshError(f"mesh: {facets} faces exceed the limit of {max_faces}")
        return
    if len(data) < STL_HEADER_BYTES + 4:
        raise MeshError(f"mesh: binary STL of {len(data)} bytes is shorter than its 84-byte header")
    (declared,) = struct.unpack_from("<I", data, STL_HEADER_BYTES)
    if declared > max_faces:
        raise MeshError(f"mesh: binary STL declares {declared} faces, over the limit of {max_faces}")
    expected = STL_HEADER_BYTES + 4 + STL_FACE_BYTES * declared
    if len(data) != expected:
        raise MeshError(f"mesh: binary STL declares {declared} faces, so it must be {expected} bytes, not {len(data)}")


def parse_mesh(data: bytes, file_type: MeshFileType, max_faces: int) -> ParsedMesh:
    import trimesh

    if not data:
        raise MeshError("mesh: the file is empty")
    if file_type == "stl":
        _check_stl(data, max_faces)
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=file_type, force="mesh", process=False)
    except (ValueError, IndexError, KeyError, TypeError, OverflowError, struct.error, UnicodeDecodeError) as error:
        raise MeshError(f"mesh: cannot parse the {file_type.upper()} file: {error}") from None
    vertices = np.asarray(getattr(loaded, "vertices", np.empty((0, 3))), dtype=float)
    faces = np.asarray(getattr(loaded, "faces", np.empty((0, 3))), dtype=np.int64)
    if len(faces) == 0 or len(vertices) == 0:
        raise MeshError(f"mesh: the {file_type.upper()} file holds no triangles")
    if len(faces) > max_faces:
        raise MeshError(f"mesh: {len(faces)} faces exceed the limit of {max_faces}")
    if not np.isfinite(vertices).all():
        raise MeshError("mesh: vertex coordinates must be finite (found NaN or infinity)")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError("mesh: a face refers to a vertex that does not exist")
    return ParsedMesh(file_type, hashlib.sha256(data).hexdigest(), vertices, faces)
