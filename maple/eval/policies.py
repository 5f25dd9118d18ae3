"""Learned driving policies for the closed-loop simulator (:mod:`maple.eval.sim`).

:class:`MaplePolicy` wraps a :class:`~maple.model.MapleModel` and the
:class:`~maple.data.config.SampleConfig` it was trained with. At every ``plan(obs)`` it:

1. builds the model's input window at the current step from ``obs.to_scene()`` (the simulated
   history only; the logged future is never read, see :func:`input_scene`). The route's map
   index and static raster are built once, at ``reset(scene)``, and shared by every replan's
   input (only the light states differ between them, :meth:`MaplePolicy.route_cache`);
2. runs one forward pass, rollout off (``rollout(..., horizon=0, policy="greedy")``) under
   ``torch.inference_mode``, and takes the ego's plan at frame 0 (ego frame at now, ``W_m``
   waypoints one ``model_waypoint_dt`` apart);
3. resamples that plan to the simulator's spacing and count (:func:`resample_plan`).

History and future around the current step ``t`` (the window needs ``before`` steps of history
and ``after`` steps of rollout and supervision, :meth:`SampleConfig.span`):

- **future**: the scene is padded with ``after`` made-up steps after ``t``: every agent's state
  at ``t`` copied, valid False, except the ego, whose copies are valid (``make_sample`` needs a
  valid ego throughout its window). Lights and commands hold their value at ``t``. The sample is
  then masked (:func:`mask_future`): rollout frames ``d >= 1`` and every supervision waypoint are
  invalid (values 0, MS / TS -100), lights after ``t`` unknown. With ``horizon=0`` and the greedy
  policy the model reads only frame 0, so the padding never reaches the plan.
- **history** at early steps (``t < before``): the scene is padded *in front* with ``before - t``
  steps that **repeat the first state**: the ego's step-0 state, valid (the model never saw an
  invalid ego history in training, and ``make_sample`` requires it), every other agent's step-0
  state marked **invalid** (like an agent appearing in a log). Lights and commands repeat their
  step-0 value. The sample's ``t`` and step arrays are shifted back to the real step numbers, so
  padded history frames have negative ``history_steps``.

Frames: plans are in the ego frame (x forward, y left, origin at the box centre), the same frame
for the model's sample and the simulator's observation; metres and seconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from maple.data.config import SampleConfig
from maple.data.dataset import collate
from maple.data.samples import Sample, SceneCache, make_sample
from maple.data.tokens import IGNORE_INDEX
from maple.eval.imagine import Imagined, imagined_from_trace
from maple.eval.sim import Observation
from maple.geometry.planar import from_frame
from maple.rollout import EgoMode, rollout
from maple.scene.types import DT, AgentTracks, Scene

if TYPE_CHECKING:
    from maple.model import MapleModel


# --------------------------------------------------------------------------------------------
# Pure helpers: scene windows and plan resampling.


def scene_until(scene: Scene, t: int) -> Scene:
    """``scene`` cut to its steps ``0..t`` (agents, light states, commands): what a policy may
    know at step ``t`` of a logged scene."""
    if not 0 <= t < scene.num_steps:
        raise ValueError(f"t={t} outside 0..{scene.num_steps - 1}")
    return _reframe(scene, lambda a: a[..., :t + 1].copy(), lambda a: a[..., :t + 1].copy())


def _reframe(scene: Scene, states_fn, steps_fn) -> Scene:
    """A new scene whose per-step arrays are mapped: ``states_fn`` on agent states (A, S, 5)
    moved to (A, 5, S) and back, ``steps_fn`` on every (..., S) array (valid, lights, commands)."""
    ag = scene.agents
    states = np.moveaxis(states_fn(np.moveaxis(ag.states, 1, -1)), -1, 1)
    agents = AgentTracks(ids=list(ag.ids), types=ag.types.copy(), length=ag.length.copy(),
                         width=ag.width.copy(), states=np.ascontiguousarray(states),
                         valid=steps_fn(ag.valid), behavior=ag.behavior.copy(),
                         role=ag.role.copy(), planner=ag.planner.copy())
    lights = [type(tl)(id=tl.id, position=tl.position, stop_point=tl.stop_point,
                       lane_ids=list(tl.lane_ids), states=steps_fn(tl.states))
              for tl in scene.map.traffic_lights]
    m = type(scene.map)(**{**scene.map.__dict__, "traffic_lights": lights})
    return scene.replace(map=m, agents=agents, commands=steps_fn(scene.commands))


def input_scene(known: Scene, config: SampleConfig) -> tuple[Scene, int, int]:
    """Pads ``known`` (a scene whose last step is *now*) so that a window at now fits:
    ``(padded scene, t in the padded scene, front padding)``; see the module docstring for what
    the padded steps hold (ego valid copies, other agents invalid, lights / commands held)."""
    before, after = config.span()
    now = known.num_steps - 1
    front = max(0, before - now)
    ego = known.ego_index

    def pad(a: np.ndarray) -> np.ndarray:  # (..., S) -> (..., front + S + after), edge values
        width = [(0, 0)] * (a.ndim - 1) + [(front, after)]
        return np.pad(a, width, mode="edge")

    def pad_valid(v: np.ndarray) -> np.ndarray:
        out = np.zeros(v.shape[:-1] + (front + v.shape[-1] + after,), bool)
        out[..., front:front + v.shape[-1]] = v
        if v.ndim == 2:  # agents (A, S): the ego stays valid in both paddings
            out[ego, :front], out[ego, front + v.shape[-1]:] = v[ego, 0], v[ego, -1]
        return out

    def steps(a: np.ndarray) -> np.ndarray:
        return pad_valid(a) if a.dtype == bool else pad(a)

    padded = _reframe(known, pad, steps)
    return padded, now + front, front


def mask_future(sample: Sample) -> Sample:
    """Marks everything after the sample's current frame unknown (in place, returns it):
    rollout frames ``d >= 1`` and every supervision waypoint invalid with zero values, their
    MS / TS tokens ignored, lane lights after frame 0 ``LightState.UNKNOWN``."""
    sample.rollout[:, 1:] = 0.0
    sample.rollout_valid[:, 1:] = False
    sample.dyn[:, 1:] = 0.0
    sample.ms[:, 1:] = IGNORE_INDEX
    sample.ts[:, 1:] = IGNORE_INDEX
    sample.future[:] = 0.0
    sample.future_valid[:] = False
    sample.map_light[:, 1:] = 0
    return sample


def resample_plan(plan: np.ndarray, dt_in: float, dt_out: float, num_out: int) -> np.ndarray:
    """Waypoints ``plan`` (W, 2) at times ``(1..W) * dt_in`` -> ``(num_out, 2)`` at times
    ``(1..num_out) * dt_out``: linear in time from the origin at t = 0, extrapolated along the
    last segment's velocity beyond ``W * dt_in``."""
    plan = np.asarray(plan, float).reshape(-1, 2)
    pts = np.concatenate([np.zeros((1, 2)), plan], 0)  # (W + 1, 2)
    t_in = np.arange(len(pts)) * dt_in
    t_out = np.arange(1, num_out + 1) * dt_out
    out = np.stack([np.interp(t_out, t_in, pts[:, i]) for i in range(2)], -1)
    beyond = t_out > t_in[-1]
    if beyond.any():
        vel = (pts[-1] - pts[-2]) / dt_in
        out[beyond] = pts[-1] + (t_out[beyond] - t_in[-1])[:, None] * vel
    return out


# --------------------------------------------------------------------------------------------
# The policy


class MaplePolicy:
    """The MAPLE model as a simulator :class:`~maple.eval.sim.Policy` (module docstring).

    ``ego_mode``: the ego planner's mode from the navigation command (``"command"``) or the
    ego mode scorer's argmax (``"scorer"``). After each ``plan`` call, ``last_plan`` (W_m, 2)
    holds the model's own plan in the ego frame and ``last_plan_world`` (W_m + 1, 2) the same
    plan in world coordinates, starting at the ego's position (None before the first call).

    ``imagine``: at each replan also play the scene forward the config's horizon T in latent
    space (greedy; the reactive agents on their planners, the background on the motion head)
    and keep it in ``imagined`` (one :class:`~maple.eval.imagine.Imagined` per replan of the
    current route): the plan followed is the same (frame 0 of that rollout is the horizon-0
    rollout's step).
    """

    def __init__(self, model: MapleModel, sample_config: SampleConfig, *,
                 ego_mode: EgoMode = "command", imagine: bool = False) -> None:
        if ego_mode not in ("command", "scorer"):
            raise ValueError(f"ego_mode must be 'command' or 'scorer', got {ego_mode!r}")
        self.model = model
        self.config = sample_config
        self.ego_mode: EgoMode = ego_mode
        self.last_plan: np.ndarray | None = None
        self.last_plan_world: np.ndarray | None = None
        self._route: tuple[Scene, SceneCache] | None = None
        self.imagine = bool(imagine)
        self.imagined: list[Imagined] = []
        self._step: tuple[int, float] = (0, 0.0)

    @classmethod
    def from_checkpoint(cls, path: str | Path, *, device: str | torch.device = "cpu",
                        ego_mode: EgoMode = "command", trust_config: bool = False,
                        imagine: bool = False) -> MaplePolicy:
        """A policy from a checkpoint (``model.json`` of a run, any stage checkpoint or a run
        folder); ``trust_config``: see :func:`maple.train.trainer.load_model`."""
        from maple.train.runconfig import load_model

        model, cfg = load_model(path, device=device, trust_config=trust_config)
        return cls(model, cfg.sample, ego_mode=ego_mode, imagine=imagine)

    @property
    def model_waypoint_dt(self) -> float:
        """Seconds between the model's waypoints (``waypoint_stride * DT``)."""
        return self.config.waypoint_stride(self.config.stride) * DT

    # ---- Policy protocol -------------------------------------------------------------------
    def reset(self, scene: Scene) -> None:
        """A new route on ``scene``: builds its map index and static raster (once per route;
        every replan's input scene shares them, :meth:`route_cache`)."""
        self.last_plan = None
        self.last_plan_world = None
        self._route = None
        self.imagined = []
        self.route_cache(scene)

    def route_cache(self, scene: Scene) -> SceneCache:
        """The :class:`~maple.data.samples.SceneCache` of the route ``scene`` under the
        policy's sample config, built at the first call for that scene (by identity) and kept
        until another scene is asked for. Only the map, the traffic-light placement and the
        route are read from it: the logged future never reaches an input sample, whose light
        states come from its own (cut, padded) scene (:meth:`SceneCache.for_scene`)."""
        if self._route is None or self._route[0] is not scene:
            self._route = (scene, SceneCache.build(scene, self.config))
        return self._route[1]

    def plan(self, obs: Observation) -> np.ndarray:
        """``(obs.num_waypoints, 2)`` ego-frame waypoints ``obs.waypoint_dt`` apart."""
        self._step = (int(obs.step), float(obs.time))
        own = self.plan_scene(obs.to_scene(), route=obs.scene, imagine=self.imagine)
        pose = obs.ego_pose
        self.last_plan = own
        self.last_plan_world = np.concatenate([pose[None, :2], from_frame(own, pose)], 0)
        return resample_plan(own, self.model_waypoint_dt, obs.waypoint_dt, obs.num_waypoints)

    # ---- open loop -------------------------------------------------------------------------
    def open_loop_plan(self, scene: Scene, t: int) -> np.ndarray:
        """The ego plan (W_m, 2) at step ``t`` of a logged scene, in the ego frame at ``t`` at
        the model's spacing (``model_waypoint_dt``); built from steps ``0..t`` only."""
        return self.plan_scene(scene_until(scene, t), route=scene)

    def sample_at_end(self, known: Scene, route: Scene | None = None) -> Sample:
        """The model's input sample at the last step of ``known`` (padded, future masked).

        ``route``: the scene ``known`` was cut from (same map and route); its map index and
        static raster are reused (:meth:`route_cache`) instead of being built for the padded
        scene. The sample is the same either way."""
        padded, t, front = input_scene(known, self.config)
        cache = None if route is None else self.route_cache(route).for_scene(padded)
        sample = mask_future(make_sample(padded, t, self.config, cache=cache))
        sample.t = t - front
        sample.history_steps = sample.history_steps - front
        sample.rollout_steps = sample.rollout_steps - front
        return sample

    def plan_scene(self, known: Scene, route: Scene | None = None, imagine: bool = False
                   ) -> np.ndarray:
        """The model's ego plan (W_m, 2) at the last step of ``known``, ego frame there
        (``route``: as :meth:`sample_at_end`). ``imagine``: roll out the config's horizon and
        append the rollout to ``imagined`` (at the step of the last :meth:`plan` call)."""
        batch = collate([self.sample_at_end(known, route)])
        device = next(self.model.parameters()).device
        with torch.inference_mode():
            trace = rollout(self.model, batch.to(device),
                            horizon=self.config.horizon if imagine else 0, policy="greedy",
                            ego_mode=self.ego_mode, rewards=False)
            plan = trace.plans[0, 0, 0].float().cpu().numpy()  # (W_m, 2)
            if imagine:
                self.imagined.append(imagined_from_trace(trace, *self._step))
        return plan.astype(np.float64)
