"""What a workbench tab's controls do to its session: choose the scene and the window,
apply and validate edits (the Edit tab's fields, the gizmo, add / delete / undo / reset / save),
choose the setups, select an agent.

:class:`EditActions` is a mixin of :class:`workbench.app.ClientView` (``self`` has ``session``,
``app``, ``client``, the widgets of :class:`workbench.panels.GuiPanels`, ``lock``, ``views``
and ``request`` / ``draw_frame``). Every change of the state ends in ``_changed``: the scene
widgets follow and a rerun is requested (the worker coalesces bursts).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from maple.errors import MapleError, MapleInputError
from maple.scene.generator import generate_scene
from maple.scene.io import load_scene
from maple.scene.types import YAW, AgentType, Behavior, Role
from workbench import edits as E
from workbench.edits import safe_path, save_scene_json
from workbench.panels import list_scene_files, setup_from_fields
from workbench.rerun.schema import ROLES
from workbench.session import Setup
from workbench.tempfiles import write_error


def _quat(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def _yaw_of(wxyz: Any) -> float:
    w, x, y, z = (float(v) for v in wxyz)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _set_options(dropdown: Any, options: list[str]) -> None:
    """Assign a dropdown's options unless they are the same (viser sends them every time)."""
    if tuple(dropdown.options) != tuple(options):
        dropdown.options = options


class EditActions:
    """The GUI callbacks that change a tab's state, and the selection (a mixin, see the
    module's docstring)."""

    session: Any
    app: Any
    client: Any

    # -- actions (GUI callbacks) -----------------------------------------------------------

    def _changed(self, camera: bool = False) -> None:
        """After a change of the state: request the rerun first (its rollout starts while the
        widgets follow), then the scene widgets (and the camera) as one batch."""
        with self.lock:
            self.replay = None
        self.request()
        with self.client.atomic():
            self._sync_scene_widgets()
            if camera:
                self._set_camera()

    def load_file(self) -> None:
        name = self.scene_file.value
        if name == "(none)":
            raise MapleInputError("pick a scene file first", field="scene file")
        path = safe_path(name, self.app.scenes_dir)
        self.session.load(load_scene(path))
        self.selected = None
        self.info(f"loaded `{name}`")
        self._changed(camera=True)

    def generate(self) -> None:
        kind, seed = self.gen_type.value, self.gen_seed.value
        if not (isinstance(seed, int | float) and math.isfinite(seed) and seed >= 0
                and float(seed).is_integer()):
            raise MapleInputError(f"the seed must be a non-negative integer, got {seed!r}",
                                  field="seed")
        self.session.load(generate_scene(kind, int(seed)))
        self.scene_file.options = ["(none)", *list_scene_files(self.app.scenes_dir)]
        self.scene_file.value = "(none)"  # the scene shown is no file of the folder
        self.selected = None
        self.info(f"generated `{kind}` seed {int(seed)}")
        self._changed(camera=True)

    def _window_changed(self) -> None:
        wins = self.session.windows()
        i = int(np.clip(self.window.value, 0, len(wins) - 1))
        if wins[i] != self.session.t:
            self.session.set_t(wins[i])
            self._changed()

    def apply_edit(self, edit: E.Edit) -> None:
        """Apply one edit (raises :class:`MapleInputError`: nothing changes) and rerun."""
        self.session.apply(edit)
        with self.client.atomic():
            self._changed()
            self.info(f"applied {type(edit).__name__} to `{getattr(edit, 'agent_id', None)}`")

    def apply_edits(self, edit_list: list[E.Edit]) -> None:
        """Several edits as one step: all or none (the applied ones are undone on an error)."""
        done = 0
        try:
            for e in edit_list:
                self.session.apply(e)
                done += 1
        except MapleError:
            for _ in range(done):
                self.session.undo()
            raise
        if edit_list:
            names = ", ".join(type(e).__name__ for e in edit_list)
            with self.client.atomic():
                self._changed()
                self.info(f"applied {names} to `{self.selected}`")
        else:
            self.info("nothing changed")

    def _selected_index(self) -> int:
        sc = self.session.scene
        if self.selected is None or self.selected not in sc.agents.ids:
            raise MapleInputError("select an agent first (click its box or pick it in Agent)",
                                  field="agent")
        return sc.agents.ids.index(self.selected)

    def field_edits(self) -> list[E.Edit]:
        """The edits that the Edit tab's fields ask for (only the fields that differ)."""
        sc = self.session.scene
        i = self._selected_index()
        aid, ag, t = self.selected, sc.agents, self.session.t
        out: list[E.Edit] = []
        x, y = float(self.f_x.value), float(self.f_y.value)
        yaw = math.radians(float(self.f_yaw.value))
        st = ag.states[i, t]
        if (abs(x - st[0]) > 1e-3 or abs(y - st[1]) > 1e-3
                or abs(math.remainder(yaw - st[YAW], 2 * math.pi)) > 1e-3):
            out.append(self._move_to(i, x, y, yaw))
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

    def _move_to(self, i: int, x: float, y: float, yaw: float) -> E.MoveAgent:
        """The MoveAgent that puts agent ``i``'s pose at the window start at (x, y, yaw): the
        edit is expressed on the reference (first valid) step, moved rigidly alongside."""
        ag, t = self.session.scene.agents, self.session.t
        ref = int(np.argmax(ag.valid[i]))
        px, py, pyaw = ag.states[i, t, :3]
        rx, ry, ryaw = ag.states[i, ref, :3]
        dyaw = yaw - pyaw
        c, s = math.cos(dyaw), math.sin(dyaw)
        vx, vy = rx - px, ry - py
        return E.MoveAgent(self.selected, x + c * vx - s * vy, y + s * vx + c * vy, ryaw + dyaw)

    def apply_fields(self) -> None:
        self.apply_edits(self.field_edits())

    def delete(self) -> None:
        self._selected_index()
        aid = self.selected
        self.session.apply(E.DeleteAgent(aid))
        self.selected = None
        self.info(f"deleted `{aid}`")
        self._changed()

    def add_agent(self) -> None:
        lane, arc, v = self.add_lane.value, self.add_arc.value, self.add_speed.value
        if not (isinstance(lane, int | float) and float(lane).is_integer()):
            raise MapleInputError(f"lane id must be an integer, got {lane!r}", field="lane id")
        scene = self.session.apply(E.AddAgent(int(lane), float(arc), speed=float(v)))
        self.selected = scene.agents.ids[-1]
        self.info(f"added `{self.selected}` on lane {int(lane)}")
        self._changed()

    def undo(self) -> None:
        if not self.session.history.can_undo:
            self.info("nothing to undo")
            return
        self.session.undo()
        self.info("undone")
        self._changed()

    def reset(self) -> None:
        self.session.reset()
        self.info("reset to the original scene")
        self._changed()

    def save(self) -> None:
        target = safe_path(self.save_name.value, self.app.scenes_dir)
        try:
            path = save_scene_json(self.session.scene, target, self.app.scenes_dir)
        except OSError as err:
            raise write_error(err, target, "save as") from None
        rel = path.relative_to(self.app.scenes_dir)
        self.scene_file.options = ["(none)", *list_scene_files(self.app.scenes_dir)]
        self.info(f"saved `{rel}` in the scenes folder")

    def read_setups(self) -> list[Setup]:
        return [setup_from_fields(f) for f in self.setup_fields[: int(self.n_setups.value)]]

    def apply_setups(self) -> None:
        self.session.set_setups(self.read_setups())
        self.info("setups: " + ", ".join(s.name for s in self.session.setups))
        self._changed(camera=True)

    # -- selection -------------------------------------------------------------------------

    def select(self, agent_id: str | None) -> None:
        before, self.selected = self.selected, agent_id
        if agent_id is not None and self.agent.value != agent_id:
            self.agent.value = agent_id  # fires _agent_changed
        else:
            self._fill_fields()
            if agent_id != before:
                self.draw_frame()  # its box turns yellow

    def _agent_changed(self) -> None:
        v = self.agent.value
        self.selected = None if v == "(none)" else v
        self._fill_fields()
        self.draw_frame()

    def _fill_fields(self) -> None:
        sc = self.session.scene
        with self.lock:
            if self.selected is None or self.selected not in sc.agents.ids:
                self.agent_md.content = "Click an agent's box or pick it above."
                if self.gizmo is not None:
                    self.gizmo.visible = False
                return
            i = sc.agents.ids.index(self.selected)
            ag, t = sc.agents, self.session.t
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
            self.agent_md.content = self._agent_text(self.selected)
            self._place_gizmo(float(st[0]), float(st[1]), float(st[YAW]), bool(ag.valid[i, t]))

    def _agent_text(self, agent_id: str) -> str:
        """id, type, role, planner, speed and TTC of ``agent_id`` at the current rollout
        frame, per setup."""
        sc = self.session.scene
        i = sc.agents.ids.index(agent_id)
        lines = [f"**{agent_id}** ({AgentType(int(sc.agents.types[i])).name.lower()}, "
                 f"{'ego' if i == sc.ego_index else Role(int(sc.agents.role[i])).name.lower()}"
                 " override)" if i != sc.ego_index else f"**{agent_id}** (ego)"]
        d = int(self.step_slider.value)
        for name, v in self.views.items():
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
                speed = float(sc.agents.states[i, self.session.t, 3])
            ttc = float(v.ttc[0, k, a])
            lines.append(f"- {name}: {role}, planner `{plan}`, speed {speed:.1f} m/s, TTC "
                         + ("none" if not math.isfinite(ttc) else f"{ttc:.1f} s")
                         + (" - **collision**" if v.collision[0, k, a] else ""))
        return "\n".join(lines)

    def _place_gizmo(self, x: float, y: float, yaw: float, visible: bool) -> None:
        if self.gizmo is None:
            self.gizmo = self.client.scene.add_transform_controls(
                "/gizmo", scale=4.0, active_axes=(True, True, False), disable_sliders=True,
                depth_test=False)
            self.gizmo.on_update(lambda ev: self.guarded(self._gizmo_moved)()
                                 if ev.phase == "end" else None)
        self.gizmo.position = (x, y, 0.8)
        self.gizmo.wxyz = _quat(yaw)
        self.gizmo.visible = visible and self.replay is None

    def _gizmo_moved(self) -> None:
        i = self._selected_index()
        x, y, _ = (float(v) for v in self.gizmo.position)
        edit = self._move_to(i, x, y, _yaw_of(self.gizmo.wxyz))
        try:
            self.apply_edit(edit)
        except MapleError:
            self._fill_fields()  # the gizmo goes back to where the agent is
            raise

    # -- scene widgets ---------------------------------------------------------------------

    def _sync_scene_widgets(self) -> None:
        """The Scene tab's widgets and the agent picker after a change of the state (only the
        values that changed are sent)."""
        sc = self.session.scene
        ids = list(sc.agents.ids)
        _set_options(self.agent, ["(none)", *ids])
        if self.selected not in ids:
            self.selected = None
        self.agent.value = self.selected or "(none)"
        wins = self.session.windows()
        self.window.max = max(1, len(wins) - 1)
        self.window.value = wins.index(self.session.t)
        self.show_time()
        nplan = max(m.num_planners for m in self.app.models.values())
        _set_options(self.f_planner,
                     ["by behavior", *(f"planner_{k}" for k in range(1, nplan + 1))])
        m = sc.meta
        self.scene_md.content = (
            f"**{m.scene_id}** ({m.scenario_type or m.source}): {sc.agents.num_agents} agents, "
            f"{len(sc.map.lanes)} lanes, {sc.num_steps} steps; window t = {self.session.t}; "
            f"{len(self.session.history.edits)} edit(s).")


__all__ = ["EditActions"]
