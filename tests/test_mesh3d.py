import numpy as np
import pytest
import trimesh

from solver.mesh3d import (
    THESIS_SPHERE_RESOLUTION,
    Mesh3D,
    MeshQualityError,
    QualityBounds,
    box_mesh,
    check_quality,
    ellipsoid_mesh,
    mesh_from_surface,
    sphere_mesh,
)

BOUNDS = QualityBounds()


def surface_bytes(mesh, file_type):
    data = mesh.export(file_type=file_type)
    return data.encode() if isinstance(data, str) else data


def divergence_volume(mesh):
    """∮ x·n dA / 3 over the surface: equals the volume iff the surface is closed and outward."""
    corners = mesh.nodes[mesh.surface]
    return np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])).sum() / 6


def assert_quality(mesh):
    assert np.all(mesh.tet_volumes() > 0)
    assert mesh.radius_edge_ratios().max() <= BOUNDS.max_radius_edge_ratio
    assert mesh.dihedral_angles_deg().min() >= BOUNDS.min_dihedral_deg
    assert divergence_volume(mesh) == pytest.approx(mesh.volume, rel=1e-12)


@pytest.fixture(scope="module")
def thesis_sphere():
    return sphere_mesh(0.05, THESIS_SPHERE_RESOLUTION)


def test_sphere_of_the_thesis_size(thesis_sphere):
    mesh = thesis_sphere
    assert len(mesh.surface_nodes) == 328
    assert abs(mesh.n_nodes - 367) <= 0.1 * 367
    assert abs(len(mesh.tets) - 1144) <= 0.1 * 1144
    np.testing.assert_allclose(np.linalg.norm(mesh.nodes[mesh.surface_nodes], axis=1), 0.05, rtol=1e-12)
    interior = np.setdiff1d(np.arange(mesh.n_nodes), mesh.surface_nodes)
    assert np.all(np.linalg.norm(mesh.nodes[interior], axis=1) < 0.05)
    assert 0.97 < mesh.volume / (4 / 3 * np.pi * 0.05**3) < 1.0  # an inscribed polyhedron
    assert_quality(mesh)


@pytest.mark.parametrize(
    "make",
    [
        lambda: sphere_mesh(0.03, 400, center=(0.1, 0.0, -0.02), interior_coarsening=1.0),
        lambda: ellipsoid_mesh((0.06, 0.04, 0.03), 0.012),
        lambda: box_mesh((0.1, 0.05, 0.03), 0.011),
    ],
)
def test_generated_meshes_meet_the_quality_bounds(make):
    assert_quality(make())


def test_ellipsoid_surface_nodes_lie_on_the_ellipsoid():
    axes = np.array([0.06, 0.04, 0.03])
    mesh = ellipsoid_mesh(tuple(axes), 0.012, center=(0.01, 0.02, 0.03))
    on_surface = (mesh.nodes[mesh.surface_nodes] - [0.01, 0.02, 0.03]) / axes
    np.testing.assert_allclose(np.linalg.norm(on_surface, axis=1), 1.0, rtol=1e-12)
    assert mesh.center_of_mass() == pytest.approx([0.01, 0.02, 0.03], abs=1e-3)


def test_box_mesh_is_exact():
    mesh = box_mesh((0.1, 0.05, 0.03), 0.011)
    assert mesh.volume == pytest.approx(0.1 * 0.05 * 0.03, rel=1e-13)
    assert mesh.radius_edge_ratios().min() > 0.6
    np.testing.assert_allclose(mesh.center_of_mass(), 0.0, atol=1e-15)


@pytest.mark.parametrize(
    ("shape", "file_type", "volume_tolerance"),
    [
        (trimesh.creation.box((0.1, 0.06, 0.04)), "stl", 1e-6),  # STL stores float32
        (trimesh.creation.box((0.1, 0.06, 0.04)), "obj", 1e-12),
        # Curved inputs are re-triangulated: new vertices on the facets cut chords, losing about (h/R)²/8.
        (trimesh.creation.cylinder(0.03, 0.08, sections=32), "stl", 0.02),
        (trimesh.creation.icosphere(2, 0.05), "ply", 0.02),
    ],
)
def test_mesh_from_surface_files(shape, file_type, volume_tolerance):
    mesh = mesh_from_surface(surface_bytes(shape, file_type), file_type, edge_length=0.01)
    assert mesh.volume == pytest.approx(shape.volume, rel=volume_tolerance)
    assert_quality(mesh)


def test_mesh_from_surface_path_scale_and_inverted_input(tmp_path):
    shape = trimesh.creation.box((100.0, 60.0, 40.0))  # millimetres
    inverted = trimesh.Trimesh(shape.vertices, shape.faces[:, ::-1], process=False)
    path = tmp_path / "box.stl"
    path.write_bytes(surface_bytes(inverted, "stl"))
    mesh = mesh_from_surface(path, scale=1e-3, edge_length=0.015)
    assert mesh.volume == pytest.approx(0.1 * 0.06 * 0.04, rel=1e-6)
    assert_quality(mesh)


def self_intersecting_box():
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    vertices = box.vertices.copy()
    corner = int(np.argmax(vertices.sum(axis=1)))
    vertices[corner] *= -2.0  # pushed through the opposite corner
    return trimesh.Trimesh(vertices, box.faces, process=False)


def two_boxes():
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    return trimesh.util.concatenate([box, box.copy().apply_translation([1.0, 0.0, 0.0])])


def open_box():
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    return trimesh.Trimesh(box.vertices, box.faces[:-1], process=False)


@pytest.mark.parametrize(
    ("source", "file_type", "message"),
    [
        (b"", "stl", "empty"),
        (b"solid nothing\nendsolid nothing\n", "stl", "empty"),
        (bytes(range(256)) * 4, "stl", "empty|read"),
        (b"# nothing\n", "obj", "empty"),
        (surface_bytes(open_box(), "stl"), "stl", "not watertight"),
        (surface_bytes(self_intersecting_box(), "stl"), "stl", "self-intersecting"),
        (surface_bytes(two_boxes(), "stl"), "stl", "2 disconnected"),
        ("/nonexistent/shape.stl", None, "no such file"),
        (b"solid x", None, "required"),
    ],
)
def test_bad_surfaces_give_a_clear_error(source, file_type, message):
    with pytest.raises(ValueError, match=f"(source|file_type).*({message})"):
        mesh_from_surface(source, file_type, edge_length=0.02)


def test_quality_check_rejects_slivers():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.02]], dtype=float)  # nearly coplanar
    mesh = Mesh3D.from_tets(nodes, np.array([[0, 1, 2, 3]]))
    if mesh.tet_volumes()[0] < 0:
        mesh = Mesh3D.from_tets(nodes, np.array([[0, 2, 1, 3]]))
    with pytest.raises(MeshQualityError, match="mesh"):
        check_quality(mesh)


@pytest.fixture(scope="module")
def cube():
    return box_mesh((0.02, 0.02, 0.02), 0.01)


def test_mesh3d_validation(cube):
    nodes, tets, surface = cube.nodes, cube.tets, cube.surface
    with pytest.raises(ValueError, match="^tets: tetrahedron 3 is inverted"):
        flipped = tets.copy()
        flipped[3] = flipped[3][[0, 2, 1, 3]]
        Mesh3D(nodes, flipped, surface)
    with pytest.raises(ValueError, match="^tets: tetrahedron 0 repeats"):
        Mesh3D(nodes, np.vstack([[0, 0, 1, 2], tets]), surface)
    with pytest.raises(ValueError, match="^tets: tetrahedron 0 is degenerate"):
        flat = nodes.copy()
        a, b, c, d = tets[0]
        flat[d] = (flat[a] + flat[b] + flat[c]) / 3
        Mesh3D(flat, tets, surface)
    with pytest.raises(ValueError, match="^nodes: 1 unreferenced"):
        Mesh3D(np.vstack([nodes, [[1.0, 1.0, 1.0]]]), tets, surface)
    with pytest.raises(ValueError, match="^surface: not closed"):
        Mesh3D(nodes, tets, surface[1:])
    with pytest.raises(ValueError, match="^surface: edge .* same direction"):
        reversed_one = surface.copy()
        reversed_one[0] = reversed_one[0][::-1]
        Mesh3D(nodes, tets, reversed_one)
    with pytest.raises(ValueError, match="^surface: not the outward boundary"):
        Mesh3D(nodes, tets, surface[:, ::-1])
    with pytest.raises(ValueError, match="^tets: face .* more than two"):
        Mesh3D(nodes, np.vstack([tets, tets[:1]]), surface)
    with pytest.raises(ValueError, match="^nodes must have shape"):
        Mesh3D(nodes[:, :2], tets, surface)
    with pytest.raises(ValueError, match="^tets must hold integer"):
        Mesh3D(nodes, tets.astype(float), surface)
    with pytest.raises(ValueError, match="^tets: node ids"):
        Mesh3D(nodes, tets + 100, surface)


def test_mesh3d_is_immutable(cube):
    with pytest.raises(ValueError):
        cube.nodes[0, 0] = 1.0
    with pytest.raises(AttributeError):
        cube.nodes = cube.nodes


@pytest.mark.parametrize(
    ("call", "argument"),
    [
        (lambda: sphere_mesh(-1.0, 100), "radius"),
        (lambda: sphere_mesh(0.05, 5), "resolution"),
        (lambda: sphere_mesh(0.05, 100.5), "resolution"),
        (lambda: ellipsoid_mesh((0.05, 0.04, 0.0), 0.01), "semi_axes"),
        (lambda: ellipsoid_mesh((0.05, 0.04, 0.03), 0.05), "edge_length"),
        (lambda: box_mesh((0.05, 0.04, 0.03), float("nan")), "edge_length"),
        (lambda: box_mesh((0.05, 0.04, 0.03), 0.01, center=(0.0, 1.0)), "center"),
    ],
)
def test_bad_generator_arguments_are_named(call, argument):
    with pytest.raises(ValueError, match=argument):
        call()


_WRITE_AFTER_MESHING = """
import socket, sys, threading
from solver.mesh3d import sphere_mesh

def write_to_a_closed_peer():
    ours, theirs = socket.socketpair()
    theirs.close()
    try:
        ours.sendall(b"x" * 65536)
    except BrokenPipeError:
        return "BrokenPipeError"
    return "no error"

if sys.argv[1] == "thread":
    worker = threading.Thread(target=sphere_mesh, args=(0.02, 120))
    worker.start()
    worker.join()
else:
    sphere_mesh(0.02, 120)
print(write_to_a_closed_peer())
"""


@pytest.mark.parametrize("where", ["main", "thread"])
def test_meshing_keeps_a_closed_socket_an_exception_not_a_kill(where):
    """Gmsh resets SIGPIPE to 'terminate'; after meshing, a write to a closed peer must still raise."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _WRITE_AFTER_MESHING, where], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, f"exit {done.returncode}: {done.stderr[-500:]}"
    assert done.stdout.strip() == "BrokenPipeError"
