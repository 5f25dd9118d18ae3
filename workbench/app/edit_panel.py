"""The Edit tab of a workbench tab: the selected agent's fields, the gizmo, and the edits
(apply, delete, add on a lane, undo, reset, save).

:class:`EditPanel` holds the tab's widgets and what they do to the tab's session; ``view`` is
the :class:`~workbench.app.client.ClientView` it belongs to (the selection, ``view.selected``,
is the view's: a click in the 3D view selects too). Every change of the state ends in
``view.changed()``: the widgets follow and a rerun is requested.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from maple.errors import MapleError, MapleInputError
from maple.scene.types import YAW, AgentType, Behavior, Role
from workbench import edits as E
from workbench.app.widgets import set_options
from workbench.edits import safe_path, save_scene_json
from workbench.rerun.schema import ROLES
from workbench.tempfiles import write_error

NO_AGENT = "Click an agent's box or pick it above."


def quat(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def yaw_of(wxyz: Any) -> float:
    w, x, y, z = (float(v) for v in wxyz)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class EditPanel:
    """The Edit tab (built inside the current GUI container)."""

    def __init__(self, view: Any):
        self.v = view
        gui = view.client.gui
        q = view.queued
        self.gizmo: Any = None
        self.agent = gui.add_dropdown("Agent", ["(none)"],
                                      hint="The agent to edit (or click its box).")
        self.agent.on_update(view.guarded(self.agent_changed))
        self.agent_md = gui.add_markdown(NO_AGENT)
        self.f_x = gui.add_number("x (m)", 0.0, step=0.1)
        self.f_y = gui.add_number("y (m)", 0.0, step=0.1)
        self.f_yaw = gui.add_number("heading (deg)", 0.0, step=1.0)
        self.f_speed = gui.add_number("speed (m/s)", 0.0, step=0.5)
        self.f_type = gui.add_dropdown("type", [t.name for t in AgentType])
        self.f_length = gui.add_number("length (m)", 4.5, step=0.1)
        self.f_width = gui.add_number("width (m)", 2.0, step=0.1)
        self.f_role = gui.add_dropdown("role", [r.name for r in Role])
        self.f_behavior = gui.add_dropdown("behavior", [b.name for b in Behavior])
        self.f_planner = gui.add_dropdown("planner", ["by behavior"])
        gui.add_button("Apply edits").on_click(q(self.apply_fields, "fields"))
        gui.add_button("Delete agent", color="red").on_click(q(self.delete))
        with gui.add_folder("Add an agent", expand_by_default=False):
            self.add_lane = gui.add_number("lane id", 0, step=1)
            self.add_arc = gui.add_number("arc length (m)", 0.0, min=0.0, step=1.0)
            self.add_speed = gui.add_number("speed (m/s) ", 5.0, step=0.5)
            gui.add_button("Add on lane").on_click(q(self.add_agent))
        gui.add_button("Undo").on_click(q(self.undo))
        gui.add_button("Reset to original").on_click(q(self.reset, "reset"))
        self.save_name = gui.add_text("Save as", "edited.json")
        gui.add_button("Save scene JSON").on_click(q(self.save, "save"))

    # -- edits -----------------------------------------------------------------------------

    def apply_edit(self, edit: E.Edit) -> None:
        """Apply one edit (raises :class:`MapleInputError`: nothing changes) and rerun."""
        self.v.session.apply(edit)
        with self.v.client.atomic():
            self.v.changed()
            self.v.info(f"applied {type(edit).__name__} to `{getattr(edit, 'agent_id', None)}`")

    def apply_edits(self, edit_list: list[E.Edit]) -> None:
        """Several edits as one step: all or none (the applied ones are undone on an error)."""
        ses = self.v.session
        done = 0
        try:
            for e in edit_list:
                ses.apply(e)
                done += 1
        except MapleError:
            for _ in range(done):
                ses.undo()
            raise
        if edit_list:
            names = ", ".join(type(e).__name__ for e in edit_list)
            with self.v.client.atomic():
                self.v.changed()
                self.v.info(f"applied {names} to `{self.v.selected}`")
        else:
            self.v.info("nothing changed")

    def selected_index(self) -> int:
        sc, sel = self.v.session.scene, self.v.selected
        if sel is None or sel not in sc.agents.ids:
            raise MapleInputError("select an agent first (click its box or pick it in Agent)",
                                  field="agent")
        return sc.agents.ids.index(sel)

    def field_edits(self) -> list[E.Edit]:
        """The edits that the Edit tab's fields ask for (only the fields that differ)."""
        sc = self.v.session.scene
        i = self.selected_index()
        aid, ag, t = self.v.selected, sc.agents, self.v.session.t
        out: list[E.Edit] = []
        x, y = float(self.f_x.value), float(self.f_y.value)
        yaw = math.radians(float(self.f_yaw.value))
        st = ag.states[i, t]
        if (abs(x - st[0]) > 1e-3 or abs(y - st[1]) > 1e-3
                or abs(math.remainder(yaw - st[YAW], 2 * math.pi)) > 1e-3):
            out.append(self.move_to(i, x, y, yaw))
        speed = float(self.f_speed.value)
        if abs(speed - float(st[3])) > 1e-3 or not math.isfinite(speed):
            out.append(E.SetSpeed(aid, speed=speed))
        if AgentType[self.f_type.value] != ag.types[i]:
            out.append(E.SetType(aid, AgentType[self.f_type.value]))
        ln, wd = float(self.f_length.value), float(self.f_width.value)
        if (abs(ln - ag.length[i]) > 1e-4 or abs(wd - ag.width[i]) > 1e-4
                or not (math.isfinite(ln) and math.isfinite(wd))):
            out.append(E.SetSize(aid, ln, wd))
        if Role[self.f_role.value] != ag.role[i]:
            out.append(E.SetRole(aid, Role[self.f_role.value]))
        if Behavior[self.f_behavior.value] != ag.behavior[i]:
            out.append(E.SetBehavior(aid, Behavior[self.f_behavior.value]))
        p = self.f_planner.value
        pool = -1 if p == "by behavior" else int(p.rsplit("_", 1)[1])
        current = -1 if ag.planner[i] < 0 else int(ag.planner[i]) + 1
        if pool != current:
            out.append(E.SetPlanner(aid, pool))
        return out

    def move_to(self, i: int, x: float, y: float, yaw: float) -> E.MoveAgent:
        """The MoveAgent that puts agent ``i``'s pose at the window start at (x, y, yaw): the
        edit is expressed on the reference (first valid) step, moved rigidly alongside."""
        ag, t = self.v.session.scene.agents, self.v.session.t
        ref = int(np.argmax(ag.valid[i]))
        px, py, pyaw = ag.states[i, t, :3]
        rx, ry, ryaw = ag.states[i, ref, :3]
        dyaw = yaw - pyaw
        c, s = math.cos(dyaw), math.sin(dyaw)
        vx, vy = rx - px, ry - py
        return E.MoveAgent(self.v.selected, x + c * vx - s * vy, y + s * vx + c * vy,
                           ryaw + dyaw)

    def apply_fields(self) -> None:
        self.apply_edits(self.field_edits())

    def delete(self) -> None:
        self.selected_index()
        aid = self.v.selected
        self.v.session.apply(E.DeleteAgent(aid))
        self.v.selected = None
        self.v.info(f"deleted `{aid}`")
        self.v.changed()

    def add_agent(self) -> None:
        lane, arc, v = self.add_lane.value, self.add_arc.value, self.add_speed.value
        if not (isinstance(lane, int | float) and float(lane).is_integer()):
            raise MapleInputError(f"lane id must be an integer, got {lane!r}", field="lane id")
        scene = self.v.session.apply(E.AddAgent(int(lane), float(arc), speed=float(v)))
        self.v.selected = scene.agents.ids[-1]
        self.v.info(f"added `{self.v.selected}` on lane {int(lane)}")
        self.v.changed()

    def undo(self) -> None:
        ses = self.v.session
        if not ses.history.can_undo:
            self.v.info("nothing to undo")
            return
        ses.undo()
        self.v.info("undone")
        self.v.changed()

    def reset(self) -> None:
        self.v.session.reset()
        self.v.info("reset to the original scene")
        self.v.changed()

    def save(self) -> None:
        app = self.v.app
        target = safe_path(self.save_name.value, app.scenes_dir)
        try:
            path = save_scene_json(self.v.session.scene, target, app.scenes_dir)
        except OSError as err:
            raise write_error(err, target, "save as") from None
        self.v.scene_panel.refresh_files()
        self.v.info(f"saved `{path.relative_to(app.scenes_dir)}` in the scenes folder")

    # -- the selection ---------------------------------------------------------------------

    def agent_changed(self) -> None:
        v = self.agent.value
        self.v.selected = None if v == "(none)" else v
        self.fill()
        self.v.draw_frame()

    def sync(self) -> None:
        """The agent picker and the planner choices after a change of the state."""
        ids = list(self.v.session.scene.agents.ids)
        set_options(self.agent, ["(none)", *ids])
        if self.v.selected not in ids:
            self.v.selected = None
        self.agent.value = self.v.selected or "(none)"
        nplan = max(m.num_planners for m in self.v.app.models.values())
        set_options(self.f_planner,
                    ["by behavior", *(f"planner_{k}" for k in range(1, nplan + 1))])

    def fill(self) -> None:
        """The fields, the text and the gizmo of the selected agent (none: a hint)."""
        sc, sel = self.v.session.scene, self.v.selected
        with self.v.lock:
            if sel is None or sel not in sc.agents.ids:
                self.agent_md.content = NO_AGENT
                if self.gizmo is not None:
                    self.gizmo.visible = False
                return
            i = sc.agents.ids.index(sel)
            ag, t = sc.agents, self.v.session.t
            st = ag.states[i, t]
            self.f_x.value, self.f_y.value = round(float(st[0]), 3), round(float(st[1]), 3)
            self.f_yaw.value = round(math.degrees(float(st[YAW])), 2)
            self.f_speed.value = round(float(st[3]), 3)
            self.f_type.value = AgentType(int(ag.types[i])).name
            self.f_length.value = round(float(ag.length[i]), 3)
            self.f_width.value = round(float(ag.width[i]), 3)
            self.f_role.value = Role(int(ag.role[i])).name
            self.f_behavior.value = Behavior(int(ag.behavior[i])).name
            p = int(ag.planner[i])
            self.f_planner.value = "by behavior" if p < 0 else f"planner_{p + 1}"
            self.agent_md.content = self.agent_text(sel)
            self.place_gizmo(float(st[0]), float(st[1]), float(st[YAW]), bool(ag.valid[i, t]))

    def show_agent(self) -> None:
        """The selected agent's text at the shown rollout step."""
        sel = self.v.selected
        if sel is not None and sel in self.v.session.scene.agents.ids:
            self.agent_md.content = self.agent_text(sel)

    def agent_text(self, agent_id: str) -> str:
        """id, type, role, planner, speed and TTC of ``agent_id`` at the current rollout
        frame, per setup."""
        sc = self.v.session.scene
        i = sc.agents.ids.index(agent_id)
        lines = [f"**{agent_id}** ({AgentType(int(sc.agents.types[i])).name.lower()}, "
                 f"{'ego' if i == sc.ego_index else Role(int(sc.agents.role[i])).name.lower()}"
                 " override)" if i != sc.ego_index else f"**{agent_id}** (ego)"]
        d = int(self.v.scene_panel.step_slider.value)
        for name, v in self.v.views.items():
            if agent_id not in v.agent_ids:
                lines.append(f"- {name}: not in the window")
                continue
            a = v.agent_ids.index(agent_id)
            k = min(d, v.num_frames - 1)
            if not v.valid[0, k, a]:
                lines.append(f"- {name}: not valid at step {d}")
                continue
            role = ROLES[int(v.roles[a])]
            plan = (v.planner_names[int(v.planner[0, a])] if a < v.num_controlled
                    and v.planner[0, a] >= 0 else ("log" if a < v.num_controlled else
                                                   "motion head"))
            if k > 0:
                speed = float(np.linalg.norm(v.positions[0, k, a] - v.positions[0, k - 1, a])
                              / v.dt)
            else:
                speed = float(sc.agents.states[i, self.v.session.t, 3])
            ttc = float(v.ttc[0, k, a])
            lines.append(f"- {name}: {role}, planner `{plan}`, speed {speed:.1f} m/s, TTC "
                         + ("none" if not math.isfinite(ttc) else f"{ttc:.1f} s")
                         + (" - **collision**" if v.collision[0, k, a] else ""))
        return "\n".join(lines)

    # -- the gizmo -------------------------------------------------------------------------

    def place_gizmo(self, x: float, y: float, yaw: float, visible: bool) -> None:
        if self.gizmo is None:
            self.gizmo = self.v.client.scene.add_transform_controls(
                "/gizmo", scale=4.0, active_axes=(True, True, False), disable_sliders=True,
                depth_test=False)
            self.gizmo.on_update(lambda ev: self.v.guarded(self.gizmo_moved)()
                                 if ev.phase == "end" else None)
        self.gizmo.position = (x, y, 0.8)
        self.gizmo.wxyz = quat(yaw)
        self.gizmo.visible = visible and self.v.replay is None

    def hide_gizmo(self) -> None:
        if self.gizmo is not None:
            self.gizmo.visible = False

    def gizmo_moved(self) -> None:
        i = self.selected_index()
        x, y, _ = (float(v) for v in self.gizmo.position)
        edit = self.move_to(i, x, y, yaw_of(self.gizmo.wxyz))
        try:
            self.apply_edit(edit)
        except MapleError:
            self.fill()  # the gizmo goes back to where the agent is
            raise


__all__ = ["EditPanel", "quat", "yaw_of"]
