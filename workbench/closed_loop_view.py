"""The Closed loop tab's data (pure: no viser): a scene driven in closed loop by the built-in
simulator (:func:`maple.eval.sim.run_route`) under each planner setup of a session, the drive
as a :class:`~workbench.sample_view.SampleView` (one frame per 0.1 s simulator step), and at
any step the imagined rollout of the policy's latest replan beside what then happened.

What a setup means here (:class:`workbench.session.Setup`): a ``model`` setup drives the ego
with :class:`~maple.eval.policies.MaplePolicy` on that setup's model and ego mode
(``command`` / ``scorer``), imagining at every replan (``imagine=True``). The other agents are
driven by the simulator itself (its IDM-style ``reactive`` agents, or the ``log``), never by the
model, so a setup's reactive choice (``default`` / ``selector`` / ``planner=K``), its
background choice and its sampling policy do not change the closed loop: the policy's
imagination rolls the scene out greedily with the model's own planner assignment (the
behaviour categories) and motion head. Setups that share a model and an ego mode therefore
drive identically and are driven once (:func:`drive_setups`). The ``expert`` source drives
with the runner's rule-based privileged expert (:class:`~maple.eval.sim.ExpertPolicy`), which
imagines nothing.

Scores are the evaluation's own: the result becomes a route record
(:func:`maple.eval.runner.to_record`) scored by :func:`maple.eval.runner.route_scores`
(driving score, route completion, infractions). Imagination vs reality per replan comes from
:func:`maple.eval.imagine.align` and :func:`~maple.eval.imagine.replan_divergence`.

Drawn slots (:func:`drive_view`): the ego first, then the agents some replan imagined as
reactive (first appearance), then the others by their closest approach to the ego, at most
:data:`MAX_SLOTS`; ``plans`` and the background's motion are left empty (the overlay draws
the latest imagination instead: :func:`overlay`).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from maple.eval.imagine import Imagined, align, replan_divergence
from maple.eval.sim import SimEvent, SimResult, run_route
from maple.rewards import RewardConfig, agent_contacts
from maple.scene.types import DT, Scene
from workbench.rerun.schema import ROLE_COLORS
from workbench.sample_view import SampleView

MAX_SLOTS = 32
"""Agents drawn per drive (the ego, the imagined reactive agents, then the nearest others)."""
IMAGINED_FADE = 0.35
"""An imagined path's colour: its role colour this far towards white."""
SIMULATED_SHADE = 0.6
"""A simulated path's colour: its role colour times this (darker than the driven trace)."""
OVERLAY_Z = {"imagined": 0.06, "simulated": 0.08}
TICK_M = 1.6
"""Width (m) of the tick across an imagined path at each of its rollout frames 1..T (0.5 s
apart with the default config): the imagination's timing against the simulated line's."""


def imagined_rgb(role: int) -> np.ndarray:
    """An imagined path's colour: the role colour :data:`IMAGINED_FADE` towards white."""
    rgb = ROLE_COLORS[role].astype(np.float64)
    return (rgb + IMAGINED_FADE * (255 - rgb)).astype(np.uint8)


def simulated_rgb(role: int) -> np.ndarray:
    """A simulated path's colour: the role colour times :data:`SIMULATED_SHADE`."""
    return (ROLE_COLORS[role].astype(np.float64) * SIMULATED_SHADE).astype(np.uint8)


@dataclass(frozen=True)
class ReplanNumbers:
    """One replan's imagination vs reality (frames 1..T of its rollout): ``step`` / ``time``
    of the replan, the ego's ADE / FDE (m), the mean ADE of its reactive agents (m, NaN:
    none compared), the ego's minimum TTC imagined and actual (s, clipped to the TTC
    horizon), and whether the ego collides, imagined / actually."""

    step: int
    time: float
    ade_ego: float
    fde_ego: float
    ade_reactive: float
    ttc_imagined: float
    ttc_actual: float
    collision_imagined: bool
    collision_actual: bool


@dataclass
class ClosedLoopDrive:
    """One setup's closed loop: ``result`` the simulator's, ``imagined`` the policy's replans
    (empty: it imagines nothing), ``scores`` the evaluation's per-route scores
    (:func:`maple.eval.runner.route_scores`), ``policy`` what drove the ego (text)."""

    name: str
    scene: Scene
    result: SimResult
    imagined: list[Imagined]
    scores: dict[str, Any]
    policy: str
    reward_config: RewardConfig = field(default_factory=RewardConfig)
    _numbers: dict[int, ReplanNumbers] = field(default_factory=dict, repr=False)

    @property
    def driving_score(self) -> float:
        return float(self.scores["driving_score"])

    @property
    def route_completion(self) -> float:
        """Percent, as the evaluation's."""
        return float(self.scores["route_completion"])

    @property
    def steps(self) -> int:
        """Simulator steps driven (frames - 1)."""
        return len(self.result.t) - 1

    def infractions_until(self, step: int) -> list[SimEvent]:
        """The simulator's events at or before ``step``."""
        return [e for e in self.result.events if e.step <= step]

    def latest(self, step: int) -> Imagined | None:
        """The latest replan at or before ``step`` (None: none yet, or no imagination)."""
        k = bisect.bisect_right([im.step for im in self.imagined], step)
        return self.imagined[k - 1] if k else None

    def numbers(self, im: Imagined) -> ReplanNumbers:
        """:class:`ReplanNumbers` of replan ``im`` (computed once per replan)."""
        got = self._numbers.get(im.step)
        if got is None:
            r = self.result
            al = align(im, r.agent_states, r.agent_valid, self.scene.agents.ids,
                       self.reward_config)
            rd = replan_divergence(im, al, self.reward_config.ttc_horizon)
            react = rd.ade[(im.roles == 1) & np.isfinite(rd.ade)]
            got = ReplanNumbers(im.step, im.time, float(rd.ade[0]), float(rd.fde[0]),
                                float(react.mean()) if react.size else math.nan,
                                rd.ttc_imagined, rd.ttc_actual, rd.collision_imagined,
                                rd.collision_actual)
            self._numbers[im.step] = got
        return got


# ------------------------------------------------------------------------------------------
# driving


class LockedPolicy:
    """``policy`` with each ``reset`` / ``plan`` call under ``lock`` in inference mode (the
    workbench's model lock is then held for one replan at a time, not a whole drive, so the
    other tabs' reruns interleave); its other attributes (``imagine``, ``imagined``, ...)
    are the policy's, read and set."""

    def __init__(self, policy: Any, lock: Any):
        object.__setattr__(self, "policy", policy)
        object.__setattr__(self, "lock", lock)

    def reset(self, scene: Scene) -> None:
        with self.lock, torch.inference_mode():
            self.policy.reset(scene)

    def plan(self, obs: Any) -> np.ndarray:
        with self.lock, torch.inference_mode():
            return self.policy.plan(obs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.policy, name)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self.policy, name, value)  # e.g. ``imagine = True`` reaches the policy



def setup_policy(setup: Any, models: Mapping[str, Any]) -> tuple[Any, str]:
    """The policy a session setup drives with in closed loop (module docstring) and its
    description: MAPLE on the setup's model and ego mode, imagining; the runner's expert for
    the ``expert`` source."""
    if setup.source == "expert":
        from maple.eval.runner import PolicySpec

        return PolicySpec("expert").check().build(), "expert (rule-based, privileged)"
    from maple.eval.policies import MaplePolicy

    lm = models[setup.model]
    return (MaplePolicy(lm.model, lm.sample, ego_mode=setup.ego, imagine=True),
            f"MAPLE `{lm.name}`, ego mode {setup.ego}")


def drive(scene: Scene, policy: Any, name: str, *, steps: int | None = None,
          agents: str = "reactive", replan_hz: float = 2.0, label: str = "",
          reward_config: RewardConfig | None = None,
          route_end_step: int | None = None) -> ClosedLoopDrive:
    """Run ``policy`` on ``scene`` in closed loop up to scene step ``steps`` (None: to the
    scene's end; the first :func:`maple.eval.sim.start_step` steps replay the log, as in
    ``maple eval``) and score it as ``maple eval`` does (``route_end_step``: the run's)."""
    from maple.eval.runner import route_scores, to_record
    from maple.eval.sim import start_step

    if hasattr(policy, "imagine"):
        policy.imagine = True
    progress: list[float] = []
    driven = None if steps is None else max(int(steps) - start_step(scene), 1)
    result = run_route(scene, policy, agents=agents, replan_hz=replan_hz, max_steps=driven,
                       on_step=lambda _k, st: progress.append(float(st["progress"])),
                       route_end_step=route_end_step)
    record = to_record(scene.meta.scene_id, result, np.asarray(progress))
    return ClosedLoopDrive(name, scene, result, list(getattr(policy, "imagined", [])),
                           route_scores(record), label or type(policy).__name__,
                           reward_config or RewardConfig())


def drive_setups(scene: Scene, setups: Sequence[Any], models: Mapping[str, Any], *,
                 steps: int | None = None, agents: str = "reactive", replan_hz: float = 2.0,
                 reward_config: RewardConfig | None = None) -> dict[str, ClosedLoopDrive]:
    """Setup name -> its :class:`ClosedLoopDrive`; setups that drive the same (same model
    and ego mode, or both the expert) share one drive. A model's replans run under
    :data:`workbench.session.MODEL_COMPUTE` (:class:`LockedPolicy`)."""
    from workbench.session import MODEL_COMPUTE

    done: dict[tuple, ClosedLoopDrive] = {}
    out = {}
    for s in setups:
        key = ("expert",) if s.source == "expert" else ("model", s.model, s.ego)
        if key not in done:
            policy, label = setup_policy(s, models)
            if s.source != "expert":
                policy = LockedPolicy(policy, MODEL_COMPUTE)
            done[key] = drive(scene, policy, s.name, steps=steps, agents=agents,
                              replan_hz=replan_hz, label=label, reward_config=reward_config)
        d = done[key]
        out[s.name] = d if d.name == s.name else ClosedLoopDrive(
            s.name, d.scene, d.result, d.imagined, d.scores, d.policy, d.reward_config,
            d._numbers)
    return out


# ------------------------------------------------------------------------------------------
# drawing


def drive_slots(scene: Scene, result: SimResult, imagined: Sequence[Imagined] = (),
                cap: int = MAX_SLOTS) -> tuple[list[int], int]:
    """Scene agent indices of the drawn slots (module docstring) and how many of them are
    controlled (the ego and the imagined reactive agents)."""
    ids, ego = scene.agents.ids, scene.ego_index
    index = {a: j for j, a in enumerate(ids)}
    slots = [ego]
    for im in imagined:
        for a, aid in enumerate(im.agent_ids):
            j = index.get(aid)
            if im.roles[a] == 1 and j is not None and j not in slots:
                slots.append(j)
    slots = slots[:cap]
    nc = len(slots)
    st, ok = result.agent_states, result.agent_valid
    d = np.hypot(*(st[:, :, :2] - st[ego, None, :, :2]).transpose(2, 0, 1))
    near = np.where(ok & ok[ego], d, np.inf).min(1)
    rest = [int(j) for j in np.argsort(near, kind="stable")
            if ok[j].any() and int(j) not in slots]
    return slots + rest[:max(cap - nc, 0)], nc


def drive_view(scene: Scene, result: SimResult, imagined: Sequence[Imagined] = (),
               frames: int | None = None, cap: int = MAX_SLOTS,
               reward_config: RewardConfig | None = None) -> SampleView:
    """The drive as a :class:`SampleView` (G = 1, one frame per simulator step, dt 0.1 s;
    slots of :func:`drive_slots`); ``frames`` > the drive's: its last step held (a drive that
    ended early stays where it ended). TTC and collisions are computed on the simulated
    states as a rollout's (:func:`maple.rewards.agent_contacts`); no plans, no rewards."""
    cfg = reward_config or RewardConfig()
    slots, nc = drive_slots(scene, result, imagined, cap)
    T = result.agent_states.shape[1]
    R = max(int(frames or T), T)
    hold = np.minimum(np.arange(R), T - 1)
    st = result.agent_states[slots][:, hold]  # (A, R, 5)
    ok = result.agent_valid[slots][:, hold]
    ag = scene.agents
    size = np.stack([ag.length[slots], ag.width[slots]], -1).astype(np.float64)
    with torch.no_grad():
        hit, ttc = agent_contacts(torch.as_tensor(st)[None], torch.as_tensor(ok)[None],
                                  torch.as_tensor(size)[None], horizon=cfg.ttc_horizon,
                                  step=cfg.ttc_step, tol=cfg.collision_tol)
    A = len(slots)
    roles = np.full(A, 2, np.int64)
    roles[0], roles[1:nc] = 0, 1
    e0 = result.agent_states[scene.ego_index, 0]
    return SampleView(
        scene_id=scene.meta.scene_id, sample=0, agent_ids=[ag.ids[j] for j in slots],
        planner_names=[], dt=DT, origin=e0[:2].copy(), heading=float(e0[2]),
        positions=st[None, :, :, :2].transpose(0, 2, 1, 3).copy(),
        yaw=st[None, :, :, 2].transpose(0, 2, 1).copy(), valid=ok[None].transpose(0, 2, 1),
        mask=np.ones(A, bool), roles=roles, size=size, plans=np.zeros((1, R, nc, 0, 2)),
        background=np.zeros((1, R, A, 0, 2)), planner=np.full((1, nc), -1, np.int64),
        ttc=ttc[0].numpy().T[None].copy(), collision=hit[0].numpy().T[None].copy(),
        rewards={}, vehicle=None, step_rewards={}, step_valid=None)


def _stack(segs: list[np.ndarray], cols: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Segment arrays (n_i, 2, 3) and their colours as one (N, 2, 3) pair (N = 0: empty)."""
    if not segs:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    return np.concatenate(segs), np.ascontiguousarray(np.concatenate(cols))


def _strips(paths: list[np.ndarray], colors: list[np.ndarray], z: float
            ) -> tuple[np.ndarray, np.ndarray]:
    segs, cols = [], []
    for p, c in zip(paths, colors, strict=True):
        if len(p) < 2:
            continue
        s = np.zeros((len(p) - 1, 2, 3), np.float32)
        s[:, 0, :2], s[:, 1, :2], s[..., 2] = p[:-1], p[1:], z
        segs.append(s)
        cols.append(np.broadcast_to(np.asarray(c, np.uint8), (len(s), 2, 3)))
    return _stack(segs, cols)


def _ticks(paths: list[np.ndarray], colors: list[np.ndarray], z: float
           ) -> tuple[np.ndarray, np.ndarray]:
    """A short segment across each path at its points 1.. (perpendicular to the path)."""
    segs, cols = [], []
    for p, c in zip(paths, colors, strict=True):
        if len(p) < 2:
            continue
        ahead = np.diff(p, axis=0)  # the direction into each point 1..
        n = np.hypot(ahead[:, 0], ahead[:, 1])
        ok = n > 1e-3
        left = np.stack([-ahead[ok, 1], ahead[ok, 0]], -1) / n[ok, None] * TICK_M / 2
        mid = p[1:][ok]
        s = np.zeros((len(mid), 2, 3), np.float32)
        s[:, 0, :2], s[:, 1, :2], s[..., 2] = mid - left, mid + left, z
        segs.append(s)
        cols.append(np.broadcast_to(np.asarray(c, np.uint8), (len(s), 2, 3)))
    return _stack(segs, cols)


def overlay(d: ClosedLoopDrive, step: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The latest replan at or before ``step`` drawn beside what happened: ``imagined`` its
    rollout of the ego and the reactive agents from the replan's positions over its horizon
    (faded role colours; the paths first, in slot order, then a tick across each at its
    rollout frames 1..T), ``simulated`` the same agents' simulated paths over the same
    seconds at the simulator's 0.1 s (darker role colours). World coordinates; both kinds at
    every step (empty without a replan)."""
    im = d.latest(step)
    imag: tuple[list, list] = ([], [])
    sim: tuple[list, list] = ([], [])
    if im is not None:
        r = d.result
        index = {a: j for j, a in enumerate(d.scene.agents.ids)}
        end = min(im.step + im.stride * (im.num_frames - 1) + 1, r.agent_states.shape[1])
        for a, aid in enumerate(im.agent_ids):
            role = int(im.roles[a])
            if not aid or role > 1:
                continue
            imag[0].append(im.states[im.valid[:, a], a, :2])
            imag[1].append(imagined_rgb(role))
            j = index.get(aid)
            if j is not None:
                ok = r.agent_valid[j, im.step:end]
                sim[0].append(r.agent_states[j, im.step:end][ok, :2])
                sim[1].append(simulated_rgb(role))
    z = OVERLAY_Z["imagined"]
    paths, ticks = _strips(*imag, z), _ticks(*imag, z)
    return {"imagined": (np.concatenate([paths[0], ticks[0]]),
                         np.concatenate([paths[1], ticks[1]])),
            "simulated": _strips(*sim, OVERLAY_Z["simulated"])}


# ------------------------------------------------------------------------------------------
# text


def _f(x: float, unit: str = "") -> str:
    return f"{x:.2f}{unit}" if math.isfinite(x) else "—"


def time_label(d: ClosedLoopDrive | None, step: int, steps: int) -> str:
    """"closed loop · t = 3.4 s / 12.0 s · latest replan 3.0 s" (``d``: the first drive)."""
    text = f"closed loop · t = {step * DT:.1f} s / {steps * DT:.1f} s"
    im = d.latest(step) if d is not None else None
    return text + (f" · latest replan {im.time:.1f} s" if im is not None else
                   " · no replan imagined")


def table_markdown(drives: Mapping[str, ClosedLoopDrive], step: int) -> str:
    """One column per setup: its scores, the infractions up to ``step``, and the latest
    replan's imagination vs reality at ``step``."""
    names = list(drives)
    rows: list[tuple[str, list[str]]] = [
        ("DS", [f"{d.driving_score:.1f}" for d in drives.values()]),
        ("RC", [f"{d.route_completion:.0f} %" for d in drives.values()]),
        ("ended", [f"{d.result.termination} at {d.steps * DT:.1f} s"
                   for d in drives.values()])]
    infs, reps = [], []
    nums: list[ReplanNumbers | None] = []
    for d in drives.values():
        ev = d.infractions_until(step)
        infs.append(", ".join(f"{e.kind} {e.time:.1f} s" for e in ev) or "none")
        im = d.latest(step)
        nums.append(d.numbers(im) if im is not None else None)
        reps.append(f"{im.time:.1f} s" if im is not None else "none")
    rows += [("infractions so far", infs), ("latest replan", reps)]
    for key, label, unit in (("ade_ego", "ADE ego", " m"), ("fde_ego", "FDE ego", " m"),
                             ("ade_reactive", "ADE reactive", " m"),
                             ("ttc_imagined", "min TTC imagined", " s"),
                             ("ttc_actual", "min TTC actual", " s")):
        rows.append((label, [_f(getattr(n, key), unit) if n else "—" for n in nums]))
    rows.append(("ego collides (im. / act.)",
                 [f"{'yes' if n.collision_imagined else 'no'} / "
                  f"{'yes' if n.collision_actual else 'no'}" if n else "—" for n in nums]))
    out = ["| | " + " | ".join(f"`{n}`" for n in names) + " |",
           "|---|" + "---:|" * len(names)]
    out += [f"| {label} | " + " | ".join(vals) + " |" for label, vals in rows]
    return "\n".join(out)


__all__ = ["ClosedLoopDrive", "LockedPolicy", "MAX_SLOTS", "ReplanNumbers", "drive", "drive_setups",
           "drive_slots", "drive_view", "imagined_rgb", "overlay", "setup_policy",
           "simulated_rgb", "table_markdown", "time_label"]
