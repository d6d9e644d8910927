"""Algorithm 1 read back from a recording: its rounds (one per run of the pipeline; a
coordinator records one per replan) and in each the Stage III attempts with their
verdicts and refinements, grouped by the events' `derived_from` links. The audit, the
diff and the `recorded` stage plugins all read attempts through this one grouping."""

from __future__ import annotations

from collections.abc import Iterable

from attrs import define, field

from eflux_core.kernel.events import Event


@define
class Attempt:
    """One Stage III attempt as recorded: the candidate, its verdict, the refinement."""

    candidate: Event
    verdict: Event | None = None
    refined: Event | None = None
    refined_verdict: Event | None = None

    @property
    def kept(self) -> tuple[Event, Event | None]:
        """The (plan, verdict) events Algorithm 1 keeps for this attempt."""
        if self.refined is not None and self.refined.payload.accepted:
            return self.refined, self.refined_verdict
        return self.candidate, self.verdict

    @property
    def kept_plan(self):
        plan_event, _ = self.kept
        return plan_event.payload.plan if plan_event.kind == "refined" else plan_event.payload


@define
class Round:
    """One run of Algorithm 1 inside a recording (a coordinator records one per replan)."""

    path: Event
    attempts: list[Attempt] = field(factory=list)
    final: Event | None = None


def planning_rounds(events: Iterable[Event]) -> list[Round]:
    """Group the planning events into rounds, each starting at a `path` event."""
    rounds: list[Round] = []
    by_candidate: dict[int, Attempt] = {}
    by_refined: dict[int, Attempt] = {}
    for event in events:
        if event.kind == "path":
            rounds.append(Round(event))
        elif not rounds:
            continue
        elif event.kind == "candidate":
            attempt = Attempt(event)
            rounds[-1].attempts.append(attempt)
            by_candidate[event.seq] = attempt
        elif event.kind == "verdict" and event.derived_from:
            parent = event.derived_from[0]
            if parent in by_candidate and by_candidate[parent].verdict is None:
                by_candidate[parent].verdict = event
            elif parent in by_refined:
                by_refined[parent].refined_verdict = event
        elif event.kind == "refined" and event.derived_from and event.derived_from[0] in by_candidate:
            attempt = by_candidate[event.derived_from[0]]
            attempt.refined = event
            by_refined[event.seq] = attempt
        elif event.kind == "plan":
            rounds[-1].final = event
    return rounds
