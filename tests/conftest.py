import numpy as np
import pytest

from solver.fem import plane_stress_stiffness
from solver.mesh import ellipse_mesh, polygon_mesh
from solver.reduced import ContactReduction

from tests.support import FOAM


@pytest.fixture(scope="session")
def ellipse():
    return ellipse_mesh((0.06, 0.05), 0.008)


@pytest.fixture(scope="session")
def lshape():
    vertices = [(0, 0), (0.08, 0), (0.08, 0.03), (0.03, 0.03), (0.03, 0.07), (0, 0.07)]
    return polygon_mesh(np.array(vertices) - (0.03, 0.03), 0.007)


@pytest.fixture(scope="session", params=["ellipse", "lshape"])
def mesh(request):
    return request.getfixturevalue(request.param)


@pytest.fixture(scope="session")
def stiffness(mesh):
    return plane_stress_stiffness(mesh.nodes, mesh.triangles, **FOAM)


@pytest.fixture(scope="session")
def sparse(mesh, stiffness):
    return ContactReduction(stiffness, mesh.nodes, method="sparse")


@pytest.fixture(scope="session")
def spectral(mesh, stiffness):
    return ContactReduction(stiffness, mesh.nodes, method="spectral")


@pytest.fixture(scope="session")
def ellipse_sparse(ellipse):
    K = plane_stress_stiffness(ellipse.nodes, ellipse.triangles, **FOAM)
    return ContactReduction(K, ellipse.nodes)


@pytest.fixture(scope="session")
def ellipse_spectral(ellipse):
    K = plane_stress_stiffness(ellipse.nodes, ellipse.triangles, **FOAM)
    return ContactReduction(K, ellipse.nodes, method="spectral")
