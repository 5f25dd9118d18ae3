"""Sample windows: one scene at step t, cut into history, rollout and supervision frames.

Frames (scene steps, ``s`` = rollout stride, ``w`` = waypoint stride, see
:class:`~maple.data.config.SampleConfig`):

- history ``h = 0..H-1``: step ``t - (H - 1 - h) * s`` (the last one is the current frame t);
- rollout ``d = 0..T``: step ``t + d * s`` (``d = 0`` is the current frame);
- supervision of rollout step d, waypoint ``k = 0..W-1``: step ``t + d * s + (k + 1) * w``.

Everything is in the **ego frame at t**: origin at the ego's position at step t, +x along its
heading, +y to its left, yaw relative to the ego's yaw (wrapped to (-pi, pi]); speeds and
accelerations are unchanged. ``origin`` and ``yaw`` (the window's world pose) map back:
``world = origin + R(yaw) @ p``. The only exception are the BEV rasters and detection targets,
which are drawn in each history frame's own ego frame (see :mod:`maple.data.raster`; with
``SampleConfig.raster_history_frame = "current"`` all in the frame at t); ``history_poses``
gives the ego's poses at the history frames in the ego frame at t.

Agent slots (axis A = 1 + N_R + N_B): slot 0 is the ego; slots ``1..N_R`` the reactive agents;
the rest background. Candidates are agents valid at step t (an agent that appears only after t is
not in the sample). Reactive: agents with ``Role.REACTIVE`` first (nearest first, radius not
applied), then the nearest AUTO agents within ``radius``; ``Role.BACKGROUND`` never becomes
reactive. Background: every remaining candidate within ``radius``, nearest first, up to N_B.
Empty slots are padding: ``agent_mask`` False, all per-step valid masks False, values 0. An agent
that appears or vanishes inside the window has per-step valid masks False at those frames (values
0 there); never read a value without its mask.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, fields

import numpy as np

from maple.data.config import SampleConfig
from maple.data.mapindex import MapIndex
from maple.data.raster import StaticRaster, render
from maple.data.route import input_route
from maple.data.tokens import IGNORE_INDEX, dyn_tokens, state_tokens
from maple.errors import MapleInputError
from maple.geometry.planar import (
    arc_length,
    interp_polyline,
    points_dist,
    project,
    to_frame,
    wrap_angle,
)
from maple.scene.types import DT, Role, Scene, TrafficStatus


@dataclass
class Sample:
    """One training window (numpy). Axis order: A agent slots (0 ego, 1..N_R reactive, then
    background), H history frames, R = T + 1 rollout frames, W waypoints, M map tokens, P points
    per map segment, E road-edge pieces, Q route points, C raster channels, D detections.

    State features are ``[x, y, yaw, speed, accel]`` in the ego frame at t (module docstring).

    Meta: ``scene_id``, ``t``, ``stride``, ``waypoint_stride`` (scene steps), ``num_reactive``,
    ``origin`` (2,) float64 and ``yaw`` (world pose of the ego frame), ``scenario_type``,
    ``ability``, ``description`` (str).
    Steps: ``history_steps`` (H,), ``rollout_steps`` (R,) int64 scene steps.
    Agents: ``agent_ids`` list (A,) ('' = padding); ``agent_index`` (A,) int64 scene index or -1;
    ``agent_mask`` (A,) bool; ``types``, ``behavior``, ``planner`` (A,) int64 (planner -1: by
    behavior); ``size`` (A, 2) float32 [length, width].
    States: ``history`` (A, H, 5) / ``history_valid`` (A, H); ``rollout`` (A, R, 5) /
    ``rollout_valid`` (A, R); ``future`` (A, R, W, 5) / ``future_valid`` (A, R, W) supervision.
    Tokens (:mod:`maple.data.tokens`): ``dyn`` (A, R, 6) float32; ``ms``, ``ts`` (A, R) int64
    (-100 where invalid; MS none = M); ``perceived`` (A, 6) DYN at d = 0 with the configured
    query noise (for track-query initialisation; equals ``dyn[:, 0]`` without noise).
    Ego and controlled agents: ``history_poses`` (H, 3) [x, y, yaw] of the ego at the history
    frames; ``commands`` (R,) int64 :class:`Command` per rollout frame; ``route`` (Q, 2) the ego
    route from its position at t; ``ref_route`` (1 + N_R, Q, 2) reference routes of ego and
    reactive slots (ego: the input route, :func:`input_route`; reactive: own logged path from
    t, extended straight along its final heading), ``ref_route_mask`` (1 + N_R,).
    Map: ``map_points``, ``map_left``, ``map_right`` (M, P, 2) float32 centerline and boundaries
    (boundaries copy the centerline where ``map_has_bounds`` is False); ``map_mask``,
    ``map_has_bounds``, ``map_intersection``, ``map_stop_sign``, ``map_in_raster`` (M,) bool;
    ``map_lane_id`` (M,) int64 (-1 = padding), ``map_type`` (M,) int64 :class:`LaneType`;
    ``map_light`` (M, R) int64 :class:`LightState` of the lane's light per rollout frame (0 =
    none/unknown); ``map_speed_limit`` (M,) float32 the lane's speed limit (m/s, 0 for
    padding); ``route_speed_limit`` (Q,) float32 the speed limit at each point of ``route``
    (m/s, of the nearest route lane); ``ego_since_stop`` (1,) float32 seconds since the ego's
    speed was last below :data:`STOPPED_SPEED` at or before t, from its past in the scene
    (capped at ``SampleConfig.stop_memory_s``; 0 when it stands now); ``edge_points`` (E, P,
    2), ``edge_mask`` (E,). Map-head
    targets are the
    tokens with ``map_in_raster`` (a point inside the current frame's raster window).
    Raster (None when ``render_raster`` is off): ``raster`` (H, C, n, n) uint8;
    ``det_boxes`` (H, D, 6) float32 [x, y, yaw, length, width, speed] in each frame's ego frame;
    ``det_types``, ``det_slot`` (H, D) int64; ``det_mask`` (H, D) bool.
    """

    scene_id: str
    t: int
    stride: int
    waypoint_stride: int
    num_reactive: int
    origin: np.ndarray
    yaw: float
    scenario_type: str
    ability: str
    description: str
    history_steps: np.ndarray
    rollout_steps: np.ndarray
    agent_ids: list[str]
    agent_index: np.ndarray
    agent_mask: np.ndarray
    types: np.ndarray
    behavior: np.ndarray
    planner: np.ndarray
    size: np.ndarray
    history: np.ndarray
    history_valid: np.ndarray
    rollout: np.ndarray
    rollout_valid: np.ndarray
    future: np.ndarray
    future_valid: np.ndarray
    dyn: np.ndarray
    ms: np.ndarray
    ts: np.ndarray
    perceived: np.ndarray
    history_poses: np.ndarray
    commands: np.ndarray
    route: np.ndarray
    ref_route: np.ndarray
    ref_route_mask: np.ndarray
    map_points: np.ndarray
    map_left: np.ndarray
    map_right: np.ndarray
    map_mask: np.ndarray
    map_has_bounds: np.ndarray
    map_intersection: np.ndarray
    map_stop_sign: np.ndarray
    map_in_raster: np.ndarray
    map_lane_id: np.ndarray
    map_type: np.ndarray
    map_light: np.ndarray
    map_speed_limit: np.ndarray
    route_speed_limit: np.ndarray
    ego_since_stop: np.ndarray
    edge_points: np.ndarray
    edge_mask: np.ndarray
    raster: np.ndarray | None = None
    det_boxes: np.ndarray | None = None
    det_types: np.ndarray | None = None
    det_slot: np.ndarray | None = None
    det_mask: np.ndarray | None = None

    @property
    def num_agents(self) -> int:
        return len(self.agent_ids)

    @property
    def reactive_slots(self) -> slice:
        return slice(1, 1 + self.num_reactive)

    @property
    def background_slots(self) -> slice:
        return slice(1 + self.num_reactive, self.num_agents)

    def validate(self) -> Sample:
        """Checks shapes, dtypes, mask consistency and finiteness; raises ``ValueError``."""
        A, H, R = self.num_agents, len(self.history_steps), len(self.rollout_steps)
        W = self.future.shape[2]
        M, P = self.map_points.shape[:2]
        nc = 1 + self.num_reactive
        Q = self.route.shape[0]
        shapes = {
            "agent_index": (A,), "agent_mask": (A,), "types": (A,), "behavior": (A,),
            "planner": (A,), "size": (A, 2), "history": (A, H, 5), "history_valid": (A, H),
            "rollout": (A, R, 5), "rollout_valid": (A, R), "future": (A, R, W, 5),
            "future_valid": (A, R, W), "dyn": (A, R, 6), "ms": (A, R), "ts": (A, R),
            "perceived": (A, 6), "history_poses": (H, 3), "commands": (R,), "route": (Q, 2),
            "ref_route": (nc, Q, 2), "ref_route_mask": (nc,), "map_left": (M, P, 2),
            "map_right": (M, P, 2), "map_mask": (M,), "map_has_bounds": (M,),
            "map_intersection": (M,), "map_stop_sign": (M,), "map_in_raster": (M,),
            "map_lane_id": (M,), "map_type": (M,), "map_light": (M, R),
            "map_speed_limit": (M,), "route_speed_limit": (Q,), "ego_since_stop": (1,),
            "edge_mask": (self.edge_points.shape[0],), "origin": (2,),
        }
        for name, shape in shapes.items():
            got = getattr(self, name).shape
            _check(got == shape, f"{name}: shape {got}, expected {shape}")
        for name, kind in _KINDS.items():
            v = getattr(self, name)
            if v is not None:
                _check(v.dtype.kind == kind, f"{name}: dtype {v.dtype}, expected kind {kind!r}")
        for name in ("history", "rollout", "future", "dyn", "perceived", "route", "ref_route",
                     "map_points", "map_left", "map_right", "edge_points", "history_poses",
                     "size", "origin"):
            _check(bool(np.all(np.isfinite(getattr(self, name)))), f"{name}: non-finite values")
        am = self.agent_mask
        _check(bool(am[0]) and bool(self.rollout_valid[0, 0]), "slot 0 must be the valid ego")
        _check(bool(np.all(np.abs(self.rollout[0, 0, :3]) < 1e-4)), "ego not at the origin at t")
        for name in ("history_valid", "rollout_valid"):
            v = getattr(self, name)
            _check(not np.any(v & ~am[:, None]), f"{name}: valid in a padding slot")
        _check(not np.any(self.future_valid & ~am[:, None, None]), "future_valid on padding")
        _check(not np.any(self.rollout_valid[:, 0] != am), "every agent is valid at t")
        _check(bool(np.all((self.agent_index >= 0) == am)), "agent_index vs agent_mask")
        for states, valid, name in ((self.history, self.history_valid, "history"),
                                    (self.rollout, self.rollout_valid, "rollout"),
                                    (self.future, self.future_valid, "future")):
            _check(not np.any(states[~valid]), f"{name}: non-zero values where invalid")
        inv = ~self.rollout_valid
        _check(bool(np.all((self.ms == IGNORE_INDEX) == inv)), "ms: -100 exactly where invalid")
        _check(bool(np.all((self.ts == IGNORE_INDEX) == inv)), "ts: -100 exactly where invalid")
        _check(bool(np.all((self.ms[~inv] >= 0) & (self.ms[~inv] <= M))), "ms out of 0..M")
        _check(bool(np.all(np.isin(self.ts[~inv], [int(s) for s in TrafficStatus]))), "ts enum")
        _check(bool(np.all(self.map_lane_id[~self.map_mask] == -1)), "map padding lane id")
        _check(not np.any(self.map_points[~self.map_mask]), "map padding not zero")
        if self.raster is not None:
            rs = self.raster.shape
            _check(len(rs) == 4 and rs[0] == H and rs[2] == rs[3], f"raster shape {rs}")
            _check(int(self.raster.max(initial=0)) <= 1, "raster values must be 0 or 1")
            D = self.det_boxes.shape[1]
            for name, shape in (("det_boxes", (H, D, 6)), ("det_types", (H, D)),
                                ("det_slot", (H, D)), ("det_mask", (H, D))):
                got = getattr(self, name).shape
                _check(got == shape, f"{name}: shape {got}, expected {shape}")
            _check(bool(np.all(np.isfinite(self.det_boxes))), "det_boxes: non-finite")
        return self


_KINDS = {
    "agent_index": "i", "agent_mask": "b", "types": "i", "behavior": "i", "planner": "i",
    "size": "f", "history": "f", "history_valid": "b", "rollout": "f", "rollout_valid": "b",
    "future": "f", "future_valid": "b", "dyn": "f", "ms": "i", "ts": "i", "perceived": "f",
    "commands": "i", "route": "f", "ref_route": "f", "ref_route_mask": "b", "map_points": "f",
    "map_mask": "b", "map_light": "i", "map_lane_id": "i", "map_type": "i", "edge_mask": "b",
    "map_speed_limit": "f", "route_speed_limit": "f", "ego_since_stop": "f",
    "raster": "u", "det_boxes": "f", "det_types": "i", "det_slot": "i", "det_mask": "b",
}

SAMPLE_FIELDS = tuple(f.name for f in fields(Sample))
STOPPED_SPEED = 0.1
"""m/s: below this the ego stands still (``Sample.ego_since_stop``; the simulator's stop-sign
check uses the same value)."""


def since_stop(speed: np.ndarray, valid: np.ndarray, t: int, cap: float) -> float:
    """Seconds from the last step at or before ``t`` at which ``speed`` (S,) was below
    :data:`STOPPED_SPEED` (where ``valid``) to ``t``, at most ``cap``."""
    stopped = np.flatnonzero((speed[:t + 1] < STOPPED_SPEED) & valid[:t + 1])
    if len(stopped) == 0:
        return float(cap)
    return float(min((t - int(stopped[-1])) * DT, cap))


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(f"invalid Sample: {message}")


# --------------------------------------------------------------------------------------------
# Per-scene cache (map index and static raster), keyed by scene identity and the config fields
# they depend on. Scenes are treated as immutable: edit a scene by making a new one
# (``scene.replace``), not in place.


@dataclass
class SceneCache:
    """What a scene's samples share: the map index, the static raster (None until a config
    renders rasters), the ego route the model is given (:func:`input_route`), its cumulative
    arc length and the speed limit at each of its points (of the nearest route lane)."""

    index: MapIndex
    static: StaticRaster | None
    route_cum: np.ndarray  # cumulative arc length of route
    route: np.ndarray  # (K, 2) world frame: the model's ego route
    route_limit: np.ndarray  # (K,) m/s

    @staticmethod
    def build(scene: Scene, config: SampleConfig, raster: bool | None = None) -> SceneCache:
        """A new (uncached) entry for ``scene``; with ``raster`` (default
        ``config.render_raster``) the static raster too."""
        want_raster = config.render_raster if raster is None else raster
        route = input_route(scene, config)
        return SceneCache(MapIndex.build(scene.map, config, scene.num_steps),
                          StaticRaster.build(scene, config, route) if want_raster else None,
                          arc_length(route), route, route_speed_limits(scene, route))

    def for_scene(self, scene: Scene) -> SceneCache:
        """This entry for another scene with the same map geometry, traffic-light placement
        and route but its own steps (a cut or padded copy, e.g. the closed-loop policy's
        input at each replan): the map index takes ``scene``'s light states, the rest is
        shared. Equal to building an entry for ``scene`` from scratch."""
        return SceneCache(self.index.with_lights(scene.map, scene.num_steps), self.static,
                          self.route_cum, self.route, self.route_limit)


def route_speed_limits(scene: Scene, route: np.ndarray) -> np.ndarray:
    """(K,) the speed limit (m/s) at each point of ``route`` (K, 2): that of the nearest of the
    scene's route lanes (of any lane without route lanes; the lane default 13.9 m/s, 50 km/h,
    where the map has none)."""
    index = scene.map.lane_index()
    lanes = [scene.map.lanes[index[i]] for i in scene.route_lanes if i in index] \
        or list(scene.map.lanes)
    if not lanes or len(route) == 0:
        return np.full(len(route), 13.9)
    dist = np.stack([points_dist(route, np.asarray(ln.centerline, float)) for ln in lanes])
    return np.array([ln.speed_limit for ln in lanes], float)[dist.argmin(0)]


_CACHE: dict[tuple, tuple[weakref.ref, SceneCache]] = {}
_CACHE_MAX = 512


def _cache_key(config: SampleConfig) -> tuple:
    return (config.segment_length, config.segment_points, config.lane_match_distance,
            config.lane_match_heading, config.raster_resolution, config.light_zone_length,
            config.route_source)


def scene_cache(scene: Scene, config: SampleConfig, raster: bool | None = None) -> SceneCache:
    """The cached :class:`MapIndex` (and :class:`StaticRaster`) of ``scene`` under ``config``."""
    key = (id(scene), _cache_key(config))
    hit = _CACHE.get(key)
    want_raster = config.render_raster if raster is None else raster
    if hit is not None and hit[0]() is scene:
        entry = hit[1]
    else:
        if len(_CACHE) >= _CACHE_MAX:
            _CACHE.pop(next(iter(_CACHE)))
        entry = SceneCache.build(scene, config, raster=False)
        _CACHE[key] = (weakref.ref(scene), entry)
    if want_raster and entry.static is None:
        entry.static = StaticRaster.build(scene, config, entry.route)
    return entry


# --------------------------------------------------------------------------------------------
# Windows and roles


def valid_windows(scene: Scene, config: SampleConfig, stride: int | None = None) -> list[int]:
    """Steps t whose window fits the scene: history before, rollout and supervision after, and
    the ego valid at every step in between."""
    before, after = config.span(stride)
    S = scene.num_steps
    if S < before + after + 1:
        return []
    ok = scene.agents.valid[scene.ego_index].astype(np.int64)
    c = np.concatenate([[0], np.cumsum(ok)])
    t = np.arange(before, S - after)
    full = (c[t + after + 1] - c[t - before]) == before + after + 1
    return t[full].tolist()


def select_agents(scene: Scene, t: int, config: SampleConfig) -> np.ndarray:
    """Scene agent index per slot (A,) int64, -1 for padding (module docstring for the rules)."""
    ag, ego = scene.agents, scene.ego_index
    out = np.full(config.num_agents, -1, np.int64)
    out[0] = ego
    xy = ag.states[:, t, :2]
    dist = np.linalg.norm(xy - xy[ego], axis=1)
    cand = ag.valid[:, t].copy()
    cand[ego] = False
    role = ag.role
    order = np.argsort(np.round(dist, 4), kind="stable")  # ties by scene index
    forced = order[cand[order] & (role[order] == int(Role.REACTIVE))]
    auto = order[cand[order] & (role[order] == int(Role.AUTO)) & (dist[order] <= config.radius)]
    nr = config.num_reactive
    reactive = np.concatenate([forced[:nr], auto[:max(0, nr - len(forced))]]).astype(np.int64)
    out[1:1 + len(reactive)] = reactive
    rest = cand & (dist <= config.radius)
    rest[reactive] = False
    bg = order[rest[order]][:config.max_background]
    out[1 + nr:1 + nr + len(bg)] = bg
    return out


def _ego_frame(xy: np.ndarray, origin: np.ndarray, yaw: float) -> np.ndarray:
    """World points (..., 2) into the frame at ``origin`` heading ``yaw``: R(-yaw) (xy - o)."""
    return to_frame(xy, np.array([origin[0], origin[1], yaw], np.float64))


def _states_to_ego(states: np.ndarray, origin: np.ndarray, yaw: float) -> np.ndarray:
    out = states.copy()
    out[..., :2] = _ego_frame(states[..., :2], origin, yaw)
    out[..., 2] = wrap_angle(states[..., 2] - yaw)
    return out


def _logged_routes(scene: Scene, agents: np.ndarray, t: int, end: int, config: SampleConfig
                   ) -> np.ndarray:
    """Reference routes (N, Q, 2) world frame of scene ``agents`` (N,): each one's logged
    positions over steps t..end while it stays valid, extended straight along its last valid
    heading, resampled every ``route_spacing`` metres from its position at t (all at once)."""
    Q, sp = config.route_points, config.route_spacing
    reach = Q * sp
    N = len(agents)
    valid = scene.agents.valid[agents, t:end + 1]  # (N, L)
    L = valid.shape[1]
    n = np.maximum(np.where(valid.all(1), L, np.argmin(valid, axis=1)), 1)  # valid steps from t
    st = scene.agents.states[agents, t:end + 1]  # (N, L, 5)
    last = st[np.arange(N), n - 1]  # (N, 5)
    tail = last[:, :2] + reach * np.stack([np.cos(last[:, 2]), np.sin(last[:, 2])], 1)
    pts = np.where((np.arange(L) < n[:, None])[..., None], st[..., :2], tail[:, None])
    pts = np.concatenate([pts, tail[:, None]], axis=1)  # (N, L + 1, 2)
    cum = np.zeros((N, L + 1))
    np.cumsum(np.sqrt((np.diff(pts, axis=1) ** 2).sum(-1)), axis=1, out=cum[:, 1:])
    sq = np.arange(Q) * sp  # (Q,), all < reach <= cum[:, -1]
    big = cum[:, -1:].max() + reach + 1.0  # row offsets: one searchsorted for every row
    off = np.arange(N)[:, None] * big
    pos = np.searchsorted((cum + off).ravel(), (sq[None] + off).ravel(), side="right")
    hi = np.minimum(pos.reshape(N, Q) - np.arange(N)[:, None] * (L + 1), L)  # 1..L
    lo = hi - 1
    r = np.arange(N)[:, None]
    c0, c1 = cum[r, lo], cum[r, hi]
    u = ((sq[None] - c0) / np.maximum(c1 - c0, 1e-12))[..., None]
    return pts[r, lo] * (1.0 - u) + pts[r, hi] * u


# --------------------------------------------------------------------------------------------


def make_sample(scene: Scene, t: int, config: SampleConfig,
                rng: np.random.Generator | None = None, stride: int | None = None,
                cache: SceneCache | None = None) -> Sample:
    """The window of ``scene`` at step ``t`` (see the module docstring).

    ``stride`` overrides ``config.stride`` (a dataset drawing among ``rates_hz`` passes it).
    ``rng`` draws the track-query noise (``noise_*`` fields); without it the sample has no
    noise and is deterministic. ``cache``: the scene's :class:`SceneCache` under ``config``
    when the caller holds it (e.g. :meth:`SceneCache.for_scene` of a scene it was cut from);
    default :func:`scene_cache`. Raises :class:`MapleInputError` when the window does not fit.
    """
    s = config.stride if stride is None else int(stride)
    if s < 1:
        raise MapleInputError(f"stride must be >= 1, got {s}", field="stride")
    if isinstance(t, bool) or not isinstance(t, int | np.integer):
        raise MapleInputError(f"t must be an integer step, got {t!r}", source=scene.meta.scene_id,
                              field="t")
    t = int(t)
    before, after = config.span(s)
    S = scene.num_steps
    if not (before <= t <= S - 1 - after):
        raise MapleInputError(
            f"t={t} does not fit: a window at stride {s} needs t in [{before}, {S - 1 - after}] "
            f"for a scene of {S} steps", source=scene.meta.scene_id, field="t")
    ego = scene.ego_index
    span = slice(t - before, t + after + 1)
    if not scene.agents.valid[ego, span].all():
        raise MapleInputError(f"t={t}: the ego is not valid throughout steps "
                              f"{t - before}..{t + after}", source=scene.meta.scene_id, field="t")

    if cache is None:
        cache = scene_cache(scene, config)
    elif config.render_raster and cache.static is None:
        raise ValueError("make_sample: the cache has no static raster but the config renders "
                         "rasters")
    ag = scene.agents
    ws = config.waypoint_stride(s)
    H, R, W, A = config.history_frames, config.rollout_frames, config.waypoints, config.num_agents
    hist_steps = t - (H - 1 - np.arange(H)) * s
    roll_steps = t + np.arange(R) * s
    fut_steps = roll_steps[:, None] + (np.arange(W) + 1) * ws  # (R, W)
    origin = ag.states[ego, t, :2].copy()
    yaw0 = float(ag.states[ego, t, 2])

    slots = select_agents(scene, t, config)
    mask = slots >= 0
    idx = np.where(mask, slots, 0)

    # history, rollout and supervision states in one gather: (A, H + R + R * W, 5)
    all_steps = np.concatenate([hist_steps, roll_steps, fut_steps.ravel()])
    st = _states_to_ego(ag.states[idx[:, None], all_steps[None]], origin, yaw0)
    v = ag.valid[idx[:, None], all_steps[None]] & mask[:, None]
    st[~v] = 0.0
    st = st.astype(np.float32)
    history, history_valid = st[:, :H], v[:, :H]
    rollout, rollout_valid = st[:, H:H + R], v[:, H:H + R]
    future = st[:, H + R:].reshape(A, R, W, 5)
    future_valid = v[:, H + R:].reshape(A, R, W)

    # map tokens near the ego
    index = cache.index
    M, P = config.max_map_segments, config.segment_points
    segs = index.nearby_segments(origin, config.map_radius, M)
    k = len(segs)
    seg_to_token = np.full(index.num_segments, config.ms_none, np.int64)
    seg_to_token[segs] = np.arange(k)

    def pad_pts(world: np.ndarray, n: int) -> np.ndarray:
        out = np.zeros((n, P, 2), np.float32)
        out[:len(world)] = _ego_frame(world, origin, yaw0)
        return out

    map_points = pad_pts(index.seg_points[segs], M)
    map_left = pad_pts(index.seg_left[segs], M)
    map_right = pad_pts(index.seg_right[segs], M)

    def pad(values: np.ndarray, fill, dtype) -> np.ndarray:
        out = np.full((M,) + values.shape[1:], fill, dtype)
        out[:k] = values
        return out

    light = index.seg_light[segs]
    map_light = np.zeros((k, R), np.int64)
    lit = light >= 0
    if lit.any():
        map_light[lit] = index.light_states[light[lit]][:, roll_steps]
    xmin, xmax, ymin, ymax = config.raster_extent
    in_r = ((map_points[..., 0] >= xmin) & (map_points[..., 0] < xmax)
            & (map_points[..., 1] >= ymin) & (map_points[..., 1] < ymax)).any(-1)
    in_r[k:] = False
    edges = index.nearby_edges(origin, config.map_radius, config.max_edge_segments)
    edge_points = pad_pts(index.edge_points[edges], config.max_edge_segments)
    edge_mask = np.arange(config.max_edge_segments) < len(edges)

    # tokens over rollout frames (world-frame lookups)
    wst = ag.states[idx[:, None], roll_steps[None]]
    types = np.where(mask, ag.types[idx], 0).astype(np.int64)
    ms, ts = state_tokens(index, wst[..., :2], wst[..., 2], types, rollout_valid, roll_steps,
                          seg_to_token, config.ms_none, config.status_lookahead)
    dyn = dyn_tokens(rollout).astype(np.float32)
    dyn[~rollout_valid] = 0.0
    perceived = dyn[:, 0].copy()
    if rng is not None and (config.noise_position or config.noise_yaw or config.noise_speed):
        sel = np.flatnonzero(mask)
        n = len(sel)
        yaw_p = np.arctan2(perceived[sel, 3], perceived[sel, 2])
        yaw_p += rng.normal(0, config.noise_yaw, n)
        perceived[sel, :2] += rng.normal(0, config.noise_position, (n, 2))
        perceived[sel, 2], perceived[sel, 3] = np.cos(yaw_p), np.sin(yaw_p)
        perceived[sel, 4] += rng.normal(0, config.noise_speed, n)

    # routes: ego (scene route, from its projection) and reactive agents (own path)
    nc = config.num_controlled
    ref_route = np.zeros((nc, config.route_points, 2), np.float32)
    route_limit = np.full(config.route_points, 13.9, np.float32)
    if len(cache.route) >= 2:
        start = project(origin, cache.route, cache.route_cum)[0]
        s_q = start + np.arange(config.route_points) * config.route_spacing
        ref_route[0] = _ego_frame(interp_polyline(cache.route, s_q, cache.route_cum), origin,
                                  yaw0)
        kq = np.clip(np.searchsorted(cache.route_cum, s_q, side="right") - 1, 0,
                     len(cache.route_limit) - 1)
        route_limit = cache.route_limit[kq].astype(np.float32)
    else:
        path = _logged_routes(scene, np.array([ego]), t, t + after, config)[0]
        ref_route[0] = _ego_frame(path, origin, yaw0)
    react = np.flatnonzero(mask[1:nc]) + 1
    if len(react):
        paths = _logged_routes(scene, slots[react], t, t + after, config)
        ref_route[react] = _ego_frame(paths, origin, yaw0)
    ref_route_mask = mask[:nc].copy()

    ego_hist = _states_to_ego(ag.states[ego, hist_steps], origin, yaw0)
    sample = Sample(
        scene_id=scene.meta.scene_id, t=t, stride=s, waypoint_stride=ws,
        num_reactive=config.num_reactive, origin=origin, yaw=yaw0,
        scenario_type=scene.meta.scenario_type, ability=scene.meta.ability.value,
        description=scene.meta.description,
        history_steps=hist_steps.astype(np.int64), rollout_steps=roll_steps.astype(np.int64),
        agent_ids=[ag.ids[i] if m else "" for i, m in zip(idx, mask, strict=True)],
        agent_index=slots, agent_mask=mask, types=types,
        behavior=np.where(mask, ag.behavior[idx], 0).astype(np.int64),
        planner=np.where(mask, ag.planner[idx], -1).astype(np.int64),
        size=np.where(mask[:, None], np.stack([ag.length[idx], ag.width[idx]], 1),
                      0.0).astype(np.float32),
        history=history, history_valid=history_valid, rollout=rollout,
        rollout_valid=rollout_valid, future=future, future_valid=future_valid,
        dyn=dyn, ms=ms, ts=ts, perceived=perceived,
        history_poses=ego_hist[:, :3].astype(np.float32),
        commands=scene.commands[roll_steps].astype(np.int64),
        route=ref_route[0].copy(), ref_route=ref_route, ref_route_mask=ref_route_mask,
        map_points=map_points, map_left=map_left, map_right=map_right,
        map_mask=np.arange(M) < k,
        map_has_bounds=pad(index.seg_has_bounds[segs], False, bool),
        map_intersection=pad(index.seg_intersection[segs], False, bool),
        map_stop_sign=pad(index.seg_stop_sign[segs], False, bool),
        map_in_raster=in_r, map_lane_id=pad(index.seg_lane_id[segs], -1, np.int64),
        map_type=pad(index.seg_type[segs], 0, np.int64), map_light=pad(map_light, 0, np.int64),
        map_speed_limit=pad(index.seg_speed_limit[segs], 0.0, np.float32),
        route_speed_limit=route_limit,
        ego_since_stop=np.array([since_stop(ag.states[ego, :, 3], ag.valid[ego], t,
                                            config.stop_memory_s)], np.float32),
        edge_points=edge_points, edge_mask=edge_mask,
    )
    if config.render_raster:
        slot_of_agent = np.full(ag.num_agents, -1, np.int64)
        slot_of_agent[slots[mask]] = np.flatnonzero(mask)
        poses = ag.states[ego, hist_steps, :3]
        if config.raster_history_frame == "current":  # every frame in the frame at t
            poses = np.repeat(ag.states[ego, t, None, :3], len(hist_steps), 0)
        out = render(scene, cache.static, hist_steps, poses, config, slot_of_agent)
        sample.raster = out["raster"]
        sample.det_boxes, sample.det_types = out["det_boxes"], out["det_types"]
        sample.det_slot, sample.det_mask = out["det_slot"], out["det_mask"]
    return sample
