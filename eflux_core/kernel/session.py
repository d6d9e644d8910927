"""One run of EFLUX: its stage selection, its event bus, its observers, and the first and
last events every recording has (run_started, run_finished)."""

from __future__ import annotations

import json
import signal
from collections.abc import Callable, Iterable, Mapping
from types import TracebackType
from typing import TYPE_CHECKING, Any

from eflux_core import __version__
from eflux_core.kernel import interrupts
from eflux_core.kernel.codec import to_data
from eflux_core.kernel.contracts import Selection
from eflux_core.kernel.errors import (
    EfluxError,
    InputError,
    NoPathFound,
    PlanningFailed,
    StageMissing,
)
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.records import RunFinished, RunOutcome, RunStarted, StageChoice
from eflux_core.kernel.registry import Registry

if TYPE_CHECKING:
    from eflux_core.model.problem import Problem


def settings_data(stages: Selection) -> dict[str, dict[str, Any]]:
    """The resolved settings of a selection as JSON data, id by id."""
    return {id: to_data(settings) for id, settings in sorted(stages.settings.items())}


def run_metadata(problem: Problem, stages: Selection, command: str,
                 run_id: str) -> dict[str, str]:
    return {
        "run_id": run_id,
        "command": command,
        "eflux_version": __version__,
        "scenario": problem.name,
        "scenario_text": problem.source,
        "params": json.dumps(to_data(problem.params)),
        "settings": json.dumps(settings_data(stages)),
        "plugins": json.dumps({s: {"id": i.id, "plugin": i.plugin, "version": i.version}
                               for s, i in stages.items() if i is not None}),
    }


def outcome_of(exc: BaseException | None) -> tuple[RunOutcome, int]:
    if exc is None:
        return "admissible", 0
    if isinstance(exc, interrupts.Interrupted):
        return "interrupted", exc.exit_code
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted", 130
    if interrupts.requested() is not None and not isinstance(exc, EfluxError):
        # a signal raised inside a C extension surfaces as its SystemError (say): the stop
        return "interrupted", interrupts.exit_code()
    if isinstance(exc, InputError):
        return "input_error", exc.exit_code
    if isinstance(exc, NoPathFound):
        return "no_path", exc.exit_code
    if isinstance(exc, StageMissing):
        return "stage_missing", exc.exit_code
    if isinstance(exc, PlanningFailed):
        return ("stage_failed" if exc.stage else "no_admissible_plan"), exc.exit_code
    if isinstance(exc, EfluxError):
        return "internal_error", exc.exit_code
    return "internal_error", 1


def outcome_message(exc: BaseException | None) -> str:
    if exc is None:
        return ""
    if isinstance(exc, interrupts.Interrupted):
        return f"interrupted by {exc.name}"
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted by SIGINT"
    if interrupts.requested() is not None and not isinstance(exc, EfluxError):
        return f"interrupted by {signal.Signals(interrupts.requested() or 2).name}"
    return getattr(exc, "message", None) or f"{type(exc).__name__}: {exc}"


class Run:
    """A run's lifecycle. Use as a context manager: observers are registered and
    run_started emitted on entry; run_finished is emitted and observers closed on exit,
    also when the run fails, so a recording always says how its run ended."""

    def __init__(self, registry: Registry, problem: Problem, *, command: str,
                 stages: Selection, observers: Iterable[Any] = (),
                 run_id: str | None = None) -> None:
        self.registry = registry
        self.problem = problem
        self.command = command
        self.stages = stages
        self.bus = EventBus(registry.notify, run_id)
        self.observers = list(observers)
        self.finished = False

    @property
    def run_id(self) -> str:
        return self.bus.run_id

    def __enter__(self) -> Run:
        for observer in self.observers:
            self.registry.add_observer(observer)
        try:
            self.bus.emit("run_started", RunStarted(
                command=self.command, scenario=self.problem.name,
                scenario_text=self.problem.source, params=self.problem.params,
                stages=[StageChoice(s, i.id, i.plugin, i.version)
                        for s, i in self.stages.items() if i is not None],
                eflux_version=__version__, settings=settings_data(self.stages)))
        except BaseException:
            self._close_observers()
            raise
        # the recording is open and says the run started: a signal held while the command
        # started is raised now, and the exit records the run as interrupted
        try:
            interrupts.release()
        except BaseException as exc:
            self.__exit__(type(exc), exc, exc.__traceback__)
            raise
        return self

    def finish(self, outcome: RunOutcome, exit_code: int, message: str = "", *,
               stage_times: Mapping[str, float] | None = None,
               metrics: Mapping[str, float] | None = None) -> None:
        if self.finished:
            return
        self.finished = True
        self.bus.emit("run_finished", RunFinished(
            outcome=outcome, exit_code=exit_code, message=message,
            stage_times={k: float(v) for k, v in (stage_times or {}).items()},
            metrics={k: float(v) for k, v in (metrics or {}).items()}))

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        with interrupts.deferred():  # a second signal must not leave the recording open
            try:
                if not self.finished:
                    outcome, code = outcome_of(exc)
                    self.finish(outcome, code, outcome_message(exc))
            finally:
                self._close_observers()

    def _close_observers(self) -> None:
        for observer in self.observers:
            self.registry.remove_observer(observer)
            close: Callable[[], None] | None = getattr(observer, "close", None)
            if close is not None:
                close()
