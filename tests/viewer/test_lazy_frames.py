"""The viewer reads a stored result frame by frame: the summary's heads when it is shown, then one frame's
contacts and fields per frame change, never every frame; a Run's result goes through the store too."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from app.lazy_result import LazyResult, open_result
from app.results import ResultError, parse_result
from app.scenario import load_scenario
from app.store import StoreError, load_result, open_store, read_document, store_path, write_result
from app.viewer.commands import LoadScenario, SelectFrame, ShowResult, StepEvent
from solver.mesh3d import sphere_mesh
from tests.viewer.conftest import EXAMPLES, run_to_completion, start_viewer
from tests.viewer.solves import CannedSolve
from tests.viewer.synthetic import frictional_document, sheet_mesh, write_pickup_result

N_FRAMES = 40


@pytest.fixture(scope="module")
def stored_pickup(tmp_path_factory):
    """A synthetic pickup result of 40 frames (about 30 contacts each) on a small sphere, as a summary and its store."""
    path = tmp_path_factory.mktemp("stored") / "pickup.json"
    write_pickup_result(path, sphere_mesh(0.05, 120), N_FRAMES, 30)
    return path


@dataclasses.dataclass(eq=False)
class CountingResult(LazyResult):
    """A result that records each frame it is asked for: ("frame", k) for its contacts, ("fields", k) for its fields."""

    reads: list[tuple[str, int]] = dataclasses.field(default_factory=list)

    @classmethod
    def wrapping(cls, result: LazyResult) -> CountingResult:
        return cls(**{f.name: getattr(result, f.name) for f in dataclasses.fields(result) if f.init})

    def frame(self, k):  # type: ignore[no-untyped-def]
        self.reads.append(("frame", k))
        return super().frame(k)

    def fields(self, k):  # type: ignore[no-untyped-def]
        self.reads.append(("fields", k))
        return super().fields(k)


def shown(session, command):
    session.submit(command)
    assert session.wait_idle(20.0)


def test_a_frame_change_reads_that_frame_only(viewer, stored_pickup):
    session = viewer.session
    result = CountingResult.wrapping(open_result(stored_pickup))
    shown(session, ShowResult(load_scenario(EXAMPLES / "pickup_sphere.json"), result, "stored pickup"))
    assert session.result is result and session.model.status == "lifted"
    assert len(session.model.steps) == len(session.model.frames) == N_FRAMES
    assert result.reads == [("frame", 0), ("fields", 0)]  # the first scene: frame 0, nothing else
    with open_store(stored_pickup) as store:
        largest = max(np.linalg.norm(c.force) for f in store.summary.frames for b in f.bodies.values() for c in b.contacts)
        assert session.model.largest_force_n == pytest.approx(largest, rel=1e-12)
        for k in (7, N_FRAMES - 1, 7):
            result.reads.clear()
            shown(session, SelectFrame(k))
            assert result.reads == [("frame", k), ("fields", k)]
            geometry = session.model.geometry
            np.testing.assert_array_equal(session.scene.surface.vertices, geometry.surface_vertices_m(store.frame(k).displacements))
            contacts = [(name, c.node) for name, body in store.summary.frames[k].bodies.items() for c in body.contacts]
            assert len(session.scene.stick.points) + len(session.scene.slide.points) == len(contacts)
    result.reads.clear()
    shown(session, SelectFrame(7))  # the frame shown: kept, not read again
    shown(session, StepEvent(+1))
    assert result.reads == [("frame", 8), ("fields", 8)]
    shown(session, LoadScenario("example: resist_convex"))
    assert session.result is None and session.model.steps[0].phase == "preview"
    with pytest.raises(ValueError, match="closed"):
        result.fields(0)  # closed when the preview replaced it


def test_a_run_result_is_written_to_the_results_folder_and_removed_when_replaced(tmp_path, resist_document):
    app = start_viewer(tmp_path, solve=CannedSolve.of(resist_document))
    try:
        session = app.session
        run_to_completion(session)
        first = session.result.document
        assert first is not None and first.parent == session.results_dir and store_path(first).is_file()
        assert open_result(first).n_frames == len(resist_document["frames"])
        run_to_completion(session)
        second = session.result.document
        assert second != first and second.is_file()
        assert not first.exists() and not store_path(first).exists()
    finally:
        app.stop()
    assert not session.results_dir.exists()


@pytest.fixture(scope="module")
def stored_sheet(tmp_path_factory):
    """A synthetic 2D frictional result written by app.store.write_result (summary and store)."""
    path = tmp_path_factory.mktemp("sheet") / "sheet.json"
    write_result(parse_result(frictional_document(sheet_mesh(300), n_frames=6)), path)
    return path


@pytest.mark.parametrize("which", ["stored_sheet", "stored_pickup"])
def test_a_summary_read_lazily_is_the_summary_read_whole(which, request):
    path = request.getfixturevalue(which)
    summary, whole = read_document(path), load_result(path)
    with open_result(path) as lazy:
        assert lazy.n_frames == len(whole.frames) and lazy.document == path
        assert lazy.head == summary.model_copy(update={"frames": [], "trajectories": {name: [] for name in summary.trajectories}})
        assert {name: list(points) for name, points in lazy.trajectories.items()} == summary.trajectories
        paths, expected = lazy.fingertip_paths(), summary.fingertip_paths()
        assert (paths.frames, paths.phases, paths.parameters, paths.motion) == (
            expected.frames,
            expected.phases,
            expected.parameters,
            expected.motion,
        )
        np.testing.assert_array_equal(paths.f1_m, expected.f1_m)
        np.testing.assert_array_equal(paths.f2_m, expected.f2_m)
        for k, frame in enumerate(whole.frames):
            assert lazy.frame(k) == summary.frames[k]
            np.testing.assert_array_equal(lazy.fields(k).displacements, np.asarray(frame.displacements))
            head = lazy.heads[k]
            assert (head.phase, head.parameter, tuple(head.events)) == (frame.phase, frame.parameter, tuple(frame.events))
        largest = max((np.linalg.norm(c.force) for f in whole.frames for b in f.bodies.values() for c in b.contacts), default=0.0)
        assert lazy.largest_contact_force() == pytest.approx(largest, rel=1e-12)
        with pytest.raises(IndexError, match=f"frame {len(whole.frames)}"):
            lazy.fields(len(whole.frames))


def rewritten(path, tmp_path, change) -> Path:
    """A copy of the summary at `path` (its store beside it) with `change` applied to its document."""
    document = json.loads(path.read_text())
    change(document)
    copy = tmp_path / path.name
    copy.write_text(json.dumps(document))
    shutil.copy(store_path(path), store_path(copy))
    return copy


def test_a_bad_summary_is_refused_as_the_models_refuse_it(stored_pickup, tmp_path):
    def bad_event(document):
        document["frames"][3]["events"] = [len(document["events"])]

    with pytest.raises(ResultError, match=r"frames\.3\.events: event \d+ is not among the \d+ events"):
        open_result(rewritten(stored_pickup, tmp_path, bad_event))

    def bad_contact(document):
        document["frames"][5]["bodies"]["table"]["contacts"][0]["mode"] = "glide"

    with open_result(rewritten(stored_pickup, tmp_path, bad_contact)) as lazy:  # a frame's contacts are read when it is
        lazy.frame(4)
        with pytest.raises(ResultError, match=r"frames\.5\.bodies\.table\.contacts\.0\.mode: Input should be 'stick' or 'slide'"):
            lazy.frame(5)

    def bad_phase(document):
        document["frames"][2]["phase"] = "hover"

    with pytest.raises(ResultError, match=r"frames\.2\.phase"):
        open_result(rewritten(stored_pickup, tmp_path, bad_phase))
    store_path(rewritten(stored_pickup, tmp_path, lambda document: None)).unlink()
    with pytest.raises(StoreError, match="no such file"):
        open_result(tmp_path / stored_pickup.name)
