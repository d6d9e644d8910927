"""Offline audit of a recorded run: is the event chain intact, does the final plan follow
from the recorded verdicts as Algorithm 1 says, and does the current validator agree
with every recorded verdict?

Nothing here needs the machine or the network the run had: the recording holds the
scenario text, Θ, γ and every candidate. Findings are values; `eflux audit` prints them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

from attrs import evolve, field, frozen

from eflux_core.kernel.codec import to_data
from eflux_core.kernel.events import Event, envelope_digest
from eflux_recordings.rounds import Attempt, Round, planning_rounds

FindingKind = Literal[
    "unhashed",      # the recording predates the hash chain
    "foreign",       # an event of another run
    "duplicate",     # two events with one seq
    "missing",       # a seq that is not there
    "edited",        # the stored payload no longer has its recorded hash
    "envelope",      # an envelope field changed after recording
    "broken_link",   # prev_hash or parent_hashes do not match the events they name
    "reordered",     # events stored out of their order
    "truncated",     # the writer did not finish (a crash), not tampering
    "undecodable",   # messages that could not be read as events
    "algorithm",     # the final plan is not what Algorithm 1 returns from the verdicts
    "revalidation",  # the current validator disagrees with a recorded verdict
    "parent",        # a replay's parent recording no longer holds what the replay reused
]

#: findings that mean the recording was changed after it was written
TAMPER_KINDS: tuple[str, ...] = ("foreign", "duplicate", "missing", "edited", "envelope",
                                 "broken_link", "reordered")


@frozen
class Finding:
    kind: FindingKind
    seq: int | None = field(metadata={"doc": "the event concerned, if one"})
    event: str = field(metadata={"doc": "its kind"})
    message: str

    def line(self) -> str:
        where = f"event {self.seq} ({self.event})" if self.seq is not None else "recording"
        return f"{self.kind}: {where}: {self.message}"


@frozen
class AuditReport:
    """The audit of one recording."""

    path: str
    run_id: str
    scenario: str
    command: str
    events: int
    complete: bool
    head: str = field(metadata={"doc": "digest of the last event read"})
    plans_checked: int
    rounds: int = field(metadata={"doc": "planning rounds (Algorithm 1 runs) found"})
    findings: tuple[Finding, ...] = field(converter=tuple)
    notes: tuple[str, ...] = field(default=(), converter=tuple)

    @property
    def status(self) -> Literal["clean", "truncated", "tampered", "findings"]:
        kinds = {f.kind for f in self.findings}
        if kinds & set(TAMPER_KINDS):
            return "tampered"
        if kinds - {"truncated"}:
            return "findings"
        return "truncated" if "truncated" in kinds else "clean"


# ---- the hash chain ------------------------------------------------------------------------


def check_chain(events: Sequence[Event], stored_hashes: Mapping[int, str],
                file_order: Sequence[int], complete: bool, damage: str = "",
                undecodable: int = 0) -> list[Finding]:
    """Every event verifies against its payload, its envelope, its predecessor and its
    parents; seqs run 0..n without gaps; the file holds them in order."""
    findings: list[Finding] = []
    if not events and not complete:
        return [Finding("truncated", None, "", f"the writer did not finish "
                        f"({damage or 'no footer'}) before a first chunk of events was stored "
                        f"whole: no event survived to be checked")]
    if not events:
        return [Finding("missing", None, "", "the recording holds no events")]
    if not any(e.digest for e in events):
        return [Finding("unhashed", None, "", "the recording was written by an eflux without the "
                        "hash chain; only the plans and the Algorithm 1 decisions are checked")]
    by_seq: dict[int, Event] = {}
    run_id = events[0].run_id
    for event in events:
        if event.run_id != run_id:
            findings.append(Finding("foreign", event.seq, event.kind,
                                    f"belongs to run {event.run_id}, not {run_id}"))
        if event.seq in by_seq:
            findings.append(Finding("duplicate", event.seq, event.kind,
                                    f"a second event with seq {event.seq} "
                                    f"({by_seq[event.seq].kind} is the first)"))
            continue
        by_seq[event.seq] = event
    findings += _gaps(by_seq)
    for seq, event in sorted(by_seq.items()):
        findings += _event_links(event, by_seq, stored_hashes.get(seq))
    findings += _order(file_order, by_seq)
    if not complete:
        findings.append(Finding("truncated", max(by_seq), by_seq[max(by_seq)].kind,
                                f"the writer did not finish ({damage or 'no footer'}); "
                                f"{len(by_seq)} events up to here were read and checked"))
    elif by_seq[max(by_seq)].kind != "run_finished":
        last = by_seq[max(by_seq)]
        findings.append(Finding("missing", last.seq + 1, "run_finished",
                                f"the file was closed properly but ends with a {last.kind} event: "
                                f"events were removed from its end"))
    if undecodable:
        findings.append(Finding("undecodable", None, "", f"{undecodable} message(s) could not be "
                                "read as events (another eflux version, or edited JSON)"))
    return findings


def _gaps(by_seq: Mapping[int, Event]) -> list[Finding]:
    present = sorted(by_seq)
    out = []
    for seq in sorted(set(range(present[-1] + 1)) - set(present)):
        before = max((s for s in present if s < seq), default=None)
        after = min(s for s in present if s > seq)
        around = (f"between {by_seq[before].kind} ({before}) and " if before is not None
                  else "before ") + f"{by_seq[after].kind} ({after})"
        out.append(Finding("missing", seq, "?", f"no event with seq {seq}, {around}: it was "
                           f"removed"))
    return out


def _event_links(event: Event, by_seq: Mapping[int, Event], stored: str | None) -> list[Finding]:
    out = []
    if stored is not None and stored != event.payload_hash:
        out.append(Finding("edited", event.seq, event.kind,
                           f"its payload does not match the hash recorded with it "
                           f"({event.payload_hash[:12]}): it was changed after the run"))
    if envelope_digest(event) != event.digest:
        out.append(Finding("envelope", event.seq, event.kind,
                           "its envelope (seq, links, stage, plugin or time) does not match its "
                           "digest: it was changed after the run"))
    previous = by_seq.get(event.seq - 1)
    if event.seq > 0 and previous is not None and event.prev_hash != previous.digest:
        out.append(Finding("broken_link", event.seq, event.kind,
                           f"it does not follow event {previous.seq} ({previous.kind}): the chain "
                           f"was reordered or an event was replaced"))
    if len(event.parent_hashes) != len(event.derived_from):
        out.append(Finding("broken_link", event.seq, event.kind,
                           "its parent digests do not match its derived_from list"))
    for parent, digest in zip(event.derived_from, event.parent_hashes):
        source = by_seq.get(parent)
        if source is not None and source.digest != digest:
            out.append(Finding("broken_link", event.seq, event.kind,
                               f"it was derived from a different event {parent} than the "
                               f"{source.kind} the recording now holds"))
    return out


def _order(file_order: Sequence[int], by_seq: Mapping[int, Event]) -> list[Finding]:
    for before, after in zip(file_order, file_order[1:]):
        if after < before:
            return [Finding("reordered", after, by_seq[after].kind if after in by_seq else "?",
                            f"stored after event {before}: the file's event order was changed")]
    return []


# ---- Algorithm 1 from the recorded verdicts ---------------------------------------------------


def check_algorithm(round_: Round, attempts_allowed: int) -> list[Finding]:
    """The final plan must be the first attempt whose kept verdict is admissible, or, when
    none is, the attempt with the lowest blocking score (the first of equals)."""
    out: list[Finding] = []
    for attempt in round_.attempts:
        out += _check_refinement(attempt)
    if round_.final is None:
        return out
    final = round_.final.payload
    expected, admissible = _expected_final(round_.attempts)
    if expected is None:
        out.append(Finding("algorithm", round_.final.seq, "plan",
                           "a final plan without any recorded attempt before it"))
        return out
    plan_event, verdict_event = expected.kept
    k = round_.attempts.index(expected) + 1
    if admissible and round_.attempts[k:]:
        later = round_.attempts[k].candidate
        out.append(Finding("algorithm", later.seq, "candidate",
                           f"attempt {k} was already admissible, yet attempt {k + 1} was made"))
    if final.admissible != admissible:
        out.append(Finding("algorithm", round_.final.seq, "plan",
                           f"the final plan says admissible={final.admissible}, but the recorded "
                           f"verdicts make it {admissible}"))
    elif admissible and final.attempts != k:
        out.append(Finding("algorithm", round_.final.seq, "plan",
                           f"the final plan names attempt {final.attempts}; the first admissible "
                           f"one is attempt {k}"))
    elif not admissible and final.attempts != attempts_allowed:
        out.append(Finding("algorithm", round_.final.seq, "plan",
                           f"a failed run reports {final.attempts} attempts of "
                           f"{attempts_allowed} allowed"))
    if to_data(final.plan) != to_data(expected.kept_plan):
        which = "refined plan" if plan_event.kind == "refined" else "candidate"
        out.append(Finding("algorithm", round_.final.seq, "plan",
                           f"its plan is not the {which} of attempt {k} (event {plan_event.seq}) "
                           f"that Algorithm 1 returns from the recorded verdicts"))
    if verdict_event is not None and to_data(final.verdict) != to_data(verdict_event.payload):
        out.append(Finding("algorithm", round_.final.seq, "plan",
                           f"its verdict is not the recorded verdict {verdict_event.seq} of "
                           f"attempt {k}"))
    return out


def _expected_final(attempts: Sequence[Attempt]) -> tuple[Attempt | None, bool]:
    best, best_score = None, None
    for attempt in attempts:
        _, verdict = attempt.kept
        if verdict is None:
            continue
        if verdict.payload.admissible:
            return attempt, True
        if best_score is None or verdict.payload.score < best_score:
            best, best_score = attempt, verdict.payload.score
    return best, False


def _check_refinement(attempt: Attempt) -> list[Finding]:
    refined = attempt.refined
    if refined is None or attempt.verdict is None or attempt.refined_verdict is None:
        return []
    r = refined.payload
    before, after = attempt.verdict.payload.score, attempt.refined_verdict.payload.score
    out = []
    if abs(r.score_before - before) > 1e-9 or abs(r.score_after - after) > 1e-9:
        out.append(Finding("algorithm", refined.seq, "refined",
                           f"its scores {r.score_before:.4f} -> {r.score_after:.4f} are not those "
                           f"of the recorded verdicts ({before:.4f} -> {after:.4f})"))
    if r.accepted != (after <= before):
        out.append(Finding("algorithm", refined.seq, "refined",
                           f"accepted={r.accepted}, but the rule keeps a refinement exactly when "
                           f"the blocking score does not increase ({before:.4f} -> {after:.4f})"))
    return out


# ---- the current validator ----------------------------------------------------------------------


def revalidate(round_: Round, validator, cut_short: bool = False) -> tuple[list[Finding], int]:
    """Validate every recorded plan of a round again; a finding wherever the verdict differs
    from the recorded one (a plan without one is a finding only if the run was not
    `cut_short`, by a signal or a crash, before validating it). Returns (findings, plans
    checked)."""
    checks: list[tuple[Event, Any, Event | None, str]] = []
    for k, attempt in enumerate(round_.attempts, start=1):
        checks.append((attempt.candidate, attempt.candidate.payload, attempt.verdict,
                       f"attempt {k}'s candidate"))
        if attempt.refined is not None:
            checks.append((attempt.refined, attempt.refined.payload.plan, attempt.refined_verdict,
                           f"attempt {k}'s refined plan"))
    if round_.final is not None:
        checks.append((round_.final, round_.final.payload.plan, round_.final, "the final plan"))
    out = []
    for event, plan, recorded_event, what in checks:
        fresh = validator.validate(plan)
        recorded = None
        if recorded_event is not None:
            payload = recorded_event.payload
            recorded = payload.verdict if recorded_event.kind == "plan" else payload
        if recorded is None and cut_short:
            continue
        if recorded is None or (fresh.admissible, fresh.blocking) != (recorded.admissible,
                                                                      recorded.blocking):
            out.append(Finding("revalidation", event.seq, event.kind,
                               _disagreement(what, recorded, fresh)))
    return out, len(checks)


def _disagreement(what: str, recorded, fresh) -> str:
    said = ("no recorded verdict" if recorded is None else
            "recorded admissible" if recorded.admissible else
            f"recorded with {recorded.blocking} blocking violation(s)")
    if fresh.admissible:
        return f"{what}: {said}, but the current validator admits it"
    first = fresh.blocking_violations[0].message if fresh.blocking_violations else ""
    return (f"{what}: {said}, but the current validator finds {fresh.blocking} blocking "
            f"violation(s); the first: {first}")


# ---- a replay and its parent -----------------------------------------------------------------


def check_parent(events: Sequence[Event], parent) -> list[Finding]:
    """A replay (`eflux replay --from`) against its parent recording: every event it reused
    is still there with the digest the replay saw, and was copied with the same payload."""
    source = next((e for e in events if e.kind == "replay_source"), None)
    if source is None:
        return []
    by_seq = {e.seq: e for e in parent.events}
    copies = {e.kind: e for e in events if source.seq in e.derived_from}
    out = []
    for reused in source.payload.reused:
        original = by_seq.get(reused.seq)
        if original is None or original.digest != reused.digest:
            out.append(Finding("parent", source.seq, "replay_source",
                               f"the parent {source.payload.parent} no longer holds the "
                               f"{reused.kind} event {reused.seq} this replay reused"))
            continue
        copy = copies.get(reused.kind)
        stored = parent.stored_payload_hashes.get(reused.seq, original.payload_hash)
        if copy is not None and stored != copy.payload_hash:
            out.append(Finding("parent", copy.seq, reused.kind,
                               f"the parent's {reused.kind} event {reused.seq} was edited after "
                               f"this replay reused it"))
        elif copy is None or copy.payload_hash != original.payload_hash:
            out.append(Finding("parent", copy.seq if copy else source.seq, reused.kind,
                               f"the reused {reused.kind} is not the parent's event {reused.seq}"))
    return out


# ---- one recording ---------------------------------------------------------------------------


def audit(recording, validator_for, read_parent=None) -> AuditReport:
    """Audit a read recording. `validator_for(problem, path)` builds the current validator;
    the problem comes from the recording's run_started (scenario text and Θ).
    `read_parent(path)` reads a replay's parent recording, or returns None when it cannot."""
    events = list(recording.events)
    findings = check_chain(events, recording.stored_payload_hashes, recording.file_order,
                           recording.complete, recording.damage, recording.undecodable)
    parent_findings, notes = _against_parent(events, read_parent)
    findings += parent_findings
    started = next((e for e in events if e.kind == "run_started"), None)
    findings += check_metadata(recording.eflux, started)
    more, note = check_schemas(recording, events)
    findings += more
    notes = (*notes, *([note] if note else []))
    rounds = planning_rounds(events)
    checked = 0
    finished = next((e for e in reversed(events) if e.kind == "run_finished"), None)
    cut_short = finished is None or finished.payload.outcome == "interrupted"
    problem = recorded_problem(started.payload) if started is not None else None
    for index, round_ in enumerate(rounds):
        attempts_allowed = problem.params.planning.attempts if problem else len(round_.attempts)
        findings += check_algorithm(round_, attempts_allowed)
        if problem is None or index > 0:
            continue  # a replan's problem is derived from a snapshot, not the scenario
        more, n = revalidate(round_, validator_for(problem, round_.path.payload), cut_short)
        findings += more
        checked += n
    meta = recording.eflux
    return AuditReport(
        path=str(recording.path), run_id=events[0].run_id if events else meta.get("run_id", ""),
        scenario=started.payload.scenario if started else meta.get("scenario", ""),
        command=started.payload.command if started else meta.get("command", ""),
        events=len(events), complete=recording.complete,
        head=events[-1].digest if events else "", plans_checked=checked, rounds=len(rounds),
        findings=sorted(findings, key=lambda f: (-1 if f.seq is None else f.seq)), notes=notes)


#: metadata fields and how run_started (which the chain covers) says them
METADATA_FIELDS = {
    "run_id": lambda e: e.run_id, "command": lambda e: e.payload.command,
    "scenario": lambda e: e.payload.scenario, "scenario_text": lambda e: e.payload.scenario_text,
    "params": lambda e: to_data(e.payload.params),
    "settings": lambda e: to_data(e.payload.settings),
}


def check_metadata(meta: Mapping[str, str], started: Event | None) -> list[Finding]:
    """The metadata record (what tools show without reading events) says what the chained
    run_started says."""
    import json

    out = []
    for key, chained in METADATA_FIELDS.items():
        if started is None or key not in meta:
            continue
        value = meta[key]
        if key in ("params", "settings"):
            try:
                value = json.loads(value)
            except ValueError:
                value = None
        if value != chained(started):
            out.append(Finding("edited", None, "metadata",
                               f"the metadata record's {key} is not what the run_started event "
                               f"(covered by the hash chain) says"))
    return out


def check_schemas(recording, events: Sequence[Event]) -> tuple[list[Finding], str]:
    """The channels' schemas are those whose digests the writer stored, tied to the chain's
    last event, when it finished (a torn file has none: its schemas go unchecked)."""
    import hashlib

    from eflux_recordings.writer import INTEGRITY_NAME

    record = recording.metadata.get(INTEGRITY_NAME)
    if record is None:
        return [], ("" if not recording.complete else
                    "no schema digests (written by an older eflux): the schemas were not checked")
    out = []
    if recording.complete and events and record.get("head") != events[-1].digest:
        out.append(Finding("edited", None, "metadata", "the integrity record does not end the "
                           "hash chain: it or the events were changed"))
    stored = {k.removeprefix("schema:"): v for k, v in record.items() if k.startswith("schema:")}
    for name, data in sorted(recording.schema_data.items()):
        if stored.get(name) != hashlib.sha256(data).hexdigest():
            out.append(Finding("edited", None, "schema",
                               f"the schema {name} is not the one the recording was written "
                               f"with"))
    return out, ""


def _against_parent(events: Sequence[Event], read_parent) -> tuple[list[Finding], list[str]]:
    """A replay's findings against its parent recording, and a note on what was compared."""
    source = next((e for e in events if e.kind == "replay_source"), None)
    if source is None or read_parent is None:
        return [], []
    parent = read_parent(source.payload.parent)
    if parent is None:
        return [], [f"a replay of {source.payload.parent}, which cannot be read here: the "
                    f"reused events were not compared with it"]
    mismatches = check_parent(events, parent)
    if mismatches:
        return mismatches, []
    return [], [f"a replay of {source.payload.parent} from {source.payload.from_stage}; its "
                f"{len(source.payload.reused)} reused events match the parent"]


def recorded_problem(started):
    """The problem a recorded run solved: its scenario text with its Θ, and the plugin
    settings as that run resolved them (in place of the scenario's own tables)."""
    from eflux_core.inputs import scenario

    problem = scenario.loads(started.scenario_text, f"<recorded {started.scenario}>")
    return evolve(problem, params=started.params,
                  settings={**problem.settings, **started.settings})
