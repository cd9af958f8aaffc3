"""The 2D adapter: scene models from real result documents."""

import numpy as np
import pytest

from app.results import parse_result
from app.viewer.planar import model_from_frictional_result
from app.viewer.scene_data import event_caption


@pytest.fixture(scope="module")
def model(resist_document):
    return model_from_frictional_result(parse_result(resist_document))


def test_frames_and_events_follow_the_document(model, resist_document):
    assert len(model.frames) == len(resist_document["frames"]) and len(model.events) == len(resist_document["events"])
    for k, (frame, raw) in enumerate(zip(model.frames, resist_document["frames"])):
        assert frame.label.startswith(f"{k} · ") and frame.phase == raw["phase"]
        for index in raw["events"]:
            assert model.events[index].frame == k
    first = resist_document["events"][0]
    labelled = model.frames[model.events[0].frame].label
    assert event_caption(first["type"], first["finger"], first["node"]) in labelled
    assert model.frames[0].label == "0 · squeeze start"


def test_sliding_contacts_and_forces_match_the_frame(model, resist_document):
    raw = resist_document["frames"][-1]
    contacts = [(name, c) for name, f in raw["fingers"].items() for c in f["contacts"]]
    frame = model.frames[-1]
    assert frame.contact_finger == tuple(name for name, _ in contacts)
    np.testing.assert_array_equal(frame.contact_sliding, [c["mode"] == "slide" for _, c in contacts])
    np.testing.assert_allclose(frame.contact_forces_n[:, :2], [c["force"] for _, c in contacts])
    assert frame.contact_sliding.any() and not frame.contact_sliding.all()


def test_accumulated_work_matches_the_phase_totals(model, resist_document):
    """The plotted work is the engine's eq. 4.12 work, carried over from the squeeze into the resistance."""
    phases = resist_document["phases"]
    frames = resist_document["frames"]
    end_of_squeeze = max(k for k, f in enumerate(frames) if f["phase"] == "squeeze")
    work = model.plots.work_j
    for name in ("F1", "F2"):
        assert work[name][end_of_squeeze] == pytest.approx(phases["squeeze"]["work"][name], rel=1e-9, abs=1e-15)
        assert work[name][-1] - work[name][end_of_squeeze] == pytest.approx(phases["resistance"]["work"][name], rel=1e-12)
    assert work["A"][-1] == pytest.approx(phases["resistance"]["work"]["A"], rel=1e-12)
    x = model.plots.x
    assert np.all(np.diff(x) >= 0) and x[-1] == pytest.approx(sum(p["parameter_range"][1] for p in phases.values()))


def test_force_along_translation_matches_the_phase_summary(model, resist_document):
    resistance = resist_document["phases"]["resistance"]["force_along_translation"]
    for name in ("F1", "F2", "A"):
        assert model.plots.force_along_translation_n[name][-1] == pytest.approx(resistance[name]["end"], rel=1e-9)


def test_next_event_frame_steps_over_events_and_phase_bounds(model):
    marks = sorted({e.frame for e in model.events} | model.phase_boundaries())
    walked, frame = [0], 0
    while (frame := model.next_event_frame(frame, +1)) != walked[-1]:
        walked.append(frame)
    assert walked == marks
    assert model.next_event_frame(marks[-1], +1) == marks[-1] and model.next_event_frame(0, -1) == 0


def test_sheet_tips_stand_proud_of_both_faces_so_a_magnified_overlap_does_not_z_fight(model):
    thickness = model.geometry.rest_vertices_m[:, 2].max()
    for tip in model.tips.values():
        z = tip.vertices_m[:, 2]
        assert z.min() < -0.01 * thickness and z.max() > 1.01 * thickness, "no tip face coplanar with the sheet's faces"
