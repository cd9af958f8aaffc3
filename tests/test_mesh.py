import numpy as np
import pytest

from solver.mesh import Mesh2D, ellipse_mesh, polygon_mesh, polygon_signed_area


@pytest.mark.parametrize("edge_length", [0.01, 0.004])
def test_ellipse_mesh_quality_area_and_spacing(edge_length):
    mesh = ellipse_mesh((0.05, 0.03), edge_length)
    assert mesh.min_angles_deg().min() >= 20.0
    assert np.all(mesh.triangle_areas() > 0)
    # The polygon inscribed in the ellipse loses area O(h²): compare with π a b.
    assert mesh.triangle_areas().sum() == pytest.approx(np.pi * 0.05 * 0.03, rel=0.02)
    assert polygon_signed_area(mesh.nodes[mesh.boundary]) > 0  # boundary loop counter-clockwise
    assert mesh.boundary_edge_lengths().max() <= 1.05 * edge_length
    corners = mesh.nodes[mesh.triangles]
    edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2)
    assert 0.6 * edge_length < edges.mean() < 1.2 * edge_length
    radii = (mesh.nodes[mesh.boundary] / (0.05, 0.03)) ** 2
    np.testing.assert_allclose(radii.sum(axis=1), 1.0, atol=1e-9)  # boundary nodes lie on the ellipse


def test_refinement_multiplies_node_count():
    coarse = ellipse_mesh((0.05, 0.05), 0.004).n_nodes
    fine = ellipse_mesh((0.05, 0.05), 0.002).n_nodes
    assert 3.0 < fine / coarse < 5.0


def test_nonconvex_clockwise_polygon_meshes_exactly():
    vertices = np.array([(0, 0), (0, 0.07), (0.03, 0.07), (0.03, 0.03), (0.08, 0.03), (0.08, 0)])  # clockwise
    mesh = polygon_mesh(vertices, 0.005)
    assert mesh.min_angles_deg().min() >= 20.0
    assert mesh.triangle_areas().sum() == pytest.approx(0.03 * 0.07 + 0.05 * 0.03, rel=1e-12)
    for corner in vertices:  # every polygon corner is a mesh node
        assert np.min(np.linalg.norm(mesh.nodes - corner, axis=1)) < 1e-12


def test_self_intersecting_polygon_is_rejected():
    bowtie = [(0, 0), (2, 0), (2, 2), (1, -1), (0, 2)]
    with pytest.raises(ValueError, match="self-intersecting"):
        polygon_mesh(bowtie, 0.1)


def test_corner_sharper_than_the_angle_bound_is_rejected():
    with pytest.raises(ValueError, match="sharper"):
        polygon_mesh([(0, 0), (1, 0), (1, 0.2)], 0.1)


@pytest.mark.parametrize("bad", [float("nan"), 0.0, -1.0, float("inf")])
def test_bad_edge_length_is_rejected(bad):
    with pytest.raises(ValueError, match="edge_length"):
        polygon_mesh([(0, 0), (1, 0), (0, 1)], bad)


def square():
    nodes = np.array([(0, 0), (1, 0), (1, 1), (0, 1), (0.5, 0.5)], float)
    triangles = np.array([(0, 1, 4), (1, 2, 4), (2, 3, 4), (3, 0, 4)])
    return nodes, triangles, np.array([0, 1, 2, 3])


def test_valid_mesh_is_accepted_and_read_only():
    mesh = Mesh2D(*square())
    assert mesh.n_nodes == 5
    with pytest.raises(ValueError):
        mesh.nodes[0, 0] = 3.0


def test_inverted_triangle_is_rejected():
    nodes, triangles, boundary = square()
    triangles[1] = triangles[1][[0, 2, 1]]
    with pytest.raises(ValueError, match="inverted"):
        Mesh2D(nodes, triangles, boundary)


def test_degenerate_triangle_is_rejected():
    nodes, triangles, boundary = square()
    nodes[4] = (0.5, 0.0)  # centre moved onto the bottom edge: triangle (0, 1, 4) has zero area
    with pytest.raises(ValueError, match="degenerate|inverted"):
        Mesh2D(nodes, triangles, boundary)


def test_repeated_node_in_triangle_is_rejected():
    nodes, triangles, boundary = square()
    triangles[0] = (0, 0, 4)
    with pytest.raises(ValueError, match="degenerate"):
        Mesh2D(nodes, triangles, boundary)


def test_unreferenced_node_is_rejected():
    nodes, triangles, boundary = square()
    with pytest.raises(ValueError, match="unreferenced"):
        Mesh2D(np.vstack([nodes, [(2.0, 2.0)]]), triangles, boundary)


def test_wrong_boundary_loop_is_rejected():
    nodes, triangles, _ = square()
    with pytest.raises(ValueError, match="boundary"):
        Mesh2D(nodes, triangles, np.array([0, 3, 2, 1]))  # clockwise
