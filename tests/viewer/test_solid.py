"""The 3D pickup adapter on its own: a result → SceneModel."""

import copy

import numpy as np

from app.results import parse_result
from app.viewer.solid import model_from_pickup_result
from app.viewer.scene_data import event_caption


def test_labels_events_and_frames_follow_the_document(pickup_document):
    model = model_from_pickup_result(parse_result(pickup_document))
    assert len(model.frames) == len(pickup_document["frames"]) and model.status == pickup_document["status"]
    for k, raw in enumerate(pickup_document["frames"]):
        if raw["events"]:
            first = pickup_document["events"][raw["events"][0]]
            assert model.frames[k].label.startswith(f"{k} · {event_caption(first['type'], first['body'], first['node'])}")
            assert model.events[raw["events"][0]].frame == k
    assert {e.finger for e in model.events} <= {"F1", "F2", "table"}
    rest = model.frames[0]
    assert rest.phase == "rest" and not rest.fingers and set(rest.contact_finger) == {"table"}


def test_a_pickup_that_stops_at_rest_still_makes_a_model(pickup_document):
    document = copy.deepcopy(pickup_document)
    document["frames"] = [f for f in document["frames"] if f["phase"] == "rest"]
    kept = {k for f in document["frames"] for k in f["events"]}
    document["events"] = [e for k, e in enumerate(document["events"]) if k in kept]
    assert kept == set(range(len(document["events"]))), "rest events come first"
    document["phases"] = {"rest": document["phases"]["rest"]}
    document["trajectories"] = {"F1": [], "F2": []}
    document["status"] = "no_force_closure"
    model = model_from_pickup_result(parse_result(document))
    assert all(not f.fingers for f in model.frames) and model.status == "no_force_closure"
    assert all(len(path) == 0 for path in model.trajectories_m.values())
    assert np.all(model.plots.x == 0.0) and all(np.all(w == 0.0) for w in model.plots.work_j.values())
