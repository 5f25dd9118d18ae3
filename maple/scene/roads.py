"""Procedural road layouts of the built-in generator (canonical frame, right-hand traffic).

Each builder returns a :class:`RoadLayout`: a :class:`~maple.scene.types.SceneMap` (lanes with
boundaries, connectivity, neighbours and speed limits; road edges; drivable areas; crosswalks;
stop lines; stop signs) plus what a scenario needs to place actors: named lane handles,
pedestrian walk paths and the traffic-light groups (the per-step light states are drawn per
scene by :func:`light_states`, so layouts can be cached and shared).

Layouts:
- :func:`straight_road`: 1-4 lanes per direction, optional opposite direction, optional
  mid-block crosswalk and parking shoulder, split into aligned lane segments.
- :func:`highway`: a one-way multi-lane highway with an on-ramp (an acceleration lane that
  ends) and an off-ramp (diverge taper and deceleration lane).
- :func:`junction`: a 4-way or T junction with curved turn lanes (``is_intersection=True``),
  controlled by traffic lights, all-way stops, two-way stops (minor road) or nothing.

Canonical frame: straight roads and highways run along +x from x = 0; junctions are centred at
the origin. Lanes of one direction are numbered from the right (index 0 is the outer lane).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from maple.scene import paths
from maple.scene.types import DT, Lane, LightState, SceneMap, StopLine, StopSign

LANE_WIDTH = 3.5
URBAN_LIMIT = 13.9  # m/s (50 km/h)
HIGHWAY_LIMIT = 27.8  # m/s (100 km/h)
RAMP_LIMIT = 16.7  # m/s (60 km/h)
SIDEWALK_NEAR = 1.8  # m beyond the road edge: the first sidewalk walking line
SIDEWALK_FAR = 3.4  # m beyond the road edge: the second (opposite direction) line


@dataclass
class LightGroup:
    """One approach's traffic light: the lanes it controls and its phase (0 or 1)."""

    lane_ids: list[int]
    stop_point: np.ndarray
    position: np.ndarray
    phase: int


@dataclass
class RoadLayout:
    """A road layout: its map and the handles scenarios use to place actors.

    ``handles`` maps names to lane-id lists (e.g. ``"fwd0"``: the segments of forward lane 0 in
    driving order; ``"in_E0"``: the approach lane 0 of the east arm); ``walk_paths`` maps names
    to pedestrian paths ``(P, 2)``; ``light_groups`` are empty for unsignalised layouts.
    """

    name: str
    map: SceneMap
    handles: dict[str, list[int]] = field(default_factory=dict)
    walk_paths: dict[str, np.ndarray] = field(default_factory=dict)
    light_groups: list[LightGroup] = field(default_factory=list)
    info: dict[str, float] = field(default_factory=dict)


class _Builder:
    """Accumulates lanes and map features with sequential ids."""

    def __init__(self) -> None:
        self.lanes: list[Lane] = []
        self.edges: list[np.ndarray] = []
        self.areas: list[np.ndarray] = []
        self.crosswalks: list[np.ndarray] = []
        self.stop_lines: list[StopLine] = []
        self.stop_signs: list[StopSign] = []

    def lane(self, centerline: np.ndarray, width: float = LANE_WIDTH,
             speed_limit: float = URBAN_LIMIT, is_intersection: bool = False) -> int:
        lane = Lane(id=len(self.lanes), centerline=centerline,
                    left_boundary=paths.offset(centerline, width / 2),
                    right_boundary=paths.offset(centerline, -width / 2),
                    is_intersection=is_intersection, speed_limit=speed_limit)
        self.lanes.append(lane)
        return lane.id

    def connect(self, a: int, b: int) -> None:
        if b not in self.lanes[a].successors:
            self.lanes[a].successors.append(b)
        if a not in self.lanes[b].predecessors:
            self.lanes[b].predecessors.append(a)

    def neighbours(self, right: int, left: int) -> None:
        self.lanes[right].left_neighbor = left
        self.lanes[left].right_neighbor = right

    def build(self) -> SceneMap:
        return SceneMap(lanes=self.lanes, road_edges=self.edges, drivable_areas=self.areas,
                        crosswalks=self.crosswalks, stop_lines=self.stop_lines,
                        stop_signs=self.stop_signs)


def _segments(length: float, seg: float) -> np.ndarray:
    n = max(int(round(length / seg)), 1)
    return np.linspace(0.0, length, n + 1)


def _carriageway(b: _Builder, xs: np.ndarray, ys: list[float], heading: int,
                 speed_limit: float) -> list[list[int]]:
    """Parallel straight lanes at lateral positions ``ys`` (index 0 = outer right lane) between
    the x breakpoints ``xs``; ``heading`` +1 (towards +x) or -1. Returns lane ids [k][segment]."""
    out: list[list[int]] = []
    order = range(len(xs) - 1) if heading > 0 else range(len(xs) - 1, 0, -1)
    for y in ys:
        ids = []
        for i in order:
            x0, x1 = (xs[i], xs[i + 1]) if heading > 0 else (xs[i], xs[i - 1])
            ids.append(b.lane(paths.line((x0, y), (x1, y)), speed_limit=speed_limit))
        for a, c in zip(ids[:-1], ids[1:], strict=True):
            b.connect(a, c)
        out.append(ids)
    for k in range(len(ys) - 1):
        for a, c in zip(out[k], out[k + 1], strict=True):
            b.neighbours(a, c)
    return out


@functools.lru_cache(maxsize=64)
def straight_road(n_lanes: int = 2, n_opposite: int = 0, length: float = 360.0,
                  speed_limit: float = URBAN_LIMIT, crosswalk_x: float | None = None,
                  shoulder: bool = False, seg_length: float = 60.0,
                  walk_x: float | None = None) -> RoadLayout:
    """A straight road along +x: ``n_lanes`` forward lanes (y < 0), ``n_opposite`` lanes the
    other way (y > 0), optional crosswalk at ``crosswalk_x`` and a 2.5 m parking shoulder on the
    right. ``walk_x`` adds a walk path across the road without a crosswalk (jaywalking).
    Sidewalk walk paths ``side_{r|l}_fwd`` / ``side_{r|l}_back`` run along +x / -x beyond the
    right / left edge (on two lines, ``SIDEWALK_NEAR`` and ``SIDEWALK_FAR`` from the edge).
    Handles: ``fwd{k}`` / ``opp{k}`` (segment ids in driving order)."""
    if not (1 <= n_lanes <= 4 and 0 <= n_opposite <= 4):
        raise ValueError("straight_road needs 1-4 forward lanes and 0-4 opposite lanes")
    W = LANE_WIDTH
    b = _Builder()
    xs = _segments(length, seg_length)
    fwd = _carriageway(b, xs, [-(n_lanes - k - 0.5) * W for k in range(n_lanes)], +1,
                      speed_limit)
    opp = _carriageway(b, xs, [(n_opposite - k - 0.5) * W for k in range(n_opposite)], -1,
                       speed_limit) if n_opposite else []
    # opposite lanes: index 0 is the outer (right, for their direction) lane at the largest y
    y_right = -n_lanes * W - (2.5 if shoulder else 0.0)
    y_left = n_opposite * W
    b.edges += [paths.line((0.0, y_right), (length, y_right), 20.0),
                paths.line((length, y_left), (0.0, y_left), 20.0)]
    b.areas.append(np.array([[0.0, y_right], [length, y_right], [length, y_left], [0.0, y_left]]))
    layout = RoadLayout(name=f"straight_{n_lanes}x{n_opposite}", map=SceneMap())
    if crosswalk_x is not None:
        cw = np.array([[crosswalk_x - 2.0, y_right], [crosswalk_x + 2.0, y_right],
                       [crosswalk_x + 2.0, y_left], [crosswalk_x - 2.0, y_left]])
        b.crosswalks.append(cw)
        layout.walk_paths["cross_up"] = paths.line((crosswalk_x, y_right - 3.0),
                                                   (crosswalk_x, y_left + 3.0), 2.0)
        layout.walk_paths["cross_down"] = layout.walk_paths["cross_up"][::-1].copy()
        layout.info["crosswalk_x"] = crosswalk_x
    # sidewalks beyond both road edges: two walking lines each, one per direction
    for side, y_edge, sgn in (("r", y_right, -1.0), ("l", y_left, 1.0)):
        y_a, y_b = y_edge + sgn * SIDEWALK_NEAR, y_edge + sgn * SIDEWALK_FAR
        fwd_line = paths.line((0.0, y_a if side == "r" else y_b),
                              (length, y_a if side == "r" else y_b), 2.0)
        back_line = paths.line((length, y_b if side == "r" else y_a),
                               (0.0, y_b if side == "r" else y_a), 2.0)
        layout.walk_paths[f"side_{side}_fwd"] = fwd_line
        layout.walk_paths[f"side_{side}_back"] = back_line
    if walk_x is not None:
        layout.walk_paths["jaywalk_up"] = paths.line((walk_x, y_right - 3.0),
                                                     (walk_x, y_left + 3.0), 2.0)
        layout.info["walk_x"] = walk_x
    layout.map = b.build()
    for k, ids in enumerate(fwd):
        layout.handles[f"fwd{k}"] = ids
    for k, ids in enumerate(opp):
        layout.handles[f"opp{k}"] = ids
    layout.info.update(length=length, seg_length=float(xs[1] - xs[0]), lane_width=W,
                       y_right=y_right, y_left=y_left)
    return layout


@functools.lru_cache(maxsize=16)
def highway(n_lanes: int = 3, length: float = 500.0, speed_limit: float = HIGHWAY_LIMIT
            ) -> RoadLayout:
    """A one-way highway along +x with an on-ramp at x = 100 m (an acceleration lane to 200 m
    that ends: ramp traffic merges by changing lanes) and an off-ramp (diverge taper from 300 m,
    deceleration lane 350-400 m, ramp curving away to the right). Handles: ``main{k}``,
    ``onramp`` (ramp, acceleration lanes), ``offramp`` (taper, deceleration lane, ramp)."""
    if not 2 <= n_lanes <= 4:
        raise ValueError("highway needs 2-4 lanes")
    W = LANE_WIDTH
    b = _Builder()
    xs = _segments(length, 50.0)
    y0 = -(n_lanes - 0.5) * W  # main lane 0 (the right lane)
    main = _carriageway(b, xs, [y0 + k * W for k in range(n_lanes)], +1, speed_limit)
    seg = {round(float(x)): i for i, x in enumerate(xs[:-1])}  # segment index by start x
    y_acc = y0 - W
    # on-ramp: curve from the lower left into the acceleration lane at x = 100
    ramp_in = b.lane(paths.bezier((10.0, y_acc - 32.0), (0.94, 0.34), (100.0, y_acc), (1.0, 0.0),
                                  step=2.0), speed_limit=RAMP_LIMIT)
    acc = [b.lane(paths.line((x, y_acc), (x + 50.0, y_acc)), speed_limit=speed_limit)
           for x in (100.0, 150.0)]
    b.connect(ramp_in, acc[0])
    b.connect(acc[0], acc[1])  # the acceleration lane ends at x = 200: merge by lane change
    for a, x in zip(acc, (100, 150), strict=True):
        b.neighbours(a, main[0][seg[x]])
    # off-ramp: diverge taper from main lane 0 at 300, deceleration lane 350-400, ramp away
    taper_out = b.lane(paths.bezier((300.0, y0), (1.0, 0.0), (350.0, y_acc), (1.0, 0.0),
                                    step=2.0), speed_limit=speed_limit)
    dec = b.lane(paths.line((350.0, y_acc), (400.0, y_acc)), speed_limit=RAMP_LIMIT)
    ramp_out = b.lane(paths.bezier((400.0, y_acc), (1.0, 0.0), (490.0, y_acc - 32.0),
                                   (0.94, -0.34), step=2.0), speed_limit=RAMP_LIMIT)
    b.connect(main[0][seg[250]], taper_out)
    b.connect(taper_out, dec)
    b.connect(dec, ramp_out)
    b.neighbours(dec, main[0][seg[350]])
    top = 0.0
    bottom = -n_lanes * W
    b.edges += [paths.line((0.0, top), (length, top), 20.0),
                paths.line((0.0, bottom), (100.0, bottom), 20.0),
                paths.line((200.0, bottom), (300.0, bottom), 20.0),
                paths.line((400.0, bottom), (length, bottom), 20.0)]
    b.areas.append(np.array([[0.0, bottom], [length, bottom], [length, top], [0.0, top]]))
    for lid in (ramp_in, acc[0], acc[1], taper_out, dec, ramp_out):
        ln = b.lanes[lid]
        b.areas.append(paths.strip(ln.centerline, W))
        b.edges.append(ln.right_boundary.copy())
    layout = RoadLayout(name=f"highway_{n_lanes}", map=b.build())
    for k, ids in enumerate(main):
        layout.handles[f"main{k}"] = ids
    layout.handles["onramp"] = [ramp_in, acc[0], acc[1]]
    layout.handles["offramp"] = [taper_out, dec, ramp_out]
    layout.info.update(length=length, lane_width=W, merge_end_x=200.0, exit_x=300.0)
    return layout


_ARM_ANGLES = {"E": 0.0, "N": 90.0, "W": 180.0, "S": 270.0}


def _turn(u_in: np.ndarray, u_out: np.ndarray) -> str:
    """'left' / 'right' / 'straight' / 'uturn' for travel direction ``u_in`` into ``u_out``."""
    cross = u_in[0] * u_out[1] - u_in[1] * u_out[0]
    dot = float(u_in @ u_out)
    if cross > 0.5:
        return "left"
    if cross < -0.5:
        return "right"
    return "straight" if dot > 0 else "uturn"


@functools.lru_cache(maxsize=64)
def junction(arms: str = "ENWS", n_in: int = 1, n_out: int = 1, control: str = "lights",
             arm_length: float = 120.0, crosswalks: bool = True, major: str = "EW",
             speed_limit: float = URBAN_LIMIT) -> RoadLayout:
    """A junction of the arms in ``arms`` (letters E, N, W, S; three for a T junction) with
    ``n_in`` approach and ``n_out`` exit lanes per arm.

    ``control``: ``"lights"`` (two phases: the ``major`` axis, then the other), ``"all_stop"``
    (a stop sign on every approach), ``"minor_stop"`` (stop signs on the arms not in
    ``major``), or ``"none"``. Handles: ``in_{A}{k}``, ``out_{A}{k}`` (one lane each),
    ``turn_{A}{B}`` (the junction lanes from arm A to arm B). Walk paths ``cw_{A}`` (and
    ``cw_{A}_rev``) cross arm A on its crosswalk; ``side_{A}{l|r}_out`` / ``_in`` run along
    the sidewalks on the left / right of arm A (seen from the junction), away from / towards
    the junction, on two lines (``SIDEWALK_NEAR`` / ``SIDEWALK_FAR`` beyond the edge).
    """
    if control not in ("lights", "all_stop", "minor_stop", "none"):
        raise ValueError(f"unknown junction control {control!r}")
    W = LANE_WIDTH
    b = _Builder()
    half = max(n_in, n_out) * W
    rb = half + 2.5  # junction box half size
    cw_w = 3.0
    r_stop = rb + (cw_w + 1.0 if crosswalks else 0.5)
    layout = RoadLayout(name=("t_junction" if len(arms) == 3 else "junction4") + f"_{control}",
                        map=SceneMap())
    ins: dict[str, list[int]] = {}
    outs: dict[str, list[int]] = {}
    dirs: dict[str, np.ndarray] = {}
    for a in arms:
        ang = np.deg2rad(_ARM_ANGLES[a])
        u = np.array([np.cos(ang), np.sin(ang)])
        n = np.array([-u[1], u[0]])
        dirs[a] = u
        ins[a] = [b.lane(paths.line(u * (r_stop + arm_length) + n * (n_in - k - 0.5) * W,
                                    u * r_stop + n * (n_in - k - 0.5) * W, 10.0),
                         speed_limit=speed_limit) for k in range(n_in)]
        outs[a] = [b.lane(paths.line(u * r_stop - n * (n_out - k - 0.5) * W,
                                     u * (r_stop + arm_length) - n * (n_out - k - 0.5) * W,
                                     10.0),
                          speed_limit=speed_limit) for k in range(n_out)]
        for k in range(n_in - 1):
            b.neighbours(ins[a][k], ins[a][k + 1])
        for k in range(n_out - 1):
            b.neighbours(outs[a][k], outs[a][k + 1])
        for k, lid in enumerate(ins[a]):
            layout.handles[f"in_{a}{k}"] = [lid]
        for k, lid in enumerate(outs[a]):
            layout.handles[f"out_{a}{k}"] = [lid]
        # arm drivable area, edges, crosswalk, stop line
        p_far, p_near = u * (r_stop + arm_length), u * rb
        b.areas.append(np.array([p_near - n * n_out * W, p_far - n * n_out * W,
                                 p_far + n * n_in * W, p_near + n * n_in * W]))
        b.edges.append(paths.line(p_near - n * n_out * W, p_far - n * n_out * W, 20.0))
        b.edges.append(paths.line(p_far + n * n_in * W, p_near + n * n_in * W, 20.0))
        if crosswalks:
            c0, c1 = u * rb, u * (rb + cw_w)
            b.crosswalks.append(np.array([c0 - n * n_out * W, c1 - n * n_out * W,
                                          c1 + n * n_in * W, c0 + n * n_in * W]))
            mid = u * (rb + cw_w / 2)
            walk = paths.line(mid - n * (n_out * W + 3.0), mid + n * (n_in * W + 3.0), 2.0)
            layout.walk_paths[f"cw_{a}"] = walk
            layout.walk_paths[f"cw_{a}_rev"] = walk[::-1].copy()
        # sidewalks along the arm on both sides, from beyond the crosswalk outwards
        r0, r1 = rb + cw_w + 2.0, rb + arm_length - 2.0
        for side, lat in (("l", n_in * W), ("r", -n_out * W)):
            sg = 1.0 if lat > 0 else -1.0
            near, far = lat + sg * SIDEWALK_NEAR, lat + sg * SIDEWALK_FAR
            layout.walk_paths[f"side_{a}{side}_out"] = paths.line(u * r0 + n * near,
                                                                  u * r1 + n * near, 2.0)
            layout.walk_paths[f"side_{a}{side}_in"] = paths.line(u * r1 + n * far,
                                                                 u * r0 + n * far, 2.0)
        b.stop_lines.append(StopLine(id=len(b.stop_lines),
                                     points=np.array([u * r_stop, u * r_stop + n * n_in * W]),
                                     lane_ids=list(ins[a])))
        is_major = a in major
        if control == "all_stop" or (control == "minor_stop" and not is_major):
            b.stop_signs.append(StopSign(id=len(b.stop_signs),
                                         position=u * (r_stop + 0.5) + n * (n_in * W + 1.0),
                                         lane_ids=list(ins[a])))
        if control == "lights":
            layout.light_groups.append(LightGroup(
                lane_ids=list(ins[a]), stop_point=u * r_stop + n * n_in * W / 2,
                position=u * (r_stop + 0.5) + n * (n_in * W + 1.0),
                phase=0 if is_major else 1))
    b.areas.append(np.array([[-rb, -rb], [rb, -rb], [rb, rb], [-rb, rb]]))
    # turn lanes
    for a in arms:
        u_in = -dirs[a]
        for c in arms:
            if c == a:
                continue
            kind = _turn(u_in, dirs[c])
            if kind == "uturn":
                continue
            for k in range(n_in):
                ok = (n_in == 1 or (kind == "right" and k == 0) or (kind == "left" and
                      k == n_in - 1) or kind == "straight")
                if not ok:
                    continue
                if kind == "right":
                    ko = 0
                elif kind == "left":
                    ko = n_out - 1
                else:
                    ko = min(k, n_out - 1)
                src, dst = b.lanes[ins[a][k]], b.lanes[outs[c][ko]]
                cl = paths.bezier(src.centerline[-1], u_in, dst.centerline[0], dirs[c], step=1.0,
                                  k=0.4 if kind != "straight" else 0.33)
                lid = b.lane(cl, speed_limit=speed_limit, is_intersection=True)
                b.connect(src.id, lid)
                b.connect(lid, dst.id)
                layout.handles.setdefault(f"turn_{a}{c}", []).append(lid)
                layout.info[f"turnkind_{lid}"] = {"left": 1.0, "right": 2.0, "straight": 3.0}[kind]
    layout.map = b.build()
    layout.info.update(r_stop=r_stop, box=rb, arm_length=arm_length, lane_width=W)
    return layout


@dataclass(frozen=True)
class LightCycle:
    """A two-phase fixed-time signal plan (seconds): green, yellow and all-red per phase."""

    green: tuple[float, float] = (12.0, 10.0)
    yellow: float = 3.5
    all_red: float = 1.5

    @property
    def period(self) -> float:
        return sum(self.green) + 2 * (self.yellow + self.all_red)


def light_states(cycle: LightCycle, num_steps: int, offset_s: float, dt: float = DT
                 ) -> np.ndarray:
    """Per-step states ``(2, S)`` int8 (:class:`LightState`) of the two phases of ``cycle``,
    starting ``offset_s`` seconds into the cycle. The two phases are never green or yellow at
    the same time (an all-red clearance separates them)."""
    t = (np.arange(num_steps) * dt + offset_s) % cycle.period
    out = np.full((2, num_steps), int(LightState.RED), np.int8)
    start = 0.0
    for ph in range(2):
        g_end = start + cycle.green[ph]
        y_end = g_end + cycle.yellow
        out[ph, (t >= start) & (t < g_end)] = int(LightState.GREEN)
        out[ph, (t >= g_end) & (t < y_end)] = int(LightState.YELLOW)
        start = y_end + cycle.all_red
    return out
