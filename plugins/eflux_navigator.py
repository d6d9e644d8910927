"""Navigator `eflux`: the paper's method as one navigation stage.

Algorithm 1 over the selected stages (`Planner`), the selected time parameterization,
then one tracker per robot (the selected tracking stage) on the shared simulator. This
is what `eflux run` does, packaged so that `eflux bench` can set it beside the baselines.
"""

from __future__ import annotations

from eflux_core import __version__
from eflux_core.kernel.errors import PlanningFailed
from eflux_core.kernel.hookspec import hookimpl
from eflux_runtime.inprocess.navigation import NavigationContext, NavigationOutcome

PLUGIN_ID = "eflux"


@hookimpl
def eflux_register_navigators(register) -> None:
    register(PLUGIN_ID, navigate_with_eflux,
             description="EFLUX: Algorithm 1 over the selected stages, then one tracker per robot")


def navigate_with_eflux(problem, ctx: NavigationContext) -> NavigationOutcome:
    from eflux_core.kernel.pipeline import Planner

    planner = Planner(problem, ctx.stages, ctx.bus, options=ctx.all_options,
                      on_progress=ctx.on_progress)
    try:
        result = planner.run()
    except PlanningFailed as exc:  # no path, or a stage that gave up
        return NavigationOutcome.no_plan(PLUGIN_ID, exc.message, planner.result.metrics())
    if not result.admissible or result.timed is None:
        from eflux_core.kernel.verdict import Verdict

        verdict: Verdict | None = result.final.verdict if result.final else None
        blocking = verdict.blocking if verdict is not None else 0
        return NavigationOutcome.no_plan(
            PLUGIN_ID, f"no admissible plan in {result.attempts} attempt(s); the best candidate "
                       f"has {blocking} blocking violation(s)", result.metrics())
    trajectory = ctx.bus.last("trajectory")
    parents = (trajectory.seq,) if trajectory is not None else ()
    episode = ctx.simulate(result.timed, parents=parents)
    return NavigationOutcome.from_episode(PLUGIN_ID, episode.result,
                                          {**result.metrics(), **reference_metrics(result.timed)})


def reference_metrics(timed) -> dict[str, float]:
    """T_ref, the duration of the reference trajectories, and L_lead, the length of the
    team's longest move summed over the segments (how far a synchronized team's pace
    setter goes): what `benchmarks/bench_timing.py` sets beside the single-disc bound."""
    import numpy as np

    steps = np.linalg.norm(np.diff(timed.plan.array, axis=0), axis=-1)
    return {"T_ref": float(timed.duration), "L_lead": float(steps.max(axis=1, initial=0.0).sum())}


navigate_with_eflux.version = __version__
