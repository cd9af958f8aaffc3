"""schemathesis hooks for the console's API (loaded by tests/server/schemathesis.toml).

The mesh upload takes its file as ``model/stl`` or ``model/obj``. No JSON Schema can say which bytes
parse as a mesh, so schemathesis would send random bytes as a "valid" upload and then report the
422 as a valid request rejected; it has sample files for images, not meshes. These strategies give it
real, small mesh files (binary and ASCII STL, OBJ), as ``register_media_type`` is meant for. The
server's refusals of malformed files are covered by tests/server/test_contract.py and the parser
fuzzers (test_fuzz_parsers.py).
"""

from __future__ import annotations

import struct

import schemathesis
from hypothesis import strategies as st

# float32-exact, finite coordinates (metres), so binary and ASCII files hold the same values
coordinate = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False, allow_infinity=False, width=32)
point = st.tuples(coordinate, coordinate, coordinate)
MAX_FACES = 24


@st.composite
def binary_stl(draw: st.DrawFn) -> bytes:
    faces = draw(st.lists(st.tuples(point, point, point), min_size=1, max_size=MAX_FACES))
    header = draw(st.binary(min_size=80, max_size=80).filter(lambda h: not h[:5].lower().startswith(b"solid")))
    body = b"".join(struct.pack("<12fH", 0.0, 0.0, 0.0, *a, *b, *c, 0) for a, b, c in faces)
    return header + struct.pack("<I", len(faces)) + body


@st.composite
def ascii_stl(draw: st.DrawFn) -> bytes:
    faces = draw(st.lists(st.tuples(point, point, point), min_size=1, max_size=MAX_FACES))
    lines = ["solid fuzz"]
    for triangle in faces:
        lines += ["facet normal 0 0 0", "outer loop", *(f"vertex {x:.9g} {y:.9g} {z:.9g}" for x, y, z in triangle), "endloop", "endfacet"]
    return ("\n".join([*lines, "endsolid fuzz"]) + "\n").encode()


@st.composite
def obj_file(draw: st.DrawFn) -> bytes:
    vertices = draw(st.lists(point, min_size=3, max_size=3 * MAX_FACES))
    index = st.integers(min_value=1, max_value=len(vertices))
    faces = draw(st.lists(st.lists(index, min_size=3, max_size=3, unique=True), min_size=1, max_size=MAX_FACES))
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices] + [f"f {a} {b} {c}" for a, b, c in faces]
    return ("\n".join(lines) + "\n").encode()


schemathesis.openapi.media_type("model/stl", st.one_of(binary_stl(), ascii_stl()))
schemathesis.openapi.media_type("model/obj", obj_file())
