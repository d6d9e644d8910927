"""`eflux audit`: verify recorded runs offline."""

from __future__ import annotations

import argparse
import json
import sys

from eflux_cli import common

EXAMPLES = """\
examples:
  eflux audit eflux-runs/*.mcap           a verdict per recording, as a table
  eflux audit RUN.mcap --json             the findings for machines

what is checked:
  chain       every event's payload hash, envelope digest, link to the event before it
              and to the events it was derived from; no seq missing, none out of order
  algorithm   the final plan is the one Algorithm 1 returns from the recorded verdicts
              (the first admissible attempt, else the lowest blocking score), and every
              refinement was kept exactly when it did not raise the score
  validator   every recorded candidate, refined and final plan validated again with the
              current validator against the recorded scenario and Θ

verdicts: clean; truncated (the writer crashed: what was read is checked); findings (the
current code disagrees, e.g. after a validator change); tampered (the file was changed).
exit codes: 0 every recording clean, 1 any finding or truncation, 2 a file unreadable.
"""


def add_to(subparsers) -> None:
    parser = subparsers.add_parser(
        "audit", help="verify recordings offline: hash chain, Algorithm 1, re-validation",
        description="Audit recorded runs without the network or the machine they ran on: "
                    "check the tamper-evident event chain, check that the final plan follows "
                    "from the recorded verdicts as Algorithm 1 says, and re-validate every "
                    "recorded plan with the current validator.",
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recordings", metavar="RUN.mcap", nargs="+", type=common.Path)
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object per recording (a list), findings included")
    parser.set_defaults(func=run)


def run(args) -> int:
    from eflux_core.kernel.codec import to_data
    from eflux_core.kernel.errors import EfluxError
    from eflux_recordings.reader import read
    from eflux_runtime.offline.audit import audit

    validator_for = _validator_factory(args.registry)
    reports, unreadable = [], []
    for path in args.recordings:
        try:
            recording = read(path, args.registry.kinds)
        except EfluxError as exc:
            unreadable.append((str(path), exc.message))
            continue
        reports.append(audit(recording, validator_for, _parent_reader(path)))
    if args.json:
        out = [{**to_data(r), "status": r.status} for r in reports]
        out += [{"path": p, "status": "unreadable", "message": m} for p, m in unreadable]
        print(json.dumps(out, indent=1))
    else:
        print_table(reports, unreadable)
    sys.stdout.flush()
    if unreadable:
        return 2
    return 0 if all(r.status == "clean" for r in reports) else 1


def _validator_factory(registry):
    """The current default validator (or the project's choice), built per problem and γ."""
    from eflux_core.inputs.project import find_project
    from eflux_core.kernel.contracts import ValidationRequest
    from eflux_core.kernel.events import EventBus
    from eflux_core.kernel.pipeline import Planner
    from eflux_runtime.selection import select_with

    project = find_project()
    stages = select_with(registry, {k: v for k, v in project.choices.items()
                                    if k == "validation"}, [project.settings])

    def validator_for(problem, path):
        return Planner(problem, stages, EventBus(lambda event: None)).call(
            "validation", ValidationRequest(problem, path))
    return validator_for


def _parent_reader(path):
    """Reads a replay's parent as it was named (relative to where the replay ran, usually
    the working directory), else next to the replay."""
    from eflux_core.kernel.errors import EfluxError
    from eflux_recordings.reader import read

    def read_parent(name: str):
        for candidate in (common.Path(name), path.parent / common.Path(name).name):
            if candidate.is_file():
                try:
                    return read(candidate)
                except EfluxError:
                    return None
        return None
    return read_parent


STATUS_WORDS = {"clean": "clean", "truncated": "TRUNCATED", "findings": "FINDINGS",
                "tampered": "TAMPERED"}


def print_table(reports, unreadable) -> None:
    rows = [(r.path, r.scenario, str(r.events), str(r.plans_checked),
             STATUS_WORDS[r.status], _first(r)) for r in reports]
    rows += [(p, "?", "-", "-", "UNREADABLE", m) for p, m in unreadable]
    headers = ("recording", "scenario", "events", "plans", "verdict", "first finding")
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(headers[:-1])]
    print("  ".join(h.ljust(w) for h, w in zip(headers, widths)) + "  " + headers[-1])
    for row in rows:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths)) + "  " + row[-1])
    for report in reports:
        if report.findings or report.notes:
            print(f"\n{report.path} (run {report.run_id}, head {report.head[:16]}):")
            for note in report.notes:
                print(f"  note: {note}")
            for finding in report.findings:
                print(f"  {finding.line()}")


def _first(report) -> str:
    if not report.findings:
        return f"{report.rounds} planning round(s), chain verified"
    first = report.findings[0]
    more = f" (+{len(report.findings) - 1} more)" if len(report.findings) > 1 else ""
    return f"{first.kind} at {'event ' + str(first.seq) if first.seq is not None else 'file'}{more}"
