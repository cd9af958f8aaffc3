import numpy as np
import pytest

from app.viewer.picking import nearest_node, ray_surface_hit
from app.viewer.planar import planar_geometry
from solver.mesh import ellipse_mesh


@pytest.fixture(scope="module")
def sheet():
    mesh = ellipse_mesh((0.05, 0.03), 0.005)
    return mesh, planar_geometry(mesh.nodes, mesh.triangles, mesh.boundary, 0.01)


def test_ray_from_above_hits_the_top_face_first(sheet):
    _, geometry = sheet
    hit = ray_surface_hit(np.array([0.01, 0.005, 0.5]), np.array([0.0, 0.0, -2.0]), geometry.rest_vertices_m, geometry.faces)
    np.testing.assert_allclose(hit, [0.01, 0.005, 0.01], atol=1e-9)


def test_oblique_ray_hits_the_side_wall(sheet):
    _, geometry = sheet
    hit = ray_surface_hit(np.array([0.2, 0.0, 0.005]), np.array([-1.0, 0.0, 0.0]), geometry.rest_vertices_m, geometry.faces)
    assert hit is not None and hit[0] == pytest.approx(0.05, abs=2e-4) and hit[2] == pytest.approx(0.005)


def test_ray_pointing_away_or_beside_misses(sheet):
    _, geometry = sheet
    assert ray_surface_hit(np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, 1.0]), geometry.rest_vertices_m, geometry.faces) is None
    assert ray_surface_hit(np.array([0.2, 0.2, 0.5]), np.array([0.0, 0.0, -1.0]), geometry.rest_vertices_m, geometry.faces) is None


def test_click_near_a_boundary_node_snaps_to_it(sheet):
    mesh, geometry = sheet
    node = int(mesh.boundary[5])
    inside = geometry.marker_nodes_m[node] - 0.1 * np.array([*mesh.nodes[node], 0.0]) * 0.05
    origin = np.array([0.02, -0.15, 0.2])
    hit = ray_surface_hit(origin, inside - origin, geometry.rest_vertices_m, geometry.faces)
    np.testing.assert_allclose(hit, inside, atol=1e-7)
    assert nearest_node(hit, geometry.pickable_nodes, geometry.marker_nodes_m) == node
