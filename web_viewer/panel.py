"""The control panel (viser GUI), shared by every browser: clock and speed, pause, allocator,
raise alarm, live metrics with small plots, layers; in replay, a time slider instead of the
plant's controls. What a control does is the controller's business (:mod:`web_viewer.app`);
the panel only shows frames and forwards clicks.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np
import viser

from .frames import Frame, MetricsView
from .scene import LAYERS, SceneView

__all__ = ["Panel", "format_clock", "metrics_markdown"]

_SERIES_COLORS = ("#1f6fe5", "#e58a1f", "#d62728", "#2ca02c", "#9467bd", "#8c564b")


def format_clock(t: float) -> str:
    """``h:mm:ss`` of simulated seconds."""
    s = int(t)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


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
        self.paused = False
        self.on_speed: Callable[[float], None] = lambda _x: None
        self.on_paused: Callable[[bool], None] = lambda _p: None
        self.on_policy: Callable[[str], None] = lambda _n: None
        self.on_alarm: Callable[[int], None] = lambda _p: None
        self.on_threshold: Callable[[float], None] = lambda _m: None
        self.on_seek: Callable[[float], None] = lambda _t: None
        self._last_metrics = 0.0
        self._last_plot = 0.0
        gui = server.gui
        gui.configure_theme(control_width="medium", show_share_button=False)
        gui.add_markdown(f"**gastwin** · {title}")
        self.clock = gui.add_markdown("t = 0:00:00")
        with gui.add_folder("Clock"):
            top = max(600.0, float(speed))
            self.speed = gui.add_slider(
                "speed (sim s / s)", min=1.0, max=top, step=1.0, initial_value=float(speed)
            )
            self.pause = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            if mode == "replay":
                self.time = gui.add_slider(
                    "time (s)", min=span[0], max=max(span[1], span[0] + 1.0), step=1.0,
                    initial_value=span[0],
                )  # fmt: skip
                self.time.on_update(self._time_moved)
        self.speed.on_update(lambda _e: self.on_speed(float(self.speed.value)))
        self.pause.on_click(lambda _e: self._toggle_pause())
        if mode == "live":
            self._build_live_controls(policies, policy, ghost_threshold_m)
        with gui.add_folder("Metrics"):
            self.metrics = gui.add_markdown("")
            self.plots = self._build_plots()
        with gui.add_folder("Layers", expand_by_default=False):
            for name, label in LAYERS.items():
                box = gui.add_checkbox(label, initial_value=True)
                box.on_update(lambda _e, n=name, b=box: self.scene.set_layer(n, bool(b.value)))

    # ------------------------------------------------------------------ live controls
    def _build_live_controls(self, policies: Sequence[str], policy: str, threshold: float) -> None:
        gui = self.server.gui
        lay = self.scene.layout
        with gui.add_folder("Allocator"):
            self.policy = gui.add_dropdown("allocator", tuple(policies), initial_value=policy)
            self.policy_note = gui.add_markdown("")
        self.policy.on_update(lambda _e: self.on_policy(str(self.policy.value)))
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
        with gui.add_folder("Twin", expand_by_default=False):
            self.threshold = gui.add_number(
                "ghost beyond (m)", initial_value=float(threshold), min=0.0, step=0.1
            )
            self.twin_note = gui.add_markdown("")
        self.threshold.on_update(lambda _e: self.on_threshold(float(self.threshold.value)))

    def selected_point(self) -> int:
        return self.scene.layout.point_labels.index(str(self.point.value))

    def pick_point(self, point: int) -> None:
        """Select ``point`` in the dropdown (a click on the map)."""
        self.point.value = self.scene.layout.point_labels[point]
        self.scene.select_point(point)

    def note_alarm(self, text: str) -> None:
        self.alarm_note.content = text

    def note_policy(self, text: str) -> None:
        self.policy_note.content = text

    # ------------------------------------------------------------------ replay controls
    def _time_moved(self, event) -> None:
        if event.client is not None:  # moved in a browser, not by show_time
            self.on_seek(float(self.time.value))

    def show_time(self, t: float) -> None:
        """Move the replay slider to ``t`` (whole seconds) without seeking."""
        self.time.value = float(round(t))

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
    ) -> None:
        """Update clock every frame, the figures a few times a second, the plots once.
        ``paused``: the plant's own state (default: the pause button's); ``failed``: what
        stopped the plant, if something did."""
        if paused is not None and paused != self.paused:  # paused by someone else
            self._show_paused(paused)
        paused = self.paused
        state = "finished" if frame.finished else ("paused" if paused else "running")
        if failed:
            state = f"stopped: {failed}"
        self.clock.content = (
            f"**t = {format_clock(frame.t)}** / {format_clock(self.horizon_s)} · "
            f"{float(self.speed.value):g}× · {state}"
        )
        now = time.monotonic()
        m = frame.metrics
        if m is not None and now - self._last_metrics > 0.25:
            self._last_metrics = now
            self.metrics.content = metrics_markdown(m)
            if self.mode == "live":
                worst = max((g.error_m for g in frame.ghosts), default=0.0)
                self.twin_note.content = f"{len(frame.ghosts)} ghost(s), largest gap {worst:.2f} m"
        if history and now - self._last_plot > 1.0:
            self._last_plot = now
            self._plot(history)

    def _plot(self, history: Sequence[MetricsView]) -> None:
        x = np.array([m.t / 60.0 for m in history])
        for handle, get in self.plots:
            cols = np.array([get(m) for m in history], dtype=np.float64).reshape(len(history), -1)
            handle.data = (x, *(cols[:, i] for i in range(cols.shape[1])))


def metrics_markdown(m: MetricsView) -> str:
    """The figures table of the panel."""
    queues = " / ".join(str(q) for q in m.queue)
    rows = [
        ("completion rate", f"{m.completion_pct:.1f} % ({m.completed}/{m.generated})"),
        ("emergent on time", f"{m.emergent_on_time_pct:.1f} %"),
        ("mean wait", f"{m.mean_wait_min:.2f} min"),
        ("energy", f"{m.energy_wh:.1f} Wh"),
        ("cost C", f"{m.cost:.1f}"),
        ("Q per level", queues),
        ("B (in system)", str(m.backlog)),
        ("D (deficit)", f"{m.deficit_wh:.2f} Wh"),
    ]
    return "| metric | now |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)
