"""The Edit tab of a workbench tab: the selected agent's fields, the gizmo, and the edits
(apply, delete, add on a lane, undo, reset, save).

:class:`EditPanel` holds the tab's widgets and what they do to the tab's session; ``view`` is
the :class:`~workbench.app.client.ClientView` it belongs to (the selection, ``view.selected``,
is the view's: a click in the 3D view selects too). Every change of the state ends in
``view.changed()``: the widgets follow (the fields refill from the scene, also after a refused
edit) and a rerun is requested. Ctrl+Z (a viser command) undoes; a click on the map off the
boxes picks the nearest lane for "Add an agent". The number fields keep their last valid value:
viser's page sends finite numbers only, anything else reaching the server is refused.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from maple.errors import MapleError, MapleInputError
from maple.scene.types import YAW, AgentType, Behavior, Role
from workbench import edits as E
from workbench import views
from workbench.app.widgets import set_options
from workbench.edits import safe_path, save_scene_json
from workbench.rerun.schema import BOX_HEIGHT, ROLES
from workbench.tempfiles import write_error

NO_AGENT = "Click an agent's box or pick it above."
SPEED_NOTE = ("*A speed edit keeps the logged path and re-times it (constant speed from the "
              "first step): the pose at the window start moves along the path.*")
GIZMO_NOTE = ("*The gizmo moves the pose at the window start: it shows at rollout step 0 only "
              "(now step {step}; set Rollout step to 0 in the Scene tab to drag it).*")
LANE_NOTE = "*Click the map in the 3D view to pick a lane (its id and the arc length).*"
LANE_PICK_M = 10.0
"""A map click farther than this (m) from every lane centerline picks no lane."""


def quat(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def yaw_of(wxyz: Any) -> float:
    w, x, y, z = (float(v) for v in wxyz)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class EditPanel:
    """The Edit tab (built inside the current GUI container).

    :attr:`live_controls` holds the widgets (and the Ctrl+Z command) that edit the live scene:
    whoever replays a recording disables them meanwhile.
    """

    def __init__(self, view: Any):
        self.v = view
        gui = view.client.gui
        q = view.queued
        self.gizmo: Any = None
        self._gizmo_ok = False  # the selected agent is valid at the window start
        self._valid: dict[int, float] = {}  # a number field's last valid value
        self._precision: dict[int, int] = {}  # a number field's precision (digits) as made
        self.agent = gui.add_dropdown("Agent", ["(none)"],
                                      hint="The agent to edit (or click its box).")
        self.agent.on_update(view.guarded(self.agent_changed))
        self.agent_md = gui.add_markdown(NO_AGENT)
        self.gizmo_md = gui.add_markdown("")
        num = self._number
        self.f_x = num("x (m)", 0.0, "x of the agent at the window start (world frame, m).",
                       step=0.1)
        self.f_y = num("y (m)", 0.0, "y of the agent at the window start (world frame, m).",
                       step=0.1)
        self.f_yaw = num("heading (deg)", 0.0, "Heading at the window start (degrees, "
                         "counter-clockwise from +x); the track turns rigidly.", step=1.0)
        self.f_speed = num("speed (m/s)", 0.0, "Speed at the window start (m/s, >= 0): the "
                           "logged path is re-timed at this constant speed.", step=0.5)
        self.speed_md = gui.add_markdown(SPEED_NOTE)
        self.f_type = gui.add_dropdown("type", [t.name for t in AgentType],
                                       hint="The agent's type (car, pedestrian, ...).")
        self.f_length = num("length (m)", 4.5, "The box length (m, > 0).", step=0.1)
        self.f_width = num("width (m)", 2.0, "The box width (m, > 0).", step=0.1)
        self.f_role = gui.add_dropdown(
            "role", [r.name for r in Role],
            hint="REACTIVE: driven by a planner; BACKGROUND: by the motion head or the log; "
                 "AUTO: as the scene decides.")
        self.f_behavior = gui.add_dropdown("behavior", [b.name for b in Behavior],
                                           hint="The behaviour category (picks its planner "
                                                "when the planner is 'by behavior').")
        self.f_planner = gui.add_dropdown("planner", ["by behavior"],
                                          hint="The behaviour planner of a reactive agent "
                                               "(pool id), or from its behaviour category.")
        apply = gui.add_button("Apply edits", hint="Apply the fields that differ from the "
                               "scene, all or none; the rollouts rerun.")
        apply.on_click(q(self.refilled(self.apply_fields), "fields"))
        delete = gui.add_button("Delete agent", color="red",
                                hint="Remove the selected agent (not the ego).")
        delete.on_click(q(self.refilled(self.delete)))
        with gui.add_folder("Add an agent", expand_by_default=False):
            self.lane_md = gui.add_markdown(LANE_NOTE)
            self.add_lane = num("lane id", 0.0, "The lane the new agent starts on (click the "
                                "map to pick one).", step=1.0)
            self.add_arc = num("arc length (m)", 0.0, "Where on the lane: metres from the "
                               "centerline's start.", min=0.0, step=1.0)
            self.add_speed = num("new agent speed (m/s)", 5.0, "The new agent's constant "
                                 "speed along the lane (m/s, >= 0).", step=0.5)
            add = gui.add_button("Add on lane", hint="Add a car on the lane at the arc length.")
            add.on_click(q(self.add_agent))
        undo = gui.add_button("Undo", hint="Undo the last edit (Ctrl+Z).")
        undo.on_click(q(self.undo))
        reset = gui.add_button("Reset to original",
                               hint="Drop every edit: back to the scene as loaded.")
        reset.on_click(q(self.reset, "reset"))
        self.save_name = gui.add_text("Save as", "edited.json",
                                      hint="A .json or .json.gz name inside the scenes folder.")
        save = gui.add_button("Save scene JSON",
                              hint="Write the edited scene into the scenes folder.")
        save.on_click(q(self.save, "save"))
        self.undo_key = gui.add_command("Undo the last edit", description="Ctrl+Z / Cmd+Z",
                                        hotkey="Z", modifier="cmd/ctrl")
        self.undo_key.on_trigger(q(self.undo))
        view.client.scene.on_click()(lambda ev: view.guarded(lambda: self.map_clicked(ev))())
        self.live_controls: list[Any] = [
            self.agent, self.f_x, self.f_y, self.f_yaw, self.f_speed, self.f_type, self.f_length,
            self.f_width, self.f_role, self.f_behavior, self.f_planner, apply, delete,
            self.add_lane, self.add_arc, self.add_speed, add, undo, reset, self.save_name, save,
            self.undo_key]

    # -- number fields ---------------------------------------------------------------------

    def _number(self, label: str, value: float, hint: str, **kw: Any) -> Any:
        h = self.v.client.gui.add_number(label, value, hint=hint, **kw)
        self._valid[id(h)] = value
        self._precision[id(h)] = h.precision
        h.on_update(lambda _ev, h=h: self.checked(h))
        return h

    def checked(self, h: Any) -> None:
        """A number field's update. viser's page sends finite numbers only (it ignores a
        blank, "abc" or "nan", leaving the field empty); anything else (NaN, infinity, from
        another client) is refused in the page, naming the field, which shows its last
        valid value again."""
        v = h.value
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            self._valid[id(h)] = v
            return
        last = self._valid[id(h)]
        h.value = last
        self.v.error(f"{h.label.strip()} must be a number, got {v!r}: it shows its last "
                     f"valid value {last:g} again")

    def show(self, h: Any, value: float) -> None:
        """Put ``value`` in a number field so that the page shows it. The page's field keeps
        what the user typed (also a blank or "abc", which it does not send) until the value it
        is given *formats* differently, so every call changes the field's precision: one digit
        finer (the value a hair, 1e-6, farther from 0 so that the digit shows) and back."""
        v = float(value)
        if h.precision == self._precision[id(h)]:
            h.precision = self._precision[id(h)] + 1
            v += math.copysign(1e-6, v) if v else 1e-6
        else:
            h.precision = self._precision[id(h)]
        h.value = v

    def refilled(self, fn: Callable[[], Any]) -> Callable[[], Any]:
        """``fn`` (an edit) that puts the fields back to the scene's values when refused."""
        def run() -> Any:
            try:
                return fn()
            except MapleError:
                self.fill()
                raise
        return run

    # -- edits -----------------------------------------------------------------------------

    def apply_edit(self, edit: E.Edit) -> None:
        """Apply one edit (raises :class:`MapleInputError`: nothing changes) and rerun."""
        self.v.session.apply(edit)
        with self.v.client.atomic():
            self.v.changed()
            self.v.info(f"applied {type(edit).__name__} to `{getattr(edit, 'agent_id', None)}`")

    def apply_edits(self, edit_list: list[E.Edit]) -> None:
        """Several edits as one step: all or none (the applied ones are undone on an error).
        After a speed edit, the speed note says how far the agent moved at the window start."""
        ses = self.v.session
        before = self.pose_at_start(self.v.selected)
        done = 0
        try:
            for e in edit_list:
                ses.apply(e)
                done += 1
        except MapleError:
            for _ in range(done):
                ses.undo()
            raise
        if not edit_list:
            self.fill()  # a field the page shows empty gets its value back
            self.v.info("nothing to apply: the fields show the agent's values (the page does "
                        "not send an empty field or one that is not a number)")
            return
        names = ", ".join(type(e).__name__ for e in edit_list)
        text = f"applied {names} to `{self.v.selected}`"
        after = self.pose_at_start(self.v.selected)
        if any(isinstance(e, E.SetSpeed) for e in edit_list) and before and after:
            moved = math.dist(before, after)
            said = (f"at the window start (t = {ses.t}), `{self.v.selected}` moved "
                    f"{moved:.2f} m")
            self.speed_md.content = f"{SPEED_NOTE}\n\n**Last speed edit:** {said}."
            text += f": re-timed, {said}"
        with self.v.client.atomic():
            self.v.changed()
            self.v.info(text)

    def pose_at_start(self, agent_id: str | None) -> tuple[float, float] | None:
        """``agent_id``'s position at the window start in the current scene (None: none)."""
        sc = self.v.session.scene
        if agent_id is None or agent_id not in sc.agents.ids:
            return None
        x, y = sc.agents.states[sc.agents.ids.index(agent_id), self.v.session.t, :2]
        return float(x), float(y)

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
        fields = (self.add_lane, self.add_arc, self.add_speed)
        lane, arc, v = (h.value for h in fields)
        try:
            if abs(lane - round(lane)) > 1e-3:
                raise MapleInputError(f"lane id must be an integer, got {lane:g}",
                                      field="lane id")
            scene = self.v.session.apply(E.AddAgent(round(lane), float(arc), speed=float(v)))
        except MapleError:
            for h in fields:  # a field the page shows empty gets its value back
                self.show(h, h.value)
            raise
        lane = round(lane)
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
        self.speed_md.content = SPEED_NOTE
        self.fill()
        self.v.draw_frame()  # the highlight moves to the new agent's box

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
        self.fill()  # the fields follow every edit, undo and reset

    def fill(self) -> None:
        """The fields, the text and the gizmo of the selected agent (none: a hint)."""
        sc, sel = self.v.session.scene, self.v.selected
        with self.v.lock:
            if sel is None or sel not in sc.agents.ids:
                self.agent_md.content = NO_AGENT
                self._gizmo_ok = False
                self.show_gizmo()
                return
            i = sc.agents.ids.index(sel)
            ag, t = sc.agents, self.v.session.t
            st = ag.states[i, t]
            for h, value in ((self.f_x, round(float(st[0]), 3)),
                             (self.f_y, round(float(st[1]), 3)),
                             (self.f_yaw, round(math.degrees(float(st[YAW])), 2)),
                             (self.f_speed, round(float(st[3]), 3)),
                             (self.f_length, round(float(ag.length[i]), 3)),
                             (self.f_width, round(float(ag.width[i]), 3))):
                self.show(h, value)
            self.f_type.value = AgentType(int(ag.types[i])).name
            self.f_role.value = Role(int(ag.role[i])).name
            self.f_behavior.value = Behavior(int(ag.behavior[i])).name
            p = int(ag.planner[i])
            self.f_planner.value = "by behavior" if p < 0 else f"planner_{p + 1}"
            self.agent_md.content = self.agent_text(sel)
            self.place_gizmo(float(st[0]), float(st[1]), float(st[YAW]), bool(ag.valid[i, t]))

    def show_agent(self) -> None:
        """The selected agent's text and the gizmo at the shown rollout step."""
        sel = self.v.selected
        if sel is not None and sel in self.v.session.scene.agents.ids:
            self.agent_md.content = self.agent_text(sel)
        self.show_gizmo()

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
        self._gizmo_ok = visible
        self.show_gizmo()

    def show_gizmo(self) -> None:
        """The gizmo edits the pose at the window start, where the boxes are at rollout step
        0: it shows there only (a valid selected agent, no replay); at a later step it hides
        and the tab says why."""
        step = int(self.v.scene_panel.step_slider.value)
        ok = self._gizmo_ok and self.v.replay is None and self.v.selected is not None
        if self.gizmo is not None:
            self.gizmo.visible = ok and step == 0
        self.gizmo_md.content = GIZMO_NOTE.format(step=step) if ok and step > 0 else ""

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


    # -- the lane picker -----------------------------------------------------------------

    def map_clicked(self, event: Any) -> None:
        """A click in the 3D view off the boxes (a box's own click selects its agent): the lane
        nearest to where the ray meets the ground, in the copy clicked, fills "lane id" and
        "arc length (m)" of "Add an agent"."""
        o = np.asarray(event.ray_origin, np.float64)
        r = np.asarray(event.ray_direction, np.float64)
        if abs(r[2]) < 1e-9 or self.v.replay is not None:
            return
        with self.v.lock:
            boxes, offsets = list(self.v.box_sets.values()), np.array(self.v.offsets)
        mid = o + r * ((BOX_HEIGHT / 2 - o[2]) / r[2])
        if any(views.pick_box(c, y, z, mid[:2], max_distance=0.0) is not None
               for _ids, c, y, z in boxes):
            return
        ground = (o + r * (-o[2] / r[2]))[:2]
        x0, y0, x1, y1 = self.v.focus()
        centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        k = int(np.argmin(np.linalg.norm(ground - centre - offsets, axis=1)))
        found = E.nearest_lane(self.v.session.scene, ground - offsets[k])
        if found is None or found[2] > LANE_PICK_M:
            self.lane_md.content = (f"{LANE_NOTE}\n\nNo lane within {LANE_PICK_M:g} m of the "
                                    "click.")
            return
        lane, arc, dist = found
        for h, value in ((self.add_lane, float(lane)), (self.add_arc, round(arc, 1))):
            if h.value == value:
                self.show(h, value)
            else:  # a new value: shown at the field's own precision
                h.precision, h.value = self._precision[id(h)], value
        self.lane_md.content = (f"{LANE_NOTE}\n\n**Picked lane {lane}** at {arc:.1f} m from "
                                f"its start ({dist:.1f} m from the click).")
        self.v.info(f"picked lane {lane} at {arc:.1f} m for Add on lane")


__all__ = ["EditPanel", "quat", "yaw_of"]
