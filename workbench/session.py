"""One workbench user's state, without a browser: a scene and its edit history, the planner
setups to compare, and the rollouts of the current scene under each setup.

The viser app (:mod:`workbench.app`) keeps one :class:`Session` per browser tab and only turns
its traces into scene handles; tests and the latency benchmark drive a :class:`Session`
directly.

A :class:`Setup` is one column of the comparison: a model (the untrained default or a
checkpoint), the ego planner's mode choice (navigation ``command`` or the mode ``scorer``), the
reactive assignment (``default``: each agent's planner from the scene or its behavior category;
``selector``: the RL selector head's choice; ``planner=K``: every reactive agent drives with
behaviour planner K), and the background agents (motion head or log). The ``expert`` source is
not a model: every agent follows the scene's logged track (for generated scenes the privileged
IDM / MOBIL expert's drive), so the others do not react to an edit; its reward terms are
computed on the logged states like any rollout's.

Model setups that share a model and a background mode run as one batched rollout (one prefix
encoding, one group member per setup, the ego-mode and selector choices per member), which is
what keeps an edit's rerun cheap.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from maple.data.config import SampleConfig
from maple.data.dataset import Batch, collate
from maple.data.samples import make_sample, valid_windows
from maple.errors import MapleInputError
from maple.rewards import RewardConfig, agent_collisions, agent_ttc
from maple.rollout import RolloutTrace, rollout, trace_rewards
from maple.scene.types import DT, Scene
from workbench.edits import Edit, EditHistory

REACTIVE_CHOICES = ("default", "selector")
EGO_CHOICES = ("command", "scorer")
BACKGROUND_CHOICES = ("motion", "log")
POLICY_CHOICES = ("greedy", "sample")
SETUP_HELP = ("A planner setup: comma-separated tokens: 'default' (planners from the behaviour "
              "categories), 'selector' (the RL selector's choice), 'planner=K' (every reactive "
              "agent drives with planner_K, pool id K), 'scorer' (the ego mode from the mode "
              "scorer), 'sample' (sampled latents), 'log' (background from the log).")
SOURCES = ("model", "expert")
MAX_SETUPS = 4

MODEL_COMPUTE = threading.Lock()
"""Serialises model forward passes across sessions (two cores: concurrent rollouts only slow
each other down)."""


@dataclass
class LoadedModel:
    """A model the workbench can roll out: ``name`` as shown in the page, ``trained`` False for
    the randomly initialised default, ``source`` the checkpoint path (or a description)."""

    name: str
    model: Any
    sample: SampleConfig
    trained: bool
    source: str

    @property
    def num_planners(self) -> int:
        return int(self.model.num_planners)


def default_model(seed: int = 0) -> LoadedModel:
    """The untrained default model (``ModelConfig()`` with ``SampleConfig()``), seeded."""
    from maple.model import MapleModel, ModelConfig

    torch.manual_seed(seed)
    cfg = SampleConfig()
    return LoadedModel("untrained", MapleModel(ModelConfig(), cfg).eval(), cfg, False,
                       "untrained (random weights)")


def load_checkpoint(path: str | Path, name: str | None = None, *,
                    trust_config: bool = False) -> LoadedModel:
    """A trained model from a run's checkpoint (``model.json`` or its run folder);
    ``trust_config``: see :func:`maple.train.trainer.load_model`."""
    from maple.train.trainer import load_model

    model, cfg = load_model(path, trust_config=trust_config)
    return LoadedModel(name or Path(path).parent.name or str(path), model.eval(), cfg.sample,
                       True, str(path))


@dataclass(frozen=True)
class Setup:
    """One planner setup of the comparison (see the module docstring)."""

    name: str
    source: str = "model"
    model: str = ""
    ego: str = "command"
    reactive: str = "default"
    background: str = "motion"
    policy: str = "greedy"

    def check(self, models: Mapping[str, LoadedModel]) -> Setup:
        """Raises :class:`MapleInputError` naming ``setups[<name>].<field>``; returns self."""
        where = f"setups[{self.name}]"
        if not self.name or not self.name.strip():
            raise MapleInputError("a setup needs a name", field=where + ".name")
        if self.source not in SOURCES:
            raise MapleInputError(f"source must be one of {SOURCES}, got {self.source!r}",
                                  field=where + ".source")
        if self.source == "expert":
            return self
        if self.model not in models:
            raise MapleInputError(f"unknown model {self.model!r} (loaded: {sorted(models)})",
                                  field=where + ".model")
        if self.ego not in EGO_CHOICES:
            raise MapleInputError(f"ego must be one of {EGO_CHOICES}, got {self.ego!r}",
                                  field=where + ".ego")
        if self.background not in BACKGROUND_CHOICES:
            raise MapleInputError(f"background must be one of {BACKGROUND_CHOICES}, got "
                                  f"{self.background!r}", field=where + ".background")
        if self.policy not in POLICY_CHOICES:
            raise MapleInputError(f"policy must be one of {POLICY_CHOICES}, got "
                                  f"{self.policy!r}", field=where + ".policy")
        reactive_planner(self.reactive, models[self.model].num_planners, where + ".reactive")
        return self


def parse_setup(text: str, model: str, num_planners: int, field: str = "--planner") -> Setup:
    """A setup written as comma-separated tokens (:data:`SETUP_HELP`; ``record --planner``) ->
    a checked :class:`Setup` of model ``model`` named after the tokens. The one parser of
    setups: the page's fields and these tokens build the same :class:`Setup`."""
    kw: dict[str, str] = {}
    for tok in filter(None, (t.strip() for t in str(text).split(","))):
        if tok == "default":
            kw.setdefault("reactive", "default")
        elif tok == "selector" or tok.startswith("planner="):
            reactive_planner(tok, num_planners, field)
            kw["reactive"] = tok
        elif tok == "scorer":
            kw["ego"] = "scorer"
        elif tok == "sample":
            kw["policy"] = "sample"
        elif tok == "log":
            kw["background"] = "log"
        else:
            raise MapleInputError(f"unknown token {tok!r} in setup {text!r}; {SETUP_HELP}",
                                  field=field)
    return Setup(str(text).strip() or "default", model=model, **kw)


def setup_label(setup: Setup, with_model: bool = False) -> str:
    """A setup's default name from its settings, in :func:`parse_setup`'s tokens ("planner=2,
    scorer", "selector, log", "default"; "expert" for the logged tracks), the model first with
    ``with_model`` (several models loaded)."""
    if setup.source == "expert":
        return "expert"
    toks = [setup.reactive]
    toks += ["scorer"] if setup.ego == "scorer" else []
    toks += ["log"] if setup.background == "log" else []
    toks += ["sample"] if setup.policy == "sample" else []
    label = ", ".join(toks)
    return f"{setup.model}: {label}" if with_model else label


def rollout_kwargs(setup: Setup, num_planners: int) -> dict:
    """The :func:`maple.rollout.rollout` keywords of a one-member model ``setup`` (the
    planner override as ``planner``: a pool id or None)."""
    return {"policy": setup.policy, "ego_mode": "scorer" if setup.ego == "scorer" else "command",
            "select_planners": setup.reactive == "selector", "background": setup.background,
            "planner": reactive_planner(setup.reactive, num_planners)}


def reactive_planner(text: str, num_planners: int, field: str = "reactive") -> int | None:
    """``planner=K`` -> pool id K (1..N_P); ``default`` / ``selector`` -> None."""
    if text in REACTIVE_CHOICES:
        return None
    if text.startswith("planner="):
        try:
            k = int(text.split("=", 1)[1])
        except ValueError:
            k = -1
        if 1 <= k <= num_planners:
            return k
        raise MapleInputError(f"planner must be 1..{num_planners}, got {text!r}", field=field)
    raise MapleInputError(f"reactive must be 'default', 'selector' or 'planner=K', got "
                          f"{text!r}", field=field)


def reactive_choices(num_planners: int) -> list[str]:
    return [*REACTIVE_CHOICES, *(f"planner={k}" for k in range(1, num_planners + 1))]


def default_setups(models: Mapping[str, LoadedModel]) -> list[Setup]:
    """Two setups of the first model: behaviour planners as assigned, and the RL selector."""
    first = next(iter(models))
    return [Setup(setup_label(s, len(models) > 1), model=first, reactive=s.reactive)
            for s in (Setup("", model=first), Setup("", model=first, reactive="selector"))]


# ------------------------------------------------------------------------------------------
# rollouts


def _key(s: Setup) -> tuple:
    return (s.model, s.background, s.policy)


def run_setups(scene: Scene, t: int, setups: Sequence[Setup], models: Mapping[str, LoadedModel],
               reward_config: RewardConfig | None = None) -> dict[str, RolloutTrace]:
    """The rollout (greedy unless a setup samples) of ``scene``'s window at step ``t`` under
    each setup (name -> trace,
    one sample, one group member each, in ``setups`` order). Model setups with the same model
    and flags share one batched call; the expert trace is built on the first model's sample
    configuration (or the default one)."""
    for s in setups:
        s.check(models)
    rc = reward_config or RewardConfig()
    batches: dict[str, Batch] = {}

    def batch_for(cfg_name: str, cfg: SampleConfig) -> Batch:
        if cfg_name not in batches:
            wins = valid_windows(scene, cfg)
            if t not in wins:
                raise MapleInputError(
                    f"t={t} is not a valid window start of this scene for model {cfg_name!r}"
                    + (f" (valid: {wins[0]}..{wins[-1]})" if wins else " (it has none)"),
                    field="t")
            batches[cfg_name] = collate([make_sample(scene, t, cfg)])
        return batches[cfg_name]

    out: dict[str, RolloutTrace] = {}
    groups: dict[tuple, list[Setup]] = {}
    for s in setups:
        if s.source == "model":
            groups.setdefault(_key(s), []).append(s)
    with torch.inference_mode(), MODEL_COMPUTE:
        for (mname, background, policy), members in groups.items():
            lm = models[mname]
            batch = batch_for(mname, lm.sample)
            G = len(members)
            po = torch.full((G, batch.num_reactive), -1, dtype=torch.long)
            for g, s in enumerate(members):
                k = reactive_planner(s.reactive, lm.num_planners)
                if k is not None:
                    po[g] = k
            scorer = torch.tensor([s.ego == "scorer" for s in members])
            select = torch.tensor([s.reactive == "selector" for s in members])
            tr = rollout(lm.model, batch, group_size=G, policy=policy, background=background,
                         ego_mode=scorer, select_planners=select, planner_override=po,
                         reward_config=rc, aux=False)  # the app draws no perception head
            for g, s in enumerate(members):
                out[s.name] = member(tr, g)
        for s in setups:
            if s.source == "expert":
                name, cfg = ((next(iter(models)), next(iter(models.values())).sample) if models
                             else ("default", SampleConfig()))
                out[s.name] = expert_trace(batch_for(name, cfg), rc)
    return {s.name: out[s.name] for s in setups}


_PER_ROW = ("dt", "waypoint_dt", "origin", "yaw", "types", "size", "agent_mask", "tokens",
            "states", "valid", "dyn_pred", "ms_logits", "ts_logits", "planner", "plans",
            "ego_modes", "ego_mode", "mode_logits", "selector_logits", "mu_p", "logsig_p",
            "mu_q", "logsig_q", "motion", "motion_logits", "motion_mode", "logp", "step_mask",
            "logp_latent", "logp_mode", "logp_planner", "latents", "collision", "ttc",
            "logp_ego")


def member(trace: RolloutTrace, g: int) -> RolloutTrace:
    """Group member ``g`` of a one-sample trace as a trace of group size 1."""
    if trace.batch_size != 1:
        raise ValueError("member() takes a one-sample trace")
    rows = slice(g, g + 1)
    kw = {f.name: getattr(trace, f.name) for f in dataclasses.fields(trace)}
    for name in _PER_ROW:
        v = kw[name]
        if torch.is_tensor(v) and v.ndim > 0:
            kw[name] = v[rows]
    if trace.rewards is not None:
        r = trace.rewards
        kw["rewards"] = dataclasses.replace(r, **{
            f.name: getattr(r, f.name)[rows] for f in dataclasses.fields(r)
            if torch.is_tensor(getattr(r, f.name)) and getattr(r, f.name).ndim > 0
            and getattr(r, f.name).shape[0] == trace.num_rollouts})
    kw["group_size"] = 1
    return RolloutTrace(**kw)


def expert_trace(batch: Batch, reward_config: RewardConfig | None = None) -> RolloutTrace:
    """A :class:`RolloutTrace` of the logged states at the rollout frames of a one-sample
    batch (ego frame, like a rollout): ``states`` = ``batch.rollout``, ``plans`` the controlled
    agents' logged futures, ``planner`` -1 (no planner drives them), collisions / TTC / rewards
    computed on those states. Fields that only a model produces (tokens, latents, logits) are
    zeros of their shapes."""
    rc = reward_config or RewardConfig()
    B, A, R = batch.rollout.shape[:3]
    T, NR = R - 1, batch.num_reactive
    Nc, W = 1 + NR, batch.future.shape[3]
    z = lambda *shape: torch.zeros(*shape)  # noqa: E731
    valid = batch.rollout_valid & batch.agent_mask[..., None]
    states = torch.where(valid[..., None], batch.rollout, torch.zeros(()))
    step_s = batch.stride.to(torch.float32) * DT
    planner = torch.full((B, Nc), -1, dtype=torch.long)
    tr = RolloutTrace(
        batch_size=B, group_size=1, horizon=T, num_reactive=NR, policy="log", background="log",
        scene_id=list(batch.scene_id), agent_ids=[list(a) for a in batch.agent_ids],
        planner_names=["ego"], dt=step_s, waypoint_dt=batch.waypoint_stride.float() * DT,
        origin=batch.origin, yaw=batch.yaw, types=batch.types, size=batch.size,
        agent_mask=batch.agent_mask, tokens=z(B, R, A, 1), states=states, valid=valid,
        dyn_pred=z(B, A, R, 6), ms_logits=z(B, A, R, 1), ts_logits=z(B, A, R, 1),
        planner=planner, plans=batch.future[:, :Nc, :, :, :2].clone(),
        ego_modes=z(B, R, 1, W, 2), ego_mode=torch.zeros(B, R, dtype=torch.long),
        mode_logits=z(B, R, 1), selector_logits=None, mu_p=z(B, Nc, R, 1),
        logsig_p=z(B, Nc, R, 1), mu_q=None, logsig_q=None, motion=z(B, A, R, 1, W, 2),
        motion_logits=z(B, A, R, 1), motion_mode=torch.zeros(B, A, R, dtype=torch.long),
        logp=z(B, R), step_mask=torch.ones(B, R, dtype=torch.bool), logp_latent=z(B, R),
        logp_mode=z(B, R), logp_planner=z(B), latents=z(B, Nc, R, 1),
        collision=torch.zeros(0), ttc=torch.zeros(0))
    tr.step_mask[:, T] = False
    if T > 0:
        tr.rewards = trace_rewards(tr, batch, rc)
        tr.collision, tr.ttc = tr.rewards.collision, tr.rewards.ttc
    else:
        tr.collision = agent_collisions(states, valid, batch.size, tol=rc.collision_tol)
        tr.ttc = agent_ttc(states, valid, batch.size, horizon=rc.ttc_horizon, step=rc.ttc_step,
                           tol=rc.collision_tol)
    return tr


# ------------------------------------------------------------------------------------------
# a user's session


class Session:
    """A scene being edited and compared. Thread-safe: every method takes the session lock.

    ``models``: name -> :class:`LoadedModel` (shared by all sessions, read only). The scene's
    window start ``t`` is kept valid (the first valid start when the scene changes or an edit
    makes ``t`` invalid). :meth:`apply`, :meth:`undo`, :meth:`reset` and :meth:`set_setups`
    change the state; :meth:`run` computes the traces of the current state (cached by a
    version counter).
    """

    def __init__(self, models: Mapping[str, LoadedModel], scene: Scene,
                 setups: Sequence[Setup] | None = None,
                 reward_config: RewardConfig | None = None):
        if not models:
            raise ValueError("a session needs at least one model")
        self.models = dict(models)
        self.reward_config = reward_config or RewardConfig()
        self.lock = threading.RLock()
        self.version = 0
        self._cache: tuple[int, dict[str, RolloutTrace]] | None = None
        self.setups: list[Setup] = list(setups or default_setups(self.models))
        self.load(scene)

    # -- state
    @property
    def scene(self) -> Scene:
        return self.history.current

    @property
    def sample_config(self) -> SampleConfig:
        return next(iter(self.models.values())).sample

    def windows(self) -> list[int]:
        return valid_windows(self.scene, self.sample_config)

    def _bump(self) -> None:
        self.version += 1
        wins = self.windows()
        if not wins:
            raise MapleInputError("no rollout window of this scene fits the model's sample "
                                  "configuration (too short, or the ego is not valid)",
                                  source=self.scene.meta.scene_id)
        if self.t not in wins:
            self.t = wins[0]

    def load(self, scene: Scene) -> None:
        """Start over on ``scene`` (a new edit history); raises if no window fits (the
        previous scene is kept)."""
        with self.lock:
            wins = valid_windows(scene, self.sample_config)
            if not wins:
                raise MapleInputError("no rollout window of this scene fits the model's sample "
                                      "configuration", source=scene.meta.scene_id)
            self.history = EditHistory(scene)
            self.t = wins[0]
            self.version += 1

    def set_t(self, t: int) -> None:
        with self.lock:
            wins = self.windows()
            if int(t) not in wins:
                raise MapleInputError(f"t={t} is not a valid window start (valid: {wins[0]}.."
                                      f"{wins[-1]})", field="t")
            self.t = int(t)
            self.version += 1

    def apply(self, edit: Edit) -> Scene:
        """Applies ``edit`` (raises :class:`MapleInputError` and changes nothing when it is
        invalid, including an edit that leaves no valid rollout window)."""
        with self.lock:
            self.history.apply(edit)
            try:
                self._bump()
            except MapleInputError:
                self.history.undo()
                self._bump()
                raise
            return self.scene

    def undo(self) -> Scene:
        with self.lock:
            self.history.undo()
            self._bump()
            return self.scene

    def reset(self) -> Scene:
        with self.lock:
            self.history.reset()
            self._bump()
            return self.scene

    def set_setups(self, setups: Sequence[Setup]) -> None:
        """Two to four setups with distinct names (one is allowed too)."""
        setups = list(setups)
        if not 1 <= len(setups) <= MAX_SETUPS:
            raise MapleInputError(f"compare 1..{MAX_SETUPS} setups, got {len(setups)}",
                                  field="setups")
        names = [s.name for s in setups]
        if len(set(names)) != len(names):
            raise MapleInputError(f"setup names must differ, got {names}", field="setups")
        for s in setups:
            s.check(self.models)
        with self.lock:
            self.setups = setups
            self.version += 1

    # -- results
    def run(self) -> dict[str, RolloutTrace]:
        """The traces of the current scene, window and setups (recomputed only after a
        change)."""
        with self.lock:
            if self._cache is not None and self._cache[0] == self.version:
                return self._cache[1]
            version, scene, t, setups = self.version, self.scene, self.t, list(self.setups)
        traces = run_setups(scene, t, setups, self.models, self.reward_config)
        with self.lock:
            if version == self.version:
                self._cache = (version, traces)
        return traces


__all__ = ["LoadedModel", "MAX_SETUPS", "Session", "Setup", "default_model", "default_setups",
           "expert_trace", "load_checkpoint", "member", "reactive_choices", "reactive_planner",
           "run_setups"]
