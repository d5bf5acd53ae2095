"""The control panel (viser GUI), shared by every browser: an operator's console. Clock with the
requested and the real speed, pause; when the run ends, its summary with "save trace" and
"restart"; the fleet table; the alarm list with an acknowledge button per alarm and "raise
alarm"; the event log; the allocator; the twin's link; live metrics with small plots; the
legend; layers. In replay, a time slider instead of the plant's controls.

What a control does is the controller's business (:mod:`web_viewer.app`); the panel only shows
frames and forwards clicks. Every text it shows comes from :mod:`web_viewer.console`.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence

import numpy as np
import viser

from .console import (
    TASK_SORTS,
    AlarmBook,
    EventLog,
    TaskBook,
    alarms_markdown,
    fleet_markdown,
    fleet_rows,
    format_clock,
    headline_markdown,
    history_markdown,
    legend_html,
    parse_clock,
    speed_line,
    tasks_markdown,
)
from .frames import Frame, MetricsView
from .scene import LAYERS, SceneView

__all__ = ["Panel", "format_clock", "metrics_markdown"]

_SERIES_COLORS = ("#1f6fe5", "#e58a1f", "#d62728", "#2ca02c", "#9467bd", "#8c564b")
#: At most this many acknowledge buttons at once (the oldest alarms first).
MAX_ACK_BUTTONS = 6
#: The docked panel's width: at 1600 px the yard keeps about 1000 px beside it.
PANEL_WIDTH_PX = 600
#: Compact tables, so that the fleet, the alarms and the open tasks fit on one screen.
CONSOLE_CSS = """<style>
.viser-gui table, [class*="Markdown"] table { font-size: 0.82em; border-collapse: collapse; }
.viser-gui td, .viser-gui th, [class*="Markdown"] td, [class*="Markdown"] th {
  padding: 0.5px 5px !important; line-height: 1.25; white-space: nowrap; }
</style>"""


class Panel:
    """The GUI of one viewer. ``mode`` is "live" or "replay". The ``on_*`` attributes are
    what the controls call; the viewer sets them."""

    def __init__(
        self,
        server: viser.ViserServer,
        scene: SceneView,
        *,
        mode: str,
        title: str,
        speed: float,
        horizon_s: float,
        levels: int,
        policies: Sequence[str] = (),
        policy: str = "",
        ghost_threshold_m: float = 0.5,
        span: tuple[float, float] = (0.0, 0.0),
    ):
        self.server, self.scene, self.mode = server, scene, mode
        self.horizon_s, self.levels = horizon_s, levels
        self._init_state()
        self._build_header(title, speed, span)
        self._build_tabs(policies, policy, ghost_threshold_m)

    def _init_state(self) -> None:
        """The panel's state before any widget: the callbacks (none yet), the books, the
        last times shown."""
        self.paused = False
        self.behind = False  # the last clock line warned that the plant falls behind
        self.on_speed: Callable[[float], None] = lambda _x: None
        self.on_paused: Callable[[bool], None] = lambda _p: None
        self.on_policy: Callable[[str], None] = lambda _n: None
        self.on_alarm: Callable[[int], None] = lambda _p: None
        self.on_threshold: Callable[[float], None] = lambda _m: None
        self.on_seek: Callable[[float], None] = lambda _t: None
        self.on_ack: Callable[[int], None] = lambda _t: None
        self.on_save: Callable[[], None] = lambda: None
        self.on_restart: Callable[[], None] = lambda: None
        self.alarms = AlarmBook()
        self.log = EventLog()
        self._ack_buttons: dict[int, viser.GuiButtonHandle] = {}
        self._last_metrics = 0.0
        self._last_plot = 0.0
        self._log_seen = -1
        self._last_t = 0.0
        self.tasks = TaskBook()
        self.task_sort = "age"

    def _build_header(self, title: str, speed: float, span: tuple[float, float]) -> None:
        """The theme and dock, the title, the clock, speed and pause (and, replaying, the
        time slider), the run's summary."""
        gui = self.server.gui
        gui.configure_theme(control_width="large", show_share_button=False)
        # docked, not floating: the 3D view gets the rest of the window, so the yard framed
        # by the scene's camera is never under the panel
        gui.main_panel.dock_right()
        gui.main_panel.set_width(PANEL_WIDTH_PX)
        gui.add_html(CONSOLE_CSS)
        gui.add_markdown(f"**gastwin** · {title}")
        self.clock = gui.add_markdown("t = 0:00:00 · starting")
        top = max(600.0, float(speed))
        self.speed = gui.add_slider(
            "speed (sim s / s)", min=1.0, max=top, step=1.0, initial_value=float(speed)
        )
        self.pause = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
        if self.mode == "replay":
            self._build_time_slider(span)
        self.speed.on_update(lambda _e: self.on_speed(float(self.speed.value)))
        self.pause.on_click(lambda _e: self._toggle_pause())
        self._build_summary()

    def _build_tabs(self, policies: Sequence[str], policy: str, ghost_threshold_m: float) -> None:
        """What an operator needs at a glance, all on the first screen (the headline figures,
        the fleet, the open alarms and the open tasks), the rest behind tabs."""
        gui = self.server.gui
        self.headline = gui.add_markdown("*no figures yet*")
        with gui.add_folder("Fleet"):
            self.fleet = gui.add_markdown("")
        self.alarm_folder = gui.add_folder("Alarms")
        with self.alarm_folder:
            self.alarm_list = gui.add_markdown("*no open alarms*")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Tasks", viser.Icon.LIST_CHECK):
            self.sort = gui.add_button_group("sort by", TASK_SORTS)
            self.task_list = gui.add_markdown("*no open tasks*")
        self.sort.on_click(lambda e: self._sort_by(str(e.target.value)))
        with tabs.add_tab("History", viser.Icon.HISTORY):
            self.history_list = gui.add_markdown("*no finished tasks yet*")
        with tabs.add_tab("Log", viser.Icon.NOTES):
            self.log_view = gui.add_markdown("*no events yet*")
        if self.mode == "live":
            with tabs.add_tab("Operate", viser.Icon.ADJUSTMENTS):
                self._build_live_controls(policies, policy, ghost_threshold_m)
        with tabs.add_tab("Metrics", viser.Icon.CHART_LINE):
            self.metrics = gui.add_markdown("")
            self.plots = self._build_plots()
        with tabs.add_tab("Legend", viser.Icon.PALETTE):
            self.legend = gui.add_html(legend_html(self.levels))
            for name, label in LAYERS.items():
                box = gui.add_checkbox(label, initial_value=self.scene.layers[name])
                box.on_update(functools.partial(self._toggle_layer, name, box))

    def _toggle_layer(self, name: str, box: viser.GuiCheckboxHandle, _event: object) -> None:
        self.scene.set_layer(name, bool(box.value))

    def _sort_by(self, how: str) -> None:
        if how in TASK_SORTS:
            self.task_sort = how
            self._show_tasks(self._last_t)

    # ------------------------------------------------------------------ end of a run
    def _build_summary(self) -> None:
        gui = self.server.gui
        self.summary_folder = gui.add_folder("Run finished", visible=False)
        with self.summary_folder:
            if self.mode == "live":
                self.save = gui.add_button("Save trace", icon=viser.Icon.DEVICE_FLOPPY)
                self.restart = gui.add_button("Restart", icon=viser.Icon.REFRESH)
                self.save.on_click(lambda _e: self.on_save())
                self.restart.on_click(lambda _e: self.on_restart())
            self.summary_note = gui.add_markdown("")
            self.summary = gui.add_markdown("")

    def show_summary(self, markdown: str) -> None:
        """Show the run's summary (the metrics table) at the top of the panel."""
        self.summary.content = markdown
        self.summary_folder.visible = True

    def hide_summary(self) -> None:
        """Hide the run's summary."""
        self.summary_folder.visible = False

    def note_summary(self, text: str) -> None:
        """Show ``text`` under the run's summary."""
        self.summary_note.content = text

    def reset(self) -> None:
        """Forget the run shown (a restart): summary hidden, alarms and log cleared."""
        self.summary_folder.visible = False
        self.summary_note.content = ""
        self.alarms.clear()
        self.tasks.clear(records=True)
        self.log.clear()
        self.pause.disabled = False
        self._last_metrics = 0.0
        self._last_plot = 0.0
        for button in self._ack_buttons.values():
            button.remove()
        self._ack_buttons.clear()

    # ------------------------------------------------------------------ live controls
    def _build_live_controls(self, policies: Sequence[str], policy: str, threshold: float) -> None:
        gui = self.server.gui
        lay = self.scene.layout
        with gui.add_folder("Raise alarm"):
            self.point = gui.add_dropdown(
                "point", lay.point_labels, initial_value=lay.point_labels[0]
            )
            self.pick = gui.add_checkbox("pick the point by clicking the map", initial_value=False)
            self.raise_alarm = gui.add_button(
                "Raise alarm", icon=viser.Icon.ALERT_TRIANGLE, color="red"
            )
            self.alarm_note = gui.add_markdown("")
        self.point.on_update(lambda _e: self.scene.select_point(self.selected_point()))
        self.raise_alarm.on_click(lambda _e: self.on_alarm(self.selected_point()))
        with gui.add_folder("Allocator"):
            self.policy = gui.add_dropdown("allocator", tuple(policies), initial_value=policy)
            self.policy_note = gui.add_markdown("")
        self.policy.on_update(lambda _e: self.on_policy(str(self.policy.value)))
        with gui.add_folder("Twin"):
            self.threshold = gui.add_number(
                "ghost beyond (m)", initial_value=float(threshold), min=0.0, step=0.1
            )
            self.twin_note = gui.add_markdown("")
        self.threshold.on_update(lambda _e: self.on_threshold(float(self.threshold.value)))

    def selected_point(self) -> int:
        """The index of the inspection point chosen in the alarm selector."""
        return self.scene.layout.point_labels.index(str(self.point.value))

    def pick_point(self, point: int) -> None:
        """Select ``point`` in the dropdown (a click on the map)."""
        self.point.value = self.scene.layout.point_labels[point]  # type: ignore[misc]  # viser: setter apart from getter
        self.scene.select_point(point)

    def note_alarm(self, text: str) -> None:
        """Show ``text`` under the alarm button."""
        self.alarm_note.content = text

    def note_policy(self, text: str) -> None:
        """Show ``text`` under the allocator selector."""
        self.policy_note.content = text

    def note_twin(self, text: str) -> None:
        """Show the twin's figures (live view only)."""
        if self.mode == "live" and self.twin_note.content != text:
            self.twin_note.content = text

    def _sync_ack_buttons(self) -> None:
        """One "acknowledge" button per open, unacknowledged alarm (the oldest few)."""
        wanted = self.alarms.unacknowledged()[:MAX_ACK_BUTTONS]
        for task in [k for k in self._ack_buttons if k not in wanted]:
            self._ack_buttons.pop(task).remove()
        labels = self.scene.layout.point_labels
        rows = {r.task: r for r in self.alarms.rows(0.0, labels)}
        for task in wanted:
            if task in self._ack_buttons:
                continue
            where = rows[task].point if task in rows else ""
            with self.alarm_folder:
                button = self.server.gui.add_button(
                    f"Acknowledge t{task} ({where})", icon=viser.Icon.CHECK, color="orange"
                )
            button.on_click(functools.partial(self._acknowledge, task))
            self._ack_buttons[task] = button

    def _acknowledge(self, task: int, _event: object) -> None:
        self.on_ack(task)

    # ------------------------------------------------------------------ replay controls
    def _build_time_slider(self, span: tuple[float, float]) -> None:
        gui = self.server.gui
        t0, t1 = span[0], max(span[1], span[0] + 1.0)
        mid = t0 + (t1 - t0) / 2
        marks = tuple((k, format_clock(k)) for k in (t0, mid, t1))
        self.time = gui.add_slider(
            "time", min=t0, max=t1, step=1.0, initial_value=t0, marks=marks,
            hint="simulated time (h:mm:ss in the marks, the clock and the box below)",
        )  # fmt: skip
        self.time.on_update(self._time_moved)
        self._hide_number_box(self.time)
        self.goto = gui.add_text(
            "time (h:mm:ss)", initial_value=format_clock(t0), hint="type a time to go there"
        )
        self.goto.on_update(self._goto_moved)

    def _hide_number_box(self, slider: viser.GuiSliderHandle) -> None:
        """Hide the box of seconds beside a slider (the text box shows h:mm:ss instead).
        viser has no option for it: a style rule on the slider's element id does it."""
        uuid = getattr(getattr(slider, "_impl", None), "uuid", None)
        if isinstance(uuid, str) and uuid.replace("-", "").isalnum():
            self.server.gui.add_html(f'<style>[id="{uuid}"] ~ div {{ display: none; }}</style>')

    def _time_moved(self, event) -> None:
        if event.client is not None:  # moved in a browser, not by show_time
            self.on_seek(float(self.time.value))

    def _goto_moved(self, event) -> None:
        if event.client is None:
            return
        try:
            t = parse_clock(str(self.goto.value))
        except ValueError:
            return
        self.on_seek(min(max(t, float(self.time.min)), float(self.time.max)))

    def show_time(self, t: float) -> None:
        """Move the replay slider and its h:mm:ss box to ``t`` (whole seconds) without
        seeking."""
        self.time.value = float(round(t))  # type: ignore[misc]  # viser: setter apart from getter
        text = format_clock(t)
        if self.goto.value != text:
            self.goto.value = text  # type: ignore[misc]  # viser: setter apart from getter

    def _toggle_pause(self) -> None:
        self._show_paused(not self.paused)
        self.on_paused(self.paused)

    def _show_paused(self, paused: bool) -> None:
        self.paused = paused
        self.pause.label = "Resume" if paused else "Pause"
        self.pause.icon = viser.Icon.PLAYER_PLAY if paused else viser.Icon.PLAYER_PAUSE

    # ------------------------------------------------------------------ plots
    def _build_plots(self) -> list[tuple[viser.GuiUplotHandle, Callable[[MetricsView], list]]]:
        levels = self.levels
        specs: list[tuple[str, list[str], Callable[[MetricsView], list]]] = [
            ("completion rate (%)", ["completion %"], lambda m: [m.completion_pct]),
            ("mean waiting time (min)", ["mean wait"], lambda m: [m.mean_wait_min]),
            (
                "Q per level and B",
                [f"Q{k + 1}" for k in range(levels)] + ["B"],
                lambda m: [*m.queue, m.backlog],
            ),
            ("energy (Wh) and cost C", ["energy", "cost"], lambda m: [m.energy_wh, m.cost]),
            ("energy deficit D (Wh)", ["D"], lambda m: [m.deficit_wh]),
        ]
        plots = []
        for title, labels, get in specs:
            series = [{"label": "t (min)"}] + [
                {"label": lab, "stroke": _SERIES_COLORS[i % len(_SERIES_COLORS)], "width": 2}
                for i, lab in enumerate(labels)
            ]
            data = tuple(np.zeros(1) for _ in series)
            handle = self.server.gui.add_uplot(
                data,
                tuple(series),  # type: ignore[arg-type]
                title=title,
                scales={"x": {"time": False, "auto": True}, "y": {"auto": True}},
                height=150,
            )
            plots.append((handle, get))
        return plots

    # ------------------------------------------------------------------ per frame
    def show(
        self,
        frame: Frame,
        history: Sequence[MetricsView] = (),
        paused: bool | None = None,
        failed: str = "",
        real_speed: float | None = None,
        requested: float | None = None,
    ) -> None:
        """Update clock every frame, the tables a few times a second, the plots once.
        ``paused``: the plant's own state (default: the pause button's); ``failed``: what
        stopped the plant, if something did; ``real_speed``: the plant's measured speed
        (live), shown beside ``requested`` (default: the speed slider's)."""
        if paused is not None and paused != self.paused:  # paused by someone else
            self._show_paused(paused)
        paused = self.paused
        state = "finished" if frame.finished else ("paused" if paused else "running")
        if requested is None:
            requested = float(self.speed.value)
        else:  # the plant's speed set elsewhere (another browser, the code): the slider follows
            requested = float(requested)
            if abs(float(self.speed.value) - requested) > 0.5 and requested <= self.speed.max:
                self.speed.value = requested  # type: ignore[misc]  # viser: setter apart from getter
        speed_text, self.behind = speed_line(requested, real_speed, state)
        if failed:
            state = f"stopped: {failed}"
        content = (
            f"**t = {format_clock(frame.t)}** / {format_clock(self.horizon_s)} · "
            f"{speed_text} · {state}"
        )
        if self.clock.content != content:
            self.clock.content = content
        if self.pause.disabled != frame.finished:  # nothing to pause once the run ended
            self.pause.disabled = frame.finished
        closed = self.tasks.update(frame)
        closed += self.alarms.update(frame, self.tasks.end_of)
        self._last_t = frame.t
        now = time.monotonic()
        if now - self._last_metrics > 0.25 or closed:
            self._last_metrics = now
            self._show_tables(frame)
        if history and now - self._last_plot > 1.0:
            self._last_plot = now
            self._plot(history)

    def _show_tables(self, frame: Frame) -> None:
        labels = self.scene.layout.point_labels
        _set(self.fleet, fleet_markdown(fleet_rows(frame, labels)))
        _set(
            self.alarm_list,
            alarms_markdown(self.alarms.rows(frame.t, labels), self.alarms.closed_rows(labels)),
        )
        self._show_tasks(frame.t)
        if self.mode == "live":
            self._sync_ack_buttons()
        if self.log.added != self._log_seen:
            self._log_seen = self.log.added
            _set(self.log_view, self.log.markdown(40))  # the Log tab has room
        if frame.metrics is not None:
            _set(self.headline, headline_markdown(frame.metrics))
            _set(self.metrics, metrics_markdown(frame.metrics))

    def _show_tasks(self, t: float) -> None:
        labels = self.scene.layout.point_labels
        _set(self.task_list, tasks_markdown(self.tasks.open_rows(t, labels, self.task_sort)))
        _set(self.history_list, history_markdown(self.tasks.done_rows(labels)))

    def refresh(self, frame: Frame) -> None:
        """Redraw the tables now (after an operator's action)."""
        self._show_tables(frame)

    def _plot(self, history: Sequence[MetricsView]) -> None:
        x = np.array([m.t / 60.0 for m in history])
        for handle, get in self.plots:
            cols = np.array([get(m) for m in history], dtype=np.float64).reshape(len(history), -1)
            handle.data = (x, *(cols[:, i] for i in range(cols.shape[1])))


def _set(handle: viser.GuiMarkdownHandle, content: str) -> None:
    if handle.content != content:  # an unchanged text is not sent again
        handle.content = content


def metrics_markdown(m: MetricsView) -> str:
    """The figures table of the panel ("n/a" for a rate or mean over nothing)."""
    queues = " / ".join(str(q) for q in m.queue)

    def pct(x: float) -> str:
        return f"{x:.1f} %" if np.isfinite(x) else "n/a"

    wait = f"{m.mean_wait_min:.2f} min" if np.isfinite(m.mean_wait_min) else "n/a"
    rows = [
        ("completion rate", f"{pct(m.completion_pct)} ({m.completed}/{m.generated})"),
        ("emergent on time", pct(m.emergent_on_time_pct)),
        ("mean wait", wait),
        ("energy", f"{m.energy_wh:.1f} Wh"),
        ("cost C", f"{m.cost:.1f}"),
        ("Q per level", queues),
        ("B (in system)", str(m.backlog)),
        ("D (deficit)", f"{m.deficit_wh:.2f} Wh"),
    ]
    return "| metric | now |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)
