"""Eval observers (maple.eval.observers): ``maple eval --log-rerun`` records through the
observer named by a spec string, so that maple/ never imports workbench/."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from maple.errors import MapleInputError
from maple.eval.observers import SIM_RECORDING, EvalObserver, load_eval_observer
from maple.eval.sim import ConstantVelocityPolicy, run_route
from maple.scene.generator import generate_scene


def _outcome(scene, route_id: str):
    steps: list[dict] = []
    result = run_route(scene, ConstantVelocityPolicy(), on_step=lambda k, s: steps.append(s))
    return SimpleNamespace(scene=scene, record=SimpleNamespace(route_id=route_id), steps=steps,
                           result=result)


def test_the_sim_recording_observer_writes_the_file_at_the_end(tmp_path):
    from workbench.recordings import read_sim_recording

    scene = generate_scene("HighwayCutIn", 0)
    path = tmp_path / "out" / "eval.rrd"
    obs = load_eval_observer(SIM_RECORDING, path=str(path))
    assert isinstance(obs, EvalObserver)
    outcomes = [_outcome(scene, "r0"), _outcome(scene, "r1")]
    for o in outcomes:
        obs.on_route(o)
    assert not path.exists()  # a temporary file until the end
    obs.on_end()
    assert [p.name for p in path.parent.iterdir()] == ["eval.rrd"]
    routes = read_sim_recording(path)
    assert [r.route_id for r in routes] == ["r0", "r1"] and [r.index for r in routes] == [0, 1]
    assert routes[0].num_steps == len(outcomes[0].steps)


def test_an_aborted_recording_leaves_nothing(tmp_path):
    scene = generate_scene("HighwayCutIn", 0)
    path = tmp_path / "eval.rrd"
    obs = load_eval_observer(SIM_RECORDING, path=str(path))
    obs.on_route(_outcome(scene, "r0"))
    obs.on_abort()
    assert list(tmp_path.iterdir()) == []


def test_cli_eval_log_goes_through_the_spec(tmp_path, monkeypatch):
    from maple import cli_eval
    from maple.eval import observers

    seen = []

    class Spy:
        def __init__(self, path):
            seen.append(("init", path))

        def on_route(self, outcome):
            seen.append(("route", outcome))

        def on_end(self):
            seen.append(("end",))

    import sys
    mod = SimpleNamespace(Spy=Spy)
    monkeypatch.setitem(sys.modules, "spy_observers", mod)
    monkeypatch.setattr(observers, "SIM_RECORDING", "spy_observers:Spy")
    cli_eval._log(tmp_path / "eval.rrd", ["a", "b"])
    assert seen == [("init", str(tmp_path / "eval.rrd")), ("route", "a"), ("route", "b"),
                    ("end",)]


@pytest.mark.parametrize("spec,what", [("nope", "package.module:Name"),
                                       ("no_such_module_x:Obs", "cannot import"),
                                       ("maple.eval.observers:Nothing", "has no"),
                                       ("builtins:dict", "on_route")])
def test_bad_specs(spec, what):
    with pytest.raises(MapleInputError, match=what):
        load_eval_observer(spec, path="x")
