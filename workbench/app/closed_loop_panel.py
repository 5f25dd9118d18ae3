"""The Closed loop tab of a workbench tab: drive the live scene in closed loop (the built-in
simulator) under every setup of the session, or an eval run's route up to an infraction (the
Failures tab's "Play closed loop"), and play the drives on the step slider as a replay: each
setup's copy shows the simulated agents at the slider's time with the trace driven so far,
and the imagined rollout of the policy's latest replan (faded, thick) beside what then
happened over the same seconds (dark, thin). A table per setup: driving score, route
completion, the infractions so far and the latest replan's imagination vs reality.

The data is :mod:`workbench.closed_loop_view` (what a setup means in closed loop is in its
docstring); the drives are shown through :class:`~workbench.app.replay_panel.ReplayPanel`
(live controls disabled while they play; "Back to live scene" leaves). ``view`` is the
:class:`~workbench.app.client.ClientView` the panel belongs to.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from maple.errors import MapleInputError
from maple.scene.types import DT, Scene
from workbench.app.replay_panel import Replay
from workbench.closed_loop_view import (
    ClosedLoopDrive,
    LockedPolicy,
    drive,
    drive_setups,
    drive_view,
    overlay,
    table_markdown,
    time_label,
)
from workbench.replay_view import replay_box

FAILURE_AFTER_S = 3.0
"""How far past an infraction "Play closed loop" drives (seconds)."""
BOX_MARGIN = 20.0
"""Metres around the drives' ego paths that the copies frame (closer than a replay's, so
that the imagined and simulated paths stand apart)."""
HINTS = {
    "seconds": "How long to drive the live scene in closed loop, from its first step "
               "(seconds; at most to the scene's end).",
    "run": "Drive the live scene (with your edits) in closed loop from its first step under "
           "every setup of the Compare tab (the model's policy imagining at each replan; the "
           "simulator's reactive agents drive the others), then play it on the step slider.",
    "back": "Leave the closed loop: the live scene, its rollouts and its controls again.",
    "failure": "Drive the opened infraction's route in closed loop with the run's policy "
               f"from its start to {FAILURE_AFTER_S:.0f} s past the infraction; the slider "
               "stops at it (the trace up to it, the imagination of the replan before it).",
}


class ClosedLoopPanel:
    """The Closed loop tab (built inside the current GUI container)."""

    def __init__(self, view: Any):
        self.v = view
        gui = view.client.gui
        self.drives: dict[str, ClosedLoopDrive] = {}
        sc = view.session.scene
        self.seconds = gui.add_number("Seconds", round((sc.num_steps - 1) * DT, 1), min=0.1,
                                      step=0.1, hint=HINTS["seconds"])
        gui.add_button("Run closed loop", hint=HINTS["run"]).on_click(
            view.queued(self.run, "closed-loop"))
        gui.add_button("Back to live scene", hint=HINTS["back"]).on_click(
            view.queued(self.leave, "live"))
        self.note = gui.add_markdown("Run the live scene in closed loop, or play an "
                                     "infraction from the Failures tab.")
        self.table = gui.add_markdown("")

    # -- actions ---------------------------------------------------------------------------

    def leave(self) -> None:
        self.v.replay_panel.leave()

    def run(self) -> None:
        """The live scene from its first step, for Seconds, under every setup."""
        v = self.v
        ses = v.session
        with ses.lock:
            scene, setups = ses.scene, list(ses.setups)
        secs = self.seconds.value
        if not (isinstance(secs, int | float) and math.isfinite(secs) and secs > 0):
            raise MapleInputError(f"seconds must be a positive number, got {secs!r}",
                                  field="seconds")
        steps = max(1, min(int(round(float(secs) / DT)), scene.num_steps - 1))
        v.info(f"Driving `{scene.meta.scene_id}` in closed loop for {steps * DT:.1f} s ...")
        drives = drive_setups(scene, setups, ses.models, steps=steps,
                              reward_config=ses.reward_config)
        how = "; ".join(sorted({f"{d.policy}" for d in drives.values()}))
        self.play(drives, scene, 0, f"the live scene `{scene.meta.scene_id}`",
                  f"Drove the live scene `{scene.meta.scene_id}` for {steps * DT:.1f} s "
                  f"from its first step ({how}; the others: the simulator's reactive "
                  "agents). A setup's reactive, background and sampling choices do not "
                  "change the closed loop: setups of one model and ego mode drive alike.")

    def play_failure(self, fp: Any) -> None:
        """The Failures tab's opened infraction (``fp`` its panel): :meth:`play_route` to
        :data:`FAILURE_AFTER_S` past it, the slider at its step."""
        if fp.folder is None or fp.opened is None:
            raise MapleInputError("open an infraction first (Open infraction)",
                                  field="infraction")
        self.play_route(fp, *fp.opened)

    def play_route(self, fp: Any, row: Any, inf: Any = None) -> None:
        """Route ``row`` of the Failures tab's eval run (``fp`` its panel) from its start
        with the run's policy and settings (a MAPLE policy imagining, its replans under the
        model lock): to :data:`FAILURE_AFTER_S` past infraction ``inf`` with the slider at
        it, or (None) the whole route as the run drove it with the slider at its first
        infraction (at 0 without one)."""
        scene = fp.folder.scene(row.route_id)
        pol = fp.folder.policy
        kind = str(pol.get("kind", "maple"))
        policy, label = fp._policy()
        if hasattr(policy, "imagine"):
            from workbench.session import MODEL_COMPUTE

            policy = LockedPolicy(policy, MODEL_COMPUTE)
        steps = (None if inf is None else
                 min(inf.step + int(round(FAILURE_AFTER_S / DT)), scene.num_steps - 1))
        what = row.route_id + (f" ({inf.label()})" if inf is not None else "")
        self.v.info(f"Driving {what} in closed loop ...")
        d = drive(scene, policy, f"{kind} (eval run)", steps=steps,
                  agents=str(pol.get("agents", "reactive")),
                  replan_hz=float(pol.get("replan_hz", 2.0)), label=label,
                  reward_config=self.v.session.reward_config,
                  route_end_step=fp.folder.route_end_step(row.route_id))
        first = inf if inf is not None else (row.infractions[0] if row.infractions else None)
        at = min(first.step, d.steps) if first is not None else 0
        im = d.latest(at)
        where = (f"the slider is at {'the' if inf is not None else 'its first'} infraction "
                 f"({first.label()}, step {first.step})" if first is not None else
                 "no infraction in the run")
        self.play({d.name: d}, scene, at, what,
                  f"Closed loop of **{row.route_id}** with the run's policy ({label}) to "
                  f"{d.steps * DT:.1f} s (the run: DS {row.driving_score:.0f}); {where}"
                  + (f", the imagination drawn is the replan at {im.time:.1f} s."
                     if im is not None and first is not None else "."))

    # -- what it shows ---------------------------------------------------------------------

    def play(self, drives: Mapping[str, ClosedLoopDrive], scene: Scene, step: int,
             what: str, note: str) -> None:
        """Show ``drives`` (setup name -> drive) side by side as a replay, the step slider
        at ``step``."""
        v = self.v
        drives = dict(drives)
        frames = max(d.steps for d in drives.values()) + 1
        vs = {n: drive_view(scene, d.result, d.imagined, frames=frames,
                            reward_config=d.reward_config) for n, d in drives.items()}
        first = next(iter(drives.values()))
        ds = list(drives.values())
        rep = Replay(
            file="closed loop", label=what, traces=[], views=vs,
            box=replay_box(list(vs.values()), BOX_MARGIN), map=None, scene=scene, t=0,
            banner=(f"**Closed loop of {what}** — the step slider is the time; live controls "
                    "disabled; **Back to live scene** (Closed loop tab) returns to the live "
                    "scene."),
            title_suffix=" (closed loop)",
            table_note=("**Closed loop** (0.1 s per step): collisions and TTC of the "
                        "simulated drive; no rewards (DS, RC: Closed loop tab)."),
            overlay=lambda k: [overlay(d, k) for d in ds],
            on_frame=lambda k: self._show_table(drives, k),
            time_label=lambda k: time_label(first, k, frames - 1))
        self.drives = drives
        self.note.content = note
        with v.lock:
            v.replay = rep
            slider = v.scene_panel.step_slider
            v._in_send = True  # no frame of the previous state drawn meanwhile
            try:
                slider.max = max(1, frames - 1)
                slider.value = int(min(max(step, 0), frames - 1))
            finally:
                v._in_send = False
        v.replay_panel.show(rep)
        v.replay_panel._entered(rep)
        v.info(f"Playing the closed loop of {what} ({frames - 1} steps): move the step "
               "slider or Play.")

    def _show_table(self, drives: Mapping[str, ClosedLoopDrive], step: int) -> None:
        self.table.content = (f"**At t = {step * DT:.1f} s**\n\n"
                              + table_markdown(drives, step))


__all__ = ["FAILURE_AFTER_S", "ClosedLoopPanel"]
