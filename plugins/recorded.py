"""Stage plugins `recorded`: Stages I-III answered from a recording's LLM exchanges.

An LLM run recorded to MCAP can be planned again offline and deterministically, for
instance after a change to the validator or the refiner: Stage I takes each region's
RegionContext, Stage II the strategy, and Stage III attempt k the candidate that the
recorded run's stage took from its final reply of attempt k (`LlmExchange.final`). The
recording is the plugin's setting `recording` (`eflux plan --replay RUN.mcap` sets it); it
is read once per run, when the stages are configured, before anything runs or is
recorded. A replay that needs an answer the recording does not hold (an attempt the
recorded run never made, a region it never saw) fails cleanly; nothing is asked of any
model. A recorded run that an LLM served only in part (its requests failed in Stage III,
say) is replayed as far as it got, and the error says how to go on from there
(`eflux replay RUN.mcap --from STAGE --llm anthropic`).

Each replayed stage emits the recorded exchanges it answers from again, so the new
recording holds the same exchanges as the old one. Stage III also replays a run that used
no LLM: attempt k then takes the recorded candidate Π_k (`eflux replay --from validation`
re-validates and refines the recorded candidates with the current code).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import attrs
from attrs import frozen

from eflux_core.kernel.codec import describe_error, from_data
from eflux_core.kernel.contracts import (
    Registration,
    SceneRequest,
    StageContext,
    StrategyRequest,
    WaypointRequest,
)
from eflux_core.kernel.errors import InputError, PlanningFailed, RecordingError
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.params import param
from eflux_core.model.plan import WaypointPlan
from eflux_core.model.scene import RegionContext, SceneContext
from eflux_core.model.strategy import AdaptationStrategy
from eflux_plugins.reasoning import no_region_strategy, scene_overview
from eflux_recordings.reader import Recording, read
from eflux_recordings.rounds import planning_rounds

PLUGIN_ID = "recorded"


@frozen
class RecordedSettings:
    """The recording the `recorded` stages answer from."""

    recording: str = param("", "the recording (.mcap) of the run whose answers are replayed; "
                               "`eflux plan --replay RUN.mcap` sets it")


@frozen
class Replayed:
    """One stage answered from a recording: `answer(recording, request, ctx)`, with the
    recording of the run's settings (read by `configure`, checked by `preflight`)."""

    stage: str
    answer: Callable[[Recording, Any, StageContext], Any]
    may_be_silent: bool
    recording: Recording | None = None

    def configure(self, settings: RecordedSettings | None) -> Replayed:
        path = settings.recording if settings is not None else ""
        if not path:
            return self  # preflight says how to give one
        try:
            return attrs.evolve(self, recording=read(path))
        except RecordingError as exc:
            raise InputError(f"the `recorded` stage plugins cannot replay {path}: "
                             f"{exc.message}") from exc

    def preflight(self, problem: Any, settings: Any) -> None:
        recording = self.loaded()
        if final_exchanges(recording, self.stage):
            return
        if self.stage == "waypoints" and recorded_candidates(recording):
            return
        regions = _recorded_regions(recording)
        if self.may_be_silent and regions == 0:
            return  # no narrow regions: the stage answered without asking anything
        failed = failed_request(recording, self.stage)
        if failed is not None:
            raise InputError(
                f"{recording.path} holds no recorded LLM answer for the {self.stage} stage: "
                f"{resume_hint(recording, self.stage, failed)}; or replay the stages it "
                f"answered and ask anew for this one (--use {self.stage}=anthropic).")
        raise InputError(
            f"{recording.path} holds no recorded LLM answers for the {self.stage} stage, so "
            f"`recorded` cannot replay it: that run did not use an LLM there. Replay only the "
            f"stages it did (--use {self.stage}=geometric for this one), or record a run with "
            f"--llm anthropic.")

    def loaded(self) -> Recording:
        if self.recording is None:
            raise InputError("the `recorded` stage plugins replay a recorded LLM run: give it "
                             "with --replay RUN.mcap (a recording of `eflux plan --llm "
                             "anthropic`), or the setting recorded.recording.")
        return self.recording

    def __call__(self, request: Any, ctx: StageContext) -> Any:
        return self.answer(self.loaded(), request, ctx)


@hookimpl
def eflux_plugin_settings() -> dict[str, type]:
    return {PLUGIN_ID: RecordedSettings}


@hookimpl
def eflux_register_scene_interpreters() -> list[Registration]:
    return [Registration(PLUGIN_ID, Replayed("scene", replay_scene, may_be_silent=True),
                         "Stage I answers replayed from a recording (--replay)")]


@hookimpl
def eflux_register_adaptation_strategies() -> list[Registration]:
    return [Registration(PLUGIN_ID, Replayed("strategy", replay_strategy, may_be_silent=True),
                         "Stage II answer replayed from a recording (--replay)")]


@hookimpl
def eflux_register_waypoint_generators() -> list[Registration]:
    return [Registration(PLUGIN_ID, Replayed("waypoints", replay_waypoints, may_be_silent=False),
                         "Stage III answers replayed from a recording, attempt by attempt "
                         "(--replay)")]


# ---- the recording -------------------------------------------------------------------------


def final_exchanges(recording: Recording, stage: str) -> list:
    return [e.payload for e in recording.of_kind("llm_exchange")
            if e.payload.stage == stage and e.payload.final]


def exchanges_of(recording: Recording, stage: str, attempt: int | None = None) -> list:
    return [e.payload for e in recording.of_kind("llm_exchange")
            if e.payload.stage == stage and (attempt is None or e.payload.attempt == attempt)]


def _emit_exchanges(ctx: StageContext, exchanges) -> None:
    for exchange in exchanges:
        ctx.emit("llm_exchange", exchange)


def recorded_candidates(recording: Recording) -> dict[int, Any]:
    """Attempt k -> the recorded candidate of attempt k of the first planning round."""
    rounds = planning_rounds(recording.events)
    attempts = rounds[0].attempts if rounds else []
    return {k: attempt.candidate.payload for k, attempt in enumerate(attempts, start=1)}


def _recorded_regions(recording: Recording) -> int | None:
    event = recording.last("regions")
    return None if event is None else len(event.payload.regions)


def failed_request(recording: Recording, stage: str, attempt: int | None = None):
    """The recorded exchange of `stage` (and `attempt`) that got no answer, if any."""
    return next((x for x in exchanges_of(recording, stage, attempt) if x.error), None)


def resume_hint(recording: Recording, stage: str, failed) -> str:
    return (f"the recorded run's request there got no answer ({failed.error}). Go on from the "
            f"recording, asking the model again from that stage: `eflux replay "
            f"{recording.path} --from {stage} --llm anthropic`")


def _unreadable(recording, what: str, exc: Exception) -> PlanningFailed:
    return PlanningFailed(f"{recording.path}: the recorded {what} cannot be read back: "
                          f"{describe_error(exc)}. It was written by another version of eflux; "
                          f"re-record the run.")


# ---- the stages -----------------------------------------------------------------------------


def replay_scene(recording: Recording, request: SceneRequest, ctx: StageContext) -> SceneContext:
    answers: dict[str, Any] = {}
    for exchange in final_exchanges(recording, "scene"):
        answers[exchange.parsed.get("region_id")] = exchange.parsed
    contexts = []
    for region in request.records.regions:
        if region.id not in answers:
            failed = failed_request(recording, "scene")
            if failed is not None:
                raise PlanningFailed(f"the replay of {recording.path} has no recorded Stage I "
                                     f"answer for {region.id}: "
                                     f"{resume_hint(recording, 'scene', failed)}.")
            known = ", ".join(sorted(k for k in answers if k)) or "none"
            raise PlanningFailed(
                f"the replay of {recording.path} has no recorded Stage I answer for {region.id} "
                f"(it has answers for: {known}); the scenario's narrow regions differ from the "
                f"recorded run's. Replay with the scenario it was recorded with, or plan anew.")
        try:
            contexts.append(from_data(RegionContext, answers[region.id]))
        except Exception as exc:
            raise _unreadable(recording, f"Stage I answer for {region.id}", exc) from None
    _emit_exchanges(ctx, exchanges_of(recording, "scene"))
    ctx.progress(f"replayed {len(contexts)} region context(s) from {recording.path}")
    return SceneContext(regions=contexts, overview=scene_overview(request.path, contexts))


def replay_strategy(recording: Recording, request: StrategyRequest,
                    ctx: StageContext) -> AdaptationStrategy:
    answers = final_exchanges(recording, "strategy")
    if not answers:
        if not request.records.regions:
            return no_region_strategy()  # the recorded run asked nothing either
        raise PlanningFailed(f"the replay of {recording.path} has no recorded Stage II answer.")
    try:
        strategy = from_data(AdaptationStrategy, answers[-1].parsed)
    except Exception as exc:
        raise _unreadable(recording, "Stage II answer", exc) from None
    _emit_exchanges(ctx, exchanges_of(recording, "strategy"))
    ctx.progress(f"replayed the strategy from {recording.path}")
    return strategy


def replay_waypoints(recording: Recording, request: WaypointRequest,
                     ctx: StageContext) -> WaypointPlan:
    answers = {e.attempt: e.parsed for e in final_exchanges(recording, "waypoints")}
    if not answers:
        return _replay_candidate(recording, request, ctx)
    if request.attempt not in answers:
        failed = failed_request(recording, "waypoints", request.attempt)
        if failed is not None:
            raise PlanningFailed(f"the replay of {recording.path} has no recorded Stage III "
                                 f"answer for attempt {request.attempt}: "
                                 f"{resume_hint(recording, 'waypoints', failed)}.")
        made = sorted(answers)
        span = f"attempts {made[0]} to {made[-1]}" if len(made) > 1 else f"attempt {made[0]}"
        raise PlanningFailed(
            f"the replay of {recording.path} ran out of recorded Stage III answers: attempt "
            f"{request.attempt} is needed, but the recorded run made only {span}. The candidates "
            f"fare differently now (a changed validator or refiner, or other parameters); "
            f"plan anew with the LLM to go further.")
    try:
        plan = from_data(WaypointPlan, answers[request.attempt])
    except Exception as exc:
        raise _unreadable(recording, f"Stage III answer of attempt {request.attempt}", exc) from None
    _emit_exchanges(ctx, exchanges_of(recording, "waypoints", request.attempt))
    ctx.progress(f"replayed attempt {request.attempt} from {recording.path}")
    return plan


def _replay_candidate(recording: Recording, request: WaypointRequest,
                      ctx: StageContext) -> WaypointPlan:
    candidates = recorded_candidates(recording)
    if request.attempt not in candidates:
        raise PlanningFailed(
            f"the replay of {recording.path} ran out of recorded candidates: attempt "
            f"{request.attempt} is needed, but the recorded run made {len(candidates)}. The "
            f"candidates fare differently now (a changed validator or refiner); replay from "
            f"waypoints with a generator (--from waypoints) to go further.")
    ctx.progress(f"replayed the candidate of attempt {request.attempt} from {recording.path}")
    return candidates[request.attempt]
