"""Events explained (spelled out, filterable, a jump to their frame), a complete legend and honest notifications (issue 16, items 3–4)."""

import copy

import numpy as np
import pytest

from app.viewer.commands import SetView, ShowEvent
from app.viewer.panels import arrow_scale_text, event_table, frame_parameter_text, legend_html, padded_range
from app.viewer.planar import model_from_frictional_result
from app.results import parse_result
from app.viewer.scene_data import EVENT_NAMES, body_label, event_caption
from tests.viewer.conftest import run_to_completion, start_viewer
from tests.viewer.solves import CannedSolve
from tests.viewer.wire import WireClient
from tests.viewer.test_session import notifications


@pytest.fixture(scope="module")
def resist_model(resist_document):
    return model_from_frictional_result(parse_result(resist_document))


def table_rows(markdown):
    return [line for line in markdown.splitlines() if line.startswith("| ") and not line.startswith("| | #")]


def test_events_are_spelled_out_and_the_adversary_is_not_event_a():
    assert event_caption("C", "A", 84) == "stick → slip (C) · adversary A node 84"
    assert event_caption("A", "F1", 29) == "new contact (A) · F1 node 29"
    assert set(EVENT_NAMES) == {"A", "B", "C", "D"} and body_label("table") == "table"


def test_the_event_table_filters_by_type_and_body(resist_model):
    events = resist_model.events
    assert len(table_rows(event_table(resist_model, 0))) == len(events)
    for kind in EVENT_NAMES:
        rows = table_rows(event_table(resist_model, 0, kind=kind))
        assert len(rows) == sum(e.kind == kind for e in events)
        assert all(f"{EVENT_NAMES[kind]} ({kind})" in row for row in rows)
    for body in {e.finger for e in events}:
        rows = table_rows(event_table(resist_model, 0, body=body))
        assert len(rows) == sum(e.finger == body for e in events)
        assert all(f"| {body_label(body)} |" in row for row in rows)
    numbers = [int(row.split("|")[2]) for row in table_rows(event_table(resist_model, 0, kind="C"))]
    assert numbers == [k for k, e in enumerate(events) if e.kind == "C"], "rows keep their number in the whole list"
    assert "No events of this type" in event_table(resist_model, 0, kind="C", body="nobody")


def test_units_legend_and_arrow_scale():
    assert frame_parameter_text("rest", 0.5) == "load factor 0.5"
    assert frame_parameter_text("squeeze", 0.00068) == "parameter 0.68 mm"
    legend = legend_html(("F1", "F2", "table"))
    for entry in (
        "sticking contact",
        "sliding contact",
        "tip F1",
        "table",
        "first contact of F1",
        "force on the object from table",
        "tip-centre path of F2",
    ):
        assert entry in legend
    assert "adversary A" in legend_html(("F1", "F2", "A"))
    assert "2.5 N" in arrow_scale_text(0.004), "1 cm of arrow at 4 mm/N is 2.5 N"
    low, high = padded_range([np.array([0.0, 1.0]), np.array([-2.0, 0.5])])
    assert low < -2.0 and high > 1.0


def test_a_filter_change_and_show_event_jump_to_the_events_frame(viewer):
    session = viewer.session
    run_to_completion(session)
    events = session.model.events
    target = next(k for k, e in enumerate(events) if e.kind == "C")
    session.panels.event_kind.value = "C stick → slip"
    session.submit(SetView())
    assert session.wait_idle()
    assert len(table_rows(session.panels.events.content)) == sum(e.kind == "C" for e in events)
    session.submit(ShowEvent(target))
    assert session.wait_idle()
    assert session.frame == events[target].frame and session.panels.frame.value == events[target].frame
    assert "▶" in next(row for row in table_rows(session.panels.events.content) if f"| {target} |" in row)


def test_an_unknown_event_number_is_refused_and_changes_nothing(tmp_path, resist_document):
    app = start_viewer(tmp_path, solve=CannedSolve.of(resist_document))
    tab = WireClient(app.server)
    try:
        session = app.session
        run_to_completion(session)
        tab.receive()
        before = session.frame
        session.submit(ShowEvent(len(session.model.events) + 5))
        assert session.wait_idle()
        bodies = [m["props"]["body"] for m in notifications(tab.receive())]
    finally:
        tab.close()
        app.stop()
    assert session.frame == before
    assert any(f"numbered 0 to {len(session.model.events) - 1}" in body for body in bodies)


@pytest.mark.parametrize("status", ["resisted", "failed"])
def test_a_failed_run_is_announced_as_a_warning_with_its_reason(tmp_path, resist_document, status):
    document = copy.deepcopy(resist_document)
    document["status"], document["reason"] = status, "the test's reason"
    app = start_viewer(tmp_path, solve=CannedSolve.of(document))
    tab = WireClient(app.server)
    try:
        tab.receive()
        run_to_completion(app.session)
        shown = [m["props"] for m in notifications(tab.receive()) if m["props"]["title"] != "Solving"]
    finally:
        tab.close()
        app.stop()
    (final,) = [m for m in shown if "the test's reason" in m["body"]]
    if status == "resisted":
        assert final["title"] == "Solved" and final["color"] == "green"
    else:
        assert final["title"] == "Run ended: failed" and final["color"] == "yellow"


class RecordingClient:
    """Stands in for a browser tab: renders a known image and records the downloads it is sent."""

    def __init__(self, image):
        self.image, self.downloads = image, []

    def get_render(self, height, width, **options):
        assert (height, width) == self.image.shape[:2] and options["transport_format"] == "png"
        return self.image

    def send_file_download(self, filename, content, save_immediately=False):
        self.downloads.append((filename, content))


def test_the_view_and_the_plotted_series_export_as_png_and_csv(pickup_viewer):
    import imageio.v3 as iio

    from app.viewer.commands import ExportPlots, ExportView

    session = pickup_viewer.session
    image = np.random.default_rng(0).integers(0, 255, (6, 8, 3), dtype=np.uint8)
    client = RecordingClient(image)
    session.submit(ExportView(client, height=6, width=8))
    session.submit(ExportPlots(client))
    assert session.wait_idle()
    (png_name, png), (csv_name, csv) = client.downloads
    assert png_name.endswith(".png") and np.array_equal(iio.imread(png, extension=".png"), image), "the browser's pixels, losslessly"
    lines = csv.decode().splitlines()
    header = lines[0].split(",")
    assert csv_name.endswith(".csv") and len(lines) == 1 + len(session.model.steps)
    assert header[:5] == ["frame", "phase", "parameter", "parameter_unit", "finger_travel_mm"] and "force_A_N" not in header
    plots = session.model.plots
    k = len(lines) // 2
    row = dict(zip(header, lines[1 + k].split(",")))
    assert float(row["force_F1_N"]) == pytest.approx(plots.force_along_translation_n["F1"][k], rel=1e-8)
    assert float(row["work_F2_mJ"]) == pytest.approx(1e3 * plots.work_j["F2"][k], rel=1e-8, abs=1e-12)
    assert float(row["finger_travel_mm"]) == pytest.approx(1e3 * plots.x[k], rel=1e-8, abs=1e-12)
    assert lines[1].split(",")[3] == "load factor", "the rest phase's parameter is a load factor"


class SilentClient(RecordingClient):
    """A tab whose browser never sends its render."""

    def __init__(self):
        super().__init__(np.zeros((6, 8, 3), dtype=np.uint8))
        self.notes = []

    def get_render(self, height, width, **options):
        raise TimeoutError

    def add_notification(self, title, body, **options):
        self.notes.append((title, body))


def test_an_export_the_browser_does_not_answer_is_reported_and_sends_nothing(viewer):
    from app.viewer.commands import ExportView

    client = SilentClient()
    viewer.session.submit(ExportView(client, height=6, width=8))
    assert viewer.session.wait_idle()
    assert client.downloads == [] and client.notes[0][0] == "Export failed" and "did not send its render" in client.notes[0][1]
