"""Navigator `eflux`: the paper's method as one navigation stage.

Algorithm 1 over the selected stages (`Planner`), the selected time parameterization,
then one tracker per robot (the selected tracking stage) on the shared simulator. This
is what `eflux run` does, packaged so that `eflux bench` can set it beside the baselines.
"""

from __future__ import annotations

import numpy as np

from eflux_core.kernel.contracts import NavigationContext, NavigationRequest, Registration
from eflux_core.kernel.errors import PlanningFailed
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.kernel.pipeline import Planner
from eflux_core.model.execution import NavigationOutcome
from eflux_core.model.plan import TimedPlan

PLUGIN_ID = "eflux"


@hookimpl
def eflux_register_navigators() -> list[Registration]:
    return [Registration(PLUGIN_ID, navigate_with_eflux,
                         "EFLUX: Algorithm 1 over the selected stages, then one tracker per robot")]


def navigate_with_eflux(request: NavigationRequest, ctx: NavigationContext) -> NavigationOutcome:
    planner = Planner(request.problem, ctx.stages, ctx.bus, on_progress=ctx.on_progress)
    try:
        result = planner.run()
    except PlanningFailed as exc:  # no path, or a stage that gave up
        return NavigationOutcome.no_plan(PLUGIN_ID, exc.message, planner.result.metrics())
    if not result.admissible or result.timed is None:
        verdict = result.final.verdict if result.final else None
        blocking = verdict.blocking if verdict is not None else 0
        return NavigationOutcome.no_plan(
            PLUGIN_ID, f"no admissible plan in {result.attempts} attempt(s); the best candidate "
                       f"has {blocking} blocking violation(s)", result.metrics())
    trajectory = ctx.bus.last("trajectory")
    parents = (trajectory.seq,) if trajectory is not None else ()
    episode = ctx.simulate(result.timed, parents=parents)
    return NavigationOutcome.from_episode(PLUGIN_ID, episode.result,
                                          {**result.metrics(), **reference_metrics(result.timed)})


def reference_metrics(timed: TimedPlan) -> dict[str, float]:
    """T_ref, the duration of the reference trajectories, and L_lead, the length of the
    team's longest move summed over the segments (how far a synchronized team's pace
    setter goes): what `benchmarks/bench_timing.py` sets beside the single-disc bound."""
    steps = np.linalg.norm(np.diff(timed.plan.array, axis=0), axis=-1)
    return {"T_ref": float(timed.duration), "L_lead": float(steps.max(axis=1, initial=0.0).sum())}
