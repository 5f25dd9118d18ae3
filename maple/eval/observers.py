"""Eval observers: how recorders (the Rerun simulator logger in ``workbench/``) watch
``maple eval``.

``maple/`` never imports ``workbench/``: the CLI names an observer by a
``"package.module:Name"`` spec and :func:`load_eval_observer` imports it only then (as
:func:`maple.train.hooks.load_observer` does for training). The CLI calls ``on_route`` once per
route outcome, in route order, then ``on_end`` once; ``on_abort`` (optional) instead of
``on_end`` when the run fails before it.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from maple.errors import MapleInputError
from maple.train.hooks import build_from_spec

SIM_RECORDING = "workbench.rerun.sim_logger:SimRecordingObserver"
"""The observer of ``maple eval --log-rerun`` (a Rerun recording of every closed-loop step)."""


@runtime_checkable
class EvalObserver(Protocol):
    """The eval observer interface (see the module docstring for when each is called)."""

    def on_route(self, outcome: Any) -> None:
        """One :class:`~maple.eval.runner.RouteOutcome` (with its steps when kept)."""
        ...

    def on_end(self) -> None:
        """The run is over: finish the output."""
        ...


def load_eval_observer(spec: str, **kwargs: Any) -> EvalObserver:
    """Import ``"package.module:Name"`` and return ``Name(**kwargs)``; a malformed spec, a
    module that does not import, a missing name or a result without ``on_route`` /
    ``on_end`` raises :class:`MapleInputError`."""
    observer = build_from_spec(spec, SIM_RECORDING, **kwargs)
    if not isinstance(observer, EvalObserver):
        raise MapleInputError("the result lacks on_route / on_end", source="observer",
                              field=spec)
    return observer


__all__ = ["SIM_RECORDING", "EvalObserver", "load_eval_observer"]
