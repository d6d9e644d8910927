"""The kernel's own event kinds: a run's lifecycle and Algorithm 1's decisions (verdicts,
feedback, refinements, the final plan). Registered by the registry itself, as a plugin
named `eflux-kernel`; the model and the runtimes declare theirs the same way."""

from __future__ import annotations

from eflux_core.kernel.events import EventKind
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.kernel.records import (
    FinalPlan,
    RefinedPlan,
    ReplaySource,
    RunFinished,
    RunStarted,
    StageFailure,
)
from eflux_core.kernel.verdict import Feedback, Verdict

PLUGIN_NAME = "eflux-kernel"


@hookimpl
def eflux_event_kinds() -> list[EventKind]:
    return [
        EventKind("run_started", RunStarted, "run", title="Run started"),
        EventKind("replay_source", ReplaySource, "run", title="Parent recording of a replay"),
        EventKind("verdict", Verdict, "validation", title="Verdict v_k"),
        EventKind("refined", RefinedPlan, "refine", title="Refined candidate"),
        EventKind("feedback", Feedback, "planning", title="Feedback record in H"),
        EventKind("plan", FinalPlan, "planning", title="Final plan"),
        EventKind("stage_failed", StageFailure, "run", title="Stage failure"),
        EventKind("run_finished", RunFinished, "run", title="Run finished"),
    ]
