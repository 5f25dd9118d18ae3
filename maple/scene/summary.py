"""Plain-data summaries of scenes and scene sets (what `maple scenes info` shows)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable

import numpy as np

from maple.scene.plausibility import motion_warnings
from maple.scene.types import AgentType, Scene

RoleFn = Callable[[Scene], np.ndarray]


def scene_summary(scene: Scene, roles: np.ndarray | None = None) -> dict:
    """Counts of agents by type and role, duration, map elements, scenario labels.

    ``roles`` (A,) holds role names per agent ("ego", "reactive", "background", "dropped"),
    as chosen for the scene's first training window; without it only the ego is singled out.
    """
    ag, m = scene.agents, scene.map
    if roles is None:
        roles = np.array(["other"] * ag.num_agents, dtype=object)
        roles[scene.ego_index] = "ego"
    by_type: dict[str, dict[str, int]] = {}
    for t, r in zip(ag.types.tolist(), list(roles), strict=True):
        row = by_type.setdefault(AgentType(t).name.lower(), {})
        row[str(r)] = row.get(str(r), 0) + 1
    ever_valid = ag.valid.any(axis=1)
    ego = ag.states[scene.ego_index]
    ego_valid = ag.valid[scene.ego_index]
    ego_path = np.linalg.norm(np.diff(ego[ego_valid, :2], axis=0), axis=1).sum() if (
        ego_valid.sum() > 1) else 0.0
    return {
        "scene_id": scene.meta.scene_id,
        "source": scene.meta.source,
        "scenario_type": scene.meta.scenario_type,
        "ability": scene.meta.ability.value,
        "description": scene.meta.description,
        "town": scene.meta.town,
        "seed": scene.meta.seed,
        "num_steps": scene.num_steps,
        "duration_s": round(scene.duration, 3),
        "dt": scene.meta.dt,
        "agents": {
            "total": ag.num_agents,
            "ever_valid": int(ever_valid.sum()),
            "by_type": {k: dict(sorted(v.items())) for k, v in sorted(by_type.items())},
            "by_role": dict(sorted(Counter(str(r) for r in roles).items())),
        },
        "ego": {
            "id": ag.ids[scene.ego_index],
            "valid_steps": int(ego_valid.sum()),
            "path_length_m": round(float(ego_path), 2),
            "mean_speed_mps": round(float(np.abs(ego[ego_valid, 3]).mean()), 3)
            if ego_valid.any() else 0.0,
            "route_lanes": len(scene.route_lanes),
            "commands": dict(sorted(Counter(int(c) for c in scene.commands).items())),
        },
        "map": {
            "lanes": len(m.lanes),
            "intersection_lanes": sum(1 for ln in m.lanes if ln.is_intersection),
            "road_edges": len(m.road_edges),
            "drivable_areas": len(m.drivable_areas),
            "crosswalks": len(m.crosswalks),
            "stop_lines": len(m.stop_lines),
            "traffic_lights": len(m.traffic_lights),
            "stop_signs": len(m.stop_signs),
        },
        "notes": list(scene.meta.notes),
        "warnings": motion_warnings(scene),
        **({"goal": {"polygons": len(scene.goal.polygons), "step_start": scene.goal.step_start,
                     "step_end": scene.goal.step_end, "lanes": len(scene.goal.lane_ids),
                     "problem_id": scene.goal.problem_id}} if scene.goal is not None else {}),
    }


def set_summary(summaries: Iterable[dict]) -> dict:
    """Aggregate of several :func:`scene_summary` results."""
    items = list(summaries)
    if not items:
        return {"scenes": 0}
    agents = np.array([s["agents"]["total"] for s in items])
    durations = np.array([s["duration_s"] for s in items])
    by_role: Counter[str] = Counter()
    by_type: Counter[str] = Counter()
    for s in items:
        by_role.update(s["agents"]["by_role"])
        for t, row in s["agents"]["by_type"].items():
            by_type[t] += sum(row.values())
    return {
        "scenes": len(items),
        "by_scenario_type": dict(sorted(Counter(s["scenario_type"] for s in items).items())),
        "by_ability": dict(sorted(Counter(s["ability"] for s in items).items())),
        "by_source": dict(sorted(Counter(s["source"] for s in items).items())),
        "agents_per_scene": {"mean": round(float(agents.mean()), 2), "min": int(agents.min()),
                             "max": int(agents.max())},
        "agents_by_type": dict(sorted(by_type.items())),
        "agents_by_role": dict(sorted(by_role.items())),
        "duration_s": {"mean": round(float(durations.mean()), 2),
                       "min": float(durations.min()), "max": float(durations.max())},
        "warnings": {"scenes": sum(1 for s in items if s.get("warnings", {}).get("count")),
                     "count": sum(s.get("warnings", {}).get("count", 0) for s in items)},
        "notes": sum(len(s.get("notes", [])) for s in items),
    }


def format_summary(s: dict) -> str:
    """Human-readable text for one scene summary."""
    lines = [
        f"scene     {s['scene_id']}  (source: {s['source']}"
        + (f", town {s['town']}" if s["town"] else "") + ")",
        f"scenario  {s['scenario_type']}  ability: {s['ability']}",
    ]
    if s["description"]:
        lines.append(f"          {s['description']}")
    lines.append(f"duration  {s['duration_s']:.1f} s  ({s['num_steps']} steps at "
                 f"{1 / s['dt']:.0f} Hz)")
    a = s["agents"]
    roles = sorted(a["by_role"])
    lines.append(f"agents    {a['total']} total, {a['ever_valid']} ever valid")
    header = "  type        " + "".join(f"{r:>11}" for r in roles) + "      total"
    lines.append(header)
    for t, row in a["by_type"].items():
        lines.append(f"  {t:<12}" + "".join(f"{row.get(r, 0):>11}" for r in roles)
                     + f"{sum(row.values()):>11}")
    e = s["ego"]
    lines.append(f"ego       id {e['id']}, {e['valid_steps']} valid steps, path "
                 f"{e['path_length_m']:.1f} m, mean speed {e['mean_speed_mps']:.1f} m/s, "
                 f"{e['route_lanes']} route lanes")
    mp = s["map"]
    lines.append("map       " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in mp.items()))
    g = s.get("goal")
    if g:
        lines.append(f"goal      planning problem {g['problem_id']}: no logged future; reach the "
                     f"goal region ({g['polygons']} polygons, {g['lanes']} lanes) at steps "
                     f"{g['step_start']}..{g['step_end']}")
    lines += format_warnings(s)
    return "\n".join(lines)


def format_warnings(s: dict) -> list[str]:
    """The notes and implausible-motion warnings of one scene summary, as text lines."""
    lines = [f"note      {n}" for n in s.get("notes", [])]
    w = s.get("warnings", {})
    if w.get("count"):
        kinds = ", ".join(f"{v} {k}" for k, v in w["by_kind"].items())
        lines.append(f"warnings  {w['count']} implausible motion values on {w['agents']} "
                     f"agents ({kinds}; the log's data, kept as it is):")
        lines += [f"          {e}" for e in w["examples"]]
        if w["count"] > len(w["examples"]):
            lines.append(f"          ... {w['count'] - len(w['examples'])} more")
    return lines


def format_set_summary(s: dict) -> str:
    if not s.get("scenes"):
        return "no scenes"
    lines = [f"{s['scenes']} scenes"]
    lines.append("by ability:        " + ", ".join(f"{k} {v}" for k, v in s["by_ability"].items()))
    lines.append("by scenario type:  " + ", ".join(
        f"{k} {v}" for k, v in s["by_scenario_type"].items()))
    ap = s["agents_per_scene"]
    lines.append(f"agents per scene:  mean {ap['mean']}, min {ap['min']}, max {ap['max']}")
    lines.append("agents by type:    " + ", ".join(
        f"{k} {v}" for k, v in s["agents_by_type"].items()))
    lines.append("agents by role:    " + ", ".join(
        f"{k} {v}" for k, v in s["agents_by_role"].items()))
    d = s["duration_s"]
    lines.append(f"duration:          mean {d['mean']} s (min {d['min']}, max {d['max']})")
    w = s.get("warnings", {})
    if w.get("count"):
        lines.append(f"warnings:          {w['count']} implausible motion values in "
                     f"{w['scenes']} scenes (`maple scenes info FILE` names them)")
    if s.get("notes"):
        lines.append(f"import notes:      {s['notes']} (`maple scenes info FILE` shows them)")
    return "\n".join(lines)
