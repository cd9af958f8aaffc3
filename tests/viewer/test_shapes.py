"""Drawn surfaces are closed and wound outwards: volume by the divergence theorem equals the solid's."""

import numpy as np
import pytest

from app.viewer.planar import planar_geometry
from app.viewer.shapes import (
    extrude_planar_mesh,
    half_disc_prism,
    rotation_about_z_wxyz,
    table_slab,
    tetrahedra_surface,
    vertex_normals,
)
from app.viewer.solid import hemisphere_tip, solid_geometry
from solver.mesh import ellipse_mesh
from solver.mesh3d import sphere_mesh
from tests.support import cross2
from tests.viewer.synthetic import box_tetrahedra


def enclosed_volume(vertices, faces):
    """Signed volume (m³) of a closed triangle surface: positive when wound outwards."""
    a, b, c = (np.asarray(vertices, dtype=float)[faces[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def assert_closed(faces):
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2), "every edge must be shared by exactly two faces"


@pytest.mark.parametrize("flip", [False, True])
def test_extruded_sheet_is_a_closed_outward_prism(flip):
    mesh = ellipse_mesh((0.05, 0.03), 0.006)
    triangles = mesh.triangles[:, ::-1] if flip else mesh.triangles
    boundary = mesh.boundary[::-1] if flip else mesh.boundary
    vertices, faces = extrude_planar_mesh(mesh.nodes, triangles, boundary, 0.01)
    assert_closed(faces)
    polygon_area = 0.5 * abs(cross2(mesh.nodes[mesh.boundary], np.roll(mesh.nodes[mesh.boundary], -1, axis=0)).sum())
    assert enclosed_volume(vertices, faces) == pytest.approx(polygon_area * 0.01, rel=1e-5)
    np.testing.assert_allclose(vertices[mesh.n_nodes + 7], [*mesh.nodes[7], 0.01], atol=1e-7)


def test_half_disc_tip_volume_and_contact_side():
    vertices, faces = half_disc_prism(0.02, 0.01, segments=64)
    assert_closed(faces)
    assert enclosed_volume(vertices, faces) == pytest.approx(0.5 * np.pi * 0.02**2 * 0.01, rel=2e-3)
    assert vertices[:, 0].min() == pytest.approx(0.0, abs=1e-9) and vertices[:, 0].max() == pytest.approx(0.02)


def test_tetrahedra_surface_of_a_cube():
    nodes, tets = box_tetrahedra(3, size_m=0.1)
    faces = tetrahedra_surface(tets, nodes)
    assert len(faces) == 6 * 9 * 2
    assert_closed(faces)
    assert enclosed_volume(nodes, faces) == pytest.approx(1e-3, rel=1e-9)


def test_solid_geometry_maps_surface_vertices_to_nodes_and_keeps_cube_edges():
    nodes, tets = box_tetrahedra(4, size_m=0.1)
    geometry = solid_geometry(nodes, tets)
    assert len(geometry.rest_vertices_m) == (5**3 - 3**3)
    np.testing.assert_allclose(geometry.rest_vertices_m, nodes[geometry.vertex_node], atol=1e-7)
    assert enclosed_volume(geometry.rest_vertices_m, geometry.faces) == pytest.approx(1e-3, rel=1e-6)
    assert len(geometry.edge_nodes) == 12 * 4, "the 12 cube edges, 4 segments each, and no diagonals"
    shift = np.zeros_like(nodes)
    shift[:, 2] = 0.01
    np.testing.assert_allclose(geometry.surface_vertices_m(shift)[:, 2], geometry.rest_vertices_m[:, 2] + 0.01, atol=1e-7)


def test_hemisphere_tip_is_closed_below_its_cap():
    tip = hemisphere_tip(0.02, rings=24, segments=64)
    assert_closed(tip.faces)
    assert enclosed_volume(tip.vertices_m, tip.faces) == pytest.approx(2 / 3 * np.pi * 0.02**3, rel=5e-3)
    assert tip.vertices_m[:, 2].max() == pytest.approx(0.0, abs=1e-9)


def test_planar_geometry_markers_on_top_face_and_boundary_edges():
    mesh = ellipse_mesh((0.05, 0.03), 0.006)
    geometry = planar_geometry(mesh.nodes, mesh.triangles, mesh.boundary, 0.01)
    np.testing.assert_allclose(geometry.marker_nodes_m[:, 2], 0.01)
    np.testing.assert_array_equal(geometry.edge_nodes[:, 0], mesh.boundary)
    np.testing.assert_array_equal(geometry.edge_nodes[:, 1], np.roll(mesh.boundary, -1))


def test_rotation_about_z_turns_x_into_the_direction():
    w, x, y, z = rotation_about_z_wxyz(np.pi / 2)
    rotated_x = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
    np.testing.assert_allclose(rotated_x, [0.0, 1.0, 0.0], atol=1e-12)


def test_vertex_normals_of_a_sphere_point_outwards_along_the_radius():
    mesh = sphere_mesh(0.05, 150)
    faces = tetrahedra_surface(mesh.tets, mesh.nodes)
    normals = vertex_normals(faces, mesh.nodes)
    surface = np.unique(faces)
    radial = mesh.nodes[surface] / np.linalg.norm(mesh.nodes[surface], axis=1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(normals[surface], axis=1), 1.0)
    assert np.einsum("ij,ij->i", normals[surface], radial).min() > 0.98
    inside = np.setdiff1d(np.arange(mesh.n_nodes), surface)
    assert len(inside) > 0 and not normals[inside].any(), "nodes on no face get no direction"


def test_table_slab_is_a_closed_outward_box_whose_top_is_the_table_height():
    object_vertices = np.array([[0.01, 0.02, -0.05], [0.11, 0.12, 0.05]])
    vertices, faces = table_slab(object_vertices, -0.05, 0.3)
    assert_closed(faces)
    assert enclosed_volume(vertices, faces) == pytest.approx(0.3 * 0.3 * 0.0006, rel=1e-4)
    assert vertices[:, 2].max() == pytest.approx(-0.05, abs=1e-7)
    np.testing.assert_allclose(0.5 * (vertices.min(axis=0) + vertices.max(axis=0))[:2], [0.06, 0.07], atol=1e-7)
