"""Where the setups' copies of a scene go on the page, how the camera frames them, and where
their labels go: pure functions (metres, world frame, z up; the camera looks straight down
with world +y up on the screen).

Each setup's copy of the scene is the :func:`~workbench.views.focus_box` (the ego's
neighbourhood) moved by its offset, framed by a rectangle in its setup colour
(:data:`SETUP_COLORS`) with its name above. Everything of a copy is clipped to its frame
(:func:`clip_copy`), so an agent leaving its copy never drives into the next one, whatever the
gap between the copies. The copies are arranged in the grid (columns x rows) that shows them
largest on a canvas of the given aspect (:func:`copy_layout`); :func:`fit_view` puts the
camera over them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from maple.scene.types import Scene
from workbench import views
from workbench.sample_view import SampleView

SETUP_COLORS: tuple[tuple[int, int, int], ...] = (
    (0, 140, 140), (130, 70, 180), (150, 95, 40), (90, 140, 30))
"""RGB of setup k (``SETUP_COLORS[k % 4]``): its copy's frame and its lines in the Compare
plots. None is red (the ego), blue (reactive agents), yellow (selected) or magenta (collision)."""
FOCUS_MARGIN = 35.0
"""Metres around the ego's logged path over the rollout window that each copy shows (the
:func:`~workbench.views.focus_box` margin): the agents it interacts with, large enough."""
GAP_FRACTION = 0.06
MIN_GAP = 10.0
"""The gap between two copies' frames (m): ``max(MIN_GAP, GAP_FRACTION * larger side)``."""
TITLE_FRACTION = 0.08
"""The band above a frame holding its title, as a fraction of the frame's larger side."""
DEFAULT_ASPECT = 1.3
"""Canvas width / height assumed before the browser has reported its camera."""
FIT_MARGIN = 1.06
"""The fitted view shows this much more than the copies' region (a thin border)."""
LABEL_EM_PX = 12.0
"""CSS pixels of one em of a viser screen-space label at ``font_screen_scale`` 1."""
HIDPI_CANVAS_PX = 1200.0
"""A canvas this many device pixels tall (rounded, in multiples) is taken as a 2x display."""
LABEL_LIFT_PX = 8.0
"""Screen gap (px) between an agent's anchor and its label's bottom edge."""


@dataclass(frozen=True)
class CopyLayout:
    """n copies of ``box`` (world ``(x0, y0, x1, y1)``): ``offsets`` (n, 2) float64
    translations; ``frames`` (n, 4) float64 each copy's rectangle ``(x0, y0, x1, y1)`` (its
    box moved); ``cols`` x ``rows`` the grid (row-major, rows going -y); ``gap`` (m) between
    neighbouring frames; ``title_band`` (m) above each frame for its title."""

    box: tuple[float, float, float, float]
    offsets: np.ndarray
    frames: np.ndarray
    cols: int
    rows: int
    gap: float
    title_band: float

    @property
    def region(self) -> tuple[float, float, float, float]:
        """The rectangle holding every frame and title."""
        f = self.frames
        return (float(f[:, 0].min()), float(f[:, 1].min()), float(f[:, 2].max()),
                float(f[:, 3].max() + self.title_band))

    def titles(self, names: Sequence[str]) -> list[tuple[str, tuple[float, float, float]]]:
        """``"<k + 1>: <name>"`` and its position (the top-left corner of copy k's frame,
        a little above) for each setup name."""
        lift = 0.15 * self.title_band
        return [(f"{k + 1}: {name}", (float(f[0]), float(f[3] + lift), 0.0))
                for k, (name, f) in enumerate(zip(names, self.frames, strict=True))]

    def frame_segments(self) -> tuple[np.ndarray, np.ndarray]:
        """Each frame as 4 line segments at z = 0.02: (4 n, 2, 3) float32 and their colours
        (4 n, 2, 3) uint8 (:data:`SETUP_COLORS`)."""
        return frame_segments(self.frames)


def grids(n: int) -> list[tuple[int, int]]:
    """The (cols, rows) grids worth trying for n copies (no empty row or column)."""
    return [(c, r) for c in range(1, n + 1) for r in range(1, n + 1)
            if c * r >= n and (c - 1) * r < n and c * (r - 1) < n]


def copy_layout(box: tuple[float, float, float, float], n: int,
                aspect: float = DEFAULT_ASPECT, gap: float | None = None) -> CopyLayout:
    """Lay n = 1..4 copies of ``box`` out in the grid that shows them largest on a canvas of
    width / height ``aspect`` (a tie keeps more columns); ``gap`` (m; None: the default of
    :data:`MIN_GAP` / :data:`GAP_FRACTION`) between frames."""
    if not 1 <= int(n) <= 4:
        raise ValueError(f"n must be 1..4, got {n}")
    if not (math.isfinite(aspect) and aspect > 0):
        raise ValueError(f"aspect must be positive and finite, got {aspect}")
    x0, y0, x1, y1 = (float(v) for v in box)
    w, h = x1 - x0, y1 - y0
    if not (w > 0 and h > 0):
        raise ValueError(f"box must have a positive size, got {box}")
    side = max(w, h)
    g = max(MIN_GAP, GAP_FRACTION * side) if gap is None else float(gap)
    band = TITLE_FRACTION * side
    best, best_scale = None, -1.0
    for cols, rows in sorted(grids(int(n)), key=lambda cr: -cr[0]):
        rw = cols * w + (cols - 1) * g
        rh = rows * (h + band) + (rows - 1) * g
        scale = min(aspect / rw, 1.0 / rh)
        if scale > best_scale * (1 + 1e-9):
            best, best_scale = (cols, rows), scale
    assert best is not None
    cols, rows = best
    idx = np.arange(int(n))
    offsets = np.stack([(idx % cols) * (w + g), -(idx // cols) * (h + band + g)], 1)
    return CopyLayout(box=(x0, y0, x1, y1), offsets=offsets.astype(np.float64),
                      frames=offset_frames((x0, y0, x1, y1), offsets), cols=cols, rows=rows, gap=g,
                      title_band=band)


def frame_segments(frames: np.ndarray, z: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Rectangles (n, 4) ``(x0, y0, x1, y1)`` -> their outlines as (4 n, 2, 3) float32
    segments and (4 n, 2, 3) uint8 colours, rectangle k in ``SETUP_COLORS[k % 4]``."""
    f = np.asarray(frames, np.float64).reshape(-1, 4)
    corners = np.stack([f[:, [0, 1]], f[:, [2, 1]], f[:, [2, 3]], f[:, [0, 3]]], 1)  # (n,4,2)
    segs = np.empty((len(f), 4, 2, 3), np.float32)
    segs[:, :, 0, :2] = corners
    segs[:, :, 1, :2] = np.roll(corners, -1, axis=1)
    segs[..., 2] = z
    rgb = np.array([SETUP_COLORS[k % len(SETUP_COLORS)] for k in range(len(f))], np.uint8)
    cols = np.broadcast_to(rgb[:, None, None], (len(f), 4, 2, 3))
    return segs.reshape(-1, 2, 3), np.ascontiguousarray(cols.reshape(-1, 2, 3))


# ------------------------------------------------------------------------------------------
# the camera


def fit_height(region: tuple[float, float, float, float], fov: float, aspect: float,
               margin: float = FIT_MARGIN) -> float:
    """Height (m) of a camera looking straight down (vertical field of view ``fov`` rad,
    canvas width / height ``aspect``) at the centre of ``region`` that shows all of it, times
    ``margin``."""
    x0, y0, x1, y1 = region
    half = max((y1 - y0) / 2, (x1 - x0) / 2 / aspect)
    return float(margin * half / math.tan(fov / 2))


def fit_view(region: tuple[float, float, float, float], fov: float, aspect: float,
             margin: float = FIT_MARGIN) -> tuple[tuple[float, float, float],
                                                   tuple[float, float, float]]:
    """(camera position, look-at point) of the straight-down view of :func:`fit_height`."""
    x0, y0, x1, y1 = region
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    h = fit_height(region, fov, aspect, margin)
    return (cx, cy - 1e-3 * h, h), (cx, cy, 0.0)  # a hair off the orbit controls' pole


def metres_per_px(distance: float, fov: float, image_height: float) -> float:
    """Metres of the ground per CSS pixel at the centre of a straight-down view from
    ``distance`` m (vertical ``fov`` rad) on a canvas ``image_height`` device pixels tall.
    viser reports device pixels only: a canvas over :data:`HIDPI_CANVAS_PX` is taken as a
    2x (or more) display, so labels are spaced for their CSS size (an estimate)."""
    dpr = max(1.0, round(image_height / HIDPI_CANVAS_PX))
    return 2 * distance * math.tan(fov / 2) / (image_height / dpr)


def project(points: np.ndarray, position: Sequence[float], look_at: Sequence[float],
            fov: float, width: float, height: float, up: Sequence[float] = (0, 0, 1)
            ) -> np.ndarray:
    """World points (n, 3) -> canvas pixels (n, 2) (x right, y down, from the top-left) of a
    pinhole camera at ``position`` looking at ``look_at`` (vertical ``fov`` rad, a canvas of
    ``width`` x ``height`` px, ``up`` the world's up hint as in three.js)."""
    p = np.asarray(position, np.float64)
    fwd = np.asarray(look_at, np.float64) - p
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, np.asarray(up, np.float64))
    if np.linalg.norm(right) < 1e-9:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, fwd)
    rel = np.asarray(points, np.float64).reshape(-1, 3) - p
    z = rel @ fwd
    f = height / 2 / math.tan(fov / 2)
    u = width / 2 + f * (rel @ right) / z
    v = height / 2 - f * (rel @ cam_up) / z
    return np.stack([u, v], 1)


# ------------------------------------------------------------------------------------------
# clipping a copy to its frame


def clip_segments(segs: np.ndarray, cols: np.ndarray, rect: Sequence[float]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The parts inside ``rect`` ``(x0, y0, x1, y1)`` of segments (N, 2, 3) with colours
    (N, 2, 3): a crossing segment is cut at the frame (Liang-Barsky), one outside dropped."""
    segs = np.asarray(segs, np.float32).reshape(-1, 2, 3)
    cols = np.asarray(cols, np.uint8).reshape(-1, 2, 3)
    a = segs[:, 0].astype(np.float64)
    d = segs[:, 1].astype(np.float64) - a
    x0, y0, x1, y1 = (float(v) for v in rect)
    t0, t1 = np.zeros(len(a)), np.ones(len(a))
    ok = np.ones(len(a), bool)
    for p, q in ((-d[:, 0], a[:, 0] - x0), (d[:, 0], x1 - a[:, 0]),
                 (-d[:, 1], a[:, 1] - y0), (d[:, 1], y1 - a[:, 1])):
        par = np.abs(p) < 1e-12
        ok &= ~(par & (q < 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(par, 0.0, q / np.where(par, 1.0, p))
        t0 = np.where(~par & (p < 0), np.maximum(t0, r), t0)
        t1 = np.where(~par & (p > 0), np.minimum(t1, r), t1)
    ok &= t0 <= t1
    out = np.stack([a + t0[:, None] * d, a + t1[:, None] * d], 1)[ok].astype(np.float32)
    return out, np.ascontiguousarray(cols[ok])


def _inside(xy: np.ndarray, rect: Sequence[float]) -> np.ndarray:
    xy = np.asarray(xy, np.float64)
    xy = xy.reshape(-1, xy.shape[-1])
    return ((xy[:, 0] >= rect[0]) & (xy[:, 0] <= rect[2]) & (xy[:, 1] >= rect[1])
            & (xy[:, 1] <= rect[3]))


def clip_copy(c: views.CopyDrawables, rect: Sequence[float]) -> views.CopyDrawables:
    """``c`` with only what lies inside its frame ``rect``: the boxes whose centre is
    inside, the labels of those agents, the segments' parts inside, the lights inside."""
    keep = _inside(c.centers, rect) if len(c.ids) else np.zeros(0, bool)
    idx = np.flatnonzero(keep)
    labels = {s: (text, pos) for s, (text, pos) in c.labels.items()
              if _inside(np.asarray(pos)[None], rect)[0]}
    lines = {k: clip_segments(s, col, rect) for k, (s, col) in c.lines.items()}
    lp, lc = c.lights
    lk = _inside(lp, rect) if len(lp) else np.zeros(0, bool)
    return views.CopyDrawables(ids=[c.ids[i] for i in idx], centers=c.centers[idx],
                               yaws=c.yaws[idx], sizes=c.sizes[idx], rgb=c.rgb[idx],
                               labels=labels, lines=lines, lights=(lp[lk], lc[lk]))


def offset_frames(box: Sequence[float], offsets: np.ndarray) -> np.ndarray:
    """The frames (n, 4) of ``box`` moved by each of ``offsets`` (n, 2)."""
    off = np.asarray(offsets, np.float64).reshape(-1, 2)
    return np.concatenate([off + (box[0], box[1]), off + (box[2], box[3])], 1)


def copy_drawables(vs: Sequence[SampleView], offsets: np.ndarray, frames: np.ndarray,
                   step: int, scene: Scene, t: int, selected: str | None = None,
                   all_labels: bool = False, label_height: float = 1.5,
                   extra: Sequence[Mapping[str, tuple[np.ndarray, np.ndarray]]] | None = None
                   ) -> list[views.CopyDrawables]:
    """:func:`~workbench.views.frame_drawables` of every copy (``offsets`` (n, 2), e.g. a
    :class:`CopyLayout`'s), clipped to its frame (``frames`` (n, 4), :func:`clip_copy`), with
    labels for the ego and the ``selected`` agent only (any agent:
    its id, with its planner when it has one), or for every controlled agent too when
    ``all_labels``. viser 1.1 sends the server no hover events, so a label cannot appear on
    hover: the selection (a click or the Edit tab's picker) shows one instead. ``extra``
    (one mapping per copy, world coordinates before the copy's offset): more line kinds,
    moved to the copy and clipped with it (the Closed loop tab's imagined paths)."""
    copies = views.frame_drawables(list(vs), offsets, step, scene, t, selected, label_height)
    out = []
    for k, (c, v, rect) in enumerate(zip(copies, vs, frames, strict=True)):
        for kind, (segs, cols) in (extra[k] if extra is not None else {}).items():
            shift = np.zeros(3, np.float32)
            shift[:2] = offsets[k]
            c.lines[kind] = (np.asarray(segs, np.float32).reshape(-1, 2, 3) + shift, cols)
        keep = {s: lab for s, lab in c.labels.items()
                if all_labels or v.roles[s] == 0 or v.agent_ids[s] == selected}
        if selected is not None and selected in c.ids and selected in v.agent_ids:
            s = v.agent_ids.index(selected)
            if s not in keep:
                top = np.array([0.0, 0.0, label_height], np.float32)
                keep[s] = (selected, c.centers[c.ids.index(selected)] + top)
        c.labels = keep
        out.append(clip_copy(c, rect))
    return out


# ------------------------------------------------------------------------------------------
# labels that do not pile up


def label_size(text: str, metres_per_px: float, font_screen_scale: float
               ) -> tuple[float, float]:
    """(width, height) in metres of a screen-space label of ``text`` (with its background
    padding) at ``metres_per_px`` (an estimate: 0.6 em per character)."""
    em = LABEL_EM_PX * font_screen_scale
    return ((0.6 * len(text) + 0.6) * em * metres_per_px, 1.45 * em * metres_per_px)


def place_labels(anchors: np.ndarray, sizes: np.ndarray, lift: float, tries: int = 8
                 ) -> np.ndarray:
    """Vertical offsets (n,) (m, +y) of labels (``sizes`` (n, 2) width, height in metres)
    placed bottom-centre above their ``anchors`` (n, 2) in order: each takes the first of
    ``lift``, below its anchor, one row higher, one row lower, ... where it overlaps no label
    placed before it (the first such place after ``tries``; else straight above). Labels
    earlier in the order (the ego, the selected agent) keep their place."""
    anchors = np.asarray(anchors, np.float64).reshape(-1, 2)
    sizes = np.asarray(sizes, np.float64).reshape(-1, 2)
    placed = np.zeros((0, 4))
    out = np.full(len(anchors), float(lift))
    for i, ((x, y), (w, h)) in enumerate(zip(anchors, sizes, strict=True)):
        cands = [lift + (k // 2) * h if k % 2 == 0 else -(lift + h + (k // 2) * h)
                 for k in range(tries)]
        for dy in cands:
            r = (x - w / 2, y + dy, x + w / 2, y + dy + h)
            hit = ((placed[:, 0] < r[2]) & (placed[:, 2] > r[0]) & (placed[:, 1] < r[3])
                   & (placed[:, 3] > r[1]))
            if not hit.any():
                break
        else:
            dy = lift
        out[i] = dy
        placed = np.vstack([placed, (x - w / 2, y + dy, x + w / 2, y + dy + h)])
    return out


def frames_overlap(frames: np.ndarray) -> float:
    """The smallest gap (m) between two of the rectangles (n, 4) (negative: they overlap;
    inf for one rectangle): the larger of the x and y separations of each pair."""
    f = np.asarray(frames, np.float64).reshape(-1, 4)
    best = math.inf
    for a, b in itertools.combinations(range(len(f)), 2):
        sx = max(f[b, 0] - f[a, 2], f[a, 0] - f[b, 2])
        sy = max(f[b, 1] - f[a, 3], f[a, 1] - f[b, 3])
        best = min(best, max(sx, sy))
    return best


__all__ = ["CopyLayout", "DEFAULT_ASPECT", "FOCUS_MARGIN", "SETUP_COLORS", "clip_copy",
           "clip_segments", "copy_drawables", "copy_layout", "fit_height", "fit_view",
           "frame_segments", "frames_overlap", "grids", "label_size", "metres_per_px",
           "offset_frames", "place_labels", "project"]
