"""Ego-centred bird's-eye-view rasters, one per history frame, plus detection targets.

Pixel convention (what detection and map heads regress against). A frame's raster is drawn in
*that frame's* ego frame (origin at the ego's position at that frame, +x along its heading, +y to
its left), like a camera mounted on the ego. With ``n = raster_size``, ``res =
raster_resolution`` metres per pixel and the origin at continuous pixel coordinates
``(r0, c0) = (n * raster_ego_row_fraction, n / 2)`` (default (96, 64)):

    row = r0 - x / res          col = c0 - y / res          (continuous coordinates)
    x = (r0 - row) * res        y = (c0 - col) * res

Pixel ``[i, j]`` covers rows ``[i, i + 1)`` and columns ``[j, j + 1)``; its centre is
``(i + 0.5, j + 0.5)``. So the ego looks *up* the image (forward = decreasing row), its left is
the image's left (+y = decreasing column), and it sits a quarter from the bottom: the default
raster covers x in [-16, 48) m and y in [-32, 32) m. Array layout ``(F, C, H, W)`` uint8 with
values 0 / 1, channels :data:`~maple.data.config.RASTER_CHANNELS`.

Rendering: the static map (drivable area, centerlines, boundaries and road edges, crosswalks,
route, and which light owns which stop zone) is rasterised once per scene into a world-aligned
bit layer (:class:`StaticRaster`, same resolution); each frame samples it at its rotated pixel
centres with index arithmetic (nearest world pixel). Light colours come from the per-step light
states; agent and ego boxes are drawn per frame with a vectorised point-in-box test over a small
pixel window around every box.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from maple.data.config import RASTER_CHANNELS, SampleConfig
from maple.data.route import input_route
from maple.geometry.planar import arc_length, interp_polyline, lane_controls, project, to_frame
from maple.scene.types import LightState, Scene

CH = {name: i for i, name in enumerate(RASTER_CHANNELS)}
_STATIC_BITS = ("drivable", "centerline", "boundary", "crosswalk", "route")
if RASTER_CHANNELS[:len(_STATIC_BITS)] != _STATIC_BITS:  # the renderer copies bits in order
    raise ImportError("RASTER_CHANNELS must start with the static bit channels")
_BIT_MASKS = (1 << np.arange(len(_STATIC_BITS))).astype(np.uint8)
_LIGHT_SHIFT = 8  # bits 8..15 of the static layer: 1 + index of the light owning the pixel


def ego_to_pixel(xy: np.ndarray, config: SampleConfig) -> np.ndarray:
    """Ego-frame points (..., 2) -> continuous pixel coordinates (..., 2) ``[row, col]``."""
    r0, c0 = config.raster_origin_px
    res = config.raster_resolution
    return np.stack([r0 - xy[..., 0] / res, c0 - xy[..., 1] / res], axis=-1)


def pixel_to_ego(rc: np.ndarray, config: SampleConfig) -> np.ndarray:
    """Continuous pixel coordinates (..., 2) ``[row, col]`` -> ego-frame points (..., 2)."""
    r0, c0 = config.raster_origin_px
    res = config.raster_resolution
    return np.stack([(r0 - rc[..., 0]) * res, (c0 - rc[..., 1]) * res], axis=-1)


@functools.lru_cache(maxsize=8)
def _axis_coords(config: SampleConfig) -> tuple[np.ndarray, np.ndarray]:
    r0, c0 = config.raster_origin_px
    k = np.arange(config.raster_size) + 0.5
    res = config.raster_resolution
    return ((r0 - k) * res).astype(np.float32), ((c0 - k) * res).astype(np.float32)


@functools.lru_cache(maxsize=64)
def ego_box_mask(config: SampleConfig, length: float, width: float) -> np.ndarray:
    """(H, W) uint8 mask of an ego box of this size at the origin, heading +x."""
    out = np.zeros((1, config.raster_size, config.raster_size), np.uint8)
    draw_boxes(out, np.zeros(1, np.int64), np.zeros((1, 2)), np.zeros(1), np.array([length]),
               np.array([width]), config)
    out.setflags(write=False)
    return out[0]


@functools.lru_cache(maxsize=8)
def pixel_centers(config: SampleConfig) -> np.ndarray:
    """Ego-frame coordinates (H * W, 2) of every pixel centre, row-major."""
    n = config.raster_size
    rr, cc = np.meshgrid(np.arange(n) + 0.5, np.arange(n) + 0.5, indexing="ij")
    out = pixel_to_ego(np.stack([rr, cc], -1), config).reshape(-1, 2)
    out.setflags(write=False)
    return out


# --------------------------------------------------------------------------------------------
# World-aligned static layer


def fill_polygon(poly: np.ndarray, x0: float, y0: float, res: float, nx: int, ny: int
                 ) -> tuple[int, int, np.ndarray]:
    """Even-odd fill of ``poly`` (P, 2) on a grid; pixel (j, i) centre at
    ``(x0 + (i + .5) res, y0 + (j + .5) res)``.

    Returns ``(j0, i0, mask)``: the bool mask of the polygon's bounding window starting at row
    ``j0``, column ``i0`` (empty mask where the polygon misses the grid). Scanline crossings are
    accumulated as parity toggles, so there is no loop over rows or pixels.
    """
    if len(poly) < 3:
        return 0, 0, np.zeros((0, 0), bool)
    gx = (poly[:, 0] - x0) / res - 0.5  # continuous index of pixel centres
    gy = (poly[:, 1] - y0) / res - 0.5
    j0 = max(0, int(math.ceil(gy.min())))
    j1 = min(ny, int(math.ceil(gy.max())))
    i0 = max(0, int(math.floor(gx.min())))
    i1 = min(nx, int(math.ceil(gx.max())) + 1)
    if j1 <= j0 or i1 <= i0:
        return 0, 0, np.zeros((0, 0), bool)
    ax, ay = gx, gy
    bx, by = np.roll(gx, -1), np.roll(gy, -1)
    lo, hi = np.minimum(ay, by), np.maximum(ay, by)
    r_lo = np.clip(np.ceil(lo).astype(np.int64), j0, j1)  # rows with lo <= row < hi
    r_hi = np.clip(np.ceil(hi).astype(np.int64), j0, j1)
    counts = np.maximum(r_hi - r_lo, 0)
    e = np.repeat(np.arange(len(gx)), counts)
    if len(e) == 0:
        return 0, 0, np.zeros((0, 0), bool)
    rows = r_lo[e] + (np.arange(len(e)) - np.repeat(np.cumsum(counts) - counts, counts))
    t = (rows - ay[e]) / (by[e] - ay[e])
    xc = ax[e] + t * (bx[e] - ax[e])
    col = np.clip(np.ceil(xc).astype(np.int64), i0, i1) - i0  # first centre right of crossing
    acc = np.zeros((j1 - j0, i1 - i0 + 1), np.int64)
    np.add.at(acc, (rows - j0, col), 1)
    mask = (np.cumsum(acc, axis=1)[:, :-1] & 1).astype(bool)
    return j0, i0, mask


def _polyline_pixels(pts: np.ndarray, x0: float, y0: float, res: float, half_width: int = 0
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the pixels a polyline passes (sampled every res / 3), optionally widened."""
    if len(pts) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    cum = arc_length(pts)
    s = np.arange(0.0, cum[-1] + 1e-9, res / 3.0)
    p = interp_polyline(pts, s, cum)
    cols = np.floor((p[:, 0] - x0) / res).astype(np.int64)
    rows = np.floor((p[:, 1] - y0) / res).astype(np.int64)
    if half_width > 0:
        o = np.arange(-half_width, half_width + 1)
        dr, dc = np.meshgrid(o, o, indexing="ij")
        rows = (rows[:, None] + dr.reshape(1, -1)).reshape(-1)
        cols = (cols[:, None] + dc.reshape(1, -1)).reshape(-1)
    return rows, cols


def _light_zone(scene: Scene, lane_pos: int, stop_point: np.ndarray, length: float) -> np.ndarray:
    """Polygon (P, 2) of the lane strip ``length`` metres before a light's stop point."""
    lane = scene.map.lanes[lane_pos]
    c = lane.centerline
    cum = arc_length(c)
    s_stop = project(stop_point, c, cum)[0]
    s = np.linspace(max(0.0, s_stop - length), s_stop, 12)
    mid = interp_polyline(c, s, cum)
    tan = interp_polyline(c, s + 0.25, cum) - interp_polyline(c, s - 0.25, cum)
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-tan[:, 1], tan[:, 0]], axis=1)
    half = 1.75
    if len(lane.left_boundary) >= 2 and len(lane.right_boundary) >= 2:
        half = 0.5 * float(np.linalg.norm(lane.left_boundary.mean(0) - lane.right_boundary.mean(0)))
        half = half if 0.5 < half < 5.0 else 1.75
    return np.concatenate([mid + half * normal, (mid - half * normal)[::-1]])


@dataclass
class StaticRaster:
    """World-aligned bit layer of a scene's static map: ``bits`` (Ny, Nx) uint16.

    World pixel ``[j, i]`` covers x in ``[x0 + i res, x0 + (i + 1) res)`` and y in
    ``[y0 + j res, ...)``. Bit k (k < 5) is channel ``_STATIC_BITS[k]``; bits 8..15 hold
    1 + the index of the traffic light whose stop zone covers the pixel (0: none).
    """

    bits: np.ndarray
    x0: float
    y0: float
    res: float

    @staticmethod
    def build(scene: Scene, config: SampleConfig, route: np.ndarray | None = None
              ) -> StaticRaster:
        """``route``: the ego route drawn in the route channel (default: the one the model is
        given, :func:`maple.data.route.input_route`)."""
        if route is None:
            route = input_route(scene, config)
        m, res = scene.map, config.raster_resolution
        pts = [lane.centerline for lane in m.lanes] + [route]
        pts += [p for p in m.road_edges + m.drivable_areas + m.crosswalks if len(p)]
        pts = [p for p in pts if len(p)]
        allp = np.concatenate(pts) if pts else np.zeros((1, 2))
        margin = max(8.0, 4 * res)  # wider than any stamped line or light zone
        x0, y0 = allp.min(0) - margin
        nx, ny = (np.ceil((allp.max(0) + margin - [x0, y0]) / res).astype(int) + 1).tolist()
        bits = np.zeros((ny, nx), np.uint16)

        def put_poly(poly: np.ndarray, value: int, replace: bool = False) -> None:
            j0, i0, mask = fill_polygon(poly, x0, y0, res, nx, ny)
            if mask.size:
                win = bits[j0:j0 + mask.shape[0], i0:i0 + mask.shape[1]]
                if replace:  # light ids (high byte)
                    win[mask] = (win[mask] & 0x00FF) | np.uint16(value)
                else:
                    win[mask] |= np.uint16(value)

        def put_line(line: np.ndarray, value: int, half_width: int = 0) -> None:
            r, c = _polyline_pixels(line, x0, y0, res, half_width)
            ok = (r >= 0) & (r < ny) & (c >= 0) & (c < nx)
            bits[r[ok], c[ok]] |= np.uint16(value)

        bit = {name: 1 << k for k, name in enumerate(_STATIC_BITS)}
        for poly in m.drivable_areas:
            put_poly(poly, bit["drivable"])
        for poly in m.crosswalks:
            put_poly(poly, bit["crosswalk"])
        for lane in m.lanes:
            put_line(lane.centerline, bit["centerline"])
            put_line(lane.left_boundary, bit["boundary"])
            put_line(lane.right_boundary, bit["boundary"])
        for edge in m.road_edges:
            put_line(edge, bit["boundary"])
        put_line(route, bit["route"], half_width=1)
        for c in lane_controls(m):
            if c.kind == "light" and c.index < 255:
                zone = _light_zone(scene, c.lane, m.traffic_lights[c.index].stop_point,
                                   config.light_zone_length)
                put_poly(zone, (c.index + 1) << _LIGHT_SHIFT, replace=True)
        bits[[0, -1], :] = 0  # off-layer samples clip to the border: keep it empty
        bits[:, [0, -1]] = 0
        return StaticRaster(bits=bits, x0=float(x0), y0=float(y0), res=res)

    def sample_grid(self, gx: np.ndarray, gy: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Static bits (low byte) and light ids (high byte, None if the scene has no lights) at
        continuous world-pixel coordinates ``gx = (x - x0) / res``, ``gy`` (any shape, uint8).

        Points off the layer clip to its border, which :meth:`build` keeps empty, so they read 0.
        """
        ny, nx = self.bits.shape
        i = gx.astype(np.int32)  # truncation: (-1, 0) lands on the empty border column as well
        j = gy.astype(np.int32)
        np.clip(i, 0, nx - 1, out=i)
        np.clip(j, 0, ny - 1, out=j)
        j *= nx
        j += i
        low = self.low.take(j)
        return low, (self.high.take(j) if self.high is not None else None)

    def sample(self, world_xy: np.ndarray) -> np.ndarray:
        """Bits at world points (..., 2) -> (...) uint16, 0 off the layer (nearest pixel)."""
        ny, nx = self.bits.shape
        i = np.floor((world_xy[..., 0] - self.x0) / self.res).astype(np.int64)
        j = np.floor((world_xy[..., 1] - self.y0) / self.res).astype(np.int64)
        ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        out = self.bits[np.where(ok, j, 0), np.where(ok, i, 0)]
        out[~ok] = 0
        return out

    def __post_init__(self) -> None:
        self.low = np.ascontiguousarray(self.bits & 0xFF).astype(np.uint8).reshape(-1)
        high = (self.bits >> _LIGHT_SHIFT).astype(np.uint8).reshape(-1)
        self.high = high if high.any() else None


# --------------------------------------------------------------------------------------------
# Per-frame rendering


def draw_boxes(out: np.ndarray, frame: np.ndarray, centers: np.ndarray, yaw: np.ndarray,
               length: np.ndarray, width: np.ndarray, config: SampleConfig) -> None:
    """Sets to 1 the pixels of ``out`` (F, H, W) whose centre lies inside an oriented box.

    Boxes (N,): ``frame`` index, ``centers`` (N, 2) and ``yaw`` in that frame's ego frame, full
    ``length`` and ``width`` in metres. Vectorised over boxes and a square pixel window each.
    """
    if len(frame) == 0:
        return
    res, n = config.raster_resolution, config.raster_size
    rc = ego_to_pixel(centers, config)
    half_diag = 0.5 * np.hypot(length, width) / res
    K = 2 * int(math.ceil(half_diag.max())) + 2
    base = np.floor(rc).astype(np.int64) - K // 2  # (N, 2) window corner
    o = np.arange(K)
    rows = base[:, 0, None] + o  # (N, K)
    cols = base[:, 1, None] + o  # (N, K)
    r0, c0 = config.raster_origin_px
    px = ((r0 - (rows + 0.5)) * res - centers[:, 0, None]).astype(np.float32)[:, :, None]
    py = ((c0 - (cols + 0.5)) * res - centers[:, 1, None]).astype(np.float32)[:, None, :]
    c = np.cos(yaw).astype(np.float32)[:, None, None]
    s = np.sin(yaw).astype(np.float32)[:, None, None]
    hl = (0.5 * length).astype(np.float32)[:, None, None]
    hw = (0.5 * width).astype(np.float32)[:, None, None]
    inside = np.abs(c * px + s * py) <= hl  # along the heading, (N, K, K)
    inside &= np.abs(c * py - s * px) <= hw
    inside &= ((rows >= 0) & (rows < n))[:, :, None]
    inside &= ((cols >= 0) & (cols < n))[:, None, :]
    b, ki, kj = np.nonzero(inside)
    out[frame[b], rows[b, ki], cols[b, kj]] = 1  # works on channel views of a raster too


def render(scene: Scene, static: StaticRaster, steps: np.ndarray, poses: np.ndarray,
           config: SampleConfig, slot_of_agent: np.ndarray) -> dict[str, np.ndarray]:
    """Rasters and detection targets for frames at scene ``steps`` (F,).

    ``poses`` (F, 3) are the ego's world poses at those steps (each frame's own ego frame);
    ``slot_of_agent`` (A_scene,) maps scene agents to sample slots (-1: not in the sample).
    Returns ``raster`` (F, C, H, W) uint8 and detection targets (D = ``max_detections``, agents
    other than the ego whose centre is inside the frame's raster, nearest first): ``det_boxes``
    (F, D, 6) ``[x, y, yaw, length, width, speed]`` float32 in the frame's ego frame,
    ``det_types`` (F, D) int64, ``det_slot`` (F, D) int64 (sample slot or -1), ``det_mask``
    (F, D) bool.
    """
    F, n = len(steps), config.raster_size
    # world-pixel coordinates of pixel centre (row i, col j): g = base + row_term[i] + col_term[j]
    ex, ey = _axis_coords(config)  # ego-frame x per row, y per column (float32)
    rel = ((poses[:, :2] - [static.x0, static.y0]) / static.res).astype(np.float32)  # (F, 2)
    c = (np.cos(poses[:, 2]) / static.res).astype(np.float32)[:, None]
    s = (np.sin(poses[:, 2]) / static.res).astype(np.float32)[:, None]
    gx = (c * ex)[:, :, None] + (rel[:, 0:1] - s * ey)[:, None, :]  # (F, n, n)
    gy = (s * ex)[:, :, None] + (rel[:, 1:2] + c * ey)[:, None, :]
    low, light_id = static.sample_grid(gx, gy)
    raster = np.empty((F, len(RASTER_CHANNELS), n, n), np.uint8)
    nb = len(_STATIC_BITS)
    np.not_equal(low[:, None] & _BIT_MASKS[:, None, None], 0, out=raster[:, :nb].view(bool))
    raster[:, nb:] = 0
    if light_id is not None and light_id.any():
        table = np.zeros((F, 256), np.int64)
        states = np.stack([tl.states for tl in scene.map.traffic_lights[:255]])  # (L, S)
        table[:, 1:len(states) + 1] = states[:, steps].T
        st = np.take_along_axis(table, light_id.reshape(F, -1).astype(np.int64), axis=1)
        st = st.reshape(F, n, n)
        raster[:, CH["light_red"]] = st == int(LightState.RED)
        raster[:, CH["light_yellow"]] = st == int(LightState.YELLOW)
        raster[:, CH["light_green"]] = st == int(LightState.GREEN)

    ag, ego = scene.agents, scene.ego_index
    st = ag.states[:, steps]  # (A, F, 5)
    local = to_frame(st[..., :2], poses[None])  # (A, F, 2)
    yaw = st[..., 2] - poses[None, :, 2]
    xmin, xmax, ymin, ymax = config.raster_extent
    margin = 0.5 * np.hypot(ag.length, ag.width)[:, None]
    others = ag.valid[:, steps].copy()
    others[ego] = False
    near = others & (local[..., 0] > xmin - margin) & (local[..., 0] < xmax + margin) & (
        local[..., 1] > ymin - margin) & (local[..., 1] < ymax + margin)
    a_i, f_i = np.nonzero(near)
    draw_boxes(raster[:, CH["agents"]], f_i, local[a_i, f_i], yaw[a_i, f_i], ag.length[a_i],
               ag.width[a_i], config)
    raster[:, CH["ego"]] = ego_box_mask(config, float(ag.length[ego]), float(ag.width[ego]))

    # detection targets: centre inside the raster window, nearest first
    D = config.max_detections
    inside = others & (local[..., 0] >= xmin) & (local[..., 0] < xmax) & (
        local[..., 1] >= ymin) & (local[..., 1] < ymax)  # (A, F)
    dist = np.where(inside, np.linalg.norm(local, axis=-1), np.inf).T  # (F, A)
    order = np.argsort(dist, axis=1, kind="stable")[:, :D]  # (F, <=D)
    k = order.shape[1]
    fi = np.arange(F)[:, None]
    det_mask = np.zeros((F, D), bool)
    det_mask[:, :k] = np.isfinite(dist[fi, order])
    boxes = np.zeros((F, D, 6), np.float32)
    boxes[:, :k, :2] = local[order, fi]
    boxes[:, :k, 2] = np.angle(np.exp(1j * yaw[order, fi]))
    boxes[:, :k, 3] = ag.length[order]
    boxes[:, :k, 4] = ag.width[order]
    boxes[:, :k, 5] = st[order, fi, 3]
    types = np.zeros((F, D), np.int64)
    types[:, :k] = ag.types[order]
    slot = np.full((F, D), -1, np.int64)
    slot[:, :k] = slot_of_agent[order]
    boxes[~det_mask] = 0.0
    types[~det_mask] = 0
    slot[~det_mask] = -1
    return {"raster": raster, "det_boxes": boxes, "det_types": types, "det_slot": slot,
            "det_mask": det_mask}
