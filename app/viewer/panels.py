"""The GUI panels: handles created once; callbacks only read widgets and submit commands.

Shared `server.gui`, so every browser tab sees the same controls. Writes made by the session's writer
thread fire `on_update` synchronously in that thread; `is_writer()` filters those echoes out.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app.plan_view import PlanView
from app.scenario import PickupScenario, Scenario
from app.viewer.commands import (
    Cancel,
    Command,
    EditScenario,
    ExportPlots,
    ExportView,
    LoadCandidate,
    LoadPlan,
    LoadScenario,
    Run,
    SaveScenario,
    SelectFrame,
    SetCamera,
    SetView,
    ShowEvent,
    StepEvent,
    TogglePlay,
)
from app.viewer.camera import OVERVIEW, available_presets
from app.viewer.planar import FINGER_ORDER
from app.viewer.fields import FIELDS, colour_bar_html
from app.viewer.scene import (
    ARROW_RGB,
    CENTER_OF_MASS_RGB,
    FINGER_RGB,
    PLAN_FIELD,
    SLIDE_RGB,
    STICK_RGB,
    TRAJECTORY_RGB,
    ShownField,
    ViewOptions,
)
from app.viewer.scene_data import EVENT_NAMES, SceneModel, body_label

EVENT_ROWS_SHOWN = 200
TYPING_SETTLE_S = 0.6  # a typed value from a tab is applied once its field has been still this long
SQUEEZE_KINDS = ("none", "stable", "pure", "given")
ADVERSARY_KINDS = ("none", "stable", "pure", "arbitrary")
LENGTH_STEP_M = 1e-5  # a length field shows (and steps by) 10 µm, so that a value such as 0.00068 m shows as entered


def css(rgb: tuple[int, int, int]) -> str:
    return f"rgb({rgb[0]},{rgb[1]},{rgb[2]})"


def swatch(rgb: tuple[int, int, int], text: str, shape: str = "50%", width: str = "0.8em", height: str = "0.8em") -> str:
    """A coloured glyph (circle, square, bar) followed by its meaning."""
    return (
        f'<span style="display:inline-block;width:{width};height:{height};border-radius:{shape};'
        f'background:{css(rgb)};margin:0 0.3em 0 0.8em;vertical-align:middle"></span>{text}'
    )


def legend_html(bodies: tuple[str, ...] = FINGER_ORDER, center_of_mass: bool = False) -> str:
    """The scene legend for the drawn `bodies` (fingertips, and "table" when there is one): every glyph the
    scene draws, with what it means."""
    fingers = tuple(name for name in bodies if name != "table")
    rows = [
        swatch(STICK_RGB, "sticking contact") + swatch(SLIDE_RGB, "sliding contact", "0"),
        "".join(swatch(FINGER_RGB[name], "table" if name == "table" else f"tip {body_label(name)}", "20%") for name in bodies),
        "".join(swatch(FINGER_RGB[name], f"first contact of {body_label(name)} (scenario)", "50%", "0.55em", "0.55em") for name in fingers),
        "".join(swatch(ARROW_RGB[name], f"force on the object from {body_label(name)}", "0", "1.6em", "0.25em") for name in bodies),
        "".join(swatch(TRAJECTORY_RGB[name], f"tip-centre path of {body_label(name)}", "0", "1.6em", "0.12em") for name in fingers),
        "Arrows end at the contact node; before a run the paths are the planned squeeze.",
    ]
    if center_of_mass:
        rows.insert(-1, swatch(CENTER_OF_MASS_RGB, "the object's centre-of-mass path over the run", "0", "1.6em", "0.12em"))
    return '<div style="font-size:0.8em;line-height:1.8em;padding:0 0.5em">' + "<br>".join(rows) + "</div>"


def arrow_scale_text(metres_per_newton: float) -> str:
    """What an arrow's length means, in newtons per centimetre of arrow (empty when there is no force)."""
    if metres_per_newton <= 0:
        return "*no contact force to draw*"
    return f"Arrow scale: 1 cm of arrow = **{0.01 / metres_per_newton:.3g} N** on the object"


EVENT_FILTER_ALL = "all"
NO_PLAN = "No plan open: give a plan file (`softgrasp plan SCENARIO -o plan.json`) and *Open plan*, or start with `softgrasp view --plan plan.json`."


def event_kind_options() -> tuple[str, ...]:
    return (EVENT_FILTER_ALL, *(f"{kind} {name}" for kind, name in EVENT_NAMES.items()))


def event_key_markdown() -> str:
    """The events' letters spelled out (the thesis' A–D), and the adversary's name."""
    key = " · ".join(f"**{kind}** {name}" for kind, name in EVENT_NAMES.items())
    return f"Key: {key}. The adversary finger is named *adversary A*."


def frame_parameter_text(phase: str, parameter: float) -> str:
    """A frame's parameter in its own unit: the rest phase's is a load factor (gravity applied from 0 to
    1), every other phase's is a finger travel in mm."""
    if phase == "rest":
        return f"load factor {parameter:.4g}"
    return f"parameter {parameter_value_text(phase, parameter)}"


def parameter_value_text(phase: str, parameter: float) -> str:
    """The parameter alone, compact (the events table's column): "0.5" of load factor or "2.101 mm"."""
    return f"{parameter:.4g}" if phase == "rest" else f"{parameter * 1e3:.4g} mm"


class Panels:
    """Every GUI handle of the viewer, grouped by tab."""

    def __init__(self, server: viser.ViserServer, submit: Callable[[Command], None], is_writer: Callable[[], bool]) -> None:
        self._submit = submit
        self._is_writer = is_writer
        self._typing: dict[int, threading.Timer] = {}
        self._typing_lock = threading.Lock()
        gui = server.gui
        self.status = gui.add_markdown("**loading…**")
        self.edit_line = gui.add_markdown("")
        self.run = gui.add_button("Run", icon=viser.Icon.PLAYER_PLAY, color="green", hint="solve the scenario in the background")
        self.cancel = gui.add_button("Cancel run", icon=viser.Icon.PLAYER_STOP, color="red", visible=False)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Timeline", viser.Icon.TIMELINE):
            self.frame = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0)
            self.frame_label = gui.add_markdown("")
            self.camera = gui.add_dropdown("Camera", options=(OVERVIEW,), initial_value=OVERVIEW, hint="turn every tab's camera to a view")
            self.follow_event = gui.add_checkbox(
                "Follow the current event", initial_value=False, hint="the camera turns to each event's node"
            )
            self.previous_event = gui.add_button("◀ previous event")
            self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.next_event = gui.add_button("next event ▶")
            self.speed = gui.add_slider("Speed (frames/s)", min=0.5, max=30.0, step=0.5, initial_value=4.0)
            self.force_scale = gui.add_slider("Force arrows ×", min=0.1, max=5.0, step=0.1, initial_value=1.0)
            self.deformation_scale = gui.add_slider(
                "Deformation ×",
                min=1.0,
                max=20.0,
                step=1.0,
                initial_value=1.0,
                hint="magnifies displacements and tip travel (display only)",
            )
            self.outline = gui.add_checkbox("Undeformed outline", initial_value=False)
            self.field = gui.add_dropdown("Colour by", options=tuple(spec.label for spec in FIELDS), initial_value=FIELDS[0].label)
            self.colour_bar = gui.add_html("")
            self.mesh_edges = gui.add_checkbox("Mesh edges", initial_value=False)
            self.legend = gui.add_html(legend_html())
            self.arrow_scale = gui.add_markdown("")
            self.export_view = gui.add_button("Export PNG of this view", icon=viser.Icon.PHOTO, hint="as your browser draws it")
        with tabs.add_tab("Edit", viser.Icon.PENCIL):
            self.source = gui.add_dropdown("Scenario", options=("(none)",))
            self.load = gui.add_button("Load scenario", icon=viser.Icon.FOLDER_OPEN)
            self.save_name = gui.add_text("Save as", initial_value="my_scenario")
            self.save = gui.add_button("Save scenario", icon=viser.Icon.DEVICE_FLOPPY)
            self.place = gui.add_dropdown("Click places", options=FINGER_ORDER, initial_value="F1")
            gui.add_markdown(
                "Click the object to put that finger's first contact on the nearest boundary (2D) or surface (3D) node, or tick *Placement gizmos* and drag one."
            )
            self.gizmos = gui.add_checkbox("Placement gizmos", initial_value=False)
            self.finger_inputs: dict[str, dict[str, viser.GuiInputHandle]] = {}
            self.finger_folders: dict[str, viser.GuiFolderHandle] = {}
            for name in FINGER_ORDER:
                with gui.add_folder(f"Finger {name}", expand_by_default=False) as folder:
                    self.finger_folders[name] = folder
                    self.finger_inputs[name] = {
                        "node": gui.add_number("node", initial_value=-1, step=1),
                        "tip_radius": gui.add_number("tip radius (m)", initial_value=0.02, step=LENGTH_STEP_M),
                        "mu": gui.add_number("μ", initial_value=0.4, step=0.05),
                    }
            with gui.add_folder("Material", expand_by_default=False):
                self.material = {
                    "E": gui.add_number("E (Pa)", initial_value=1.0e5, step=1000.0),
                    "nu": gui.add_number("ν", initial_value=0.3, step=0.01),
                    "thickness": gui.add_number("thickness (m)", initial_value=0.01, step=LENGTH_STEP_M),
                    "mass": gui.add_number("mass (kg)", initial_value=0.1, step=0.01, visible=False),
                }
            with gui.add_folder("Squeeze", expand_by_default=False) as self.squeeze_folder:
                self.squeeze_kind = gui.add_dropdown("kind", options=SQUEEZE_KINDS, initial_value="none")
                self.squeeze_depth = gui.add_number("depth (m)", initial_value=0.002, step=LENGTH_STEP_M)
                self.squeeze_f1 = gui.add_vector2("F1 translation (m)", initial_value=(0.0, 0.0), step=LENGTH_STEP_M)
                self.squeeze_f2 = gui.add_vector2("F2 translation (m)", initial_value=(0.0, 0.0), step=LENGTH_STEP_M)
            with gui.add_folder("Adversary", expand_by_default=False) as self.adversary_folder:
                self.adversary_kind = gui.add_dropdown("resist with", options=ADVERSARY_KINDS, initial_value="none")
                self.adversary_translation = gui.add_vector2("A translation (m)", initial_value=(0.001, 0.0), step=LENGTH_STEP_M)
                self.adversary_f2 = gui.add_vector2("F2 direction", initial_value=(0.0, -1.0), step=0.1)
            with gui.add_folder("Pickup (3D)", expand_by_default=False, visible=False) as self.pickup_folder:
                self.pickup_tips = {
                    "tip_radius": gui.add_number("tip radius, both (m)", initial_value=0.02, step=LENGTH_STEP_M),
                    "mu": gui.add_number("μ_F fingertips", initial_value=0.8, step=0.05),
                }
                self.pickup_plan = {
                    "d1": gui.add_vector3("d̂1 F1 squeeze direction", initial_value=(0.0, 1.0, 0.0), step=0.001),
                    "d2": gui.add_vector3("d̂2 F2 squeeze direction", initial_value=(0.0, -1.0, 0.0), step=0.001),
                    "s": gui.add_number("s (F2 speed / F1)", initial_value=1.0, step=0.05, hint="the squeeze is ρ(d̂1, s·d̂2)"),
                    "max_depth": gui.add_number("max depth ρ (m)", initial_value=0.02, step=LENGTH_STEP_M),
                    "eta": gui.add_number("η lift test", initial_value=0.2, step=0.05, hint="lift when |P|/|C| < η"),
                    "lift_height": gui.add_number("lift height (m)", initial_value=0.02, step=LENGTH_STEP_M),
                    "table_mu": gui.add_number("μ_P table", initial_value=0.8, step=0.05),
                }
        with tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            self.no_plots = gui.add_markdown("Plots appear after a frictional or pickup run.")
            self.force_plot = self._plot(gui, "Force along the finger's translation", "force (N)")
            self.work_plot = self._plot(gui, "Work done on the object", "work (mJ)")
            self.export_plots = gui.add_button("Export CSV of the plotted series", icon=viser.Icon.FILE_SPREADSHEET, visible=False)
        with tabs.add_tab("Plan", viser.Icon.TARGET):
            self.plan_summary = gui.add_markdown(NO_PLAN)
            self.plan_path = gui.add_text("Plan file", initial_value="", hint="a plan written by softgrasp plan -o (its .h5 beside it)")
            self.open_plan = gui.add_button("Open plan", icon=viser.Icon.FOLDER_OPEN)
            self.candidate = gui.add_dropdown("Candidate", options=("(no plan)",), disabled=True)
            self.load_candidate = gui.add_button("Load candidate and run it", icon=viser.Icon.PLAYER_PLAY, disabled=True)
        with tabs.add_tab("Events", viser.Icon.LIST):
            gui.add_markdown(event_key_markdown())
            self.event_kind = gui.add_dropdown("Type", options=event_kind_options(), initial_value=EVENT_FILTER_ALL)
            self.event_body = gui.add_dropdown("Body", options=(EVENT_FILTER_ALL,), initial_value=EVENT_FILTER_ALL)
            self.event_number = gui.add_number("Event #", initial_value=0, min=0, step=1)
            self.go_to_event = gui.add_button("Show its frame", hint="the frame where event # happens (the # column)")
            self.events = gui.add_markdown("No events.")
        self._bind()

    @staticmethod
    def _plot(gui: viser.GuiApi, title: str, y_label: str) -> viser.GuiUplotHandle:
        zeros = np.zeros(2)
        return gui.add_uplot(
            data=(np.array([0.0, 1.0]), zeros),
            series=plot_series(("F1",)),
            title=title,
            scales={"x": {"time": False, "auto": True}, "y": {"auto": True}},
            axes=({"label": PLOT_X_LABEL}, {"label": y_label}),
            legend={"show": True},
            aspect=1.3,
            visible=False,
        )

    def _bind(self) -> None:
        """Attach thin callbacks: each reads widgets and submits one command."""

        def on(handle: Any, make: Callable[[Any], Command | None], click: bool = False, typed: bool = False) -> None:
            def callback(event: viser.GuiEvent) -> None:
                if self._is_writer():
                    return
                if typed and event.client is not None:
                    self._after_typing(handle, lambda: make(event.client))
                    return
                command = make(event.client)
                if command is not None:
                    self._submit(command)

            (handle.on_click if click else handle.on_update)(callback)

        on(self.run, lambda client: Run(client), click=True)
        on(self.cancel, lambda client: Cancel(client), click=True)
        on(self.frame, lambda client: SelectFrame(int(self.frame.value)))
        on(self.previous_event, lambda client: StepEvent(-1), click=True)
        on(self.next_event, lambda client: StepEvent(+1), click=True)
        on(self.go_to_event, lambda client: ShowEvent(int(self.event_number.value), client), click=True)
        on(self.camera, lambda client: SetCamera(str(self.camera.value), client))
        on(
            self.open_plan,
            lambda client: LoadPlan(Path(str(self.plan_path.value)), client) if str(self.plan_path.value).strip() else None,
            click=True,
        )
        on(self.load_candidate, lambda client: LoadCandidate(self.candidate_rank(), client), click=True)
        on(self.follow_event, lambda client: SetView())
        on(self.export_view, lambda client: ExportView(client) if client is not None else None, click=True)
        on(self.export_plots, lambda client: ExportPlots(client) if client is not None else None, click=True)
        for handle in (self.event_kind, self.event_body):
            on(handle, lambda client: SetView())
        on(self.play, lambda client: TogglePlay(), click=True)
        for handle in (self.speed, self.force_scale, self.deformation_scale, self.outline, self.gizmos, self.field, self.mesh_edges):
            on(handle, lambda client: SetView())
        on(self.load, lambda client: LoadScenario(self.source.value, client), click=True)
        on(self.save, lambda client: SaveScenario(self.save_name.value, client), click=True)
        for name, inputs in self.finger_inputs.items():
            for field, handle in inputs.items():
                on(
                    handle,
                    lambda client, name=name, field=field, handle=handle: EditScenario(("fingers", name, field), handle.value, client),
                    typed=True,
                )
        for key, handle in self.material.items():
            on(handle, lambda client, key=key, handle=handle: EditScenario(("material", key), float(handle.value), client), typed=True)
        for handle in (self.squeeze_kind, self.squeeze_depth, self.squeeze_f1, self.squeeze_f2):
            on(handle, lambda client: EditScenario(("squeeze",), self.squeeze_section(), client), typed=handle is not self.squeeze_kind)
        for handle in (self.adversary_kind, self.adversary_translation, self.adversary_f2):
            on(
                handle,
                lambda client: EditScenario(("adversary",), self.adversary_section(), client),
                typed=handle is not self.adversary_kind,
            )
        for key, handle in self.pickup_tips.items():
            on(handle, lambda client, key=key, handle=handle: EditScenario(("fingers", key), float(handle.value), client), typed=True)
        for key, handle in self.pickup_plan.items():
            on(handle, lambda client, key=key, handle=handle: EditScenario(("pickup", key), widget_value(handle.value), client), typed=True)

    def _after_typing(self, handle: Any, make: Callable[[], Command | None]) -> None:
        """Submit `make()` once `handle` has not changed for TYPING_SETTLE_S: a tab sends a number input's value
        at every keystroke, and "0" on the way to "0.35" must not be refused (nor revert the field)."""
        with self._typing_lock:
            pending = self._typing.pop(id(handle), None)
            if pending is not None:
                pending.cancel()
            timer = threading.Timer(TYPING_SETTLE_S, self._typed, args=(id(handle), make))
            timer.daemon = True
            self._typing[id(handle)] = timer
            timer.start()

    def _typed(self, key: int, make: Callable[[], Command | None]) -> None:
        with self._typing_lock:
            self._typing.pop(key, None)
        command = make()
        if command is not None:
            self._submit(command)

    # Widgets → scenario sections (read in callbacks).
    def squeeze_section(self) -> dict | None:
        kind = self.squeeze_kind.value
        if kind == "none":
            return None
        if kind == "given":
            return {"kind": kind, "F1": list(self.squeeze_f1.value), "F2": list(self.squeeze_f2.value)}
        return {"kind": kind, "depth": float(self.squeeze_depth.value)}

    def adversary_section(self) -> dict | None:
        kind = self.adversary_kind.value
        if kind == "none":
            return None
        section: dict = {"translation": list(self.adversary_translation.value), "kind": kind}
        if kind == "arbitrary":
            section["f2_direction"] = list(self.adversary_f2.value)
        return section

    # Writer side: state → widgets.
    def show_scenario(self, scenario: Scenario, placements: dict[str, int]) -> None:
        """Set every edit widget from a 2D scenario (also reverts a refused edit)."""
        self._show_analysis(pickup=False)
        for name, inputs in self.finger_inputs.items():
            finger = getattr(scenario.fingers, name)
            inputs["node"].value = placements.get(name, -1)
            if finger is not None:
                inputs["tip_radius"].value = finger.tip_radius
                inputs["mu"].value = finger.mu
        for key in ("E", "nu", "thickness"):
            self.material[key].value = getattr(scenario.material, key)
        squeeze = scenario.squeeze
        self.squeeze_kind.value = "none" if squeeze is None else squeeze.kind
        if squeeze is not None and squeeze.depth is not None:
            self.squeeze_depth.value = squeeze.depth
        if squeeze is not None and squeeze.F1 is not None:
            self.squeeze_f1.value, self.squeeze_f2.value = squeeze.F1, squeeze.F2
        self.squeeze_depth.visible = self.squeeze_kind.value in ("stable", "pure")
        self.squeeze_f1.visible = self.squeeze_f2.visible = self.squeeze_kind.value == "given"
        adversary = scenario.adversary
        self.adversary_kind.value = "none" if adversary is None else adversary.kind
        if adversary is not None:
            self.adversary_translation.value = adversary.translation
            if adversary.f2_direction is not None:
                self.adversary_f2.value = adversary.f2_direction
        self.adversary_translation.visible = adversary is not None
        self.adversary_f2.visible = adversary is not None and adversary.kind == "arbitrary"

    def show_pickup_scenario(self, scenario: PickupScenario, placements: dict[str, int]) -> None:
        """Set the widgets of a 3D pickup scenario: F1/F2 nodes, material with mass, the tips' shared
        radius and μ_F, and Algorithm 2's plan (also reverts a refused edit)."""
        self._show_analysis(pickup=True)
        for name in ("F1", "F2"):
            self.finger_inputs[name]["node"].value = placements.get(name, -1)
        for key in ("E", "nu", "mass"):
            self.material[key].value = getattr(scenario.material, key)
        for key, handle in self.pickup_tips.items():
            handle.value = getattr(scenario.fingers, key)
        for key, handle in self.pickup_plan.items():
            handle.value = getattr(scenario.pickup, key)

    def _show_analysis(self, pickup: bool) -> None:
        """Show the widgets that apply to a 3D pickup (True) or a 2D scenario (False)."""
        self.finger_folders["A"].visible = not pickup
        for name in ("F1", "F2"):
            self.finger_inputs[name]["tip_radius"].visible = self.finger_inputs[name]["mu"].visible = not pickup
        self.material["thickness"].visible = not pickup
        self.material["mass"].visible = pickup
        self.squeeze_folder.visible = self.adversary_folder.visible = not pickup
        self.pickup_folder.visible = pickup
        fingers = ("F1", "F2") if pickup else FINGER_ORDER
        if tuple(self.place.options) != fingers:
            self.place.options = fingers
            self.place.value = fingers[0]

    def show_sources(self, labels: list[str], selected: str | None) -> None:
        self.source.options = tuple(labels) or ("(none)",)
        if selected in labels:
            self.source.value = selected

    def show_model(self, model: SceneModel) -> None:
        """Timeline range and marks, plots and the event table of a newly loaded model."""
        last = len(model.steps) - 1
        self.frame.max = max(last, 1)
        self.frame.disabled = last == 0
        self.frame.value = 0
        marks = sorted({e.frame for e in model.events})
        self.frame.marks = tuple(marks[:60]) if marks else None
        self.camera.options = available_presets(model)
        self.camera.value = OVERVIEW
        bodies = tuple(model.tips) + (("table",) if model.table_height_m is not None else ())
        self.legend.content = legend_html(bodies, center_of_mass=model.center_of_mass_m is not None)
        present = tuple(
            sorted({e.finger for e in model.events}, key=lambda name: (name not in bodies, bodies.index(name) if name in bodies else 0))
        )
        self.event_body.options = (EVENT_FILTER_ALL, *(body_label(name) for name in present))
        self.event_body.value = EVENT_FILTER_ALL
        self.event_number.max = max(len(model.events) - 1, 0)
        plots = model.plots
        self.no_plots.visible = plots is None
        self.export_plots.visible = plots is not None
        for handle, curves, unit in (
            (self.force_plot, plots.force_along_translation_n if plots else None, 1.0),
            (self.work_plot, plots.work_j if plots else None, 1e3),
        ):
            handle.visible = plots is not None
            if plots is not None and curves is not None and len(plots.x) >= 2:
                names = tuple(name for name in FINGER_ORDER if name in curves)
                values = [unit * curves[name] for name in names]
                handle.series = plot_series(names)
                handle.scales = {"x": {"time": False, "auto": True}, "y": {"auto": False, "range": padded_range(values)}}
                handle.data = (plots.x * 1e3, *values)

    def show_frame(self, model: SceneModel, index: int, status: str) -> None:
        step = model.steps[index]
        self.frame.value = index
        self.frame_label.content = (
            f"**{step.label}**  \n{step.phase}, {frame_parameter_text(step.phase, step.parameter)}, frame {index + 1} of {len(model.steps)}"
            + (f"  \n{lift_readout(model, index)}" if model.table_height_m is not None else "")
        )
        self.status.content = status
        self.arrow_scale.content = arrow_scale_text(model.force_scale_m_per_n * float(self.force_scale.value))
        self.events.content = event_table(model, index, self.event_kind_filter(), self.event_body_filter())

    def event_kind_filter(self) -> str | None:
        """The event letter the table is filtered by (None: every type)."""
        value = str(self.event_kind.value)
        return None if value == EVENT_FILTER_ALL else value.split(" ", 1)[0]

    def event_body_filter(self) -> str | None:
        """The body the table is filtered by, as the results name it (None: every body)."""
        value = str(self.event_body.value)
        return None if value == EVENT_FILTER_ALL else "A" if value == body_label("A") else value

    def view_options(self) -> ViewOptions:
        return ViewOptions(
            force_scale=float(self.force_scale.value),
            deformation_scale=float(self.deformation_scale.value),
            show_outline=bool(self.outline.value),
            show_gizmos=bool(self.gizmos.value),
            field=next((spec.key for spec in FIELDS if spec.label == self.field.value), PLAN_FIELD.key),
            show_mesh_edges=bool(self.mesh_edges.value),
        )

    def show_plan(self, plan: PlanView) -> None:
        """The Plan tab of an open plan, and its quality map offered under *Colour by*."""
        self.plan_path.value = str(plan.path)
        best = "higher is better" if plan.higher_is_better else "lower is better"
        self.plan_summary.content = (
            f"**{plan.path.name}**: {plan.analysis} plan of *{plan.scenario.name or 'scenario'}*, "
            f"{len(plan.candidates)} simulated candidates, best first. *Colour by* → {plan.score_label.replace('*', '∗')} "
            f"({plan.score_unit}, {best}) draws its quality map as squares on the candidate nodes; grey nodes are in no such pair."
        )
        self.candidate.options = tuple(row.caption for row in plan.candidates) or ("(no candidate)",)
        self.candidate.value = self.candidate.options[0]
        self.candidate.disabled = self.load_candidate.disabled = not plan.candidates
        self.field.options = (*(spec.label for spec in FIELDS), plan.score_label)

    def candidate_rank(self) -> int:
        """The rank (0 best) of the candidate chosen in the Plan tab."""
        return max(list(self.candidate.options).index(self.candidate.value), 0) if self.candidate.value in self.candidate.options else 0

    def show_field(self, shown: ShownField | None) -> None:
        """The colour bar of the field the object is coloured by (hidden when it is plain)."""
        if shown is None:
            self.colour_bar.content = ""
            return
        if shown.smallest is None or shown.largest is None:
            spread = "no value in this frame"
        else:
            zero = 1e-9 * max(abs(shown.low), abs(shown.high))  # round-off of a zero value (a contact with no force yet)
            smallest, largest = (0.0 if abs(v) < zero else v for v in (shown.smallest, shown.largest))
            spread = f"this frame: {smallest:.4g} to {largest:.4g} {shown.spec.unit}"
        note = f'<div style="font-size:0.75em;padding:0 0.6em;color:#555">{spread}; grey: no value</div>'
        self.colour_bar.content = colour_bar_html(shown.low, shown.high, shown.spec.label, shown.spec.unit) + note

    def set_running(self, running: bool) -> None:
        self.run.disabled = running
        self.cancel.visible = running

    def set_playing(self, playing: bool) -> None:
        self.play.label = "Pause" if playing else "Play"
        self.play.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY


def widget_value(value: Any) -> Any:
    """A widget's value as scenario JSON: vectors as lists of floats, numbers as floats."""
    if isinstance(value, (tuple, list, np.ndarray)):
        return [float(v) for v in value]
    return float(value)


PLOT_X_LABEL = "finger travel (mm)"


def plot_series(names: tuple[str, ...]) -> tuple[dict, ...]:
    """uPlot series: the x axis, then one curve per finger in `names` (its colour)."""
    return ({"label": PLOT_X_LABEL},) + tuple({"label": body_label(name), "stroke": css(FINGER_RGB[name]), "width": 2} for name in names)


def padded_range(curves: list[np.ndarray]) -> tuple[float, float]:
    """A y range holding every curve with 8 % headroom above and below (uPlot's own range can cut a
    curve's top at the frame), never empty."""
    values = np.concatenate([np.asarray(c, dtype=float).ravel() for c in curves]) if curves else np.zeros(1)
    values = values[np.isfinite(values)]
    low, high = (float(values.min()), float(values.max())) if len(values) else (0.0, 1.0)
    span = high - low if high > low else max(abs(high), 1.0)
    return (low - 0.08 * span, high + 0.08 * span)


def lift_readout(model: SceneModel, index: int) -> str:
    """The lift of frame `index` in mm: the object's lowest point above the table (its gap; 0 while it
    stands on it) and its centre of mass above the table."""
    frame = model.frames[index]
    geometry = model.geometry
    assert model.table_height_m is not None
    lowest = float((geometry.rest_vertices_m[:, 2] + frame.displacements_m[geometry.vertex_node, 2]).min())
    line = f"gap to the table **{max(lowest - model.table_height_m, 0.0) * 1e3:.3g} mm**"
    if model.node_mass_fractions is not None:
        height = float(model.node_mass_fractions @ (geometry.marker_nodes_m[:, 2] + frame.displacements_m[:, 2]))
        line += f", centre of mass {(height - model.table_height_m) * 1e3:.4g} mm above the table"
    return line


def plots_csv(model: SceneModel) -> str:
    """The plotted series as CSV, a row per frame: frame, phase, the phase's parameter in its unit, the
    accumulated finger travel (mm), then each finger's force along its translation (N) and work (mJ)."""
    plots = model.plots
    if plots is None:
        return ""
    names = [name for name in FINGER_ORDER if name in plots.force_along_translation_n]
    header = ["frame", "phase", "parameter", "parameter_unit", "finger_travel_mm"]
    header += [f"force_{name}_N" for name in names] + [f"work_{name}_mJ" for name in names]
    lines = [",".join(header)]
    for k, step in enumerate(model.steps):
        value, unit = (step.parameter, "load factor") if step.phase == "rest" else (step.parameter * 1e3, "mm")
        row = [str(k), step.phase, f"{value:.9g}", unit, f"{plots.x[k] * 1e3:.9g}"]
        row += [f"{plots.force_along_translation_n[name][k]:.9g}" for name in names]
        row += [f"{plots.work_j[name][k] * 1e3:.9g}" for name in names]
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"


def event_table(model: SceneModel, index: int, kind: str | None = None, body: str | None = None) -> str:
    """Markdown table of the model's events, filtered by type letter `kind` and `body` (None: all); rows of
    the shown frame marked ▶, numbered as in the whole list (the number "Show its frame" takes)."""
    if not model.events:
        return "No events."
    chosen = [(k, e) for k, e in enumerate(model.events) if (kind is None or e.kind == kind) and (body is None or e.finger == body)]
    if not chosen:
        return f"No events of this type and body (of {len(model.events)})."
    rows = ["| | # | frame | event | body | node | at | phase |", "|---|---|---|---|---|---|---|---|"]
    for k, event in chosen[:EVENT_ROWS_SHOWN]:
        mark = "▶" if event.frame == index else ""
        name = f"{EVENT_NAMES.get(event.kind, event.kind)} ({event.kind})"
        rows.append(
            f"| {mark} | {k} | {event.frame} | {name} | {body_label(event.finger)} | {event.node} | "
            f"{parameter_value_text(event.phase, event.parameter)} | {event.phase} |"
        )
    rows.append(f"\n{len(chosen)} of {len(model.events)} events")
    if len(chosen) > EVENT_ROWS_SHOWN:
        rows[-1] += f"; the first {EVENT_ROWS_SHOWN} shown: filter by type or body"
    return "\n".join(rows)
