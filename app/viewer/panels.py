"""The GUI panels: handles created once; callbacks only read widgets and submit commands.

Shared `server.gui`, so every browser tab sees the same controls. Writes made by the session's writer
thread fire `on_update` synchronously in that thread; `is_writer()` filters those echoes out.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from app.scenario import PickupScenario, Scenario
from app.viewer.commands import (
    Cancel,
    Command,
    EditScenario,
    LoadScenario,
    Run,
    SaveScenario,
    SelectFrame,
    SetView,
    StepEvent,
    TogglePlay,
)
from app.viewer.planar import FINGER_ORDER
from app.viewer.scene import FINGER_RGB, SLIDE_RGB, STICK_RGB, ViewOptions
from app.viewer.scene_data import SceneModel

EVENT_ROWS_SHOWN = 200
TYPING_SETTLE_S = 0.6  # a typed value from a tab is applied once its field has been still this long
SQUEEZE_KINDS = ("none", "stable", "pure", "given")
ADVERSARY_KINDS = ("none", "stable", "pure", "arbitrary")


def css(rgb: tuple[int, int, int]) -> str:
    return f"rgb({rgb[0]},{rgb[1]},{rgb[2]})"


def legend_html(bodies: tuple[str, ...] = FINGER_ORDER) -> str:
    """The scene legend for the drawn `bodies` (fingertips, and "table" when there is one)."""

    def swatch(rgb: tuple[int, int, int], text: str, shape: str = "50%") -> str:
        return (
            f'<span style="display:inline-block;width:0.8em;height:0.8em;border-radius:{shape};'
            f'background:{css(rgb)};margin:0 0.3em 0 0.8em"></span>{text}'
        )

    rows = [
        swatch(STICK_RGB, "sticking contact") + swatch(SLIDE_RGB, "sliding contact", "0"),
        "".join(swatch(FINGER_RGB[name], "table" if name == "table" else f"tip {name}", "20%") for name in bodies),
        "Arrows: the force on the object at each contact node, ending at the node (colour of the body); lines: "
        "tip-centre trajectories (before a run: the planned squeeze).",
    ]
    return '<div style="font-size:0.8em;line-height:1.8em;padding:0 0.5em">' + "<br>".join(rows) + "</div>"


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
            self.legend = gui.add_html(legend_html())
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
                        "tip_radius": gui.add_number("tip radius (m)", initial_value=0.02, step=0.001),
                        "mu": gui.add_number("μ", initial_value=0.4, step=0.05),
                    }
            with gui.add_folder("Material", expand_by_default=False):
                self.material = {
                    "E": gui.add_number("E (Pa)", initial_value=1.0e5, step=1000.0),
                    "nu": gui.add_number("ν", initial_value=0.3, step=0.01),
                    "thickness": gui.add_number("thickness (m)", initial_value=0.01, step=0.001),
                    "mass": gui.add_number("mass (kg)", initial_value=0.1, step=0.01, visible=False),
                }
            with gui.add_folder("Squeeze", expand_by_default=False) as self.squeeze_folder:
                self.squeeze_kind = gui.add_dropdown("kind", options=SQUEEZE_KINDS, initial_value="none")
                self.squeeze_depth = gui.add_number("depth (m)", initial_value=0.002, step=0.0005)
                self.squeeze_f1 = gui.add_vector2("F1 translation (m)", initial_value=(0.0, 0.0), step=0.0001)
                self.squeeze_f2 = gui.add_vector2("F2 translation (m)", initial_value=(0.0, 0.0), step=0.0001)
            with gui.add_folder("Adversary", expand_by_default=False) as self.adversary_folder:
                self.adversary_kind = gui.add_dropdown("resist with", options=ADVERSARY_KINDS, initial_value="none")
                self.adversary_translation = gui.add_vector2("A translation (m)", initial_value=(0.001, 0.0), step=0.0001)
                self.adversary_f2 = gui.add_vector2("F2 direction", initial_value=(0.0, -1.0), step=0.1)
            with gui.add_folder("Pickup (3D)", expand_by_default=False, visible=False) as self.pickup_folder:
                self.pickup_tips = {
                    "tip_radius": gui.add_number("tip radius, both (m)", initial_value=0.02, step=0.001),
                    "mu": gui.add_number("μ_F fingertips", initial_value=0.8, step=0.05),
                }
                self.pickup_plan = {
                    "d1": gui.add_vector3("d̂1 F1 squeeze direction", initial_value=(0.0, 1.0, 0.0), step=0.001),
                    "d2": gui.add_vector3("d̂2 F2 squeeze direction", initial_value=(0.0, -1.0, 0.0), step=0.001),
                    "s": gui.add_number("s (F2 speed / F1)", initial_value=1.0, step=0.05, hint="the squeeze is ρ(d̂1, s·d̂2)"),
                    "max_depth": gui.add_number("max depth ρ (m)", initial_value=0.02, step=0.001),
                    "eta": gui.add_number("η lift test", initial_value=0.2, step=0.05, hint="lift when |P|/|C| < η"),
                    "lift_height": gui.add_number("lift height (m)", initial_value=0.02, step=0.001),
                    "table_mu": gui.add_number("μ_P table", initial_value=0.8, step=0.05),
                }
        with tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            self.no_plots = gui.add_markdown("Plots appear after a frictional or pickup run.")
            self.force_plot = self._plot(gui, "Force along translation (N)")
            self.work_plot = self._plot(gui, "Accumulated work (mJ)")
        with tabs.add_tab("Events", viser.Icon.LIST):
            self.events = gui.add_markdown("No events.")
        self._bind()

    @staticmethod
    def _plot(gui: viser.GuiApi, title: str) -> viser.GuiUplotHandle:
        series = ({"label": "parameter (mm)"},) + tuple(
            {"label": name, "stroke": css(FINGER_RGB[name]), "width": 2} for name in FINGER_ORDER
        )
        zeros = np.zeros(2)
        return gui.add_uplot(
            data=(np.array([0.0, 1.0]), zeros, zeros, zeros),
            series=series,
            title=title,
            scales={"x": {"time": False, "auto": True}},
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
        on(self.play, lambda client: TogglePlay(), click=True)
        for handle in (self.speed, self.force_scale, self.deformation_scale, self.outline, self.gizmos):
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
        self.legend.content = legend_html(tuple(model.tips) + (("table",) if model.table_height_m is not None else ()))
        plots = model.plots
        self.no_plots.visible = plots is None
        for handle, curves, unit in (
            (self.force_plot, plots.force_along_translation_n if plots else None, 1.0),
            (self.work_plot, plots.work_j if plots else None, 1e3),
        ):
            handle.visible = plots is not None
            if plots is not None and len(plots.x) >= 2:
                handle.data = (plots.x * 1e3, *(unit * curves.get(name, np.zeros(len(plots.x))) for name in FINGER_ORDER))

    def show_frame(self, model: SceneModel, index: int, status: str) -> None:
        step = model.steps[index]
        self.frame.value = index
        self.frame_label.content = (
            f"**{step.label}**  \n{step.phase}, parameter {step.parameter * 1e3:.4g} mm, frame {index + 1} of {len(model.steps)}"
        )
        self.status.content = status
        self.events.content = event_table(model, index)

    def view_options(self) -> ViewOptions:
        return ViewOptions(
            force_scale=float(self.force_scale.value),
            deformation_scale=float(self.deformation_scale.value),
            show_outline=bool(self.outline.value),
            show_gizmos=bool(self.gizmos.value),
        )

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


def event_table(model: SceneModel, index: int) -> str:
    """Markdown table of the model's events; rows of the shown frame marked ▶."""
    if not model.events:
        return "No events."
    rows = ["| | # | frame | type | finger | node | p (mm) | phase |", "|---|---|---|---|---|---|---|---|"]
    for k, event in enumerate(model.events[:EVENT_ROWS_SHOWN]):
        mark = "▶" if event.frame == index else ""
        rows.append(
            f"| {mark} | {k} | {event.frame} | {event.kind} | {event.finger} | {event.node} | {event.parameter * 1e3:.4g} | {event.phase} |"
        )
    if len(model.events) > EVENT_ROWS_SHOWN:
        rows.append(f"\n… and {len(model.events) - EVENT_ROWS_SHOWN} more")
    return "\n".join(rows)
