"""A resumed run's observers are told where its steps begin (issue 13, item 8): with
``--log-rerun`` the resumed stage records to ``<run_id>.from_step_<n>.rrd``, not to a second
file indistinguishable from the first, whose steps overlap it."""

from __future__ import annotations

from maple.train.hooks import BaseObserver, ObserverList
from maple.train.loop import LoopConfig, run_loop

from .helpers import cycling_batches, mse_step, regression_data, tiny_mlp

CFG = LoopConfig(steps=6, lr=3e-2, warmup_steps=2, log_every=1, ckpt_every=2, keep_last=0,
                 progress=False)


class Starts(BaseObserver):
    def __init__(self):
        self.infos = []

    def on_start(self, info):
        self.infos.append(info)


def _run(folder, steps, observer, resume):
    from dataclasses import replace

    x, y = regression_data()
    run_loop(replace(CFG, steps=steps), tiny_mlp(), mse_step, cycling_batches(x, y, 16),
             out_dir=folder, stage="sft", resume=resume, observers=ObserverList([observer]),
             meta={"run_id": "t-sft"})


def test_a_resumed_run_id_names_its_first_step(tmp_path):
    obs = Starts()
    _run(tmp_path, 4, obs, False)
    _run(tmp_path, 6, obs, True)
    assert [(i.run_id, i.start_step) for i in obs.infos] == [("t-sft", 0),
                                                             ("t-sft.from_step_4", 4)]


def test_the_rerun_recording_of_a_resumed_run_says_where_it_starts(tmp_path):
    from workbench.rerun.observer import RerunObserver

    rec = tmp_path / "rec"
    _run(tmp_path / "run", 4, RerunObserver(out_dir=rec), False)
    _run(tmp_path / "run", 6, RerunObserver(out_dir=rec), True)
    assert sorted(p.name for p in rec.glob("*.rrd")) == ["t-sft.from_step_4.rrd", "t-sft.rrd"]
