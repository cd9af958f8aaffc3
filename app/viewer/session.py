"""The viewer's state and its single writer.

GUI and scene callbacks (viser's thread pool), the solve pool's listener and tests only `submit` commands;
one writer thread drains the queue, changes the state and writes the handles. Every browser tab sees the
same state because all handles are shared (`server.scene`, `server.gui`).

Run solves on the solve pool (`app.solve_pool`, the console's when the console started the viewer): in a
worker process, under the pool's time and memory limits; Cancel kills that process. The worker writes the
result into `results_dir` (`app.stored_solve`), and the session reads it from there frame by frame
(`app.lazy_result`): the shown result's summary heads stay in memory, and each frame change reads that
frame's contacts and fields. A result replaced by another, or by a scenario's preview, is closed and,
if it was a Run's, its files removed.
"""

from __future__ import annotations

import copy
from dataclasses import replace
import logging
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import imageio.v3 as iio
import numpy as np
import viser
from pydantic import ValidationError

from app.lazy_result import LazyResult, open_result
from app.plan import PlanError
from app.plan_view import PlanView, load_plan_view
from app.pickup import first_contact_nodes, rested_mesh
from app.results import FrictionalResult, PickupResult, ResultError
from app.scenario import AnyScenario, PickupScenario, Scenario, ScenarioError, parse_scenario
from app.solve import Model, build_mesh, build_model, first_contacts, solve_fixed_contacts
from app.solve_pool import QueueFull, SolveFunction, SolveJob, SolveOutcome, SolvePool
from app.stored_solve import SolveIntoStore, StoredOutcome, remove_result_files
from app.viewer.camera import OVERVIEW, CameraView, event_view, magnified, preset_view
from app.viewer.commands import (
    Barrier,
    Cancel,
    Command,
    DragPlacement,
    EditScenario,
    LoadScenario,
    PickOnSurface,
    Run,
    RunFinished,
    ShowResult,
    RunProgress,
    SaveScenario,
    SelectFrame,
    LoadCandidate,
    LoadPlan,
    SetCamera,
    SetView,
    ShowEvent,
    ExportPlots,
    ExportView,
    StepEvent,
    Stop,
    TogglePlay,
)
from app.viewer.library import ScenarioLibrary, scenario_document
from app.viewer.panels import Panels, plots_csv
from app.viewer.picking import nearest_node, ray_surface_hit
from app.viewer.planar import live_preview, model_from_fixed_contacts, model_from_frictional_result, model_from_scenario
from app.viewer.fields import FieldValues
from app.viewer.scene import PLAN_FIELD, GraspScene
from app.viewer.scene_data import SUCCESS_STATUSES, SceneModel
from app.viewer.solid import model_from_pickup_result, model_from_pickup_scenario
from solver.mesh import Mesh2D
from solver.mesh3d import Mesh3D

log = logging.getLogger(__name__)

EXPORT_TIMEOUT_S = 10.0  # a browser that has not sent its render by then has closed or hung


def png_bytes(image: np.ndarray) -> bytes:
    """PNG of an (h, w, 3 or 4) uint8 image."""
    return bytes(iio.imwrite("<bytes>", np.asarray(image, dtype=np.uint8), extension=".png"))


class ViewerRun:
    """One Run on the solve pool, whose worker writes the result at `document`; its progress (at most every
    `progress_interval_s`) and its one outcome come back to the session as `RunProgress` and `RunFinished`."""

    def __init__(
        self,
        number: int,
        scenario: AnyScenario,
        document: Path,
        submit: Callable[[Command], None],
        progress_interval_s: float = 0.1,
    ) -> None:
        self.number = number
        self.scenario = scenario
        self.document = document
        self._submit = submit
        self._interval_s = progress_interval_s
        self._last_report_s = 0.0
        self.job: SolveJob | None = None

    def cancel(self) -> None:
        if self.job is not None:
            self.job.cancel()

    def started(self) -> bool:
        return True

    def progress(self, phase: str, fraction: float) -> None:
        now = time.monotonic()
        if now - self._last_report_s >= self._interval_s:
            self._last_report_s = now
            self._submit(RunProgress(self.number, phase, fraction))

    def finished(self, outcome: SolveOutcome) -> None:
        if outcome.state == "cancelled":
            self._submit(RunFinished(self.number, cancelled=True))
        elif outcome.result_json is None:  # failed: the worker's error, the time limit, a dead worker
            self._submit(RunFinished(self.number, error=outcome.error or "the solver gave no result"))
        else:
            try:
                stored = StoredOutcome.model_validate_json(outcome.result_json)
            except ValidationError as error:
                log.error("solve %d: the worker's outcome does not parse: %s", self.number, error)
                self._submit(RunFinished(self.number, error=f"the worker's outcome does not parse: {error}"))
            else:
                self._submit(RunFinished(self.number, document=Path(stored.document)))


class ViewerSession:
    """Scenario, mesh, placements, shown model and frame, playback and the running solve; all written by the
    writer thread only (start() launches it). `solve` (default `app.solve.solve_result`) runs on `pool`,
    writing each Run's result into `results_dir`."""

    def __init__(
        self,
        server: viser.ViserServer,
        library: ScenarioLibrary,
        pool: SolvePool,
        results_dir: Path,
        solve: SolveFunction | None = None,
    ) -> None:
        self.server = server
        self.library = library
        self.pool = pool
        self.results_dir = results_dir
        self._solve = solve
        self._queue: queue.Queue[Command] = queue.Queue()
        self._writer = threading.Thread(target=self._loop, name="softgrasp-viewer-writer", daemon=True)
        self.scene = GraspScene(server, on_surface_click=self.on_surface_click, on_gizmo_drag=self.on_gizmo_drag)
        self.panels = Panels(server, self.submit, self._is_writer)
        self.scenario: AnyScenario | None = None
        self.scenario_label: str | None = None
        self.mesh: Mesh2D | None = None
        self._solid: tuple[Mesh3D, float] | Callable[[], tuple[Mesh3D, float]] | None = None
        self.placements: dict[str, int] = {}
        self.model: SceneModel | None = None
        self.result: LazyResult | None = None  # the result the model shows, read frame by frame
        self.frame = 0
        self.frame_changes = 0
        self.playing = False
        self.edited_since_run = False
        self.job: ViewerRun | None = None
        self._jobs_started = 0
        self._progress_notes: dict[int, viser.NotificationHandle] = {}
        self._next_tick_s = 0.0
        self._sheet: tuple[tuple[Any, Any], Model] | None = None  # (object, material) and its factored model
        self._dragged_to: tuple[str, int] | None = None  # the live preview's finger and node
        self.plan: PlanView | None = None  # the open plan, its candidates loadable

    @property
    def solid(self) -> tuple[Mesh3D, float] | None:
        """A pickup scenario's turned mesh and table height; a shown result's is built from its mesh when first needed."""
        if callable(self._solid):
            self._solid = self._solid()
        return self._solid

    # Any thread.
    def submit(self, command: Command) -> None:
        self._queue.put(command)

    def start(self, initial_label: str | None) -> None:
        self._writer.start()
        if initial_label is not None:
            self.submit(LoadScenario(initial_label))

    def wait_idle(self, timeout_s: float = 10.0) -> bool:
        """True once every command submitted so far has been handled (False on timeout)."""
        barrier = Barrier()
        self.submit(barrier)
        return barrier.done.wait(timeout_s)

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.job is not None:
            self.job.cancel()
        self.submit(Stop())
        if self._writer.is_alive():
            self._writer.join(timeout_s)

    def on_surface_click(self, event: viser.SceneNodePointerEvent) -> None:
        """Mesh click callback (viser's pool): queue a pick with the camera ray."""
        self.submit(PickOnSurface(np.asarray(event.ray_origin, dtype=float), np.asarray(event.ray_direction, dtype=float), event.client))

    def on_gizmo_drag(self, finger: str, event: viser.TransformControlsEvent) -> None:
        self.submit(DragPlacement(finger, np.asarray(event.target.position, dtype=float), event.phase, event.client))

    def _is_writer(self) -> bool:
        return threading.current_thread() is self._writer

    # Writer thread.
    def _loop(self) -> None:
        while True:
            timeout = max(0.0, self._next_tick_s - time.monotonic()) if self.playing else None
            try:
                command = self._queue.get(timeout=timeout)
            except queue.Empty:
                self._tick()
                continue
            if isinstance(command, Stop):
                self._keep_result(None)
                return
            client = getattr(command, "client", None)
            try:
                self._handle(command)
            except ScenarioError as error:
                log.info("refused %s: %s", type(command).__name__, error)
                self.notify(client, "Refused", str(error), color="red")
            except ResultError as error:
                log.warning("%s: the result cannot be read: %s", type(command).__name__, error)
                self.notify(client, "Result not shown", str(error), color="red")
            except PlanError as error:
                log.info("plan refused (%s): %s", type(command).__name__, error)
                self.notify(client, "Plan not opened", str(error), color="red")
            except Exception as error:
                log.exception("viewer command %s failed", type(command).__name__)
                self.notify(client, "Internal error", f"{type(error).__name__}; details are in the server log", color="red")

    def _handle(self, command: Command) -> None:
        match command:
            case Barrier(done=done):
                done.set()
            case SelectFrame(index=index):
                with self.server.atomic():
                    self.playing = False
                    self.panels.set_playing(False)
                    self.show_frame(index)
            case StepEvent(step=step):
                if self.model is not None:
                    self.show_frame(self.model.next_event_frame(self.frame, step))
            case ShowEvent(index=index, client=client):
                self._show_event(index, client)
            case SetCamera(preset=preset):
                self._aim_cameras(preset)
            case LoadPlan(path=path):
                self.load_plan(path)
            case LoadCandidate(rank=rank, client=client):
                self._load_candidate(rank, client)
            case ExportView(client=client, height=height, width=width):
                self._export_view(client, height, width)
            case ExportPlots(client=client):
                self._export_plots(client)
            case TogglePlay():
                self._toggle_play()
            case SetView():
                self.show_frame(self.frame)
            case PickOnSurface():
                self._pick(command)
            case DragPlacement():
                self._drag(command)
            case EditScenario(path=path, value=value, client=client):
                self._edit(path, value, client)
            case LoadScenario(label=label):
                self.load_scenario(self.library.load(label), label)
            case SaveScenario(name=name, client=client):
                if self.scenario is None:
                    raise ScenarioError("no scenario to save")
                label = self.library.save(name, self.scenario)
                self.panels.show_sources(list(self.library.entries()), label)
                self.notify(client, "Saved", f"scenario saved as {label}", color="green", auto_close_seconds=4.0)
            case Run(client=client):
                self._run(client)
            case Cancel():
                if self.job is not None:
                    self.job.cancel()
                    for note in self._progress_notes.values():
                        note.body = "cancelling…"
            case RunProgress(job=job, phase=phase, fraction=fraction):
                if self.job is not None and job == self.job.number:
                    for note in self._progress_notes.values():
                        note.body = f"{phase}: {fraction:.0%}"
            case RunFinished():
                self._finished(command)
            case ShowResult(scenario=scenario, result=result, label=label):
                if isinstance(result, LazyResult):
                    source = result
                else:
                    source = open_result(result) if isinstance(result, Path) else LazyResult.of(result)
                self.show_result(scenario, source, label)

    def load_scenario(self, scenario: AnyScenario, label: str | None) -> None:
        """Show a scenario's preview (undeformed object, tips at their first contacts); resets the timeline."""
        if isinstance(scenario, PickupScenario):
            mesh, table_height_m = rested_mesh(scenario)
            self._adopt_pickup_scenario(scenario, label, (mesh, table_height_m), first_contact_nodes(scenario, mesh))
            described = f"Loaded *{label or scenario.name}* (3D pickup)."
        else:
            self._adopt_scenario(scenario, label, build_mesh(scenario.object))
            described = f"Loaded *{label or scenario.name}*."
        self.show_model(self._preview(self.scenario, self.placements))
        self._aim_cameras()
        self.panels.edit_line.content = described

    def show_result(self, scenario: AnyScenario, result: LazyResult, label: str) -> None:
        """Load `scenario` (as `label`) and show its `result` (which the session owns from now on). A 2D or
        pickup result brings its mesh (a pickup's turned onto the table) and its first contacts, so the scenario
        is not meshed again (a pickup's mesh is checked as a `Mesh3D` only once an edit needs it)."""
        try:
            head = result.head
            if isinstance(head, PickupResult) and isinstance(scenario, PickupScenario):
                mesh, table_height_m = head.mesh, head.table.height
                placements = {name: spec.node for name, spec in head.fingers.items()}
                self._adopt_pickup_scenario(
                    scenario,
                    label,
                    lambda: (Mesh3D(np.asarray(mesh.nodes), np.asarray(mesh.tets), np.asarray(mesh.surface)), table_height_m),
                    placements,
                )
            elif isinstance(head, FrictionalResult) and isinstance(scenario, Scenario):
                mesh = Mesh2D(np.asarray(head.mesh.nodes), np.asarray(head.mesh.triangles), np.asarray(head.mesh.boundary))
                self._adopt_scenario(scenario, label, mesh)
            elif isinstance(scenario, PickupScenario):
                turned, table_height_m = rested_mesh(scenario)
                self._adopt_pickup_scenario(scenario, label, (turned, table_height_m), first_contact_nodes(scenario, turned))
            else:
                self._adopt_scenario(scenario, label, build_mesh(scenario.object))
            model = self.model_of_result(result, scenario)
        except BaseException:
            result.close()
            raise
        self.show_model(model, result)
        self._aim_cameras()
        self.panels.edit_line.content = f"Showing *{label}*."

    def _adopt_scenario(self, scenario: Scenario, label: str | None, mesh: Mesh2D) -> None:
        """A 2D scenario, its mesh and first contacts become the session's (and the widgets')."""
        placements = first_contacts(scenario, mesh)
        self.scenario, self.scenario_label, self.mesh, self.placements = scenario, label, mesh, placements
        self.edited_since_run = False
        self.panels.show_sources(list(self.library.entries()), label)
        self.panels.show_scenario(scenario, placements)

    def _adopt_pickup_scenario(
        self,
        scenario: PickupScenario,
        label: str | None,
        solid: tuple[Mesh3D, float] | Callable[[], tuple[Mesh3D, float]],
        placements: dict[str, int],
    ) -> None:
        """A 3D pickup scenario: the object turned onto the table as the solve turns it and the table height
        (`solid`, or what builds them when first needed), tips at their first contacts (`placements`)."""
        self.scenario, self.scenario_label, self.mesh, self.placements = scenario, label, None, placements
        self._solid = solid
        self.edited_since_run = False
        self.panels.show_sources(list(self.library.entries()), label)
        self.panels.show_pickup_scenario(scenario, placements)

    def show_model(self, model: SceneModel, result: LazyResult | None = None) -> None:
        """Show `model` from its first frame; `result`, if it is a result's, is kept open while it is shown."""
        self._keep_result(result)
        with self.server.atomic():
            self.model = model
            self.scene.load(model, self.panels.view_options())
            self._show_placements()
            self.panels.show_model(model)
            self.show_frame(0)

    def _keep_result(self, result: LazyResult | None) -> None:
        """Hold `result` as the shown one; close the one shown before and remove its files if a Run wrote them."""
        previous, self.result = self.result, result
        if previous is not None and previous is not result:
            previous.close()
            if previous.document is not None and previous.document.parent == self.results_dir:
                remove_result_files(previous.document)

    def show_frame(self, index: int) -> None:
        """Frame `index` (clamped) on the scene and the panels, in one atomic batch."""
        if self.model is None:
            return
        index = int(np.clip(index, 0, len(self.model.frames) - 1))
        with self.server.atomic():
            self.scene.show(index, self.panels.view_options())
            self.panels.show_frame(self.model, index, self.status_line())
            self.panels.show_field(self.scene.shown_field)
            self._follow_event(index)
        self.frame = index
        self.frame_changes += 1

    def _show_event(self, index: int, client: viser.ClientHandle | None) -> None:
        """The frame of event `index`, or a refusal naming the valid numbers."""
        events = self.model.events if self.model is not None else ()
        if not 0 <= index < len(events):
            valid = f"0 to {len(events) - 1}" if events else "none: this timeline has no events"
            self.notify(client, "No such event", f"event #{index}: the events are numbered {valid}", color="yellow", auto_close_seconds=4.0)
            return
        with self.server.atomic():
            self.playing = False
            self.panels.set_playing(False)
            self.show_frame(events[index].frame)

    def load_plan(self, path: Path) -> None:
        """Open a written plan (`app.plan_view`): its base scenario's preview, its candidates in the Plan tab and its
        quality map as the field *plan*; PlanError (shown as a refusal) if it cannot be read."""
        plan = load_plan_view(path)
        self.load_scenario(plan.scenario, f"plan: {path.name}")
        self.plan = plan
        n_nodes = len(self.model.geometry.marker_nodes_m) if self.model is not None else len(plan.node_scores)
        scores = np.full(n_nodes, np.nan)
        scores[: min(n_nodes, len(plan.node_scores))] = plan.node_scores[:n_nodes]
        self.scene.plan_scores = FieldValues(replace(PLAN_FIELD, label=plan.score_label, unit=plan.score_unit), scores)
        self.panels.show_plan(plan)
        self.panels.edit_line.content = f"Opened the plan *{path.name}* ({len(plan.candidates)} candidates)."

    def _load_candidate(self, rank: int, client: viser.ClientHandle | None) -> None:
        """Candidate `rank` of the open plan as the scenario (fingers where the plan put them), then its Run: the
        simulated result the plan ranked."""
        if self.plan is None:
            raise ScenarioError("no plan is open")
        self.load_scenario(self.plan.candidate_scenario(rank), f"plan candidate {rank + 1}")
        self._run(client)

    def _export_view(self, client: viser.ClientHandle, height: int, width: int) -> None:
        """A PNG of what `client`'s browser draws from its own camera, sent to it as a download."""
        try:
            image = client.get_render(height, width, transport_format="png", timeout=EXPORT_TIMEOUT_S)
        except TimeoutError:
            self.notify(client, "Export failed", f"the browser did not send its render within {EXPORT_TIMEOUT_S:g} s", color="red")
            return
        name = (self.scenario.name if self.scenario is not None else None) or "scene"
        client.send_file_download(f"{name}-frame-{self.frame}.png", png_bytes(image), save_immediately=True)

    def _export_plots(self, client: viser.ClientHandle) -> None:
        if self.model is None or self.model.plots is None:
            self.notify(client, "Nothing to export", "plots appear after a frictional or pickup run", auto_close_seconds=4.0)
            return
        name = (self.scenario.name if self.scenario is not None else None) or "result"
        client.send_file_download(f"{name}-series.csv", plots_csv(self.model).encode(), save_immediately=True)

    def status_line(self) -> str:
        model = self.model
        if model is None:
            return "**no scenario**"
        parts = [f"**{model.status}**" + (f" — {model.reason}" if model.reason else "")]
        if self.scenario is not None:
            parts.append(f"{self.scenario.name or self.scenario_label} ({self.scenario.analysis})")
        if self.edited_since_run:
            parts.append("*scenario edited since this run: Run to update*")
        if self.job is not None:
            parts.append("*solving…*")
        return "  \n".join(parts)

    def _toggle_play(self) -> None:
        if self.model is None:
            return
        self.playing = not self.playing
        if self.playing and self.frame >= len(self.model.frames) - 1:
            self.show_frame(0)
        self.panels.set_playing(self.playing)
        self._next_tick_s = time.monotonic() + 1.0 / float(self.panels.speed.value)

    def _tick(self) -> None:
        """Playback: advance one frame; stop at the end."""
        assert self.model is not None
        if self.frame >= len(self.model.frames) - 1:
            self.playing = False
            self.panels.set_playing(False)
            return
        self.show_frame(self.frame + 1)
        self._next_tick_s += 1.0 / float(self.panels.speed.value)
        self._next_tick_s = max(self._next_tick_s, time.monotonic())

    def _show_placements(self) -> None:
        if self.model is None:
            return
        geometry = self.model.geometry
        self.scene.set_placements(
            {name: geometry.marker_nodes_m[node] for name, node in self.placements.items()}, self.panels.view_options().show_gizmos
        )

    def _aim_cameras(self, preset: str = OVERVIEW) -> None:
        """Turn the camera of every open tab (and of tabs opened from now on) to `preset` at the shown frame
        (`camera.preset_view`), as drawn at the current deformation magnification."""
        if self.model is None:
            return
        frame = magnified(self.model, self.model.frames[self.frame], self.panels.view_options().deformation_scale)
        self._turn_cameras(preset_view(self.model, preset, frame))

    def _turn_cameras(self, view: CameraView) -> None:
        """Every tab's camera to `view`: its up direction first, then its position, then where it looks (the
        position setter moves the look-at point along with it)."""
        self.server.initial_camera.up = tuple(view.up_m)
        cameras = [self.server.initial_camera, *(client.camera for client in self.server.get_clients().values())]
        for camera in cameras:
            if camera is not self.server.initial_camera:
                camera.up_direction = tuple(view.up_m)
            camera.fov, camera.near, camera.far = view.fov_rad, view.near_m, view.far_m
            camera.position = tuple(view.position_m)
            camera.look_at = tuple(view.look_at_m)

    def _follow_event(self, index: int) -> None:
        """With "follow the current event" on, the cameras turn to the node of frame `index`'s first event."""
        assert self.model is not None
        step = self.model.steps[index]
        if not (self.panels.follow_event.value and step.events):
            return
        frame = magnified(self.model, self.model.frames[index], self.panels.view_options().deformation_scale)
        self._turn_cameras(event_view(self.model, frame, self.model.events[step.events[0]].node))

    # Editing.
    def _pick(self, command: PickOnSurface) -> None:
        if self.model is None:
            return
        geometry = self.model.geometry
        displacements = self.model.frames[self.frame].displacements_m
        hit = ray_surface_hit(command.origin_m, command.direction, geometry.surface_vertices_m(displacements), geometry.faces)
        if hit is None:
            self.notify(command.client, "Nothing picked", "the click ray does not meet the object", auto_close_seconds=3.0)
            return
        all_nodes = np.arange(len(geometry.marker_nodes_m))
        node = nearest_node(hit, geometry.pickable_nodes, geometry.marker_positions_m(all_nodes, displacements))
        self._edit(("fingers", str(self.panels.place.value), "node"), node, command.client)

    def _drag(self, command: DragPlacement) -> None:
        """A placement gizmo moved: while it is dragged over a 2D sheet, the live preview at the boundary
        node under it (`_live_preview`); when the drag ends, the edit, and for a frictional scenario its Run."""
        if self.model is None:
            return
        geometry = self.model.geometry
        node = nearest_node(command.position_m, geometry.pickable_nodes, geometry.marker_nodes_m)
        if command.phase != "end":
            if isinstance(self.scenario, Scenario):
                self._live_preview(command.finger, node)
            return
        self._dragged_to = None
        try:
            self._edit(("fingers", command.finger, "node"), node, command.client)
        finally:
            self._show_placements()
        if isinstance(self.scenario, Scenario) and self.scenario.analysis == "frictional" and self.job is None:
            self._run(command.client)

    def _live_preview(self, finger: str, node: int) -> None:
        """The fixed-contact solution with `finger` at `node` (contact forces, both squeezes, the min-work
        resistance to A: §3.4, §4.1), from the factorisation kept for the sheet (`_sheet_model`): no worker,
        no new mesh. The scene keeps its mesh and redraws the frame. A placement the scenario refuses shows
        nothing new; the drag's end reports it."""
        if self._dragged_to == (finger, node):
            return
        self._dragged_to = (finger, node)
        assert isinstance(self.scenario, Scenario)
        try:
            scenario, placements = self._edited(("fingers", finger, "node"), node)
        except ScenarioError:
            return
        assert isinstance(scenario, Scenario)
        model = self._sheet_model(scenario)
        preview = self._preview(scenario, placements)
        preview = replace(preview, geometry=self.model.geometry if self.model is not None else preview.geometry)
        self.show_model(live_preview(preview, solve_fixed_contacts(scenario, model.mesh, model.reduction, placements)))

    def _sheet_model(self, scenario: Scenario) -> Model:
        """The 2D scenario's mesh and factored reduction (`app.solve.build_model`), kept while the object and
        material stay the same (the live preview's every step reuses them)."""
        key = (scenario.object, scenario.material)
        if self._sheet is None or self._sheet[0] != key:
            self._sheet = (key, build_model(scenario))
        return self._sheet[1]

    def _edit(self, path: tuple[str, ...], value: Any, client: viser.ClientHandle | None) -> None:
        """Apply one edit if the resulting scenario is valid, else revert the widgets and re-raise."""
        if self.scenario is None:
            raise ScenarioError("no scenario loaded")
        try:
            scenario, placements = self._edited(path, value)
        except ScenarioError:
            self._show_scenario_widgets()
            raise
        if scenario == self.scenario:
            return
        self.scenario, self.placements = scenario, placements
        described = ".".join(path)
        if path[-1] == "node":
            described = f"{path[1]} → node {placements[path[1]]}"
        self.panels.edit_line.content = f"Edited: {described}"
        self._show_scenario_widgets()
        if self.model is not None and self.model.steps[0].phase == "preview":
            self.show_model(self._preview(scenario, placements))
        else:
            self.edited_since_run = True
            self._show_placements()
            self.panels.status.content = self.status_line()

    def _edited(self, path: tuple[str, ...], value: Any) -> tuple[AnyScenario, dict[str, int]]:
        """The scenario with one edit applied and its first contacts; ScenarioError (naming the field, from the
        scenario schema or the placement check) if invalid."""
        scenario = parse_scenario(edited_document(scenario_document(self.scenario), path, value))
        if isinstance(self.scenario, PickupScenario):
            if not isinstance(scenario, PickupScenario):
                raise ScenarioError("analysis: a 3D pickup scenario cannot change its analysis here")
            scenario = scenario.model_copy(update={"base_dir": self.scenario.base_dir})
            return scenario, first_contact_nodes(scenario, self.solid[0])
        if isinstance(scenario, PickupScenario):
            raise ScenarioError("analysis: a 2D scenario cannot become a 3D pickup here")
        return scenario, first_contacts(scenario, self.mesh)

    def _preview(self, scenario: AnyScenario, placements: dict[str, int]) -> SceneModel:
        if isinstance(scenario, PickupScenario):
            mesh, table_height_m = self.solid
            return model_from_pickup_scenario(scenario, mesh, table_height_m, placements)
        return model_from_scenario(scenario, self.mesh, placements)

    def _show_scenario_widgets(self) -> None:
        if isinstance(self.scenario, PickupScenario):
            self.panels.show_pickup_scenario(self.scenario, self.placements)
        else:
            self.panels.show_scenario(self.scenario, self.placements)

    # Solving.
    def _run(self, client: viser.ClientHandle | None) -> None:
        if self.scenario is None:
            raise ScenarioError("no scenario loaded")
        if self.job is not None:
            raise ScenarioError("a run is already in progress; cancel it first")
        self._jobs_started += 1
        run = ViewerRun(self._jobs_started, self.scenario, self.results_dir / f"run-{self._jobs_started}.json", self.submit)
        try:
            run.job = self.pool.submit(self.scenario, run, label=f"viewer-{run.number}", solve=SolveIntoStore(run.document, self._solve))
        except QueueFull as full:
            raise ScenarioError(f"{full}; run again once a solve has finished") from None
        self.job = run
        self.panels.set_running(True)
        self._progress_notes = {
            client_id: handle.add_notification("Solving", "starting…", loading=True, with_close_button=False)
            for client_id, handle in self.server.get_clients().items()
        }
        self.panels.status.content = self.status_line()

    def _finished(self, outcome: RunFinished) -> None:
        if self.job is None or outcome.job != self.job.number:
            return
        job, self.job = self.job, None
        self.panels.set_running(False)
        for note in self._progress_notes.values():
            note.remove()
        self._progress_notes = {}
        if outcome.cancelled or outcome.error is not None:
            remove_result_files(job.document)  # a worker stopped after writing them
            if outcome.cancelled:
                self.notify(None, "Run cancelled", "the timeline is unchanged", auto_close_seconds=4.0)
            else:
                self.notify(None, "Run failed", outcome.error, color="red")
            self.panels.status.content = self.status_line()
            return
        assert outcome.document is not None
        try:
            result = open_result(outcome.document)
            try:
                model = self.model_of_result(result, job.scenario)
            except BaseException:
                result.close()
                raise
        except ResultError as error:
            remove_result_files(outcome.document)
            self.notify(None, "Run failed", f"the solver's result cannot be read: {error}", color="red")
            self.panels.status.content = self.status_line()
            return
        self.edited_since_run = job.scenario != self.scenario
        self.show_model(model, result)
        summary = f"{model.status}: {model.reason} ({len(model.frames)} frames, {len(model.events)} events)"
        if model.status in SUCCESS_STATUSES:
            self.notify(None, "Solved", summary, color="green", auto_close_seconds=5.0)
        else:
            self.notify(None, f"Run ended: {model.status.replace('_', ' ')}", summary, color="yellow", auto_close_seconds=None)

    def model_of_result(self, result: LazyResult, scenario: AnyScenario) -> SceneModel:
        head = result.head
        if isinstance(head, FrictionalResult):
            return model_from_frictional_result(result)
        if isinstance(head, PickupResult):
            return model_from_pickup_result(result)
        mesh = self.mesh if scenario.object == self.scenario.object else build_mesh(scenario.object)
        return model_from_fixed_contacts(head, scenario, mesh, first_contacts(scenario, mesh))

    def notify(
        self, client: viser.ClientHandle | None, title: str, body: str, *, color: str | None = None, auto_close_seconds: float | None = 8.0
    ) -> None:
        """A notification on `client`'s tab, or on every tab when client is None."""
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for target in targets:
            target.add_notification(title, body, color=color, auto_close_seconds=auto_close_seconds)


def edited_document(document: dict, path: tuple[str, ...], value: Any) -> dict:
    """A copy of the scenario document with `path` set to `value` (removed when None). Setting a finger's
    `node` drops its `point`, and must be a whole number."""
    edited = copy.deepcopy(document)
    parent = edited
    for key in path[:-1]:
        parent = parent.setdefault(key, {})
    leaf = path[-1]
    if leaf == "node":
        if float(value) != int(value):
            raise ScenarioError(f"{'.'.join(path)}: {value} is not a whole node number")
        value = int(value)
        parent.pop("point", None)
    if value is None:
        parent.pop(leaf, None)
    else:
        parent[leaf] = value
    return edited
