"""A quick top-down picture of a scene (Pillow), for `maple scenes render`.

Not the model's BEV raster (that is `maple.data.raster`): this is for people. World frame
(x right, y up), the whole map or a window around the ego, agents coloured by role.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from maple.geometry.planar import box_corners, lane_controls
from maple.scene.types import AgentType, LightState, Scene

ROLE_EGO, ROLE_REACTIVE, ROLE_BACKGROUND, ROLE_DROPPED = 0, 1, 2, 3
ROLE_NAMES = ("ego", "reactive", "background", "dropped")

# RGB colours, one place.
COLORS = {
    "canvas": (24, 26, 31),
    "drivable": (58, 62, 70),
    "crosswalk": (110, 114, 122),
    "lane_boundary": (150, 150, 150),
    "centerline": (92, 96, 104),
    "road_edge": (225, 225, 225),
    "stop_line": (240, 240, 240),
    "route": (60, 130, 255),
    "stop_sign": (220, 30, 40),
    ROLE_NAMES[ROLE_EGO]: (40, 220, 110),
    ROLE_NAMES[ROLE_REACTIVE]: (255, 150, 30),
    ROLE_NAMES[ROLE_BACKGROUND]: (120, 150, 200),
    ROLE_NAMES[ROLE_DROPPED]: (80, 90, 110),
    "text": (235, 235, 235),
}
LIGHT_COLORS = {
    int(LightState.UNKNOWN): (120, 120, 120),
    int(LightState.RED): (235, 50, 50),
    int(LightState.YELLOW): (245, 200, 40),
    int(LightState.GREEN): (50, 210, 90),
}


class _View:
    """World -> pixel transform: a square window of side ``span`` metres around ``center``."""

    def __init__(self, center: np.ndarray, span: float, size: int):
        self.center = np.asarray(center, dtype=np.float64)
        self.scale = size / span
        self.size = size

    def px(self, pts: np.ndarray) -> list[tuple[float, float]]:
        p = (np.asarray(pts, dtype=np.float64).reshape(-1, 2) - self.center) * self.scale
        u = p[:, 0] + self.size / 2
        v = self.size / 2 - p[:, 1]
        return list(zip(u.tolist(), v.tolist(), strict=True))


def render_scene(
    scene: Scene,
    path: str | Path,
    *,
    step: int = 0,
    size: int = 1024,
    view: str = "ego",
    span: float = 120.0,
    roles: np.ndarray | None = None,
    trail_s: float = 2.0,
) -> Path:
    """Draws ``scene`` at ``step`` into a PNG at ``path`` (written atomically).

    ``view="ego"`` shows a ``span`` m window centred on the ego; ``"map"`` the whole map.
    ``roles`` (A,) holds ROLE_* codes per agent (default: ego vs everyone else background).
    """
    from maple.scene.io import atomic_write_bytes

    S = scene.num_steps
    step = int(np.clip(step, 0, S - 1))
    ag = scene.agents
    if roles is None:
        roles = np.full(ag.num_agents, ROLE_BACKGROUND)
        roles[scene.ego_index] = ROLE_EGO
    if view == "map":
        xmin, ymin, xmax, ymax = scene.map.bounds()
        vis = ag.states[..., :2][ag.valid]
        if vis.size:
            xmin, ymin = min(xmin, vis[:, 0].min()), min(ymin, vis[:, 1].min())
            xmax, ymax = max(xmax, vis[:, 0].max()), max(ymax, vis[:, 1].max())
        center = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
        span = max(xmax - xmin, ymax - ymin, 10.0) * 1.05
    else:
        ego_valid = np.flatnonzero(ag.valid[scene.ego_index])
        s_ego = step if ag.valid[scene.ego_index, step] or not len(ego_valid) else ego_valid[
            np.argmin(np.abs(ego_valid - step))]
        center = ag.states[scene.ego_index, s_ego, :2]
    v = _View(center, span, size)
    img = Image.new("RGB", (size, size), COLORS["canvas"])
    d = ImageDraw.Draw(img, "RGBA")
    lw = max(1, round(v.scale * 0.15))
    m = scene.map

    for poly in m.drivable_areas:
        d.polygon(v.px(poly), fill=COLORS["drivable"])
    if not m.drivable_areas:  # sources without drivable areas: paint lanes as road
        for lane in m.lanes:
            if len(lane.left_boundary) and len(lane.right_boundary):
                ring = np.concatenate([lane.left_boundary, lane.right_boundary[::-1]])
                d.polygon(v.px(ring), fill=COLORS["drivable"])
            else:
                d.line(v.px(lane.centerline), fill=COLORS["drivable"],
                       width=max(1, round(v.scale * 3.5)))
    for poly in m.crosswalks:
        d.polygon(v.px(poly), fill=COLORS["crosswalk"])
    for lane in m.lanes:
        d.line(v.px(lane.centerline), fill=COLORS["centerline"], width=1)
        for b in (lane.left_boundary, lane.right_boundary):
            if len(b) >= 2:
                d.line(v.px(b), fill=COLORS["lane_boundary"], width=1)
    for edge in m.road_edges:
        d.line(v.px(edge), fill=COLORS["road_edge"], width=lw + 1)
    for sl in m.stop_lines:
        d.line(v.px(sl.points), fill=COLORS["stop_line"], width=lw + 2)
    if len(scene.route) >= 2:
        d.line(v.px(scene.route), fill=COLORS["route"] + (110,),
               width=max(2, round(v.scale * 1.2)))
    for c in lane_controls(m):  # colour the last metres of each light-controlled lane
        if c.kind == "light":
            col = LIGHT_COLORS[int(m.traffic_lights[c.index].states[step])]
            d.line(v.px(m.lanes[c.lane].centerline[-2:]), fill=col + (200,), width=lw + 2)
    for tl in m.traffic_lights:
        col = LIGHT_COLORS[int(tl.states[step])]
        (u, w), r = v.px(tl.position)[0], max(3, v.scale * 0.8)
        d.ellipse([u - r, w - r, u + r, w + r], fill=col, outline=(0, 0, 0))
    for ss in m.stop_signs:
        (u, w), r = v.px(ss.position)[0], max(3, v.scale * 0.8)
        d.regular_polygon((u, w, r), 8, fill=COLORS["stop_sign"], outline=(255, 255, 255))

    trail = max(1, int(round(trail_s / scene.meta.dt)))
    order = np.argsort(roles == ROLE_EGO, kind="stable")  # ego drawn last, on top
    for a in order:
        col = COLORS[ROLE_NAMES[int(roles[a])]]
        lo = max(0, step - trail)
        seg = ag.states[a, lo:step + 1, :2][ag.valid[a, lo:step + 1]]
        if len(seg) >= 2:
            d.line(v.px(seg), fill=col + (140,), width=max(1, lw))
        if not ag.valid[a, step]:
            continue
        x, y, yaw = ag.states[a, step, :3]
        corners = box_corners(x, y, yaw, ag.length[a], ag.width[a])
        if int(ag.types[a]) == AgentType.PEDESTRIAN:
            (u, w), r = v.px([x, y])[0], max(2, v.scale * 0.5)
            d.ellipse([u - r, w - r, u + r, w + r], fill=col)
            continue
        d.polygon(v.px(corners), fill=col + (220,), outline=(0, 0, 0))
        nose = np.array([x, y]) + 0.5 * ag.length[a] * np.array([np.cos(yaw), np.sin(yaw)])
        d.line(v.px(np.stack([[x, y], nose])), fill=(0, 0, 0), width=max(1, lw))

    title = (f"{scene.meta.scene_id}  {scene.meta.scenario_type} ({scene.meta.ability.value})"
             f"  t={step * scene.meta.dt:.1f}s")
    d.rectangle([0, 0, size, 22], fill=(0, 0, 0, 160))
    d.text((6, 5), title, fill=COLORS["text"])
    y0 = size - 16 * len(ROLE_NAMES) - 6
    for i, name in enumerate(ROLE_NAMES):
        d.rectangle([6, y0 + 16 * i, 18, y0 + 16 * i + 11], fill=COLORS[name])
        d.text((24, y0 + 16 * i), name, fill=COLORS["text"])

    path = Path(path)
    import io as _io

    buf = _io.BytesIO()
    img.save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())
    return path
