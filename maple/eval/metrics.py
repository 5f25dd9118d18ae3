"""Bench2Drive's closed-loop metrics over finished routes (DESIGN.md, "Closed-loop evaluation").

Pure numpy / scipy functions of :class:`RouteRecord` (one finished route, filled by the
simulator). Per route:

- route completion ``RC`` in percent, the infraction penalty (product of multipliers), the driving
  score ``DS = RC x penalty``, success (completed, no infraction), efficiency and comfort;

over a suite (:func:`summarize`): means of those, success rate per ability group and their mean,
infraction counts, and the open-loop L2 of the ego plan when given. :func:`markdown_table`
prints one row per method in the paper's layout.

Choices where Bench2Drive (CARLA leaderboard 2.0) leaves room, or where this project differs:

- Collision classes follow CARLA's ``CollisionTest``: walkers are pedestrians (0.5); bicycles
  are CARLA vehicles, so a collision with a cyclist is a vehicle collision (0.6); anything else
  (static obstacles, the road layout) is static (0.65). See :func:`collision_kind`.
- The minimum-speed infraction (whose multiplier scales with the ego / traffic speed ratio) is
  left out of the penalty; its speed ratios are what :func:`efficiency` reports.
- Route deviation (> 30 m), being blocked and the route timeout end a route without a
  multiplier of their own; the route keeps the completion reached so far. A collision does not
  end a route. A route whose simulation failed (``"sim_failure"``) counts 0 (RC and DS).
- Traffic-signs ability: Bench2Drive also counts a route of a traffic-signs scenario as a
  traffic-signs success when the ego got past the junction without a red-light or stop
  infraction (needs the map's junction waypoints). That extra entry is left out; every ability
  group counts plain route success.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np
from scipy.signal import savgol_filter

from maple.scene.types import DT, SPEED, STATE_FEATURES, YAW, Ability, AgentType

# --- infractions -----------------------------------------------------------------------------


class InfractionKind(enum.Enum):
    """Infractions that multiply the driving score (CARLA leaderboard 2.0 names in comments)."""

    COLLISION_PEDESTRIAN = "collision_pedestrian"  # collisions_pedestrian
    COLLISION_VEHICLE = "collision_vehicle"  # collisions_vehicle
    COLLISION_STATIC = "collision_static"  # collisions_layout
    RED_LIGHT = "red_light"  # red_light
    STOP_SIGN = "stop_sign"  # stop_infraction
    SCENARIO_TIMEOUT = "scenario_timeout"  # scenario_timeouts
    YIELD_EMERGENCY = "yield_emergency_vehicle"  # yield_emergency_vehicle_infractions


INFRACTION_MULTIPLIERS: dict[InfractionKind, float] = {
    InfractionKind.COLLISION_PEDESTRIAN: 0.5,
    InfractionKind.COLLISION_VEHICLE: 0.6,
    InfractionKind.COLLISION_STATIC: 0.65,
    InfractionKind.RED_LIGHT: 0.7,
    InfractionKind.STOP_SIGN: 0.8,
    InfractionKind.SCENARIO_TIMEOUT: 0.7,
    InfractionKind.YIELD_EMERGENCY: 0.7,
}

_COLLISION_KIND = {
    AgentType.CAR: InfractionKind.COLLISION_VEHICLE,
    AgentType.TRUCK: InfractionKind.COLLISION_VEHICLE,
    AgentType.CYCLIST: InfractionKind.COLLISION_VEHICLE,  # CARLA bikes are vehicle.* actors
    AgentType.PEDESTRIAN: InfractionKind.COLLISION_PEDESTRIAN,
    AgentType.STATIC: InfractionKind.COLLISION_STATIC,
}


def collision_kind(agent_type: AgentType) -> InfractionKind:
    """The infraction a collision with an agent of ``agent_type`` counts as (CARLA's classes)."""
    return _COLLISION_KIND[AgentType(agent_type)]


@dataclass(frozen=True)
class InfractionEvent:
    """One infraction. Repeated contacts with the same actor should be reported once."""

    kind: InfractionKind
    t: float  # simulation time of the event, s from the route's start
    detail: str = ""  # free text for reports, e.g. "agent 3" or "light 12"


# --- the route record ------------------------------------------------------------------------

Termination = Literal["completed", "route_deviation", "blocked", "timeout", "end_of_log",
                      "sim_failure"]
"""Why a route ended. ``end_of_log``: the scene's log ran out before the ego completed the
route (no infraction; route completion counts what was driven, against the logged ego's reach
by default); ``timeout``: Bench2Drive's route time budget ran out, or a ``max_steps`` cap."""
TERMINATIONS: tuple[str, ...] = get_args(Termination)

ROUTE_DEVIATION_M = 30.0  # the route ends once the ego is this far from the route, m
NUM_CHECKPOINTS = 20  # efficiency checkpoints, evenly spaced by route distance


def _nan_checkpoints() -> np.ndarray:
    return np.full(NUM_CHECKPOINTS, np.nan)


@dataclass(frozen=True, eq=False)
class RouteRecord:
    """One finished closed-loop route, as the simulator reports it.

    Arrays: ``ego_states`` is ``(T, 5)`` over the ``T`` simulated steps at ``dt`` (10 Hz), with the
    project's state features ``[x, y, yaw, speed, accel]`` (m, m, rad, m/s along the heading,
    m/s^2; :data:`maple.scene.types.STATE_FEATURES`); step ``s`` is at time ``s * dt``. The
    checkpoint arrays are ``(NUM_CHECKPOINTS,)``: entry ``k`` covers route distance
    ``[k, k + 1) * route_length / NUM_CHECKPOINTS`` (see :func:`checkpoint_speeds`), NaN where
    the ego never drove that stretch or no vehicle was around. There is no padding, hence no
    ``valid`` mask. ``abilities`` accepts :class:`Ability` members or their string values.
    """

    route_id: str
    scenario: str  # Bench2Drive scenario type, e.g. "HardBreakRoute"
    abilities: tuple[Ability, ...]  # ability groups of the scenario (some scenarios have two)
    route_length: float  # length of the route, m
    distance_completed: float  # distance driven along the route when it ended, m
    termination: Termination  # why the route ended
    infractions: tuple[InfractionEvent, ...] = ()  # every infraction, in time order
    off_route_share: float = 0.0  # share of the route length driven outside the route lanes
    ego_states: np.ndarray = field(default_factory=lambda: np.zeros((0, len(STATE_FEATURES))))
    checkpoint_ego_speed: np.ndarray = field(default_factory=_nan_checkpoints)  # m/s
    checkpoint_traffic_speed: np.ndarray = field(default_factory=_nan_checkpoints)  # m/s
    dt: float = DT  # s per step of ego_states

    def __post_init__(self) -> None:
        abilities = self.abilities
        if isinstance(abilities, Ability | str):  # a single group
            abilities = (abilities,)
        object.__setattr__(self, "abilities", tuple(Ability(a) for a in abilities))
        object.__setattr__(self, "infractions", tuple(self.infractions))
        for name in ("ego_states", "checkpoint_ego_speed", "checkpoint_traffic_speed"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=np.float64))

    def validate(self) -> RouteRecord:
        """Checks the contract of the docstring; raises ``ValueError``."""

        def bad(why: str) -> ValueError:
            return ValueError(f"invalid RouteRecord {self.route_id!r}: {why}")

        if self.termination not in TERMINATIONS:
            raise bad(f"termination {self.termination!r}, expected one of {TERMINATIONS}")
        if not (math.isfinite(self.route_length) and self.route_length > 0):
            raise bad(f"route_length {self.route_length}")
        if not 0.0 <= self.distance_completed <= self.route_length * (1 + 1e-9):
            raise bad(f"distance_completed {self.distance_completed} outside [0, route_length]")
        if not 0.0 <= self.off_route_share <= 1.0:
            raise bad(f"off_route_share {self.off_route_share} outside [0, 1]")
        if not self.dt > 0:
            raise bad(f"dt {self.dt}")
        for event in self.infractions:
            if not isinstance(event, InfractionEvent) or event.kind not in INFRACTION_MULTIPLIERS:
                raise bad(f"infraction {event!r}")
        if self.ego_states.ndim != 2 or self.ego_states.shape[1] != len(STATE_FEATURES):
            raise bad(f"ego_states shape {self.ego_states.shape}, expected (T, 5)")
        if not np.isfinite(self.ego_states).all():
            raise bad("non-finite ego_states")
        for name in ("checkpoint_ego_speed", "checkpoint_traffic_speed"):
            if getattr(self, name).shape != (NUM_CHECKPOINTS,):
                raise bad(f"{name} shape {getattr(self, name).shape}, "
                          f"expected ({NUM_CHECKPOINTS},)")
        return self


# --- driving score and success ---------------------------------------------------------------


def route_completion(record: RouteRecord) -> float:
    """Route completion in percent (0..100): 100 once completed, else the share driven so far."""
    if record.termination == "completed":
        return 100.0
    if record.termination == "sim_failure":
        return 0.0
    return 100.0 * min(max(record.distance_completed / record.route_length, 0.0), 1.0)


def infraction_penalty(record: RouteRecord) -> float:
    """Product of the multipliers of every event, times ``1 - off_route_share`` (once)."""
    penalty = 1.0
    for event in record.infractions:
        penalty *= INFRACTION_MULTIPLIERS[event.kind]
    return penalty * (1.0 - record.off_route_share)


def driving_score(record: RouteRecord) -> float:
    """Driving score of one route in percent: route completion x infraction penalty."""
    return route_completion(record) * infraction_penalty(record)


def success(record: RouteRecord) -> bool:
    """Route completed with no infraction (driving outside the route lanes included)."""
    return (record.termination == "completed" and not record.infractions
            and record.off_route_share == 0.0)


# --- efficiency ------------------------------------------------------------------------------

EFFICIENCY_MAX = 1000.0  # checkpoint ratios above this (percent) are dropped


def checkpoint_speeds(
    progress: np.ndarray,
    ego_speed: np.ndarray,
    traffic_speed: np.ndarray,
    route_length: float,
    num_checkpoints: int = NUM_CHECKPOINTS,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean ego and traffic speed over each checkpoint stretch of the route (for the simulator).

    ``progress`` (T,) is the ego's distance along the route at each step (m), ``ego_speed`` (T,)
    its speed (m/s) and ``traffic_speed`` (T,) the mean speed of the surrounding vehicles at that
    step (m/s; NaN where none is around). Stretch ``k`` holds the steps with progress in
    ``[k, k + 1) * route_length / num_checkpoints`` (the route's end falls in the last one).
    Returns two ``(num_checkpoints,)`` arrays: the mean ego speed and the mean traffic speed over
    each stretch's steps, NaN where the ego never drove there or (traffic only) no vehicle was
    around at any of its steps.
    """
    progress = np.asarray(progress, dtype=np.float64)
    ego_speed = np.asarray(ego_speed, dtype=np.float64)
    traffic_speed = np.asarray(traffic_speed, dtype=np.float64)
    if not progress.shape == ego_speed.shape == traffic_speed.shape or progress.ndim != 1:
        raise ValueError("progress, ego_speed and traffic_speed must all be (T,)")
    stretch = np.floor(progress / route_length * num_checkpoints).astype(np.int64)
    stretch = np.clip(stretch, 0, num_checkpoints - 1)
    ego = np.full(num_checkpoints, np.nan)
    traffic = np.full(num_checkpoints, np.nan)
    for k in range(num_checkpoints):
        steps = stretch == k
        if steps.any():
            ego[k] = ego_speed[steps].mean()
            seen = traffic_speed[steps]
            seen = seen[np.isfinite(seen)]
            if seen.size:
                traffic[k] = seen.mean()
    return ego, traffic


def efficiency(record: RouteRecord) -> float:
    """Mean over checkpoints of ``100 x ego speed / traffic speed`` (percent).

    Checkpoints without traffic, with a ratio that is not finite, or above
    :data:`EFFICIENCY_MAX` are dropped; NaN when none is left.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = 100.0 * record.checkpoint_ego_speed / record.checkpoint_traffic_speed
    kept = ratio[np.isfinite(ratio) & (ratio <= EFFICIENCY_MAX)]
    return float(kept.mean()) if kept.size else math.nan


# --- comfort ---------------------------------------------------------------------------------

COMFORT_SEGMENT = 20  # samples per comfort segment (2 s at 10 Hz)
SAVGOL_WINDOW = 7  # Savitzky-Golay window, samples (Bench2Drive's), shrunk to fit short segments
SAVGOL_POLYORDER = 2  # Savitzky-Golay polynomial order (Bench2Drive's)

# nuPlan's comfort bounds, (low, high), strict: a value must lie inside the open interval.
COMFORT_BOUNDS: dict[str, tuple[float, float]] = {
    "lon_accel": (-4.05, 2.40),  # m/s^2
    "lat_accel": (-4.89, 4.89),  # m/s^2
    "jerk": (-8.37, 8.37),  # m/s^3, time derivative of the acceleration magnitude
    "lon_jerk": (-4.13, 4.13),  # m/s^3
    "yaw_accel": (-1.93, 1.93),  # rad/s^2
    "yaw_rate": (-0.95, 0.95),  # rad/s
}


def comfort_signals(ego_states: np.ndarray, dt: float = DT) -> dict[str, np.ndarray]:
    """The six comfort signals of a ``(T, 5)`` ego trace, each ``(T,)`` (units in COMFORT_BOUNDS);
    a ``(T, N, 5)`` stack of N traces gives ``(T, N)`` signals, each trace's the same as alone.

    Every derivative is a Savitzky-Golay derivative (window :data:`SAVGOL_WINDOW`, shrunk to the
    largest odd length <= T, polynomial order :data:`SAVGOL_POLYORDER`, ``mode="interp"``):
    the yaw rate from the unwrapped yaw and the yaw acceleration from the yaw rate; the
    acceleration vector from the velocity vector ``speed x (cos yaw, sin yaw)``, projected on
    the heading (longitudinal) and its left normal (lateral); the longitudinal jerk from the
    longitudinal acceleration and the jerk (nuPlan's) from the acceleration magnitude.
    """
    states = np.asarray(ego_states, dtype=np.float64)
    n = states.shape[0]
    window = min(SAVGOL_WINDOW, n if n % 2 else n - 1)
    if window <= SAVGOL_POLYORDER:
        raise ValueError(f"comfort needs at least {SAVGOL_POLYORDER + 1} samples, got {n}")

    def deriv(y: np.ndarray) -> np.ndarray:
        return savgol_filter(y, window, SAVGOL_POLYORDER, deriv=1, delta=dt, axis=0)

    yaw = np.unwrap(states[..., YAW], axis=0)
    forward = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)  # (T, ..., 2)
    left = np.stack([-forward[..., 1], forward[..., 0]], axis=-1)  # (T, ..., 2)
    # the first derivatives of every trace in one filter call, then the second ones
    first = deriv(np.concatenate([states[..., SPEED, None] * forward, yaw[..., None]], -1))
    accel, yaw_rate = first[..., :2], first[..., 2]
    lon_accel = (accel * forward).sum(-1)
    second = deriv(np.stack([np.hypot(accel[..., 0], accel[..., 1]), lon_accel, yaw_rate], -1))
    return {
        "lon_accel": lon_accel,
        "lat_accel": (accel * left).sum(-1),
        "jerk": second[..., 0],
        "lon_jerk": second[..., 1],
        "yaw_accel": second[..., 2],
        "yaw_rate": yaw_rate,
    }


def _inside_bounds(signals: dict[str, np.ndarray]) -> np.ndarray:
    """Per trace (the signals' axes after time): every signal strictly inside its bound."""
    ok = [((signals[name] > lo) & (signals[name] < hi)).all(0)
          for name, (lo, hi) in COMFORT_BOUNDS.items()]
    return np.logical_and.reduce(ok)


def is_comfortable(ego_states: np.ndarray, dt: float = DT) -> bool:
    """Whether every comfort signal of the trace stays strictly inside its nuPlan bound."""
    return bool(_inside_bounds(comfort_signals(ego_states, dt)))


def comfort_segments(num_samples: int) -> list[slice]:
    """Bench2Drive's segments: consecutive full runs of :data:`COMFORT_SEGMENT` samples (a short
    remainder is dropped); a trace of at most one segment's length is one segment."""
    if num_samples <= COMFORT_SEGMENT:
        return [slice(0, num_samples)] if num_samples else []
    return [slice(i, i + COMFORT_SEGMENT)
            for i in range(0, num_samples - COMFORT_SEGMENT + 1, COMFORT_SEGMENT)]


def comfort(record: RouteRecord) -> float:
    """Share of comfortable segments in percent; each segment is smoothed on its own, as in
    Bench2Drive (all segments have one length, so they are filtered as one stack). NaN when
    the trace is too short to differentiate."""
    if record.ego_states.shape[0] <= SAVGOL_POLYORDER:
        return math.nan
    segs = comfort_segments(record.ego_states.shape[0])
    stack = np.stack([record.ego_states[seg] for seg in segs], axis=1)  # (L, n_seg, 5)
    ok = _inside_bounds(comfort_signals(stack, record.dt))
    return 100.0 * int(ok.sum()) / len(segs)


# --- multi-ability ---------------------------------------------------------------------------

ABILITY_GROUPS: tuple[Ability, ...] = (
    Ability.MERGING, Ability.OVERTAKING, Ability.EMERGENCY_BRAKE, Ability.GIVE_WAY,
    Ability.TRAFFIC_SIGNS,
)


def ability_success(records: Iterable[RouteRecord]) -> dict[Ability, float]:
    """Success rate (percent) of the routes of each ability group; NaN for a group with none."""
    tally = {a: [0, 0] for a in ABILITY_GROUPS}
    for record in records:
        for ability in set(record.abilities):
            if ability in tally:
                tally[ability][0] += success(record)
                tally[ability][1] += 1
    return {a: 100.0 * won / n if n else math.nan for a, (won, n) in tally.items()}


def mean_ability_success(rates: Mapping[Ability, float]) -> float:
    """Mean of the per-group success rates, over the groups that have routes (NaN if none)."""
    values = [rates[a] for a in ABILITY_GROUPS if not math.isnan(rates.get(a, math.nan))]
    return sum(values) / len(values) if values else math.nan


# --- open loop -------------------------------------------------------------------------------

OPEN_LOOP_WAYPOINTS = 4  # the ego plan over 2 s at 2 Hz: waypoints at 0.5, 1.0, 1.5, 2.0 s


def _l2(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None) -> tuple[np.ndarray, ...]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim != 3 or pred.shape[-1] != 2:
        raise ValueError(f"pred {pred.shape} and gt {gt.shape} must both be (N, W, 2)")
    mask = np.ones(pred.shape[:2], dtype=bool) if valid is None else np.asarray(valid, bool)
    if mask.shape != pred.shape[:2]:
        raise ValueError(f"valid {mask.shape}, expected {pred.shape[:2]}")
    return np.linalg.norm(pred - gt, axis=-1), mask  # (N, W), (N, W)


def l2_per_waypoint(pred: np.ndarray, gt: np.ndarray,
                    valid: np.ndarray | None = None) -> np.ndarray:
    """Mean L2 (m) at each waypoint over the valid samples, ``(W,)``; NaN where none is valid.

    ``pred`` and ``gt`` are ``(N, W, 2)`` ego waypoints (x, y in m; W = 4 in Bench2Drive),
    ``valid`` ``(N, W)`` marks the ground-truth waypoints that exist.
    """
    dist, mask = _l2(pred, gt, valid)
    count = mask.sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (dist * mask).sum(0) / count, np.nan)


def open_loop_l2(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Average L2 (m) over every valid waypoint of ``(N, W, 2)`` plans; NaN if none is valid."""
    dist, mask = _l2(pred, gt, valid)
    return float(dist[mask].mean()) if mask.any() else math.nan


# --- suite summary ---------------------------------------------------------------------------


def _nanmean(values: Sequence[float]) -> float:
    kept = [v for v in values if not math.isnan(v)]
    return sum(kept) / len(kept) if kept else math.nan


def summarize(records: Sequence[RouteRecord], *, l2: float | None = None) -> dict[str, float]:
    """Suite metrics under stable slash-named keys (percent unless said otherwise).

    ``closed_loop/driving_score``, ``closed_loop/route_completion`` and
    ``closed_loop/infraction_penalty`` (a fraction) are means over all routes;
    ``closed_loop/success_rate`` the percentage of successful routes; ``closed_loop/efficiency``
    and ``closed_loop/comfort`` means over the routes where they are defined;
    ``ability/<group>`` and ``ability/mean`` as :func:`ability_success`;
    ``infractions/<kind>`` event counts (``infractions/off_route`` counts routes that drove
    outside their lanes); ``termination/<reason>`` route counts; ``open_loop/l2`` (m) is ``l2``
    passed through (NaN when not given).
    """
    if not records:
        raise ValueError("summarize needs at least one route")
    for record in records:
        record.validate()
    n = len(records)
    out: dict[str, float] = {
        "closed_loop/num_routes": float(n),
        "closed_loop/driving_score": sum(map(driving_score, records)) / n,
        "closed_loop/route_completion": sum(map(route_completion, records)) / n,
        "closed_loop/infraction_penalty": sum(map(infraction_penalty, records)) / n,
        "closed_loop/success_rate": 100.0 * sum(map(success, records)) / n,
        "closed_loop/efficiency": _nanmean([efficiency(r) for r in records]),
        "closed_loop/comfort": _nanmean([comfort(r) for r in records]),
    }
    rates = ability_success(records)
    out.update({f"ability/{a.value}": rate for a, rate in rates.items()})
    out["ability/mean"] = mean_ability_success(rates)
    for kind in InfractionKind:
        out[f"infractions/{kind.value}"] = float(
            sum(e.kind is kind for r in records for e in r.infractions))
    out["infractions/off_route"] = float(sum(r.off_route_share > 0 for r in records))
    for reason in TERMINATIONS:
        out[f"termination/{reason}"] = float(sum(r.termination == reason for r in records))
    out["open_loop/l2"] = math.nan if l2 is None else float(l2)
    return out


TABLE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("DS", "closed_loop/driving_score"),
    ("SR (%)", "closed_loop/success_rate"),
    ("Efficiency", "closed_loop/efficiency"),
    ("Comfort", "closed_loop/comfort"),
    ("Merging", "ability/merging"),
    ("Overtaking", "ability/overtaking"),
    ("Emergency Brake", "ability/emergency_brake"),
    ("Give Way", "ability/give_way"),
    ("Traffic Signs", "ability/traffic_signs"),
    ("Mean", "ability/mean"),
    ("L2 (m)", "open_loop/l2"),
)


def markdown_table(summary_rows: Mapping[str, Mapping[str, float]], digits: int = 2,
                   extra: Sequence[tuple[str, str]] = ()) -> str:
    """A markdown table, one row per method (``{method: summarize(...)}``), in the paper's
    column order (:data:`TABLE_COLUMNS`), then the ``extra`` (title, key) columns; a missing
    or NaN value prints as ``-``."""
    columns = (*TABLE_COLUMNS, *extra)

    def cell(value: float | None) -> str:
        if value is None or math.isnan(value):
            return "-"
        return f"{value:.{digits}f}"

    lines = [
        "| Method | " + " | ".join(title for title, _ in columns) + " |",
        "|---|" + "---:|" * len(columns),
    ]
    for method, summary in summary_rows.items():
        cells = [cell(summary.get(key)) for _, key in columns]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
