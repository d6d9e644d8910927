"""Navigation: a complete method, from a problem to an executed episode.

EFLUX (Algorithm 1, timing, one MPC per robot) is one navigator; the paper's baselines
(VRB, SF, DEFORM) are others. Every navigator executes on the same kinematic simulator
through `NavigationContext.simulate`, so all of them meet the same robot limits and the
same contact, deadlock and time-limit judgements, and `eflux bench` can compare them
cell by cell.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Literal, Mapping

from attrs import define, field, frozen

from .events import EventBus
from .execution import EpisodeResult
from .model import Problem
from .registry import Implementation
from .stages import PathQuery, StageContext

NavigationStatus = Literal["success", "contact", "deadlock", "time_limit", "no_plan"]


@frozen
class NavigationOutcome:
    """How one episode of one method ended, with the paper's metrics.

    `metrics` holds the episode metrics (T_tr only on success, e_sim, L_total, contacts,
    clearances) and the planning metrics the method has (T_plan, N_att, V_1st)."""

    method: str = field(metadata={"doc": "the navigator id"})
    status: NavigationStatus
    message: str
    metrics: dict[str, float] = field(factory=dict)
    episode: EpisodeResult | None = field(default=None, metadata={"doc": "None when no plan was found"})

    @property
    def success(self) -> bool:
        return self.status == "success"

    @classmethod
    def from_episode(cls, method: str, episode: EpisodeResult,
                     planning: Mapping[str, float] | None = None) -> "NavigationOutcome":
        return cls(method=method, status=episode.outcome, message=episode.message,
                   metrics={**dict(planning or {}), **episode.metrics}, episode=episode)

    @classmethod
    def no_plan(cls, method: str, message: str,
                planning: Mapping[str, float] | None = None) -> "NavigationOutcome":
        return cls(method=method, status="no_plan", message=message,
                   metrics=dict(planning or {}))

    def summary(self) -> str:
        keys = ("T_tr", "e_sim", "L_total")
        shown = ", ".join(f"{k}={self.metrics[k]:.3g}" for k in keys if k in self.metrics)
        return f"{self.method}: {self.status}" + (f" ({shown})" if shown else "")


@define
class NavigationContext(StageContext):
    """A StageContext for navigators: the other selected stages, and the shared simulator."""

    stages: Mapping[str, Implementation | None] = field(factory=dict)
    all_options: Mapping[str, Mapping[str, Any]] = field(factory=dict)
    episodes: list = field(factory=list)  # every Episode `simulate` ran, for `eflux run`

    def implementation(self, name: str) -> Implementation:
        impl = self.stages.get(name)
        if impl is None:
            from .errors import StageMissing

            raise StageMissing(f"the {name} stage has no implementation; choose one with "
                               f"--use {name}=ID (see `eflux plugins`).")
        return impl

    def stage_context(self, name: str, parents: tuple[int, ...] = ()) -> StageContext:
        impl = self.implementation(name)
        return StageContext(problem=self.problem, stage=name, plugin_id=impl.id,
                            plugin_version=impl.version, bus=self.bus,
                            options=self.all_options.get(impl.id, {}),
                            path_planner=self._plan_with_selected if self.stages.get("path") else None,
                            on_progress=self.on_progress, parents=parents)

    def _plan_with_selected(self, query: PathQuery):
        return self.implementation("path").function(query, self.stage_context("path"))

    def centroid_path(self):
        """γ from the selected path planner, emitted as a `path` event; raises NoPathFound."""
        path = self._plan_with_selected(PathQuery.for_centroid(self.problem))
        self.emit("path", path)
        return path

    def trackers(self, robots, factory: Callable | None = None,
                 parents: tuple[int, ...] = ()) -> dict[str, Any]:
        """One tracker per robot, from `factory(robot_id, problem, ctx)` or else from
        the selected tracking stage."""
        if factory is None:
            impl = self.implementation("tracking")
            factory, ctx = impl.function, self.stage_context("tracking", parents)
        else:
            ctx = self
        return {rid: factory(rid, self.problem, ctx) for rid in robots}

    def simulate(self, timed, trackers: Mapping[str, Any] | None = None, *,
                 parents: tuple[int, ...] = ()):
        """Execute `timed` (a TimedPlan: the reference every robot follows) on the shared
        simulator, with `trackers` (default: the selected tracking stage), recording team
        states, commands and the episode as events. Returns the simulator's Episode."""
        from .simulator import Simulator

        # commands are credited to the tracking stage only when its trackers run as they are
        tracking = self.stages.get("tracking") if trackers is None else None
        trackers = dict(trackers) if trackers is not None else self.trackers(
            timed.plan.robots, parents=parents)

        def emit(kind: str, payload) -> None:
            plugin = self.plugin_id if tracking is None or kind != "team_command" else tracking.id
            self.bus.emit(kind, payload, plugin=plugin, plugin_version=self.plugin_version,
                          derived_from=parents)

        def progress(t: float, message: str) -> None:
            self.progress(message)

        episode = Simulator(self.problem, timed, trackers, emit=emit, on_progress=progress).run()
        self.episodes.append(episode)
        return episode


def navigation_context(problem: Problem, stages: Mapping[str, Implementation | None],
                       bus: EventBus, *, options: Mapping[str, Mapping[str, Any]] | None = None,
                       on_progress: Callable[[str, str], None] | None = None) -> NavigationContext:
    impl = stages["navigation"]
    options = options or {}
    return NavigationContext(problem=problem, stage="navigation", plugin_id=impl.id,
                             plugin_version=impl.version, bus=bus,
                             options=options.get(impl.id, {}), on_progress=on_progress,
                             stages=stages, all_options=options)


def navigate(problem: Problem, stages: Mapping[str, Implementation | None], bus: EventBus, *,
             options: Mapping[str, Mapping[str, Any]] | None = None,
             on_progress: Callable[[str, str], None] | None = None) -> NavigationOutcome:
    """One episode of the selected navigator (`stages["navigation"]`) on `problem`.
    The outcome's metrics gain `T_wall`, the wall time of the whole episode."""
    if stages.get("navigation") is None:
        from .errors import StageMissing

        raise StageMissing("no navigator is registered; reinstall eflux (the `eflux` navigator "
                           "is built in).")
    ctx = navigation_context(problem, stages, bus, options=options, on_progress=on_progress)
    return run_navigator(ctx)


def run_navigator(ctx: NavigationContext) -> NavigationOutcome:
    """One episode of the context's navigator; the outcome's metrics gain `T_wall`. The
    simulated episodes stay in `ctx.episodes` (what `eflux run` writes and prints)."""
    from attrs import evolve

    impl = ctx.implementation("navigation")
    start = time.perf_counter()
    outcome = impl.function(ctx.problem, ctx)
    wall = time.perf_counter() - start
    return evolve(outcome, metrics={**outcome.metrics, "T_wall": wall})
