"""Re-running a recorded run from one of its stages (`eflux replay RUN.mcap --from STAGE`).

Everything upstream of the chosen stage is taken from the recording (γ, B, C, A as
recorded, emitted again in the new run under the plugins that produced them); the stage
and everything after it run with the current code and the chosen plugins. Stages the
recorded run answered with a language model default to `recorded`, so a replay asks no
model unless told to (`--use waypoints=anthropic`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from eflux_core.kernel.contracts import REASONING_STAGES
from eflux_core.kernel.errors import InputError

if TYPE_CHECKING:  # the command line imports this module for --help: keep it light
    from eflux_core.inputs.settings import SettingsLayer
    from eflux_core.kernel.events import Event
    from eflux_core.kernel.records import ReplaySource
    from eflux_core.kernel.registry import Registry
    from eflux_core.model.problem import Problem
    from eflux_recordings.reader import Recording
    from eflux_runtime.inprocess.runs import PlanRun

#: --from STAGE -> the recorded event kinds reused
REUSED_KINDS: dict[str, tuple[str, ...]] = {
    "analysis": ("path",),
    "scene": ("path", "regions"),
    "strategy": ("path", "regions", "scene"),
    "waypoints": ("path", "regions", "scene", "strategy"),
    "validation": ("path", "regions", "scene", "strategy"),
}
FROM_STAGES: tuple[str, ...] = tuple(REUSED_KINDS)


def recorded_choices(recording) -> dict[str, str]:
    """stage -> id as the recorded run chose them."""
    started = run_started(recording)
    return {choice.stage: choice.id for choice in started.payload.stages}


def run_started(recording) -> Event:
    event = next((e for e in recording.events if e.kind == "run_started"), None)
    if event is None:
        raise InputError(f"{recording.path} has no run_started event, so the run it holds "
                         f"cannot be replayed (was it written by eflux?).")
    return event


def replay_choices(recording, from_stage: str, uses: Mapping[str, str]) -> dict[str, str]:
    """The stage choices of a replay: the recorded ones, `recorded` for reasoning stages a
    model answered (and for Stage III when re-running only validation onward, so the
    recorded candidates are validated again), then the command line's."""
    choices = recorded_choices(recording)
    asked = {e.payload.stage for e in recording.of_kind("llm_exchange")}
    for stage in REASONING_STAGES:
        if stage in asked:
            choices[stage] = "recorded"
    if from_stage == "validation":
        choices["waypoints"] = "recorded"
    choices.update(uses)
    return choices


def given_events(recording, from_stage: str) -> dict[str, Event]:
    """The recorded events the replay reuses, from the recording's first planning round."""
    if from_stage not in REUSED_KINDS:
        raise InputError(f"--from {from_stage!r}: a replay starts from one of "
                         f"{', '.join(FROM_STAGES)}.")
    given: dict[str, Event] = {}
    for kind in REUSED_KINDS[from_stage]:
        event = next((e for e in recording.events if e.kind == kind), None)
        if event is None:
            ended = recording.last("run_finished")
            how = f" (the run ended: {ended.payload.summary()})" if ended else ""
            raise InputError(
                f"{recording.path} holds no recorded {kind} event{how}, so a replay cannot start "
                f"from {from_stage}; start from an earlier stage (--from "
                f"{_earliest_with(recording) or 'analysis'}) or plan anew.")
        given[kind] = event
    return given


def _earliest_with(recording) -> str | None:
    for stage in reversed(FROM_STAGES):
        if all(recording.last(k) is not None for k in REUSED_KINDS[stage]):
            return stage
    return None


def replay_source(recording, from_stage: str, given: Mapping[str, Event],
                  choices: Mapping[str, str]) -> ReplaySource:
    from eflux_core.kernel.records import ReplaySource, ReusedEvent

    recorded = recorded_choices(recording)
    changed = {s: i for s, i in choices.items() if recorded.get(s) != i}
    last = recording.events[-1] if recording.events else None
    return ReplaySource(parent=str(recording.path), parent_run_id=last.run_id if last else "",
                        parent_head=last.digest if last else "", from_stage=from_stage,
                        reused=[ReusedEvent(e.seq, e.kind, e.digest) for e in given.values()],
                        changed=changed)


def replay(registry: Registry, recording: Recording, from_stage: str, *,
           uses: Mapping[str, str] | None = None, options: Iterable[SettingsLayer] = (),
           adjust: Callable[[Problem], Problem] | None = None, observers: Iterable[Any] = (),
           record: str | Path | None = None, on_progress: Callable[[str, str], None] | None = None
           ) -> PlanRun:
    """Plan again from `from_stage`, reusing the recording upstream: the recorded problem
    (Θ and settings as the recorded run resolved them, then `adjust`), the recorded
    choices with `recorded` for what a model answered, then `uses` and `options`."""
    from eflux_core.inputs.settings import SettingsLayer as Layer
    from eflux_core.inputs.settings import scenario_layer
    from eflux_runtime.inprocess.runs import plan_problem
    from eflux_runtime.offline.audit import recorded_problem
    from eflux_runtime.selection import select_with

    problem = recorded_problem(run_started(recording).payload)
    problem = adjust(problem) if adjust is not None else problem
    given = given_events(recording, from_stage)
    choices = replay_choices(recording, from_stage, uses or {})
    replayed = Layer("the replayed recording", {"recorded": {"recording": str(recording.path)}})
    stages = select_with(registry, choices, [scenario_layer(problem), replayed, *options])
    source = replay_source(recording, from_stage, given, choices)
    metadata = {"parent_recording": source.parent, "parent_run_id": source.parent_run_id,
                "parent_head": source.parent_head, "from_stage": source.from_stage,
                "reused": json.dumps([e.seq for e in source.reused])}
    return plan_problem(registry, problem, stages, command="replay", observers=observers,
                        record=record, metadata=metadata, on_progress=on_progress,
                        replay=(source, given))
