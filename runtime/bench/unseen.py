"""Robot failures on seeded maps of named kinds no one tuned on (`eflux_core.inputs.map_kinds`):
the `unseen` suite of `eflux bench` and `benchmarks/bench_failures.py --unseen`.

Per map: plan once, then fail the first, a middle and the last robot at 25, 55 and 85 %
of the traversal, and the first and last together at 55 % (two robots of one tracker
process). Each outcome is judged with the independent shapely check `map_kinds.way_exists`
over where the survivors stood and the failed robots rested:

- arrived: every survivor at the goal without contact;
- partial: the survivors with a way arrived, the others held, and the check finds no way
  for any of those held;
- rightly closed: exit 1, and the check finds no survivor with a way;
- contact: a survivor touched something;
- failed robot's contact: only the failed robot touched something, and that ended the run;
- replan failed: exit 1 (or no arrival, or survivors held) although the check finds a way
  for a survivor that did not arrive.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from eflux_core.inputs import map_kinds

OUTCOMES = ("arrived", "partial", "rightly closed", "contact", "failed robot's contact",
            "replan failed")
NOT_PLANNED = "map not planned"
#: the outcomes to drive to zero
BAD = ("contact", "failed robot's contact", "replan failed")
FRACTIONS = (0.25, 0.55, 0.85)
QUICK_FRACTIONS = (0.55,)
PAIR_FRACTION = 0.55


def cases(robots: Sequence[str], fractions: Sequence[float],
          pair: bool) -> list[tuple[tuple[str, ...], float]]:
    """The failures of one map: (failed robots, fraction of the traversal)."""
    out = [((robot,), f) for robot in map_kinds.robots_to_fail(robots) for f in fractions]
    if pair and len(robots) > 1:
        out.append(((robots[0], robots[-1]), PAIR_FRACTION))
    return out


def fail_robots(problem, stages, fractions: Sequence[float], pair: bool) -> list[dict]:
    """Plan `problem` once with `stages`, then run every failure case of it: one row per
    case (failed, fraction, class, seconds, message), or one row of NOT_PLANNED."""
    from eflux_core.kernel.contracts import StageContext
    from eflux_core.kernel.errors import EfluxError
    from eflux_core.kernel.events import EventBus
    from eflux_core.kernel.pipeline import Planner
    from eflux_runtime.inprocess.failures import Failure, execute_with_failures, trackers_of

    bus = EventBus(lambda e: None)
    try:
        result = Planner(problem, stages, bus).run()
        why = "no admissible plan"
    except EfluxError as exc:  # no path: the map is not planned, the other maps go on
        result, why = None, str(exc)
    if result is None or not result.admissible or result.timed is None:
        return [{"failed": "-", "fraction": 0.0, "class": NOT_PLANNED, "seconds": 0.0,
                 "message": why}]
    rows = []
    for failed, fraction in cases(problem.team.robot_ids, fractions, pair):
        t = round(fraction * result.timed.duration, 3)
        start = time.perf_counter()
        trackers = trackers_of(stages, lambda p: StageContext.for_stage(p, stages, bus,
                                                                        "tracking"))
        try:
            outcome = execute_with_failures(problem, stages, bus, result,
                                            [Failure(r, t) for r in failed], trackers)
            label, message = classify(problem, outcome, failed)
        except Exception as exc:  # a crash is a replan failure with its reason, not the end
            label, message = "replan failed", f"crash: {type(exc).__name__}: {exc}"
        rows.append({"failed": "+".join(failed), "fraction": fraction, "class": label,
                     "seconds": time.perf_counter() - start, "message": message})
    return rows


def classify(problem, run, failed) -> tuple[str, str]:
    """One of OUTCOMES for a FailureRun, judged with `map_kinds.way_exists`."""
    last = run.episodes[-1]
    survivor_contacts = [c for c in last.result.contacts
                         if c.robot not in failed or (c.kind == "robot" and c.other not in failed)]
    if run.success:
        return "arrived", run.message
    if run.outcome == "contact":
        if survivor_contacts or not last.result.contacts:
            return "contact", run.message
        return "failed robot's contact", run.message
    robots = last.robots
    final = last.poses[-1]
    rest = [tuple(final[robots.index(r), :2]) for r in failed if r in robots]
    survivors = {r: tuple(final[i, :2]) for i, r in enumerate(robots) if r not in failed}
    if run.outcome == "partial":  # right only if those held have no way either
        held = {r: p for r, p in survivors.items() if r in run.cut_off}
        ways = map_kinds.way_exists(problem, rest, held)
        if not any(ways.values()):
            return "partial", run.message
        return "replan failed", f"partial, though {sum(ways.values())} of {len(ways)} held " \
                                f"have a way: {run.message}"
    ways = map_kinds.way_exists(problem, rest, survivors)
    if run.outcome == "no_admissible_plan" and not any(ways.values()):
        return "rightly closed", run.message
    return "replan failed", f"{run.outcome}: {sum(ways.values())} of {len(ways)} have a way: " \
                            f"{run.message}"


# ---- as a bench episode: one map, its failures counted per class --------------------------


def metric(outcome: str) -> str:
    """The TrialOutcome metric that counts an outcome ("failed robot's contact" ->
    "failed_robots_contact")."""
    return outcome.replace("'s", "s").replace(" ", "_")


def episode_outcome(rows: Sequence[dict]) -> tuple[str, str, dict[str, float]]:
    """The status, message and metrics (a bench TrialOutcome's) of one map's failure runs:
    the count of each class as metrics; success when none is BAD, no_plan when the map was
    not planned."""
    from collections import Counter

    counts = Counter(r["class"] for r in rows)
    metrics = {metric(o): float(counts.get(o, 0)) for o in (*OUTCOMES, NOT_PLANNED)}
    metrics["T_fail"] = float(sum(r["seconds"] for r in rows))
    bad = [r for r in rows if r["class"] in BAD]
    if counts.get(NOT_PLANNED):
        return "no_plan", rows[0]["message"], metrics
    if bad:
        status = "contact" if any("contact" in r["class"] for r in bad) else "replan_failed"
        first = bad[0]
        return status, (f"{first['failed']}@{first['fraction']:.0%}: {first['class']}: "
                        f"{first['message']}"[:500]), metrics
    return "success", f"{len(rows)} failures, none {', '.join(BAD)}", metrics


def moments_of(quick: bool) -> tuple[float, ...]:
    """The fractions of the traversal a suite fails robots at; --quick: one, and no pair."""
    return QUICK_FRACTIONS if quick else FRACTIONS


def run_map(problem, stages, moments: Sequence[float]) -> tuple[str, str, dict[str, float]]:
    """One unseen episode: the map's failures at `moments` (the pair too unless quick)."""
    return episode_outcome(fail_robots(problem, stages, moments,
                                       pair=tuple(moments) != QUICK_FRACTIONS))
