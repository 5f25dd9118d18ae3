"""The 3D scene of one browser tab: viser scene handles kept across redraws.

A :class:`SceneDrawer` creates each scene node once (on first use) and afterwards only assigns
its properties (``points`` / ``colors`` of line segments and point clouds, ``batched_*`` of the
agents' batched box mesh, ``text`` / ``position`` of labels, ``visible``), so a redraw queues
property updates instead of removing and re-adding nodes; viser skips an assignment whose value
did not change. What a redraw does not use is hidden, not removed. The arrays come from
:mod:`workbench.views` (:func:`~workbench.views.frame_drawables`,
:func:`~workbench.views.map_drawables`).

Not thread-safe: the owner (:class:`workbench.app.client.ClientView`) calls it under its
lock, inside ``client.atomic()`` so that a redraw reaches the browser as one batch.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import viser

from workbench import layout
from workbench.views import CopyDrawables

MAP_STYLE: dict[str, tuple[tuple[int, int, int], float]] = {
    "centerlines": ((200, 200, 200), 0.08), "boundaries": ((120, 120, 120), 0.12),
    "road_edges": ((60, 60, 60), 0.2), "crosswalks": ((240, 200, 60), 0.15),
    "stop_lines": ((230, 40, 40), 0.3)}
"""Map kind -> (colour, line thickness)."""
MAP_COLORS = {kind: rgb for kind, (rgb, _width) in MAP_STYLE.items()}
LINE_THICKNESS = {"plans": 0.25, "motion": 0.12, "driven": 0.12, "imagined": 0.18,
                  "simulated": 0.12}
"""Trajectory kind (:func:`~workbench.views.trajectory_segments`; ``imagined`` /
``simulated``: the Closed loop tab's overlay) -> line thickness (m)."""
LABEL_SCALE = 0.9
"""``font_screen_scale`` of the agents' labels (an em of about 11 CSS px)."""
TITLE_SCALE = 1.3
"""``font_screen_scale`` of the copies' titles."""
FRAME_PX = 3.0
"""Screen thickness (px) of a copy's frame."""
BOX_MATERIAL = "toon3"
"""The boxes' material: toon shading keeps their colours close to the legend's (the standard
material under viser's default lights washes them out: the ego's red turns pink)."""
LEADER_RGB = (90, 90, 90)
"""Colour of the line from an agent to its label when the label had to move away."""
UNIT_BOX_VERTICES = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5)
                              for z in (-0.5, 0.5)], dtype=np.float32)
UNIT_BOX_FACES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                           [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]],
                          dtype=np.uint32)

_DUMMY_SEGMENT = np.zeros((1, 2, 3), np.float32)
_DUMMY_POINT = np.zeros((1, 3), np.float32)

PickSet = tuple[list[str], np.ndarray, np.ndarray, np.ndarray]
"""What a click on a copy's boxes is picked against: ids, centres (n, 2), yaws (n,), sizes
(n, 2) [length, width], all float64."""


def yaw_quaternions(yaws: np.ndarray) -> np.ndarray:
    """(n,) yaws about z -> (n, 4) float32 wxyz quaternions."""
    h = np.asarray(yaws, np.float64) / 2
    q = np.zeros((len(h), 4), np.float32)
    q[:, 0], q[:, 3] = np.cos(h), np.sin(h)
    return q


class SceneDrawer:
    """The scene handles of one client (``scene``: its ``client.scene``).

    ``on_box_click(k, event)`` is called (on viser's thread pool) for a click on copy ``k``'s
    boxes; :attr:`box_sets` holds what each copy's boxes show, for picking. :attr:`created`
    counts the scene nodes added over the drawer's life (none is ever removed: a redraw that
    reuses every handle leaves it unchanged).
    """

    def __init__(self, scene: viser.SceneApi, on_box_click: Callable[[int, Any], None]):
        self.scene = scene
        self.on_box_click = on_box_click
        self.map_lines: dict[str, Any] = {}
        self.setup_labels: list[Any] = []
        self.boxes: dict[int, Any] = {}
        self.box_sets: dict[int, PickSet] = {}
        self.labels: dict[tuple[int, int], Any] = {}
        self.label_state: dict[tuple[int, int], tuple[str, tuple[float, ...]] | None] = {}
        self.lines: dict[tuple[int, str], Any] = {}
        self.lights: dict[int, Any] = {}
        self.frames: Any = None
        self.overlays: dict[str, Any] = {}
        self.metres_per_px: float | None = None  # the view's scale: labels are spread out
        self.created = 0

    # -- primitives ------------------------------------------------------------------------

    def _line_segments(self, store: dict, key: Any, name: str, segs: np.ndarray,
                       cols: np.ndarray, thickness: float, units: str = "world") -> None:
        """Show ``segs`` on the handle ``store[key]``, made on first use (hidden, on a dummy
        segment, when there is nothing to show yet) and hidden when there is nothing to show;
        ``thickness`` in metres (``units`` "world") or pixels ("screen")."""
        h = store.get(key)
        if h is None:
            empty = not len(segs)
            store[key] = self.scene.add_line_segments(
                name, _DUMMY_SEGMENT if empty else segs, (0, 0, 0) if empty else cols,
                thickness=thickness, thickness_units=units, visible=not empty)
            self.created += 1
            return
        if not len(segs):
            h.visible = False
            return
        h.points = segs  # a new segment count is sent as a new array; the client rebuilds
        h.colors = cols
        h.visible = True

    def _boxes(self, k: int, ids: list[str], centers: np.ndarray, yaws: np.ndarray,
               sizes: np.ndarray, rgb: np.ndarray) -> None:
        """Copy ``k``'s agents as one batched mesh of unit boxes. The instance arrays are
        assigned positions first (a changed count resizes the client's instances), then
        orientations, scales and colours."""
        self.box_sets[k] = (list(ids), np.asarray(centers, np.float64)[:, :2],
                            np.asarray(yaws, np.float64), np.asarray(sizes, np.float64)[:, :2])
        h = self.boxes.get(k)
        if not len(ids):
            if h is not None:
                h.visible = False
            return
        pos = np.asarray(centers, np.float32)
        wxyz = yaw_quaternions(yaws)
        scales = np.asarray(sizes, np.float32)
        colors = np.asarray(rgb, np.uint8)
        if h is None:
            h = self.scene.add_batched_meshes_simple(
                f"/agents/{k}", UNIT_BOX_VERTICES, UNIT_BOX_FACES, batched_wxyzs=wxyz,
                batched_positions=pos, batched_scales=scales, batched_colors=colors,
                lod="off", flat_shading=True, side="double", cast_shadow=False,
                receive_shadow=False, material=BOX_MATERIAL)
            h.on_click(lambda ev, k=k: self.on_box_click(k, ev))
            self.boxes[k] = h
            self.created += 1
            return
        h.batched_positions = pos
        h.batched_wxyzs = wxyz
        h.batched_scales = scales
        h.batched_colors = colors
        h.visible = True

    def _label(self, key: tuple[int, int], text: str, pos: np.ndarray) -> None:
        where = (float(pos[0]), float(pos[1]), float(pos[2]))
        state = self.label_state.get(key)
        if state == (text, where):
            return
        h = self.labels.get(key)
        if h is None:
            h = self.scene.add_label(f"/labels/{key[0]}/{key[1]}", text, position=where,
                                     font_screen_scale=LABEL_SCALE, anchor="bottom-center")
            self.labels[key] = h
            self.created += 1
        else:
            if state is None or state[0] != text:
                h.text = text
            if state is None or state[1] != where:
                h.position = where
            h.visible = True
        self.label_state[key] = (text, where)

    def _hide_label(self, key: tuple[int, int]) -> None:
        if self.label_state.get(key) is not None:
            self.labels[key].visible = False
            self.label_state[key] = None

    def _points(self, k: int, points: np.ndarray, colors: np.ndarray) -> None:
        h = self.lights.get(k)
        if h is None:
            empty = not len(points)
            self.lights[k] = self.scene.add_point_cloud(
                f"/lights/{k}", _DUMMY_POINT if empty else points,
                (0, 0, 0) if empty else colors, point_size=2.0, point_shape="circle",
                visible=not empty)
            self.created += 1
            return
        if not len(points):
            h.visible = False
            return
        h.points = points
        h.colors = colors
        h.visible = True

    # -- what the app draws ----------------------------------------------------------------

    def draw_map(self, lines: Mapping[str, tuple[np.ndarray, np.ndarray]],
                 setup_labels: Sequence[tuple[str, tuple[float, float, float]]],
                 frames: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """The map's line segments per kind (:data:`MAP_STYLE`; a missing kind is hidden),
        one title label per copy and the copies' frames (segments and colours, as
        :meth:`workbench.layout.CopyLayout.frame_segments`; None: hidden)."""
        empty = (np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8))
        for kind, (_rgb, width) in MAP_STYLE.items():
            segs, cols = lines.get(kind, empty)
            self._line_segments(self.map_lines, kind, f"/map/{kind}", segs, cols, width)
        segs, cols = empty if frames is None else frames
        self._line_segments(self.overlays, "frames", "/frames", segs, cols, FRAME_PX, "screen")
        for k, (text, pos) in enumerate(setup_labels):
            if k < len(self.setup_labels):
                h = self.setup_labels[k]
                h.text = text
                h.position = pos
                h.visible = True
            else:
                self.setup_labels.append(self.scene.add_label(
                    f"/setup_label/{k}", text, position=pos, font_screen_scale=TITLE_SCALE,
                    anchor="bottom-left"))
                self.created += 1
        for h in self.setup_labels[len(setup_labels):]:
            h.visible = False

    def spread_labels(self, labels: Mapping[int, tuple[str, np.ndarray]]
                      ) -> tuple[dict[int, tuple[str, np.ndarray]], list[np.ndarray]]:
        """Labels (slot -> (text, anchor (3,))) moved up or down so that none covers another
        at the view's scale :attr:`metres_per_px` (:func:`workbench.layout.place_labels`;
        slot order, the ego first; None: unmoved), and a leader segment (2, 3) from each
        moved label's anchor to it."""
        mpp = self.metres_per_px
        if mpp is None or not labels:
            return dict(labels), []
        slots = sorted(labels)
        anchors = np.array([labels[s][1][:2] for s in slots], np.float64)
        sizes = np.array([layout.label_size(labels[s][0], mpp, LABEL_SCALE) for s in slots])
        lift = layout.LABEL_LIFT_PX * mpp
        dys = layout.place_labels(anchors, sizes, lift)
        out, leaders = {}, []
        for s, dy in zip(slots, dys, strict=True):
            text, pos = labels[s]
            pos = np.asarray(pos, np.float32)
            moved = pos + np.array([0.0, dy, 0.0], np.float32)  # the label's bottom edge
            out[s] = (text, moved)
            if abs(dy - lift) > 1e-6:  # moved away: a leader to its nearer edge
                end = moved.copy()
                end[1] += 0.0 if dy > 0 else float(sizes[slots.index(s)][1])
                leaders.append(np.stack([pos, end]))
        return out, leaders

    def draw_frame(self, copies: Sequence[CopyDrawables]) -> None:
        """Every copy's boxes, labels (spread out: :meth:`spread_labels`), trajectories and
        traffic lights; the copies beyond ``len(copies)`` (fewer setups than before) are
        hidden."""
        leaders: list[np.ndarray] = []
        for k, c in enumerate(copies):
            self._boxes(k, c.ids, c.centers, c.yaws, c.sizes, c.rgb)
            for key in [key for key in self.label_state if key[0] == k
                        and key[1] not in c.labels]:
                self._hide_label(key)
            labels, lead = self.spread_labels(c.labels)
            leaders += lead
            for slot, (text, pos) in labels.items():
                self._label((k, slot), text, pos)
            for kind, (segs, cols) in c.lines.items():
                self._line_segments(self.lines, (k, kind), f"/traj/{k}/{kind}", segs, cols,
                                    LINE_THICKNESS[kind])
            self._points(k, *c.lights)
        segs = np.array(leaders, np.float32).reshape(-1, 2, 3)
        cols = np.broadcast_to(np.array(LEADER_RGB, np.uint8), segs.shape)
        self._line_segments(self.overlays, "leaders", "/labels/leaders", segs,
                            np.ascontiguousarray(cols), 1.5, "screen")
        self.hide_copies(len(copies))

    def draw_boxes(self, k: int, ids: list[str], centers: np.ndarray, yaws: np.ndarray,
                   sizes: np.ndarray, rgb: np.ndarray) -> None:
        """Copy ``k``'s boxes alone (a recording's replay draws only boxes)."""
        self._boxes(k, ids, centers, yaws, sizes, rgb)

    def hide_copies(self, first: int) -> None:
        """Hide everything of the copies ``first``, ``first + 1``, ... (boxes, labels,
        trajectories, lights); they are kept for later redraws."""
        for k in [k for k in self.boxes if k >= first]:
            self.boxes[k].visible = False
            self.box_sets.pop(k, None)
        for key in [key for key in self.label_state if key[0] >= first]:
            self._hide_label(key)
        for (k, _kind), h in self.lines.items():
            if k >= first:
                h.visible = False
        for k, h in self.lights.items():
            if k >= first:
                h.visible = False

    def hide_titles(self) -> None:
        for h in [*self.setup_labels, *self.overlays.values()]:
            h.visible = False

    def handles(self) -> list[Any]:
        """Every scene handle made so far (tests: the same objects across redraws)."""
        return [*self.map_lines.values(), *self.setup_labels, *self.boxes.values(),
                *self.labels.values(), *self.lines.values(), *self.lights.values(),
                *self.overlays.values()]


__all__ = ["LABEL_SCALE", "LINE_THICKNESS", "MAP_COLORS", "MAP_STYLE", "PickSet", "SceneDrawer",
           "UNIT_BOX_FACES", "UNIT_BOX_VERTICES", "yaw_quaternions"]
