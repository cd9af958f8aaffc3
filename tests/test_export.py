"""`softgrasp export` (app.export): a result written with its store exports to ParaView as an XDMF time series
or a PVD collection of VTU files; read back with meshio, every frame's displacement, the forces on the
contact nodes and the stick/slip modes are the store's, at a 2D and a 3D example (the coarse scenarios of
tests/test_store.py).
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from xml.etree import ElementTree

import meshio
import numpy as np
import pytest

from app.cli import main
from app.export import CONTACT_MODES, frames_folder, heavy_data_path
from app.store import open_store, store_path, write_result
from tests.test_store import V1_FIXTURES, solved_frictional, solved_pickup

CELLS = {"frictional": "triangle", "pickup": "tetra"}


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> dict:
    """analysis → the summary path of its coarse example's result, written with its store."""
    folder = tmp_path_factory.mktemp("results")
    paths = {}
    for analysis, solve in (("frictional", solved_frictional), ("pickup", solved_pickup)):
        paths[analysis] = folder / f"{analysis}.json"
        write_result(solve()[0], paths[analysis])
    return paths


def run_cli(*arguments: str | Path) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(argument) for argument in arguments])
    return code, out.getvalue(), err.getvalue()


def exported(results, analysis: str, export_format: str, target: Path) -> None:
    code, out, err = run_cli("export", results[analysis], "--format", export_format, "-o", target)
    assert code == 0 and err == "", err
    with open_store(results[analysis]) as store:
        assert out.startswith(f"{store.n_frames} frames of {results[analysis]} exported to {target}")


def xdmf_frames(path: Path) -> tuple[np.ndarray, list, list[tuple[float, dict]]]:
    with meshio.xdmf.TimeSeriesReader(path) as reader:
        points, cells = reader.read_points_cells()
        return points, cells, [reader.read_data(k)[:2] for k in range(reader.num_steps)]


def pvd_frames(path: Path) -> tuple[np.ndarray, list, list[tuple[float, dict]]]:
    datasets = ElementTree.parse(path).getroot().find("Collection")
    frames, mesh = [], None
    for dataset in datasets:
        mesh = meshio.read(path.parent / dataset.get("file"))
        frames.append((float(dataset.get("timestep")), mesh.point_data))
    return mesh.points, mesh.cells, frames


def assert_matches_the_store(result_path: Path, analysis: str, points: np.ndarray, cells: list, frames: list) -> None:
    with open_store(result_path) as store:
        summary = store.summary
        nodes = np.asarray(summary.mesh.nodes)
        d = nodes.shape[1]
        assert points.shape == (len(nodes), 3) and np.array_equal(points[:, :d], nodes) and not points[:, d:].any()
        connectivity = summary.mesh.triangles if analysis == "frictional" else summary.mesh.tets
        assert [block.type for block in cells] == [CELLS[analysis]] and np.array_equal(cells[0].data, connectivity)
        assert len(frames) == store.n_frames > 1
        for k, (time, data) in enumerate(frames):
            assert time == k
            displacement, force, mode = data["displacement"], data["contact_force"], data["contact_mode"]
            assert np.array_equal(displacement[:, :d], store.frame(k).displacements) and not displacement[:, d:].any()
            expected_mode = np.zeros(len(nodes), dtype=int)
            touched = []
            for body in summary.frames[k].bodies.values():
                for contact in body.contacts:
                    assert np.array_equal(force[contact.node, :d], contact.force), (k, contact.node)
                    expected_mode[contact.node] = CONTACT_MODES[contact.mode]
                    touched.append(contact.node)
            assert touched and len(set(touched)) == len(touched)  # one body per contact node in these examples
            assert not np.delete(force, touched, axis=0).any() and not force[:, d:].any()
            assert np.array_equal(np.ravel(mode), expected_mode)
        if analysis == "frictional":  # the 2D example slides: both modes are exported
            assert any(CONTACT_MODES["slide"] in np.ravel(data["contact_mode"]) for _, data in frames)


@pytest.mark.parametrize("analysis", ["frictional", "pickup"])
def test_the_xdmf_export_reads_back_as_the_store(results, analysis, tmp_path):
    target = tmp_path / f"{analysis}.xdmf"
    exported(results, analysis, "xdmf", target)
    assert heavy_data_path(target).is_file() and heavy_data_path(target).name == f"{analysis}.xdmf.h5"
    assert_matches_the_store(results[analysis], analysis, *xdmf_frames(target))


@pytest.mark.parametrize("analysis", ["frictional", "pickup"])
def test_the_vtu_export_reads_back_as_the_store(results, analysis, tmp_path):
    target = tmp_path / f"{analysis}.pvd"
    exported(results, analysis, "vtu", target)
    files = sorted(path.name for path in frames_folder(target).iterdir())
    assert files == [f"{analysis}_{k:05d}.vtu" for k in range(len(files))]
    assert_matches_the_store(results[analysis], analysis, *pvd_frames(target))


def test_a_version_1_document_exports_too(tmp_path):
    source = tmp_path / "v1.json"
    source.write_bytes(V1_FIXTURES["pickup"].read_bytes())
    code, _, err = run_cli("export", source, "--format", "xdmf")
    assert code == 0 and err == "" and (tmp_path / "v1.xdmf").is_file()
    assert_matches_the_store(source, "pickup", *xdmf_frames(tmp_path / "v1.xdmf"))


def test_the_default_export_is_beside_the_result_and_leaves_its_store_alone(results):
    result = results["frictional"]
    store = store_path(result)
    before = store.read_bytes()
    assert run_cli("export", result, "--format", "xdmf")[0] == 0
    assert run_cli("export", result, "--format", "vtu")[0] == 0
    assert result.with_suffix(".xdmf").is_file() and result.with_name("frictional.xdmf.h5").is_file()
    assert result.with_suffix(".pvd").is_file() and (result.parent / "frictional_frames").is_dir()
    assert store.read_bytes() == before
    open_store(result).close()


def test_an_export_over_the_results_own_files_is_refused_in_one_line(results):
    result = results["pickup"]
    before = store_path(result).read_bytes()
    # over the summary; heavy data `pickup` + `.h5` over the store; a PVD file over the store
    for export_format, target in (("xdmf", result), ("xdmf", result.with_suffix("")), ("vtu", store_path(result))):
        code, out, err = run_cli("export", result, "--format", export_format, "-o", target)
        assert code == 2 and out == "" and err.count("\n") == 1 and "is the result's own file; export elsewhere" in err, err
    assert store_path(result).read_bytes() == before
    open_store(result).close()


def test_a_fixed_contacts_result_has_nothing_to_export(tmp_path):
    code, out, err = run_cli("export", V1_FIXTURES["fixed_contacts"], "--format", "vtu", "-o", tmp_path / "f.pvd")
    assert code == 2 and out == "" and err == "softgrasp: cannot export: a fixed_contacts result has no mesh or frames to export\n"
