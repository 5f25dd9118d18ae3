"""Rerun recordings of MAPLE: the entity-path schema, the layouts and the writers.

Modules: :mod:`~workbench.rerun.schema` (application id, colours, entity-path functions),
:mod:`~workbench.rerun.blueprints` (the viewer layouts, one function per view set),
:mod:`~workbench.rerun.rollout_logger` (:class:`RolloutLogger`: rollout traces, maps, losses),
:mod:`~workbench.rerun.observer` (:class:`RerunObserver`, the training observer of ``maple train
--log-rerun``) and :mod:`~workbench.rerun.sim_logger` (:class:`SimLogger`, closed-loop routes,
and the observer of ``maple eval --log-rerun``). :mod:`workbench.recordings` reads them back.
This package imports nothing itself: import the module you need.

The logger owns its :class:`rerun.RecordingStream` (no global recording), writes it to one
``.rrd`` file and flushes after every logged trace, so the file stays readable when the process
is killed. Per-rollout-step data goes out with ``send_columns`` (one call per entity and trace).

Frame: everything is in the **world frame** of each scene (``world = origin + R(yaw) p`` from
the trace's ego frame; headings ``yaw + yaw_ego``). Every scene sits under its own entity
``world/<scene>`` whose static translation places the scenes seen so far side by side (one every
``scene_spacing`` metres along x), so samples of different scenes do not overlap in the view;
the logged coordinates themselves stay the scene's world coordinates.

Timelines: ``rollout_step`` (frame d = 0..T of a rollout; the one the layout opens on) and
``train_step`` on all trace data, plus ``sim_time`` (seconds, ``sim_time + d * dt``) when
``log_trace(..., sim_time=...)`` is given (evaluation runs). Per-rollout rewards are points at
(train_step, rollout_step = T).

Entity paths (``<S>`` the escaped scene id, ``<p>/`` the optional ``prefix`` (e.g. the stage),
``<k>`` the trace key ``<p>/step_<train_step:06d>``, ``<q>`` the GRPO group member 0..G-1):

- ``world``: view coordinates (right-handed, z up), static.
- ``world/<S>``: static translation (scene layout); ``world/<S>/map/{centerlines, boundaries,
  road_edges, crosswalks, stop_lines}``: line strips, static, logged once per scene.
- ``world/<S>/<k>/group_<q>/agents``: Boxes3D per rollout step, coloured by role (ego red,
  reactive blue, background grey), labelled ``<agent id>`` (controlled agents: ``<agent id>
  [<planner>]``); extra components ``slot`` (agent slot per box) and ``trace`` (the trace key).
- ``world/<S>/<k>/group_<q>/plans``: each controlled agent's decoded trajectory (from its
  current position); ``.../background``: the motion mode each
  background agent follows. Both carry ``slot`` and ``trace`` like the boxes.
- ``tables/<k>/planners``: markdown table (TextDocument) with one row per controlled agent and
  its planner in every group member, plus the same as AnyValues ``group``, ``slot``,
  ``agent_id``, ``planner``, ``planner_name`` (logged at rollout_step 0).
- ``plots/ttc/<k>/group_<q>``: TTC of every agent slot (one series per slot, named by agent id;
  clipped to ``ttc_clip`` seconds, which also stands for "none within the horizon"; NaN for
  invalid slots); ``plots/ttc_min/<k>/group_<q>``: minimum over the valid agents.
- ``plots/reward/<term>/<p>group_<q>`` for term in :data:`REWARD_TERMS` (``global``,
  ``vehicle`` (= w_ego r^e + sum_j r^{a_j}), ``diversity``, ``total``, ``advantage`` = total -
  group mean): one point per logged trace (with a ``trace`` component), a learning curve on
  ``train_step``;
  ``plots/reward/vehicle_agent/<p>group_<q>``: each controlled slot's vehicle reward.
- ``plots/reward_step/<k>/<term>/group_<q>`` for term in :data:`STEP_TERMS`: per controlled
  agent and step d = 1..T (NaN where the agent is invalid).
- ``events/collisions``: TextLog (WARN) per colliding agent and frame, with ``group``, ``slot``
  and ``trace`` components.
- ``traces/<k>``: AnyValues describing the trace (scene, group size, agent ids, roles, ...),
  what :mod:`workbench.recordings` reads first.
- ``losses/<name>``, ``metrics/<name>``: Scalars on ``train_step``.

Closed-loop simulator runs go through :class:`SimLogger` (same stream handling, maps, layout
and colours) on the ``sim_time`` and ``route`` timelines; its docstring lists its entities.
"""
