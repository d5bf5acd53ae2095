"""The viser shell around the frames: the station built once, then every :class:`Frame`
applied inside ``server.atomic()`` by updating existing handles (docs/ARCHITECTURE.md habit 13).

Everything that moves is a batched mesh with a fixed number of instances (one per robot; a
capacity for task markers that doubles when outgrown), so a frame is a dozen property
updates whatever the fleet size, and a browser that connects late or reconnects is sent the
current scene by viser itself. Unused instances are parked with scale 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import trimesh
import viser

from .frames import (
    ROBOT_COLORS,
    Frame,
    RobotFrame,
    alarm_pulse,
    battery_color,
    marker_scale,
    task_color,
)
from .layout import BLOCK_STYLES, StationLayout, box_mesh

__all__ = ["LAYERS", "LAYERS_OFF", "SceneView"]

#: Layer name -> label of its checkbox in the panel.
LAYERS: dict[str, str] = {
    "station": "station (equipment, fence, roads, no-go)",
    "grid": "ground grid",
    "points": "inspection points and docks",
    "tasks": "task markers",
    "paths": "robot paths",
    "batteries": "battery bars",
    "ghosts": "twin ghosts",
    "labels": "robot ids",
    "names": "inspection point names",
}
#: Layers off until switched on (the names of all points would crowd the yard).
LAYERS_OFF = ("names",)

# Robots and markers are drawn about twice life size so that a 1 m robot still shows on a
# 100 m yard seen whole.
BODY = (2.8, 1.9, 1.2)  # robot body length, width, height (m)
BODY_Z = 0.65  # centre of a robot's body above the ground (m)
HALO_RADIUS = 2.3  # a disc in the robot's status colour on the ground under it (m)
BAR_LEN = 3.0  # battery bar length (m)
BAR_Z = 2.6  # battery bar height (m)
TASK_Z = 3.6  # lowest task marker (m); each further open task at a point stacks higher
TASK_STEP_Z = 1.9
TASK_RADIUS = 0.9
PATH_Z = 0.12
# initial camera: this far south of and above the yard's centre, per metre of yard
CAMERA_BACK, CAMERA_UP = 0.7, 1.0
GHOST_COLOR = (120, 205, 255)
_PARK = np.array([0.0, 0.0, -50.0])  # where unused instances wait (scale 0, far below)


# viser's browser side takes per-instance and per-vertex colours as linear RGB and encodes
# them to sRGB for the screen, which would show (0, 114, 178) as (0, 179, 218): the colours
# the panel's legend names are sent through this table (sRGB byte -> linear byte) first
_C = np.arange(256) / 255.0
_TO_LINEAR = np.round(
    255.0 * np.where(_C <= 0.04045, _C / 12.92, ((_C + 0.055) / 1.055) ** 2.4)
).astype(np.uint8)


def linear_rgb(colors) -> np.ndarray:
    """sRGB colours (uint8, any shape ending in 3) as the linear ones to send to viser."""
    return _TO_LINEAR[np.asarray(colors, np.uint8)]


def _unit_box(dx: float, dy: float, dz: float) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.box(extents=(dx, dy, dz))
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)


def _sphere(radius: float) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)


def _disc(radius: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=20)
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)


def heading_wxyz(heading: float) -> tuple[float, float, float, float]:
    """Quaternion of a plant heading (atan2 in plant axes, y south) about world z."""
    a = -heading  # world Y points north: the plant's angle flips sign
    return (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))


class SceneView:
    """The 3D scene of one station on one viser server."""

    def __init__(
        self,
        server: viser.ViserServer,
        layout: StationLayout,
        n_robots: int,
        levels: int,
        phase: Callable[[], float] | None = None,
        *,
        build: bool = True,
    ):
        self.server = server
        self.layout = layout
        self.n_robots = n_robots
        self.levels = levels
        self.phase = phase if phase is not None else (lambda: 0.0)
        self.layers: dict[str, bool] = {name: name not in LAYERS_OFF for name in LAYERS}
        self._layer_nodes: dict[str, list] = {name: [] for name in LAYERS}
        self._headings = [0.0] * n_robots
        self._task_capacity = 0
        self._path_capacity = 0
        self.built = False
        if build:
            self.build()
        self.applied = 0

    def build(self) -> None:
        """Add the station and every moving node to the scene (once). A viewer builds its
        panel first, so that a browser gets the panel's controls before the scene's meshes."""
        if self.built:
            return
        self.built = True
        server = self.server
        self._build_station()
        self._build_robots()
        self._build_labels()
        self._build_tasks(64)
        self._build_paths(64)
        self._selection = server.scene.add_cylinder(
            "/pick/selection",
            radius=1.6,
            height=0.06,
            color=(255, 40, 40),
            opacity=0.6,
            position=(0.0, 0.0, 0.06),
            visible=False,
        )
        self._selection_name = server.scene.add_label(
            "/pick/name", "", position=(0.0, 0.0, 0.5), anchor="top-center",
            font_screen_scale=1.2, visible=False,
        )  # fmt: skip
        self._named = server.scene.add_label(
            "/pick/named", "", position=(0.0, 0.0, 0.5), anchor="top-center",
            font_screen_scale=1.2, visible=False,
        )  # fmt: skip
        for name, on in self.layers.items():
            if not on:
                self.set_layer(name, False)
        self.applied = 0

    # ------------------------------------------------------------------ static
    def _build_station(self) -> None:
        sc, lay = self.server.scene, self.layout
        w, h = lay.width_m, lay.height_m
        sc.set_up_direction("+z")
        ground = sc.add_box(
            "/station/ground",
            color=(196, 188, 166),
            dimensions=(w, h, 0.02),
            position=(w / 2, h / 2, -0.011),
            cast_shadow=False,
        )
        grid = sc.add_grid(
            "/grid",
            width=w,
            height=h,
            plane="xy",
            cell_size=lay.cell_m,
            section_size=10 * lay.cell_m,
            cell_color=(170, 162, 140),
            section_color=(120, 114, 100),
            position=(w / 2, h / 2, 0.004),
            shadow_opacity=0.0,
        )
        self._layer_nodes["grid"].append(grid)
        self._layer_nodes["station"].append(ground)
        for char, blocks in lay.blocks.items():
            style = BLOCK_STYLES[char]
            vertices, faces = box_mesh(blocks)
            node = sc.add_mesh_simple(
                f"/station/{style.label}",
                vertices,
                faces,
                color=style.color,
                opacity=None if style.opacity >= 1.0 else style.opacity,
                flat_shading=True,
                side="double" if style.opacity < 1.0 else "front",
            )
            self._layer_nodes["station"].append(node)
        disc_v, disc_f = _disc(0.5, 0.1)
        up = np.tile([1.0, 0.0, 0.0, 0.0], (len(lay.points), 1))  # trimesh cylinders stand on z
        pts = np.array([(x, y, 0.04) for x, y in lay.points], dtype=np.float32)
        self._layer_nodes["points"].append(
            sc.add_batched_meshes_simple(
                "/points/inspection",
                disc_v,
                disc_f,
                batched_wxyzs=up,
                batched_positions=pts,
                batched_colors=linear_rgb((20, 160, 170)),
                lod="off",
            )
        )
        pad_v, pad_f = _unit_box(2.4, 2.4, 0.08)
        docks = np.array([(x, y, 0.05) for x, y in lay.docks], dtype=np.float32)
        self._layer_nodes["points"].append(
            sc.add_batched_meshes_simple(
                "/points/docks",
                pad_v,
                pad_f,
                batched_wxyzs=np.tile([1.0, 0, 0, 0], (len(docks), 1)),
                batched_positions=docks,
                batched_colors=linear_rgb((250, 210, 40)),
                lod="off",
            )
        )
        # seen from the south, high up, the yard centred in the view (the panel is docked
        # beside the view, not over it)
        span = 1.1 * max(w, h * 1.3)  # the whole yard in a square view beside the panel
        cam = self.server.initial_camera
        cam.fov = math.radians(50.0)
        cam.look_at = (w * 0.5, h * 0.47, 0.0)
        cam.position = (w * 0.5, h * 0.47 - CAMERA_BACK * span, CAMERA_UP * span)
        cam.up = (0.0, 0.0, 1.0)
        # saturated colours: no environment map (it washes them out), the default lights
        # without shadows (software WebGL renders far faster without) and a sky/ground fill
        sc.configure_environment_map(None)
        sc.configure_default_lights(True, cast_shadow=False)
        sc.add_light_hemisphere("/lights/sky", intensity=0.8)

    # ------------------------------------------------------------------ dynamic nodes
    def _batch(
        self, name: str, mesh, n: int, color, opacity: float | None = None, material="standard"
    ):
        vertices, faces = mesh
        return self.server.scene.add_batched_meshes_simple(
            name,
            vertices,
            faces,
            batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
            batched_positions=np.tile(_PARK, (n, 1)),
            batched_scales=np.zeros(n, np.float32),
            batched_colors=linear_rgb(np.tile(np.array(color, np.uint8), (n, 1))),
            opacity=opacity,
            lod="off",
            material=material,
        )

    def _build_robots(self) -> None:
        n = self.n_robots
        self._body = self._batch(
            "/robots/bodies", _unit_box(*BODY), n, (150, 150, 150), material="toon3"
        )
        # toon shading: the status colours as they are, not washed out by the lights
        self._halo = self._batch(
            "/robots/halos", _disc(HALO_RADIUS, 0.08), n, (150, 150, 150), material="toon3"
        )
        self._head = self._batch("/robots/heads", _sphere(0.5), n, (255, 255, 255))
        self._bar_back = self._batch(
            "/batteries/back", _unit_box(BAR_LEN + 0.2, 0.7, 0.5), n, (15, 15, 15)
        )
        self._bar = self._batch("/batteries/level", _unit_box(BAR_LEN, 0.8, 0.6), n, (40, 190, 70))
        self._ghost = self._batch("/ghosts/bodies", _unit_box(*BODY), n, GHOST_COLOR, opacity=0.35)
        self._layer_nodes["batteries"] += [self._bar_back, self._bar]
        self._layer_nodes["ghosts"].append(self._ghost)
        self._ghost_links = self.server.scene.add_line_segments(
            "/ghosts/links",
            np.tile(_PARK, (n, 2, 1)).astype(np.float32),
            linear_rgb(np.tile(np.array(GHOST_COLOR, np.uint8), (n, 2, 1))),
            thickness=0.08,
        )
        self._layer_nodes["ghosts"].append(self._ghost_links)

    def _build_labels(self) -> None:
        """A label over each robot (its id) and one beside each inspection point (its name,
        "p17 valve"), drawn by the browser as text that keeps its size on screen."""
        sc = self.server.scene
        self._labels = [
            sc.add_label(
                f"/labels/r{i}",
                f"r{i}",
                position=tuple(_PARK),
                anchor="bottom-center",
                font_screen_scale=1.1,
            )  # fmt: skip
            for i in range(self.n_robots)
        ]
        self._label_at: list[tuple[float, float, float] | None] = [None] * self.n_robots
        self._layer_nodes["labels"] += self._labels
        names = []
        for (x, y), text in zip(self.layout.points, self.layout.point_labels, strict=True):
            names.append(
                sc.add_label(
                    f"/names/{text.split()[0]}",
                    text,
                    position=(x, y, 0.3),
                    anchor="top-center",
                    font_screen_scale=0.7,
                    depth_test=True,
                )  # fmt: skip
            )
        self._layer_nodes["names"] += names

    def _move_labels(self, body_pos: np.ndarray) -> None:
        for i, label in enumerate(self._labels):
            x, y, _ = (float(v) for v in body_pos[i])
            at = (x, y, BAR_Z + 0.5)
            old = self._label_at[i]
            if old is None or abs(old[0] - at[0]) + abs(old[1] - at[1]) > 0.05:
                label.position = at
                self._label_at[i] = at

    def _build_tasks(self, capacity: int) -> None:
        if self._task_capacity:
            self.server.scene.remove_by_name("/tasks/markers")
            self._layer_nodes["tasks"].clear()
        self._task_capacity = capacity
        self._tasks = self._batch("/tasks/markers", _sphere(TASK_RADIUS), capacity, (255, 255, 255))
        self._tasks.visible = self.layers["tasks"]
        self._layer_nodes["tasks"].append(self._tasks)

    def _build_paths(self, capacity: int) -> None:
        if self._path_capacity:
            self.server.scene.remove_by_name("/paths/lines")
            self._layer_nodes["paths"].clear()
        self._path_capacity = capacity
        self._paths = self.server.scene.add_line_segments(
            "/paths/lines",
            np.tile(_PARK, (capacity, 2, 1)).astype(np.float32),
            np.zeros((capacity, 2, 3), np.uint8),
            thickness=0.18,
        )
        self._paths.visible = self.layers["paths"]
        self._layer_nodes["paths"].append(self._paths)

    # ------------------------------------------------------------------ per frame
    def set_layer(self, name: str, on: bool) -> None:
        """Show or hide one layer (see :data:`LAYERS`; before :meth:`build`, how it will be
        built)."""
        self.layers[name] = on
        for node in self._layer_nodes[name]:
            node.visible = on

    def name_point(self, point: int | None) -> None:
        """Name the inspection point ``point`` on the map ("p17 valve"; None: no name)."""
        if point is None:
            self._named.visible = False
            return
        x, y = self.layout.points[point]
        self._named.text = self.layout.point_labels[point]
        self._named.position = (x, y - 1.8, 0.5)
        self._named.visible = True

    def select_point(self, point: int | None) -> None:
        """Ring and name the inspection point picked for an alarm (None: hide them)."""
        if point is None:
            self._selection.visible = False
            self._selection_name.visible = False
            return
        x, y = self.layout.points[point]
        self._selection.position = (x, y, 0.06)
        self._selection.visible = True
        self._selection_name.text = self.layout.point_labels[point]
        self._selection_name.position = (x, y - 1.8, 0.5)
        self._selection_name.visible = True

    def apply(self, frame: Frame) -> None:
        """Draw ``frame``: one batch of handle updates, applied by the browsers at once."""
        self.build()
        robots = self._robot_arrays(frame)
        tasks = self._task_arrays(frame)
        paths = self._path_arrays(frame)
        ghosts = self._ghost_arrays(frame)
        with self.server.atomic():
            body_pos, wxyz, colors, bar_pos, bar_scale, bar_colors, head_pos = robots[:7]
            self._body.batched_positions = body_pos
            self._body.batched_wxyzs = wxyz
            colors = linear_rgb(colors)
            self._body.batched_colors = colors
            self._body.batched_scales = np.ones(self.n_robots, np.float32)
            self._halo.batched_positions = robots[7]
            self._halo.batched_colors = colors
            self._halo.batched_scales = np.ones(self.n_robots, np.float32)
            self._head.batched_positions = head_pos
            self._head.batched_scales = np.ones(self.n_robots, np.float32)
            self._bar_back.batched_positions = bar_pos[0]
            self._bar_back.batched_scales = np.ones(self.n_robots, np.float32)
            self._bar.batched_positions = bar_pos[1]
            self._bar.batched_scales = bar_scale
            self._bar.batched_colors = linear_rgb(bar_colors)
            if tasks is not None:
                self._tasks.batched_positions, self._tasks.batched_scales = tasks[0], tasks[1]
                self._tasks.batched_colors = linear_rgb(tasks[2])
            self._paths.points, self._paths.colors = paths[0], linear_rgb(paths[1])
            self._ghost.batched_positions, self._ghost.batched_wxyzs = ghosts[0], ghosts[1]
            self._ghost.batched_scales = ghosts[2]
            self._ghost_links.points = ghosts[3]
            self._move_labels(body_pos)
        self.applied += 1

    def _robot_arrays(self, frame: Frame):
        lay = self.layout
        n = self.n_robots
        body = np.tile(_PARK, (n, 1))
        head = np.tile(_PARK, (n, 1))
        wxyz = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        colors = np.zeros((n, 3), np.uint8)
        back = np.tile(_PARK, (n, 1))
        level = np.tile(_PARK, (n, 1))
        scale = np.zeros((n, 3), np.float32)
        bar_colors = np.zeros((n, 3), np.uint8)
        halo = np.tile(_PARK, (n, 1))
        for r in frame.robots[:n]:
            wx, wy, _ = lay.to_world(r.x, r.y)
            if r.heading is not None:
                self._headings[r.id] = r.heading
            q = heading_wxyz(self._headings[r.id])
            wxyz[r.id] = q
            body[r.id] = (wx, wy, BODY_Z)
            halo[r.id] = (wx, wy, 0.09)
            a = -self._headings[r.id]
            head[r.id] = (wx + 0.7 * math.cos(a), wy + 0.7 * math.sin(a), BODY_Z + 0.8)
            colors[r.id] = ROBOT_COLORS.get(r.status, (150, 150, 150))
            frac = min(max(r.battery_frac, 0.0), 1.0)
            back[r.id] = (wx, wy, BAR_Z)
            level[r.id] = (wx - BAR_LEN * (1 - frac) / 2, wy, BAR_Z)
            scale[r.id] = (max(frac, 1e-3), 1.0, 1.0)
            bar_colors[r.id] = battery_color(frac)
        return body, wxyz, colors, (back, level), scale, bar_colors, head, halo

    def _task_arrays(self, frame: Frame):
        n = len(frame.tasks)
        if n > self._task_capacity:
            cap = self._task_capacity
            while cap < n:
                cap *= 2
            self._build_tasks(cap)
        cap = self._task_capacity
        pos = np.tile(_PARK, (cap, 1))
        scales = np.zeros(cap, np.float32)
        colors = np.zeros((cap, 3), np.uint8)
        if n:
            phase = self.phase()
            pulse = alarm_pulse(phase)
            h = self.layout.height_m
            tasks = frame.tasks
            pos[:n] = [(t.x, h - t.y, TASK_Z + TASK_STEP_Z * t.slot) for t in tasks]
            scales[:n] = [marker_scale(t, phase, pulse) for t in tasks]
            colors[:n] = [task_color(t, self.levels) for t in tasks]
        return pos, scales, colors

    def _path_arrays(self, frame: Frame):
        segs: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = []
        cols: list[tuple[int, int, int]] = []
        lay = self.layout
        for r in frame.robots:
            color = ROBOT_COLORS.get(r.status, (150, 150, 150))
            for (x0, y0), (x1, y1) in zip(r.path, r.path[1:], strict=False):
                segs.append((lay.to_world(x0, y0, PATH_Z), lay.to_world(x1, y1, PATH_Z)))
                cols.append(color)
        if len(segs) > self._path_capacity:
            cap = self._path_capacity
            while cap < len(segs):
                cap *= 2
            self._build_paths(cap)
        cap = self._path_capacity
        pts = np.tile(_PARK, (cap, 2, 1)).astype(np.float32)
        colors = np.zeros((cap, 2, 3), np.uint8)
        if segs:
            pts[: len(segs)] = np.array(segs, np.float32)
            colors[: len(segs)] = np.array(cols, np.uint8)[:, None, :]
        return pts, colors

    def _ghost_arrays(self, frame: Frame):
        n = self.n_robots
        pos = np.tile(_PARK, (n, 1))
        wxyz = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        scales = np.zeros(n, np.float32)
        links = np.tile(_PARK, (n, 2, 1)).astype(np.float32)
        real: dict[int, RobotFrame] = {r.id: r for r in frame.robots}
        lay = self.layout
        for g in frame.ghosts:
            if g.robot >= n:
                continue
            wx, wy, _ = lay.to_world(g.x, g.y)
            pos[g.robot] = (wx, wy, BODY_Z)
            heading = g.heading if g.heading is not None else self._headings[g.robot]
            wxyz[g.robot] = heading_wxyz(heading)
            scales[g.robot] = 1.0
            r = real.get(g.robot)
            if r is not None:
                links[g.robot] = (lay.to_world(r.x, r.y, BODY_Z), (wx, wy, BODY_Z))
        return pos, wxyz, scales, links
