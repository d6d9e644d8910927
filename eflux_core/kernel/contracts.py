"""What a stage implementation receives and returns, and the context it runs in.

Each stage of the pipeline is a callable registered under an id (see `hookspecs`). The
request classes bundle what the paper's Algorithm 1 passes to each stage; the protocols
state the call signature a registered implementation must have.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Mapping, Protocol, Sequence

from attrs import define, field, frozen

if TYPE_CHECKING:
    import numpy as np

    from eflux_core.kernel.events import Event, EventBus
    from eflux_core.model.problem import Obstacle, Point, Problem, Workspace
    from eflux_core.model.path import CentroidPath
    from eflux_core.model.plan import TimedPlan, WaypointPlan
    from eflux_core.model.regions import EnvironmentRecords
    from eflux_core.model.scene import SceneContext
    from eflux_core.model.strategy import AdaptationStrategy
    from eflux_core.kernel.verdict import Feedback, Verdict

#: The stages in the order the pipeline runs them (Algorithm 1, then execution).
STAGES: tuple[str, ...] = (
    "path", "analysis", "validation", "scene", "strategy", "waypoints", "refine", "timing",
    "tracking", "navigation",
)

#: The embedded default: everything offline, with the deterministic reasoner.
DEFAULT_IDS: dict[str, str] = {
    "path": "ompl",
    "analysis": "geometric",
    "validation": "geometric",
    "scene": "geometric",
    "strategy": "geometric",
    "waypoints": "geometric",
    "refine": "casadi",
    "timing": "time-optimal",
    "tracking": "mpc",
    "navigation": "eflux",
}

#: The stages an LLM can fill (`--llm anthropic` selects it for all three).
REASONING_STAGES: tuple[str, ...] = ("scene", "strategy", "waypoints")


@frozen
class PathQuery:
    """Find a path for one disk of clearance `clearance` from `start` to `goal` inside
    `workspace`, avoiding `obstacles`. The pipeline asks for the centroid path γ; Stage III
    may ask again for a subgroup's path inside its channel."""

    start: "Point"
    goal: "Point"
    clearance: float
    workspace: "Workspace"
    obstacles: tuple["Obstacle", ...] = field(converter=tuple)
    purpose: str = "centroid"

    @classmethod
    def for_centroid(cls, problem: "Problem") -> "PathQuery":
        """The query for γ: the team centroid from X_s to X_g with clearance r + δ."""
        return cls(start=problem.task.start, goal=problem.task.goal,
                   clearance=problem.team.clearance, workspace=problem.workspace,
                   obstacles=problem.obstacles)


@frozen
class SceneRequest:
    problem: "Problem"
    path: "CentroidPath"
    records: "EnvironmentRecords"


@frozen
class StrategyRequest:
    problem: "Problem"
    path: "CentroidPath"
    records: "EnvironmentRecords"
    scene: "SceneContext"


@frozen
class WaypointRequest:
    """Everything Stage III sees in attempt k: C and A stay fixed across attempts; the
    best candidate so far Π*, its verdict and the feedback buffer H change."""

    problem: "Problem"
    path: "CentroidPath"
    records: "EnvironmentRecords"
    scene: "SceneContext"
    strategy: "AdaptationStrategy"
    validator: "Validator"
    attempt: int
    best: "WaypointPlan | None" = None
    best_verdict: "Verdict | None" = None
    feedback: tuple["Feedback", ...] = ()


@frozen
class RefineRequest:
    problem: "Problem"
    plan: "WaypointPlan"
    verdict: "Verdict"
    validator: "Validator"


@frozen
class RefineResult:
    plan: "WaypointPlan"
    status: str
    solve_time: float


class Validator(Protocol):
    """The deterministic validator M, built once per problem and γ. The three tool
    checks are also what an LLM may call during Stage III."""

    def validate(self, plan: "WaypointPlan | Mapping[str, Any]") -> "Verdict": ...
    def check_point(self, point: Sequence[float]) -> Mapping[str, Any]: ...
    def check_path(self, points: Sequence[Sequence[float]]) -> Mapping[str, Any]: ...
    def check_snapshot(self, positions: Mapping[str, Sequence[float]],
                       groups: Sequence[Sequence[str]] | None = None) -> Mapping[str, Any]: ...


class Tracker(Protocol):
    """One robot's tracker. It knows only its own reference trajectory, its own state and
    its neighbours' latest broadcast positions, so the same object runs in the simulator
    and in a tracker process on a robot."""

    def set_reference(self, times: "np.ndarray", positions: "np.ndarray") -> None: ...
    def step(self, t: float, state: "np.ndarray", neighbours: "np.ndarray") -> Any: ...


PathPlanner = Callable[[PathQuery, "StageContext"], "CentroidPath"]
EnvironmentAnalyser = Callable[["Problem", "CentroidPath", "StageContext"], "EnvironmentRecords"]
ValidatorFactory = Callable[["Problem", "CentroidPath", "StageContext"], Validator]
SceneInterpreter = Callable[[SceneRequest, "StageContext"], "SceneContext"]
AdaptationStrategist = Callable[[StrategyRequest, "StageContext"], "AdaptationStrategy"]
WaypointGenerator = Callable[[WaypointRequest, "StageContext"], "WaypointPlan"]
Refiner = Callable[[RefineRequest, "StageContext"], RefineResult]
TimeParameterizer = Callable[["Problem", "WaypointPlan", "StageContext"], "TimedPlan"]
TrackerFactory = Callable[[str, "Problem", "StageContext"], Tracker]


@define
class StageContext:
    """What a stage implementation may use besides its request: the parameters, a way to
    emit events of its own (LLM exchanges), progress messages, its options, and the
    selected path planner for sub-queries."""

    problem: "Problem"
    stage: str
    plugin_id: str
    plugin_version: str
    bus: "EventBus"
    options: Mapping[str, Any] = field(factory=dict)
    path_planner: "Callable[[PathQuery], CentroidPath] | None" = None
    on_progress: Callable[[str, str], None] | None = None
    parents: tuple[int, ...] = ()

    @classmethod
    def for_stage(cls, problem: "Problem", stages: Mapping[str, Any], bus: "EventBus",
                  stage: str, *, options: Mapping[str, Mapping[str, Any]],
                  on_progress: Callable[[str, str], None] | None = None,
                  parents: tuple[int, ...] = ()) -> "StageContext":
        """The context of the selected implementation of `stage` (`stages[stage]`, which
        must be set): its own options, and γ's path planner for sub-queries, itself run in
        a context made the same way."""
        impl = stages[stage]

        def plan_path(query: PathQuery) -> "CentroidPath":
            path_ctx = cls.for_stage(problem, stages, bus, "path", options=options,
                                     on_progress=on_progress)
            return stages["path"].function(query, path_ctx)

        return cls(problem=problem, stage=stage, plugin_id=impl.id,
                   plugin_version=impl.version, bus=bus, options=options.get(impl.id, {}),
                   path_planner=plan_path if stages.get("path") else None,
                   on_progress=on_progress, parents=parents)

    @property
    def params(self):
        return self.problem.params

    def emit(self, kind: str, payload: Any, derived_from: Sequence[int] | None = None) -> "Event":
        return self.bus.emit(kind, payload, stage=self.stage, plugin=self.plugin_id,
                             plugin_version=self.plugin_version,
                             derived_from=tuple(self.parents if derived_from is None else derived_from))

    def progress(self, message: str) -> None:
        if self.on_progress is not None:
            self.on_progress(self.stage, message)

    def plan_path(self, query: PathQuery) -> "CentroidPath":
        if self.path_planner is None:
            raise RuntimeError("no path planner is available to this stage")
        return self.path_planner(query)
