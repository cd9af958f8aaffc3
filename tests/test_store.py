"""The result store (app.store): a result written as its version-2 summary and HDF5 store reads back as the
solve returned it, every frame bit for bit the solver's field; old (version-1) documents still load; a
store that is missing or not its summary's is refused naming the file, by the CLI in one line.

The version-1 fixtures in tests/data/ (result_v1_*.json) were written by `solve_scenario` on the main of
commit 4105b69, before the store: `coarse_frictional` and `coarse_pickup` below and examples/fixed_contacts.json
with edge_length 0.012.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from app.cli import main
from app.frictional import frictional_result, run_frictional
from app.pickup import build_solid_mesh, pickup_parameters, pickup_result
from app.results import INLINE_SCHEMA_VERSION, RESULT_SCHEMA_VERSION, ResultError, parse_result
from app.scenario import parse_scenario
from app.solve import build_model, first_contacts
from app.store import (
    DISPLACEMENTS,
    STORE_FORMAT,
    FrameFields,
    StoreError,
    StoreWriter,
    load_result,
    open_store,
    store_path,
    write_result,
)
from solver.pickup import pick_up, resting_solid

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
V1_FIXTURES = {analysis: DATA / f"result_v1_{analysis}.json" for analysis in ("frictional", "pickup", "fixed_contacts")}


def coarse_frictional() -> dict:
    """examples/resist_convex.json on a coarse mesh (298 nodes, 14 frames, squeeze and resistance): 0.2 s."""
    scenario = json.loads((ROOT / "examples" / "resist_convex.json").read_text())
    return {**scenario, "name": "resist_convex_coarse", "object": {**scenario["object"], "edge_length": 0.007}}


def coarse_pickup() -> dict:
    """examples/pickup_sphere.json on a coarse sphere (61 nodes, 6 frames, rest and squeeze): 0.4 s."""
    scenario = json.loads((ROOT / "examples" / "pickup_sphere.json").read_text())
    return {**scenario, "name": "pickup_sphere_coarse", "object": {**scenario["object"], "resolution": 60}}


def solved_frictional() -> tuple:
    """The typed result of `coarse_frictional` and the solver's displacement arrays of its frames, in order."""
    scenario = parse_scenario(json.dumps(coarse_frictional()))
    model = build_model(scenario)
    nodes = first_contacts(scenario, model.mesh)
    run = run_frictional(scenario, model.mesh, model.reduction, nodes)
    fields = [state.displacements for _, advance in run.phases for state in advance.frames]
    return frictional_result(scenario, model.mesh, nodes, run), fields


def solved_pickup() -> tuple:
    """The typed result of `coarse_pickup` and the solver's displacement arrays of its frames, in order."""
    scenario = parse_scenario(json.dumps(coarse_pickup()))
    material = scenario.material
    solid = resting_solid(build_solid_mesh(scenario), material.E, material.nu, material.mass)
    run = pick_up(solid, pickup_parameters(scenario, solid.mesh.nodes))
    fields = [state.displacements for advance in run.phases.values() for state in advance.frames]
    return pickup_result(scenario, run), fields


@pytest.fixture(scope="module")
def solved() -> dict:
    """analysis → (typed result, the solver's (n, d) displacement arrays per frame)."""
    return {"frictional": solved_frictional(), "pickup": solved_pickup()}


@pytest.fixture()
def written(solved, tmp_path) -> dict:
    """analysis → the summary path of its result written by `write_result`."""
    paths = {}
    for analysis, (result, _) in solved.items():
        paths[analysis] = tmp_path / f"{analysis}.json"
        write_result(result, paths[analysis])
    return paths


@pytest.mark.parametrize("analysis", ["frictional", "pickup"])
def test_every_frame_in_the_store_is_the_solvers_field_bit_for_bit(solved, written, analysis):
    result, fields = solved[analysis]
    assert len(fields) == len(result.frames)
    with open_store(written[analysis]) as store:
        assert store.n_frames == len(fields) and store.store == store_path(written[analysis])
        for k, field in enumerate(fields):
            read = store.frame(k).displacements
            assert read.dtype == np.float64 and read.shape == field.shape
            assert read.tobytes() == np.ascontiguousarray(field, dtype=np.float64).tobytes(), k


@pytest.mark.parametrize("analysis", ["frictional", "pickup"])
def test_a_written_result_loads_back_as_the_solve_returned_it(solved, written, analysis):
    result, _ = solved[analysis]
    assert load_result(written[analysis]) == result
    assert load_result(written[analysis]).model_dump(mode="json") == result.model_dump(mode="json")


@pytest.mark.parametrize("analysis", ["frictional", "pickup"])
def test_the_summary_is_the_document_without_the_frames_fields_and_names_its_store(solved, written, analysis):
    result, _ = solved[analysis]
    path = written[analysis]
    summary = json.loads(path.read_text())
    inline = result.model_dump(mode="json")
    assert summary["schema"] == RESULT_SCHEMA_VERSION and inline["schema"] == INLINE_SCHEMA_VERSION
    reference = summary.pop("store")
    assert reference["file"] == f"{analysis}.h5" and reference["size"] == (path.parent / reference["file"]).stat().st_size
    for frame in inline["frames"]:
        del frame["displacements"]
    assert summary == {**inline, "schema": RESULT_SCHEMA_VERSION}
    assert sorted(p.name for p in path.parent.iterdir()) == sorted(f"{name}{suffix}" for name in written for suffix in (".json", ".h5"))


def test_the_store_has_one_gzip_chunk_per_frame_of_float64(solved, written):
    result, _ = solved["pickup"]
    with h5py.File(store_path(written["pickup"]), "r") as file:
        dataset = file[DISPLACEMENTS]
        n = len(result.mesh.nodes)
        assert dataset.shape == (len(result.frames), n, 3) and dataset.chunks == (1, n, 3)
        assert dataset.dtype == np.float64 and dataset.compression == "gzip" and dataset.shuffle
        assert file.attrs["format"] == STORE_FORMAT and file.attrs["analysis"] == "pickup"
        assert file.attrs["id"] == json.loads(written["pickup"].read_text())["store"]["id"]


@pytest.mark.parametrize("analysis", list(V1_FIXTURES))
def test_a_version_1_document_still_loads_and_opens_frame_by_frame(analysis, tmp_path):
    path = V1_FIXTURES[analysis]
    document = json.loads(path.read_text())
    assert document["schema"] == 1 and all("displacements" in frame for frame in document.get("frames", []))
    result = load_result(path)
    assert result.model_dump(mode="json") == document and parse_result(path.read_text()) == result
    with open_store(path) as store:
        assert store.store is None and store.n_frames == len(document.get("frames", []))
        for k, frame in enumerate(document.get("frames", [])):
            assert store.frame(k).displacements.tolist() == frame["displacements"]
    rewritten = tmp_path / "rewritten.json"
    assert write_result(result, rewritten).store == (None if analysis == "fixed_contacts" else tmp_path / "rewritten.h5")
    assert json.loads(rewritten.read_text())["schema"] == RESULT_SCHEMA_VERSION
    assert load_result(rewritten) == result


def test_frames_are_read_in_range_and_not_after_close(written):
    store = open_store(written["frictional"])
    with pytest.raises(IndexError, match=r"frame 14: .*frictional\.json has 14 frames"):
        store.frame(store.n_frames)
    with pytest.raises(IndexError):
        store.frame(-1)
    store.close()
    with pytest.raises(ValueError, match="closed"):
        store.frame(0)
    with open_store(written["pickup"]) as store:
        store.frame(0)
    assert h5py.h5f.get_obj_count(h5py.h5f.OBJ_ALL, h5py.h5f.OBJ_FILE) == 0  # both files closed


def test_a_missing_store_is_refused_naming_it(written):
    store_path(written["pickup"]).unlink()
    with pytest.raises(StoreError, match=r"pickup\.h5: no such file; .*pickup\.json keeps its frames' fields there"):
        open_store(written["pickup"])


def test_the_store_of_another_write_of_the_same_result_is_refused(solved, written, tmp_path):
    again = tmp_path / "again" / "pickup.json"
    again.parent.mkdir()
    write_result(solved["pickup"][0], again)
    other, mine = store_path(again), store_path(written["pickup"])
    assert other.stat().st_size == mine.stat().st_size  # same numbers, same size: the id tells them apart
    other.replace(mine)
    with pytest.raises(StoreError, match=r"pickup\.h5: store id [0-9a-f]{32}, not the [0-9a-f]{32} .*pickup\.json names"):
        open_store(written["pickup"])


def test_a_changed_store_is_refused_by_its_size_or_its_sha256(written):
    path = store_path(written["frictional"])
    data = bytearray(path.read_bytes())
    path.write_bytes(data + b"\0")
    with pytest.raises(StoreError, match=rf"frictional\.h5: {len(data) + 1} bytes, not the {len(data)} of the store"):
        open_store(written["frictional"])
    data[-100] ^= 0xFF  # a byte of the last frame's compressed chunk
    path.write_bytes(data)
    with pytest.raises(StoreError, match=r"frictional\.h5: its SHA-256 is not the one .* names"):
        open_store(written["frictional"])
    open_store(written["frictional"], verify=False).close()  # the size and the id still match
    path.write_bytes(bytes(len(data)))
    with pytest.raises(StoreError, match=r"frictional\.h5: not an HDF5 file"):
        open_store(written["frictional"])


def test_a_store_of_another_shape_is_refused(written):
    path = store_path(written["frictional"])
    with h5py.File(path, "a") as file:
        file[DISPLACEMENTS].resize(13, axis=0)
    document = json.loads(written["frictional"].read_text())
    document["store"]["size"] = path.stat().st_size
    written["frictional"].write_text(json.dumps(document))
    with pytest.raises(StoreError, match=r"frames/displacements has shape \(13, 298, 2\), not \(14, 298, 2\)"):
        open_store(written["frictional"], verify=False)


def changed(path: Path, change) -> dict:
    document = json.loads(path.read_text())
    change(document)
    return document


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.pop("store"), "store: Field required (a version-2 document"),
        (
            lambda d: d["frames"][2].update(displacements=[[0.0, 0.0]] * 298),
            "frames.2.displacements: a version-2 document keeps them in its store",
        ),
        (lambda d: d.update(schema=1), "store: a version-1 document holds its fields inline"),
        (lambda d: (d.update(schema=1), d.pop("store")), "frames.0.displacements: Field required (a version-1 document"),
        (lambda d: d["store"].update(file="../elsewhere.h5"), "store.file: String should match pattern"),
        (lambda d: d["store"].update(file=".."), "store.file: String should match pattern"),
        (lambda d: d["store"].update(sha256="F" * 64), "store.sha256: String should match pattern"),
        (lambda d: d.update(schema=3), "schema: Input should be 1 or 2"),
    ],
)
def test_a_summary_that_disagrees_with_its_form_is_refused_naming_the_field(written, change, message):
    with pytest.raises(ResultError) as refused:
        parse_result(json.dumps(changed(written["frictional"], change)))
    assert str(refused.value).startswith(message), str(refused.value)


def test_a_version_1_document_with_a_store_is_refused():
    document = json.loads(V1_FIXTURES["frictional"].read_text())
    document["store"] = {"file": "r.h5", "size": 1, "sha256": "0" * 64, "id": "0" * 32}
    with pytest.raises(ResultError, match="^store: a version-1 document holds its fields inline"):
        parse_result(document)


def test_the_writer_refuses_a_frame_of_another_shape(tmp_path):
    with StoreWriter(tmp_path / "s.h5", "frictional", 4, 2) as writer:
        writer.append(FrameFields(np.zeros((4, 2))))
        with pytest.raises(ValueError, match=r"frame 1: displacements of shape \(3, 2\), not \(4, 2\)"):
            writer.append(FrameFields(np.zeros((3, 2))))
        reference = writer.close()
    assert reference.file == "s.h5" and reference.size == (tmp_path / "s.h5").stat().st_size


def test_write_result_refuses_a_summary(written):
    with pytest.raises(ValueError, match="needs the frames' fields inline"):
        write_result(parse_result(written["pickup"].read_text()), written["pickup"].with_name("copy.json"))


def run_cli(*arguments: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(arguments))
    return code, out.getvalue(), err.getvalue()


def test_the_cli_refuses_a_mismatched_pair_in_one_line_naming_the_file(written, tmp_path):
    store_path(written["pickup"]).unlink()
    code, out, err = run_cli("export", str(written["pickup"]), "--format", "xdmf", "-o", str(tmp_path / "p.xdmf"))
    assert code == 2 and out == "" and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"softgrasp: cannot export: {store_path(written['pickup'])}: no such file")
    code, _, err = run_cli("export", str(tmp_path / "absent.json"), "--format", "vtu")
    assert code == 2 and err == f"softgrasp: cannot export: {tmp_path / 'absent.json'}: No such file or directory\n"


def test_the_cli_cannot_write_into_a_missing_folder_and_says_so_in_one_line(tmp_path):
    target = tmp_path / "missing" / "r.json"
    code, out, err = run_cli("solve", str(ROOT / "examples" / "fixed_contacts.json"), "-o", str(target))
    assert code == 2 and out == "" and err.count("\n") == 1 and err.startswith(f"softgrasp: cannot write {target}: ")
    assert not (tmp_path / "missing").exists()
