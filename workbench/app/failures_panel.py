"""The Failures tab of a workbench tab: an eval output folder's routes by driving score with
their infractions; opening an infraction loads that route's scene with the closed loop as it
was driven up to it and the window start at the policy's last replan before it (so the
rollout shown is the model's imagination there: :mod:`workbench.failure_browser`); "save as
regression scene" writes the (edited) scene to the scenes folder with a note of its origin.

:class:`FailuresPanel` holds the tab's widgets; ``view`` is the
:class:`~workbench.app.client.ClientView` it belongs to.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from maple.errors import MapleInputError
from workbench.app.widgets import set_options
from workbench.closed_loop_view import LockedPolicy
from workbench.edits import safe_path, save_scene_json
from workbench.failure_browser import (
    EvalFolder,
    Infraction,
    RouteRow,
    closed_loop_scene,
    drive_until,
    find_eval_folders,
    regression_scene,
    same_checkpoint,
    window_before,
)
from workbench.session import MODEL_COMPUTE
from workbench.tempfiles import write_error

NONE = "(load an eval folder)"
PICK = "(pick an eval run)"


class FailuresPanel:
    """The Failures tab (built inside the current GUI container)."""

    def __init__(self, view: Any):
        self.v = view
        gui, app = view.client.gui, view.app
        q = view.queued
        self.folder: EvalFolder | None = None
        self.opened: tuple[RouteRow, Infraction] | None = None
        self.runs = gui.add_dropdown(
            "Eval run", self._runs(),
            hint="The maple eval output folders found in out/eval (of the folder the "
                 "workbench was started in) and beside --eval, newest first: picking one "
                 "loads it.")
        self.runs.on_update(q(self.run_picked, "eval"))
        gui.add_button("Find eval runs", hint="Look for eval output folders again."
                       ).on_click(view.guarded(self.find_runs))
        self.path = gui.add_text(
            "Eval folder", str(app.eval_dir or ""),
            hint="A maple eval output folder (its results.json), e.g. out/eval/b2d-lite-maple; "
                 "or pick one above.")
        gui.add_button("Load eval", hint="Read the folder's routes and infractions."
                       ).on_click(q(self.load, "eval"))
        self.table = gui.add_markdown("")
        self.route = gui.add_dropdown(
            "Route", [NONE], hint="A route of the run (worst driving score first), to play "
            "in the Closed loop tab.")
        gui.add_button("Play route in closed loop", hint="Drive the picked route from its "
                       "start with the run's policy, as the run did, and play it in the "
                       "Closed loop tab (the slider at its first infraction)."
                       ).on_click(q(self.play_route, "closed-loop"))
        self.pick = gui.add_dropdown(
            "Infraction", [NONE], hint="An infraction of a route (worst driving score first).")
        gui.add_button("Open infraction", hint="Load its route's scene as driven in closed loop "
                       "up to it, the window at the last replan before it."
                       ).on_click(q(self.open, "open-failure"))
        gui.add_button("Play closed loop", hint="Play the opened infraction's route in closed "
                       "loop with the run's policy, the time slider at the infraction (the "
                       "trace up to it, the imagination of the replan before it)."
                       ).on_click(q(lambda: view.closed_loop.play_failure(self), "play-failure"))
        self.note = gui.add_markdown("")
        self.save_name = gui.add_text("Regression name", "regression.json",
                                      hint="File name in the scenes folder.")
        gui.add_button("Save as regression scene", hint="Write the scene shown (with your "
                       "edits) to the scenes folder, noting the run, route and infraction."
                       ).on_click(q(self.save, "save-regression"))

    def _runs(self) -> list[str]:
        """The picker's options: :data:`PICK`, then the eval folders found
        (:func:`~workbench.failure_browser.find_eval_folders`)."""
        ev = self.v.app.eval_dir
        roots = [Path("out/eval"), *([ev, ev.parent] if ev is not None else [])]
        return [PICK, *(str(p) for p in find_eval_folders(roots))]

    def run_picked(self) -> None:
        """The picker's choice goes into the folder field and is loaded (unless it is the
        folder loaded already: :meth:`load` sets the picker to it)."""
        value = self.runs.value
        if value == PICK or (self.folder is not None
                             and value == str(self.folder.path.parent.resolve())):
            return
        self.path.value = value
        self.load()

    def find_runs(self) -> None:
        runs = self._runs()
        set_options(self.runs, runs)
        self.v.info(f"found {len(runs) - 1} eval run(s)")

    def _choices(self) -> list[tuple[str, RouteRow, Infraction]]:
        out = []
        for r in self.folder.rows if self.folder else ():
            for k, inf in enumerate(r.infractions):
                out.append((f"{r.route_id} (DS {r.driving_score:.0f}) #{k + 1}: {inf.label()}",
                            r, inf))
        return out

    def load(self) -> None:
        text = str(self.path.value).strip()
        if not text:
            raise MapleInputError("give an eval folder (a maple eval --out folder)",
                                  field="eval folder")
        self.folder = EvalFolder.read(Path(text).expanduser())
        choices = self._choices()
        self.pick.options = [c[0] for c in choices] or ["(no infraction in this run)"]
        self.route.options = [self._route_label(r) for r in self.folder.rows] or [NONE]
        self.table.content = (f"**{self.folder.path}** (suite `{self.folder.suite}`, policy "
                              f"`{self.folder.policy.get('kind', '?')}`): "
                              f"{len(self.folder.rows)} routes, worst first\n\n"
                              + self.folder.table_markdown(limit=15))
        shown = str(self.folder.path.parent.resolve())  # the picker names the run loaded
        if shown not in self.runs.options:
            set_options(self.runs, [*self.runs.options, shown])
        self.runs.value = shown
        self.v.info(f"read {len(self.folder.rows)} routes, {len(choices)} infractions")

    def run_model(self) -> tuple[Any, str]:
        """The workbench model a MAPLE run is replayed with and what it is: the one loaded
        from the run's checkpoint, else the first model (said: the replay then is not the
        run's drive)."""
        models = list(self.v.app.models.values())
        ck = str(self.folder.policy.get("checkpoint") or "")
        for lm in models:
            if lm.trained and ck and same_checkpoint(lm.source, ck):
                return lm, f"MAPLE `{lm.name}` (the run's checkpoint)"
        lm = models[0]
        return lm, (f"MAPLE `{lm.name}` (the workbench's first model; the run used "
                    f"`{ck or '?'}`: serve it with --checkpoint to replay the run exactly)")

    @staticmethod
    def _route_label(r: RouteRow) -> str:
        n = len(r.infractions)
        return f"{r.route_id} (DS {r.driving_score:.0f}, {n} infraction{'s' * (n != 1)})"

    def play_route(self) -> None:
        """The picked route in the Closed loop tab (whole, as the run drove it)."""
        rows = {self._route_label(r): r for r in self.folder.rows} if self.folder else {}
        row = rows.get(self.route.value)
        if row is None:
            raise MapleInputError("load an eval folder and pick a route first", field="route")
        self.v.closed_loop.play_route(self, row)

    def _policy(self) -> tuple[Any, str]:
        """The run's policy and its description: MAPLE on :meth:`run_model` (it imagines),
        else the rule-based policy the run used."""
        kind = self.folder.policy.get("kind", "maple")
        if kind == "maple":
            from maple.eval.policies import MaplePolicy

            lm, label = self.run_model()
            return MaplePolicy(lm.model, lm.sample,
                               ego_mode=self.folder.policy.get("ego_mode", "command")), label
        from maple.eval.runner import PolicySpec

        return PolicySpec(kind).check().build(), f"`{kind}` (imagines nothing)"

    def open(self) -> None:
        pick = {c[0]: c for c in self._choices()}.get(self.pick.value)
        if self.folder is None or pick is None:
            raise MapleInputError("load an eval folder and pick an infraction first",
                                  field="infraction")
        _, row, inf = pick
        scene = self.folder.scene(row.route_id)
        pol = self.folder.policy
        policy, label = self._policy()
        drive = drive_until(scene, LockedPolicy(policy, MODEL_COMPUTE), inf.step,
                            agents=pol.get("agents", "reactive"),
                            replan_hz=float(pol.get("replan_hz", 2.0)),
                            route_end_step=self.folder.route_end_step(row.route_id))
        opened = closed_loop_scene(scene, drive)
        ses = self.v.session
        ses.load(opened)
        wins = ses.windows()
        im = drive.imagined
        t = im.step if im is not None and im.step in wins else window_before(
            opened, inf.step, ses.sample_config)
        ses.set_t(t)
        self.opened = (row, inf)
        self.v.selected = inf.detail if inf.detail in opened.agents.ids else None
        dt = float(opened.meta.dt)
        self.note.content = (
            f"Opened **{row.route_id}** at window t = {t} ({t * dt:.1f} s): the closed loop as "
            f"driven up to the infraction ({inf.label()}) by {label}; "
            + self._window_note(im, t, dt, pol.get("kind")))
        self.v.info(f"opened {row.route_id}: {inf.label()}")
        self.v.changed(camera=True)

    def _window_note(self, im: Any, t: int, dt: float, kind: Any) -> str:
        """What the opened window's rollout is: the policy's own imagination, or (when its
        replan leaves too little scene after it for a window, or it imagines nothing) the
        workbench model's rollout from the window shown."""
        if im is not None and t == im.step:
            return "the rollout shown is the model's imagination at its replan there."
        if im is not None:
            after = self.v.session.sample_config.span(None)[1] * dt
            return (f"its last replan before it ({im.step * dt:.1f} s) leaves less than the "
                    f"{after:.1f} s of scene a window needs after it: the rollout shown is the "
                    f"workbench model's from the window at {t * dt:.1f} s, not the run's "
                    "imagination.")
        return (f"`{kind}` imagines nothing: the rollout shown is the workbench model's from "
                "that state.")

    def save(self) -> None:
        if self.folder is None or self.opened is None:
            raise MapleInputError("open an infraction first", field="regression name")
        app, ses = self.v.app, self.v.session
        target = safe_path(self.save_name.value, app.scenes_dir)
        row, inf = self.opened
        scene = regression_scene(ses.scene, self.folder, row, inf, len(ses.history.edits))
        try:
            path = save_scene_json(scene, target, app.scenes_dir)
        except OSError as err:
            raise write_error(err, target, "regression name") from None
        self.v.scene_panel.refresh_files()
        self.v.info(f"saved regression scene `{path.relative_to(app.scenes_dir)}`")


__all__ = ["FailuresPanel"]
