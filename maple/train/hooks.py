"""Observers: how loggers (the Rerun logger in ``workbench/``, eval collectors) watch training.

``maple/`` never imports ``workbench/``; the CLI names an observer by a ``"package.module:Name"``
spec and :func:`load_observer` imports it only then. The training loop calls, on every rank:
``on_start`` once, ``on_trace`` for every rollout trace a step returns, and ``on_end`` once (also
after an error); ``on_metrics`` on the main rank only, with the rank-averaged metrics of every
log step. An observer's exception is logged and training goes on (unless ``strict``).
"""

from __future__ import annotations

import importlib
import logging
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from maple.errors import MapleInputError

logger = logging.getLogger(__name__)

_SPEC = re.compile(r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*$")


@dataclass(frozen=True)
class RunInfo:
    """What a run is, given to :meth:`TrainObserver.on_start`."""

    stage: str
    """Training stage (``pretrain``, ``sft``, ``rl``, or a test's own name)."""
    run_id: str
    """Identifier shared by all ranks of the run (e.g. the Rerun recording id). A resumed run's
    ends in ``.from_step_<start_step>``: the steps it runs may overlap those a crashed run
    recorded under the plain id (everything after that run's last checkpoint), so its
    recording is a separate one whose name says the step it starts at."""
    out_dir: Path
    """The run's output folder (checkpoints, metrics)."""
    rank: int = 0
    """This process's rank."""
    world_size: int = 1
    """Number of processes."""
    start_step: int = 0
    """First step this process runs (non-zero when resumed)."""
    total_steps: int = 0
    """The step count the stage trains to."""
    config: dict[str, Any] = field(default_factory=dict)
    """The run's configuration as a plain dict."""


@dataclass(frozen=True)
class TraceInfo:
    """Where a rollout trace comes from, given to :meth:`TrainObserver.on_trace`."""

    stage: str
    """Training stage."""
    step: int
    """Training step (0-based) that produced the trace."""
    batch_index: int = 0
    """Index of the rollout within the step (a step may roll out several batches)."""
    sample_indices: tuple[int, ...] = ()
    """Dataset indices of the batch's samples, in batch order."""
    rank: int = 0
    """Rank that produced the trace."""


@runtime_checkable
class TrainObserver(Protocol):
    """The observer interface (see the module docstring for when each method is called)."""

    def on_start(self, info: RunInfo) -> None: ...

    def on_trace(self, trace: object, info: TraceInfo) -> None: ...

    def on_metrics(self, step: int, stage: str, metrics: dict[str, float]) -> None: ...

    def on_end(self) -> None: ...


class BaseObserver:
    """An observer that does nothing: subclass it and override what you need."""

    def on_start(self, info: RunInfo) -> None:
        pass

    def on_trace(self, trace: object, info: TraceInfo) -> None:
        pass

    def on_metrics(self, step: int, stage: str, metrics: dict[str, float]) -> None:
        pass

    def on_end(self) -> None:
        pass


class ObserverList(BaseObserver):
    """Fans every call out to ``observers`` in order.

    An observer that raises is reported through :mod:`logging` (with the traceback the first
    time, one line after that) and the others still run; with ``strict=True`` the error
    propagates instead. ``failures`` counts the errors per observer position.
    """

    def __init__(self, observers: Iterable[TrainObserver] = (), strict: bool = False):
        self.observers: list[TrainObserver] = list(observers)
        self.strict = strict
        self.failures: list[int] = [0] * len(self.observers)

    def append(self, observer: TrainObserver) -> None:
        self.observers.append(observer)
        self.failures.append(0)

    def __len__(self) -> int:
        return len(self.observers)

    def __iter__(self) -> Iterator[TrainObserver]:
        return iter(self.observers)

    def _call(self, method: str, *args: Any) -> None:
        for i, obs in enumerate(self.observers):
            try:
                getattr(obs, method)(*args)
            except Exception:
                if self.strict:
                    raise
                self.failures[i] += 1
                name = type(obs).__name__
                if self.failures[i] == 1:
                    logger.exception("observer %s failed in %s; training goes on", name, method)
                else:
                    logger.warning(
                        "observer %s failed in %s again (%d failures)",
                        name,
                        method,
                        self.failures[i],
                    )

    def on_start(self, info: RunInfo) -> None:
        self._call("on_start", info)

    def on_trace(self, trace: object, info: TraceInfo) -> None:
        self._call("on_trace", trace, info)

    def on_metrics(self, step: int, stage: str, metrics: dict[str, float]) -> None:
        self._call("on_metrics", step, stage, metrics)

    def on_end(self) -> None:
        self._call("on_end")


def load_observer(spec: str, **kwargs: Any) -> TrainObserver:
    """Import ``"package.module:Name"`` and return ``Name(**kwargs)`` (a class or a factory).

    A malformed spec, a module that does not import, a missing name or a result that is not an
    observer raises :class:`MapleInputError`.
    """
    observer = build_from_spec(spec, "workbench.rerun.observer:RerunObserver", **kwargs)
    if not isinstance(observer, TrainObserver):
        raise MapleInputError(
            "the result lacks on_start / on_trace / on_metrics / on_end",
            source="observer",
            field=spec,
        )
    return observer


def build_from_spec(spec: str, example: str, **kwargs: Any) -> Any:
    """Import ``"package.module:Name"`` and return ``Name(**kwargs)`` (a class or a factory);
    the observer loaders check what they get (``example``: a valid spec, for the error).

    A malformed spec, a module that does not import, a missing name or a failed call raises
    :class:`MapleInputError`.
    """
    if not isinstance(spec, str) or not _SPEC.match(spec):
        raise MapleInputError(
            f"expected 'package.module:Name' (e.g. {example!r})",
            source="observer",
            field=str(spec),
        )
    module_name, attr_path = spec.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise MapleInputError(
            f"cannot import module {module_name!r} ({e})", source="observer", field=spec
        ) from None
    target: Any = module
    for part in attr_path.split("."):
        if not hasattr(target, part):
            raise MapleInputError(
                f"module {module_name!r} has no {attr_path!r}", source="observer", field=spec
            )
        target = getattr(target, part)
    if not callable(target):
        raise MapleInputError(
            f"{attr_path!r} is not a class or factory", source="observer", field=spec
        )
    try:
        return target(**kwargs)
    except TypeError as e:
        raise MapleInputError(
            f"cannot create the observer ({e})", source="observer", field=spec
        ) from None


def wants_trace(step: int, every: int) -> bool:
    """Whether ``step`` is one whose rollout traces go to observers (``every <= 0``: never)."""
    return every > 0 and step % every == 0
