"""Field colouring: von Mises stress of homogeneous states equals the analytic one, nodal averages and tributary
areas conserve what they should, contact pressure is force over area with compression positive, and the
colour map, colour bar and GLB carry the colours the viewer means to show."""

import io
import json
import struct

import numpy as np
import pytest
import trimesh

from app.viewer.fields import (
    FIELDS,
    VIRIDIS_RGB,
    DrawnSurface,
    FieldModel,
    FieldValues,
    colormap_rgb,
    colour_bar_html,
    field_range,
    field_spec,
    nodal_average,
    srgb_to_linear,
    tick_labels,
    vertex_coloured_glb,
    von_mises_3d,
    von_mises_plane_stress,
)
from app.viewer.planar import planar_geometry
from app.viewer.solid import solid_geometry
from solver.fem import element_stresses, tetrahedral_stresses
from solver.mesh import polygon_mesh
from solver.mesh3d import box_mesh
from tests.support import cross2

E, NU, THICKNESS = 2.0e5, 0.3, 0.01
NO_VALUE = (205, 200, 185)
WIDTH, HEIGHT, SPACING = 0.1, 0.05, 0.01
BOX, CELL = (0.08, 0.06, 0.04), 0.02


@pytest.fixture(scope="module")
def sheet():
    return polygon_mesh(np.array([[0.0, 0.0], [WIDTH, 0.0], [WIDTH, HEIGHT], [0.0, HEIGHT]]), SPACING)


@pytest.fixture(scope="module")
def sheet_model(sheet):
    return FieldModel.planar(sheet.nodes, sheet.triangles, sheet.boundary, THICKNESS, E, NU)


@pytest.fixture(scope="module")
def box():
    return box_mesh(BOX, CELL)


@pytest.fixture(scope="module")
def box_model(box):
    return FieldModel.solid(box.nodes, box.tets, E, NU)


def no_contacts():
    return np.zeros(0, dtype=np.int64), np.zeros((0, 3))


# --------------------------------------------------------------------------- von Mises
def test_von_mises_of_uniaxial_plane_stress_is_the_applied_stress(sheet, sheet_model):
    sigma = 3.0e3
    u = np.column_stack([sigma / E * sheet.nodes[:, 0], -NU * sigma / E * sheet.nodes[:, 1]])
    np.testing.assert_allclose(sheet_model.von_mises_pa(u), sigma, rtol=1e-9)
    per_element = sheet_model.evaluate("von_mises", u, *no_contacts())
    nodal = sheet_model.evaluate("von_mises_nodal", u, *no_contacts())
    assert per_element.values.shape == (len(sheet.triangles),) and nodal.values.shape == (sheet.n_nodes,)
    np.testing.assert_allclose(per_element.values, sigma * 1e-3, rtol=1e-9)  # kPa
    np.testing.assert_allclose(nodal.values, sigma * 1e-3, rtol=1e-9)


def test_von_mises_of_uniaxial_stress_in_a_box_is_the_applied_stress(box, box_model):
    sigma = 3.0e3
    x, y, z = box.nodes.T
    u = np.column_stack([sigma / E * x, -NU * sigma / E * y, -NU * sigma / E * z])
    np.testing.assert_allclose(box_model.von_mises_pa(u), sigma, rtol=1e-9)


def test_von_mises_of_pure_shear_is_root_three_tau(sheet, sheet_model, box, box_model):
    gamma = 1e-3
    shear_modulus = E / (2 * (1 + NU))
    tau = shear_modulus * gamma
    x, y = sheet.nodes.T
    np.testing.assert_allclose(sheet_model.von_mises_pa(np.column_stack([0.5 * gamma * y, 0.5 * gamma * x])), np.sqrt(3) * tau, rtol=1e-9)
    x, y, z = box.nodes.T
    u = np.column_stack([0.5 * gamma * z, np.zeros_like(y), 0.5 * gamma * x])  # τxz only
    np.testing.assert_allclose(box_model.von_mises_pa(u), np.sqrt(3) * tau, rtol=1e-9)
    assert von_mises_plane_stress(np.array([[0.0, 0.0, 5.0]]))[0] == pytest.approx(5 * np.sqrt(3))
    assert von_mises_3d(np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 5.0]]))[0] == pytest.approx(5 * np.sqrt(3))


def test_stresses_are_the_solvers(sheet, sheet_model, box, box_model):
    rng = np.random.default_rng(7)
    u = 1e-4 * rng.standard_normal(sheet.nodes.shape)
    np.testing.assert_allclose(sheet_model.stresses_pa(u), element_stresses(sheet.nodes, sheet.triangles, u, E, NU), rtol=1e-12, atol=1e-9)
    u = 1e-4 * rng.standard_normal(box.nodes.shape)
    np.testing.assert_allclose(box_model.stresses_pa(u), tetrahedral_stresses(box.nodes, box.tets, u, E, NU), rtol=1e-12, atol=1e-9)


def test_von_mises_of_hydrostatic_stress_is_zero():
    assert von_mises_3d(np.array([[7.0, 7.0, 7.0, 0.0, 0.0, 0.0]]))[0] == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------- nodal averages
def test_nodal_average_keeps_a_constant_field(sheet, box_model):
    averaged = nodal_average(np.full(len(sheet.triangles), 4.2), sheet.triangles, sheet.triangle_areas(), sheet.n_nodes)
    np.testing.assert_allclose(averaged, 4.2, rtol=1e-14)
    averaged = nodal_average(np.full(len(box_model.elements), -1.5), box_model.elements, box_model.element_measures, box_model.n_nodes)
    np.testing.assert_allclose(averaged, -1.5, rtol=1e-14)


def test_nodal_average_weights_by_measure():
    # two triangles sharing the edge 1-2: areas 1 and 3, values 10 and 2; node 4 in no element
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [3.0, 2.0], [9.0, 9.0]])
    triangles = np.array([[0, 1, 2], [1, 3, 2]])
    areas = np.abs(0.5 * cross2(nodes[triangles[:, 1]] - nodes[triangles[:, 0]], nodes[triangles[:, 2]] - nodes[triangles[:, 0]]))
    np.testing.assert_allclose(areas, [1.0, 3.0])
    averaged = nodal_average(np.array([10.0, 2.0]), triangles, areas, 5)
    np.testing.assert_allclose(averaged[:4], [10.0, (1 * 10 + 3 * 2) / 4, (1 * 10 + 3 * 2) / 4, 2.0])
    assert np.isnan(averaged[4])


def test_nodal_average_of_a_linear_field_at_centroids_is_exact_inside_a_symmetric_mesh(box_model):
    # the Kuhn mesh's star of an interior node is centrally symmetric with equal volumes: centroid values average to the node's
    nodes, tets = box_model.nodes_m, box_model.elements
    gradient, offset = np.array([2.0, -3.0, 5.0]), 0.7
    averaged = nodal_average(nodes[tets].mean(axis=1) @ gradient + offset, tets, box_model.element_measures, len(nodes))
    interior = np.all(np.abs(nodes) < 0.5 * np.array(BOX) - 1e-9, axis=1)
    assert interior.sum() == 3 * 2 * 1
    np.testing.assert_allclose(averaged[interior], nodes[interior] @ gradient + offset, rtol=1e-12)


# --------------------------------------------------------------------------- tributary areas and contact
def test_tributary_areas_sum_to_the_surface(sheet, sheet_model, box, box_model):
    assert sheet_model.tributary_areas_m2.sum() == pytest.approx(2 * (WIDTH + HEIGHT) * THICKNESS, rel=1e-12)
    a, b, c = BOX
    assert box_model.tributary_areas_m2.sum() == pytest.approx(2 * (a * b + b * c + c * a), rel=1e-12)
    np.testing.assert_allclose(box_model.tributary_areas_m2, box.surface_vertex_areas(), rtol=1e-12)
    interior = np.setdiff1d(np.arange(sheet.n_nodes), sheet.boundary)
    assert np.all(sheet_model.tributary_areas_m2[interior] == 0)


def top_face_nodes(nodes, top, along):
    """Nodes on the face/edge coordinate `along` == top, away from its rim (every neighbour on that flat face)."""
    on_top = np.isclose(nodes[:, along], top)
    others = [k for k in range(nodes.shape[1]) if k != along]
    rim = np.zeros(len(nodes), dtype=bool)
    for k in others:
        rim |= np.isclose(np.abs(nodes[:, k] - 0.5 * (nodes[:, k].max() + nodes[:, k].min())), 0.5 * np.ptp(nodes[:, k]))
    return np.flatnonzero(on_top & ~rim)


@pytest.mark.parametrize("pressing", [True, False])
def test_uniform_force_on_a_flat_face_of_a_box_gives_force_over_area(box, box_model, pressing):
    patch = top_face_nodes(box.nodes, 0.5 * BOX[2], along=2)
    assert len(patch) == 3 * 2  # interior nodes of the 4 x 3 top face
    per_node = 0.8
    down = np.array([0.0, 0.0, -per_node if pressing else per_node])
    forces = np.tile(down, (len(patch), 1))
    u = np.zeros_like(box.nodes)
    normal_force = box_model.evaluate("contact_normal_force", u, patch, forces)
    pressure = box_model.evaluate("contact_pressure", u, patch, forces)
    sign = 1.0 if pressing else -1.0  # compression is positive
    np.testing.assert_allclose(normal_force.values[patch], sign * per_node, rtol=1e-12)
    np.testing.assert_allclose(pressure.values[patch], sign * per_node / CELL**2 * 1e-3, rtol=1e-12)  # 6 triangles of h²/2, a third each
    others = np.setdiff1d(np.arange(box.n_nodes), patch)
    assert np.all(np.isnan(normal_force.values[others])) and np.all(np.isnan(pressure.values[others]))


def test_uniform_force_on_a_straight_edge_of_a_sheet_gives_force_over_length_times_thickness(sheet, sheet_model):
    patch = top_face_nodes(sheet.nodes, HEIGHT, along=1)
    assert len(patch) == round(WIDTH / SPACING) - 1
    per_node = 0.05
    forces = np.tile([0.0, -per_node, 0.0], (len(patch), 1))  # pushing down into the sheet's top edge
    pressure = sheet_model.evaluate("contact_pressure", np.zeros_like(sheet.nodes), patch, forces)
    np.testing.assert_allclose(pressure.values[patch], per_node / (SPACING * THICKNESS) * 1e-3, rtol=1e-9)
    np.testing.assert_allclose(sheet_model.outward_normals[patch], np.tile([0.0, 1.0, 0.0], (len(patch), 1)), atol=1e-12)


def test_contact_forces_at_one_node_add_and_given_normals_are_used(box, box_model):
    node = int(top_face_nodes(box.nodes, 0.5 * BOX[2], along=2)[0])
    forces = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -2.0]])
    values = box_model.evaluate("contact_normal_force", np.zeros_like(box.nodes), [node, node], forces).values
    assert values[node] == pytest.approx(3.0)
    sideways = box_model.evaluate("contact_normal_force", np.zeros_like(box.nodes), [node], forces[:1], np.array([[1.0, 0.0, 0.0]]))
    assert sideways.values[node] == pytest.approx(0.0, abs=1e-15)


def test_fields_without_contacts_or_value_are_all_nan(sheet_model):
    u = np.zeros_like(sheet_model.nodes_m)
    for key in ("none", "contact_normal_force", "contact_pressure"):
        assert np.all(np.isnan(sheet_model.evaluate(key, u, *no_contacts()).values))


def test_displacement_is_shown_in_millimetres(box, box_model):
    u = np.tile([0.003, 0.0, -0.004], (box.n_nodes, 1))
    field = box_model.evaluate("displacement", u, *no_contacts())
    assert field.spec.unit == "mm"
    np.testing.assert_allclose(field.values, 5.0, rtol=1e-12)


def test_fields_are_listed_with_their_units():
    assert [spec.key for spec in FIELDS] == [
        "none",
        "displacement",
        "von_mises",
        "von_mises_nodal",
        "contact_normal_force",
        "contact_pressure",
    ]
    assert field_spec("von_mises").location == "element" and field_spec("contact_pressure").unit == "kPa"
    with pytest.raises(ValueError, match="unknown field 'stress'"):
        field_spec("stress")


# --------------------------------------------------------------------------- onto the drawn surface
@pytest.mark.parametrize("dimension", [2, 3])
def test_each_drawn_face_shows_its_elements_value(sheet, box, dimension):
    if dimension == 2:
        geometry = planar_geometry(sheet.nodes, sheet.triangles, sheet.boundary, THICKNESS)
        elements = sheet.triangles
    else:
        geometry = solid_geometry(box.nodes, box.tets)
        elements = box.tets
    surface = DrawnSurface.of(geometry.vertex_node, geometry.faces, elements)
    face_nodes = geometry.vertex_node[geometry.faces]
    for face, element in zip(face_nodes, surface.face_element):
        assert set(face) <= set(elements[element])
    spec = field_spec("von_mises")
    values = np.arange(len(elements), dtype=float)
    layout = surface.layout(FieldValues(spec, values))
    assert len(layout.vertex_index) == 3 * len(geometry.faces)
    np.testing.assert_array_equal(layout.values[layout.faces], np.repeat(values[surface.face_element][:, None], 3, axis=1))
    np.testing.assert_array_equal(layout.vertex_index[layout.faces], geometry.faces)

    nodal = FieldValues(field_spec("displacement"), np.arange(len(geometry.marker_nodes_m), dtype=float))
    layout = surface.layout(nodal)
    np.testing.assert_array_equal(layout.faces, geometry.faces)
    np.testing.assert_array_equal(layout.values, geometry.vertex_node)


def test_a_face_on_no_element_is_refused():
    with pytest.raises(ValueError, match="face 0 lies on no element"):
        DrawnSurface.of(np.arange(4), np.array([[0, 1, 3]]), np.array([[0, 1, 2]]))


# --------------------------------------------------------------------------- colour map and bar
def cie_lightness(rgb):
    """CIE L* of uint8 sRGB colours (k, 3)."""
    luminance = srgb_to_linear(rgb) @ np.array([0.2126, 0.7152, 0.0722])
    return np.where(luminance > (6 / 29) ** 3, 116 * np.cbrt(luminance) - 16, 903.3 * luminance)


def test_colour_map_is_viridis_from_dark_to_light():
    colours = colormap_rgb(np.linspace(-2.0, 6.0, 33), -2.0, 6.0, no_value_rgb=NO_VALUE)
    assert colours.dtype == np.uint8 and colours.shape == (33, 3)
    assert tuple(colours[0]) == (68, 1, 84) and tuple(colours[-1]) == (253, 231, 37)  # viridis(0), viridis(1)
    assert np.all(np.diff(cie_lightness(colours)) > 0)


def test_colour_map_clamps_and_shows_nan_as_no_value():
    colours = colormap_rgb(np.array([-5.0, 0.0, np.nan, 1.0, 9.0, np.inf, -np.inf]), 0.0, 1.0, no_value_rgb=NO_VALUE)
    low, high = (68, 1, 84), (253, 231, 37)
    assert [tuple(c) for c in colours] == [low, low, NO_VALUE, high, high, high, low]
    with pytest.raises(ValueError, match="must exceed low"):
        colormap_rgb(np.zeros(2), 1.0, 1.0, no_value_rgb=NO_VALUE)


def test_field_range_ignores_nan_and_is_never_empty():
    assert field_range(np.array([np.nan, 2.0, -1.0, np.inf])) == (-1.0, 2.0)
    assert field_range(np.array([4.0, 4.0, np.nan])) == (2.0, 6.0)
    assert field_range(np.zeros(3)) == (0.0, 1.0)
    assert field_range(np.full(3, np.nan)) == (0.0, 1.0)


def test_tick_labels_use_the_decimals_the_step_needs():
    assert tick_labels(0.0, 1.0, 5) == ["0.00", "0.25", "0.50", "0.75", "1.00"]
    assert tick_labels(-1.0, 1.0, 5) == ["-1.0", "-0.5", "0.0", "0.5", "1.0"]
    assert tick_labels(0.0, 2000.0, 3) == ["0", "1000", "2000"]
    assert tick_labels(0.123, 0.987, 5) == ["0.12", "0.34", "0.55", "0.77", "0.99"]


def test_colour_bar_shows_label_unit_ticks_and_the_same_colours():
    bar = colour_bar_html(0.0, 12.0, "von Mises <nodal>", "kPa", ticks=4)
    assert "von Mises &lt;nodal&gt; (kPa)" in bar
    assert all(f">{tick}</span>" in bar for tick in ("0", "4", "8", "12"))
    assert "rgb(68, 1, 84) 0.0%" in bar and "rgb(253, 231, 37) 100.0%" in bar
    assert bar.count("rgb(") == len(VIRIDIS_RGB)


# --------------------------------------------------------------------------- GLB
def glb_parts(glb):
    """(document, binary chunk) of a GLB."""
    magic, version, total = struct.unpack("<4sII", glb[:12])
    assert (magic, version, total) == (b"glTF", 2, len(glb))
    length, kind = struct.unpack("<I4s", glb[12:20])
    assert kind == b"JSON" and length % 4 == 0
    document = json.loads(glb[20 : 20 + length])
    binary_length, binary_kind = struct.unpack("<I4s", glb[20 + length : 28 + length])
    assert binary_kind == b"BIN\x00"
    return document, glb[28 + length : 28 + length + binary_length]


def glb_attribute(glb, name):
    document, binary = glb_parts(glb)
    accessor = document["accessors"][document["meshes"][0]["primitives"][0]["attributes"][name]]
    view = document["bufferViews"][accessor["bufferView"]]
    assert accessor["componentType"] == 5126
    data = np.frombuffer(binary, dtype="<f4", count=3 * accessor["count"], offset=view["byteOffset"])
    return data.reshape(-1, 3)


def test_glb_carries_the_surface_and_its_colours_linearised(box):
    geometry = solid_geometry(box.nodes, box.tets)
    vertices = geometry.rest_vertices_m
    rgb = colormap_rgb(vertices[:, 2], vertices[:, 2].min(), vertices[:, 2].max(), no_value_rgb=NO_VALUE)
    glb = vertex_coloured_glb(vertices, geometry.faces, rgb)
    loaded = trimesh.load(io.BytesIO(glb), file_type="glb", process=False, force="mesh")
    np.testing.assert_allclose(loaded.vertices, vertices, atol=1e-7)
    np.testing.assert_array_equal(loaded.faces, geometry.faces)
    linear = glb_attribute(glb, "COLOR_0")
    srgb = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    np.testing.assert_allclose(255 * srgb, rgb, atol=1e-3)
    normals = glb_attribute(glb, "NORMAL")
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    assert np.all(np.einsum("ij,ij->i", normals, geometry.outward[geometry.vertex_node]) > 0.5)  # outwards
    material = glb_parts(glb)[0]["materials"][0]["pbrMetallicRoughness"]
    assert material["metallicFactor"] == 0.0 and material["roughnessFactor"] == 1.0
