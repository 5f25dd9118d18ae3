"""The legend of the 3D view (the Scene tab's "Legend" folder): HTML swatches built from the
colour and line constants the drawing uses, so the legend cannot drift from the view.

Boxes are coloured by role (:data:`~workbench.rerun.schema.ROLE_COLORS`), the selected agent
and agents in a collision override it; plans by planner (:data:`~workbench.views.PLANNER_PALETTE`,
the names of the loaded models' planners); driven paths in the role colour; background motion
in grey; the map by line kind (:data:`~workbench.app.drawing.MAP_STYLE`); each setup's copy
framed in its colour (:data:`~workbench.layout.SETUP_COLORS`).
"""

from __future__ import annotations

import html
from collections.abc import Sequence

import numpy as np

from maple.scene.types import LightState
from workbench import views
from workbench.app.drawing import LINE_THICKNESS, MAP_STYLE
from workbench.app.widgets import css
from workbench.closed_loop_view import imagined_rgb, simulated_rgb
from workbench.layout import SETUP_COLORS
from workbench.rerun.schema import ROLE_COLORS, ROLES

MOTION_RGB = (170, 170, 170)
"""Background agents' motion lines (as :func:`~workbench.views.trajectory_segments`)."""
_PX_PER_M = 12.0  # a line's swatch height: its thickness in metres times this, at least 1 px


def _rgb(c) -> tuple[int, int, int]:
    r, g, b = (int(v) for v in np.asarray(c).reshape(3))
    return r, g, b


def box_swatch(rgb, text: str) -> str:
    """A filled square and its text."""
    return (f'<span style="display:inline-block;width:11px;height:11px;margin-right:4px;'
            f'vertical-align:middle;border:1px solid #555;background:{css(_rgb(rgb))}"></span>'
            f'{html.escape(text)}')


def line_swatch(rgb, thickness_m: float, text: str, dashed: bool = False) -> str:
    """A short line of its thickness (scaled) and its text."""
    h = max(1, round(thickness_m * _PX_PER_M))
    style = "dashed" if dashed else "solid"
    return (f'<span style="display:inline-block;width:22px;margin-right:4px;'
            f'vertical-align:middle;border-top:{h}px {style} {css(_rgb(rgb))}"></span>'
            f'{html.escape(text)}')


def _row(title: str, items: Sequence[str]) -> str:
    cells = "".join(f'<span style="white-space:nowrap;margin-right:10px">{i}</span>'
                    for i in items)
    return (f'<div style="margin:2px 0 5px 0;line-height:1.6"><b>{html.escape(title)}</b>'
            f"<br>{cells}</div>")


def legend_html(planner_names: Sequence[str], setup_names: Sequence[str] = ()) -> str:
    """The legend as one HTML fragment: agents (roles, selected, collision), plans by planner
    (``planner_names``: pool id p -> name, p = 0 the ego planner), the lines (plan, driven
    path, background motion, the Closed loop tab's imagined and simulated paths), the map's
    line kinds, traffic lights and the setups' frames (``setup_names``, in setup order; none:
    the colours alone)."""
    role_names = {"ego": "ego", "reactive": "reactive (controlled)",
                  "background": "background (logged / motion)"}
    agents = [box_swatch(ROLE_COLORS[i], role_names.get(r, r)) for i, r in enumerate(ROLES)]
    agents += [box_swatch(views.SELECTED_RGB, "selected"),
               box_swatch(views.COLLISION_RGB, "in a collision")]
    pal = views.PLANNER_PALETTE
    planners = [line_swatch(pal[p % len(pal)], LINE_THICKNESS["plans"], name)
                for p, name in enumerate(planner_names)]
    planners.append(line_swatch(views.LOG_COLOR, LINE_THICKNESS["plans"], "logged (expert)"))
    lines = [line_swatch(pal[0], LINE_THICKNESS["plans"], "plan (planner colour)"),
             line_swatch(ROLE_COLORS[0], LINE_THICKNESS["driven"], "driven path (role colour)"),
             line_swatch(MOTION_RGB, LINE_THICKNESS["motion"], "background motion"),
             line_swatch(imagined_rgb(0), LINE_THICKNESS["imagined"],
                         "imagined at the latest replan (Closed loop)"),
             line_swatch(simulated_rgb(0), LINE_THICKNESS["simulated"],
                         "simulated over the same seconds")]
    kinds = {"centerlines": "lane centre", "boundaries": "lane boundary",
             "road_edges": "road edge", "crosswalks": "crosswalk", "stop_lines": "stop line"}
    road = [line_swatch(rgb, w, kinds.get(k, k)) for k, (rgb, w) in MAP_STYLE.items()]
    lights = [box_swatch(views.LIGHT_COLORS[int(s)], s.name.lower()) for s in LightState]
    setups = [line_swatch(SETUP_COLORS[k % len(SETUP_COLORS)], 0.25,
                          f"{k + 1}: {name}" if name else f"setup {k + 1}")
              for k, name in enumerate(setup_names or [""] * len(SETUP_COLORS))]
    return "".join([
        '<div style="font-size:0.85em">',
        _row("Agents (boxes)", agents), _row("Plans by planner", planners),
        _row("Lines", lines), _row("Map", road), _row("Traffic lights (dots)", lights),
        _row("Setup copies (frames)", setups), "</div>"])


__all__ = ["box_swatch", "legend_html", "line_swatch"]
