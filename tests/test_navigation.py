"""The navigation stage: EFLUX as one navigator, executed on the shared simulator."""

from __future__ import annotations

from eflux_core.inputs import scenario
from eflux_core.kernel.events import EventBus
from eflux_runtime.inprocess.navigation import navigate
from eflux_runtime.plugins import load_registry


def test_the_eflux_navigator_plans_and_executes_like_eflux_run():
    registry = load_registry(autoload=False)
    problem = scenario.load("corridor-1.2-square")
    bus = EventBus(lambda event: None)
    outcome = navigate(problem, registry.select({"navigation": "eflux"}), bus)
    assert outcome.success, outcome.message
    kinds = [e.kind for e in bus.events]
    assert kinds.index("path") < kinds.index("plan") < kinds.index("trajectory") < kinds.index("episode")
    episode = bus.last("episode").payload
    assert outcome.episode == episode
    assert outcome.metrics["T_tr"] == episode.metrics["T_tr"] > 0
    assert outcome.metrics["N_att"] >= 1 and outcome.metrics["T_wall"] > 0
    states = [e for e in bus.events if e.kind == "team_state"]
    assert all(e.derived_from == (bus.last("trajectory").seq,) for e in states)


def test_a_navigator_without_a_plan_says_so_instead_of_raising():
    registry = load_registry(autoload=False)
    problem = scenario.load("corridor-0.7-square")
    tight = problem.params.override("planning", attempts=1, refine=False)
    from attrs import evolve

    # a team of disks too wide for the 0.7 m gap: no centroid path exists
    wide = evolve(problem, params=tight, team=evolve(problem.team, robot_radius=0.4))
    outcome = navigate(wide, registry.select({}), EventBus(lambda event: None))
    assert outcome.status == "no_plan" and not outcome.success
    assert outcome.episode is None and "path" in outcome.message.lower()
