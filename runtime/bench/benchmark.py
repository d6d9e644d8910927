"""`eflux bench`: the paper's validation experiments on our stack.

Three suites, each a list of episodes (`EpisodeSpec`):

- main: the five scenarios x {triangle, square} x trials x navigators (Table
  main_comparison); Dense spreads its trials over its four maps.
- ablation: EFLUX's pipeline with stages or mechanisms left out, on the challenge map
  (Table stage_ablation).
- scalability: EFLUX on the challenge map with N robots on a 1.5 m x 1.5 m square
  footprint (Table scalability_robot_number).

An episode is one `navigate` call on a problem built from a built-in scenario, a trial
seed and the settings: the seed drives OMPL's sampling (Θ.path.seed), the simulator's
actuation noise (Θ.sim.seed) and a start jitter, so the same seed gives the same
numbers. OMPL takes one seed per process, so every episode runs in a process of its own,
forked from a server that has already imported the heavy dependencies (the episode's
result then depends on nothing else that ran before it). Results are cached per episode
under a hash of everything that determines them, so an interrupted run continues.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
import zlib
from collections import Counter, deque
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import attrs
from attrs import define, field, frozen

from eflux_core import __version__
from eflux_core.kernel.errors import InputError

SUITES: tuple[str, ...] = ("main", "ablation", "scalability")

#: Wall-clock guards raised so that results depend on the seed, not on the machine's load:
#: a simulated MPC solve is never late in simulated time, OMPL's planner stops by
#: iterations, and its path simplification (which stops at convergence, in well under
#: 0.2 s on the built-in maps, or at its time limit) gets time to converge even on a
#: loaded machine; with the default 0.05 s it is cut short on the dense maps.
LATE_AFTER = 10.0     # s, Θ.tracking.late_after
PATH_TIME_CAP = 30.0  # s, Θ.path.time_budget
SIMPLIFY_CAP = 5.0    # s, Θ.path.simplify_time (when simplification is on)
JITTER_DRAWS = 20     # start jitters tried before keeping the scenario's own start
EPISODE_TIMEOUT = 900.0  # s of wall time before an episode is stopped and reported as an error


# ---- what is benchmarked ---------------------------------------------------------------------


@frozen
class ScenarioFamily:
    """One scenario of the main comparison: a built-in scenario per formation (and map)."""

    key: str
    label: str
    pattern: str = field(metadata={"doc": "built-in scenario name; {formation} and {map} filled in"})
    maps: int = 1

    def scenario(self, formation: str, trial: int) -> str:
        return self.pattern.format(formation=formation, map=trial % self.maps + 1)


SCENARIOS: tuple[ScenarioFamily, ...] = (
    ScenarioFamily("corridor-1.2", "Narrow corridor (gap 1.2 m)", "corridor-1.2-{formation}"),
    ScenarioFamily("corridor-0.7", "Narrow corridor (gap 0.7 m)", "corridor-0.7-{formation}"),
    ScenarioFamily("large-obstacle", "Single large obstacle", "large-obstacle-{formation}"),
    ScenarioFamily("sparse-field", "Obstacle environment (sparse)", "sparse-field-{formation}"),
    ScenarioFamily("dense-field", "Obstacle environment (dense)",
                   "dense-field-{map}-{formation}", maps=4),
)
SCENARIO_ALIASES = {"corridor-1.2": "corridor-1.2", "corridor-0.7": "corridor-0.7",
                    "large-obstacle": "large-obstacle", "large": "large-obstacle",
                    "sparse-field": "sparse-field", "sparse": "sparse-field",
                    "dense-field": "dense-field", "dense": "dense-field"}

#: the paper's navigators, in its table's order
METHODS: tuple[str, ...] = ("deform", "vrb", "sf", "eflux")
METHOD_LABELS = {"deform": "DEFORM", "vrb": "VRB", "sf": "SF", "eflux": "EFLUX"}
FORMATIONS: tuple[str, ...] = ("triangle", "square")


@frozen
class Variant:
    """A stage-wise ablation of EFLUX: stages swapped out, or Θ.planning changed."""

    key: str
    label: str
    stages: tuple[tuple[str, str], ...] = ()
    planning: tuple[tuple[str, Any], ...] = ()


VARIANTS: tuple[Variant, ...] = (
    Variant("full", "Full pipeline"),
    Variant("no-strategy", "w/o Stage II", stages=(("strategy", "none"),)),
    Variant("no-scene-strategy", "w/o Stage I & II (direct waypoints)",
            stages=(("scene", "none"), ("strategy", "none"))),
    Variant("open-loop", "w/o retry mechanism, open loop", planning=(("attempts", 1),)),
    Variant("no-refine", "w/o waypoint refinement", planning=(("refine", False),)),
)
ABLATION_SCENARIO = "challenge-square"
SCALABILITY_SCENARIO = "challenge-square"
FOOTPRINT = 1.5  # m, the square footprint of the scalability suite
ROBOT_COUNTS: tuple[int, ...] = (4, 6, 8, 12, 16)


def variant(key: str) -> Variant:
    return next(v for v in VARIANTS if v.key == key)


def family(key: str) -> ScenarioFamily:
    return next(f for f in SCENARIOS if f.key == key)


@frozen
class Settings:
    """What every episode shares besides its seed."""

    trials: int = field(default=20, metadata={"doc": "trials per cell"})
    seed: int = field(default=1, metadata={"doc": "seed of trial 0; trial k uses seed + k"})
    jitter: float = field(default=0.2, metadata={"doc": "start jitter radius", "unit": "m"})
    noise: float = field(default=0.02, metadata={"doc": "Θ.sim.actuation_noise"})
    uses: tuple[tuple[str, str], ...] = field(
        default=(), converter=lambda v: tuple(sorted(dict(v).items())),
        metadata={"doc": "stage implementations chosen for every episode (--use, --llm)"})


@frozen
class Selection:
    """The suites and cells a benchmark run covers."""

    suites: tuple[str, ...] = field(default=SUITES, converter=tuple)
    methods: tuple[str, ...] = field(default=METHODS, converter=tuple)
    scenarios: tuple[str, ...] = field(default=tuple(f.key for f in SCENARIOS), converter=tuple)
    formations: tuple[str, ...] = field(default=FORMATIONS, converter=tuple)
    variants: tuple[str, ...] = field(default=tuple(v.key for v in VARIANTS), converter=tuple)
    robots: tuple[int, ...] = field(default=ROBOT_COUNTS, converter=tuple)
    settings: Settings = field(factory=Settings)


@frozen
class EpisodeSpec:
    """One episode: which cell of which suite, which trial, and what it runs."""

    suite: str
    cell: str = field(metadata={"doc": "main: scenario key; ablation: variant key; scalability: robot count"})
    formation: str
    method: str = field(metadata={"doc": "navigator id"})
    trial: int
    seed: int
    scenario: str = field(metadata={"doc": "the built-in scenario it runs on"})
    robots: int = field(default=0, metadata={"doc": "team size on the square footprint; 0: the scenario's own"})


def episodes(selection: Selection) -> list[EpisodeSpec]:
    """Every episode of the selection, trial by trial (so partial runs cover every cell)."""
    s = selection.settings
    out: list[EpisodeSpec] = []
    for trial in range(s.trials):
        seed = s.seed + trial
        if "main" in selection.suites:
            out += [EpisodeSpec("main", key, formation, method, trial, seed,
                                family(key).scenario(formation, trial))
                    for key in selection.scenarios for formation in selection.formations
                    for method in selection.methods]
        if "ablation" in selection.suites:
            out += [EpisodeSpec("ablation", key, "square", "eflux", trial, seed, ABLATION_SCENARIO)
                    for key in selection.variants]
        if "scalability" in selection.suites:
            out += [EpisodeSpec("scalability", str(n), "square", "eflux", trial, seed,
                                SCALABILITY_SCENARIO, robots=n) for n in selection.robots]
    return out


# ---- the problem an episode runs --------------------------------------------------------------


@lru_cache(maxsize=None)
def base_scenario(name: str):
    from eflux_core.inputs import scenario

    return scenario.load(name)


def episode_problem(spec: EpisodeSpec, settings: Settings):
    """The Problem of one episode: the scenario, its team size, the seeds, the ablation's
    Θ and the jittered start. Deterministic in (spec, settings)."""
    problem = base_scenario(spec.scenario)
    if spec.robots:
        problem = with_team_size(problem, spec.robots, FOOTPRINT)
    params = problem.params
    simplify = params.path.simplify_time and max(params.path.simplify_time, SIMPLIFY_CAP)
    params = params.override("path", seed=spec.seed, simplify_time=simplify,
                             time_budget=max(params.path.time_budget, PATH_TIME_CAP))
    params = params.override("sim", seed=spec.seed, actuation_noise=settings.noise)
    params = params.override("tracking", late_after=max(params.tracking.late_after, LATE_AFTER))
    if spec.suite == "ablation" and variant(spec.cell).planning:
        params = params.override("planning", **dict(variant(spec.cell).planning))
    problem = problem.with_params(params)
    return jittered(problem, settings.jitter, spec.seed)


def stage_choices(spec: EpisodeSpec, settings: Settings) -> dict[str, str]:
    """The stage ids of an episode: the settings' choices, its navigator, its ablation's."""
    choices = {**dict(settings.uses), "navigation": spec.method}
    if spec.suite == "ablation":
        choices.update(dict(variant(spec.cell).stages))
    return choices


def square_footprint(count: int, size: float, separation: float):
    """`count` robots on a size x size square: evenly on its perimeter while they stay
    `separation` apart there, otherwise filling it as a grid."""
    import numpy as np

    from eflux_core.model.formations import from_template
    from eflux_core.numerics.geometry import GEOMETRIC_TOLERANCE
    from eflux_core.numerics.metrics import min_pairwise_distance

    for name in ("square", "grid"):
        formation = from_template(name, size, count)
        extent = np.ptp(formation.array, axis=0)
        square = bool(np.allclose(extent, size, atol=1e-9))
        spacing = float(min_pairwise_distance(formation.array))
        if square and spacing >= separation - GEOMETRIC_TOLERANCE:
            return formation
    raise InputError(f"{count} robots do not fit on a {size:g} m x {size:g} m square footprint "
                     f"{separation:g} m apart (2(r+δ)), neither on its perimeter nor as a grid; "
                     f"choose team sizes such as {', '.join(map(str, ROBOT_COUNTS))}.")


def with_team_size(problem, count: int, size: float):
    team = problem.team
    formation = square_footprint(count, size, team.separation)
    return attrs.evolve(problem, team=attrs.evolve(team, formation=formation))


def start_is_clear(problem) -> bool:
    """The nominal formation at the start keeps r+δ from every obstacle and the boundary
    (the check the scenario loader makes)."""
    from eflux_core.inputs.scenario import start_shortfall

    return start_shortfall(problem) is None


def jittered(problem, radius: float, seed: int):
    """The start moved uniformly within `radius` (drawn from the seed and the scenario's
    name, so every method of a trial starts alike), redrawn until the formation fits."""
    import numpy as np

    if radius <= 0:
        return problem
    rng = np.random.default_rng([seed, zlib.crc32(problem.name.encode())])
    x, y = problem.task.start
    for _ in range(JITTER_DRAWS):
        r, a = radius * math.sqrt(rng.uniform()), rng.uniform(0.0, 2 * math.pi)
        start = (round(x + r * math.cos(a), 6), round(y + r * math.sin(a), 6))
        moved = attrs.evolve(problem, task=attrs.evolve(problem.task, start=start))
        if start_is_clear(moved):
            return moved
    return problem


# ---- episodes and their cache ---------------------------------------------------------------


@frozen
class Outcome:
    """What one episode gave; the cache stores this."""

    status: str = field(metadata={"doc": "success, contact, deadlock, time_limit, no_plan, or error (not cached)"})
    message: str
    metrics: dict[str, float] = field(factory=dict)
    eflux: str = __version__

    @property
    def success(self) -> bool:
        return self.status == "success"

    @property
    def planned(self) -> bool:
        return self.status not in ("no_plan", "error")


@frozen
class EpisodeRecord:
    spec: EpisodeSpec
    key: str
    outcome: Outcome
    cached: bool = False


def episode_key(spec: EpisodeSpec, problem, stages: Mapping[str, Any]) -> str:
    """A hash of everything the episode's result depends on: the problem (scenario text,
    team, jittered start, Θ with the seeds), the selected implementations and versions,
    and the source code they come from (so an edited navigator is not served stale)."""
    from eflux_core.kernel.codec import to_data

    selected = [impl for _, impl in sorted(stages.items()) if impl is not None]
    packages = sorted({"eflux_core"} | {_top_package(impl.function) for impl in selected})
    data = {"eflux": __version__, "problem": to_data(problem), "seed": spec.seed,
            "stages": {impl.stage: [impl.id, impl.version] for impl in selected},
            "code": [source_digest(name) for name in packages]}
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _top_package(function) -> str:
    module = getattr(function, "__module__", None) or ""
    return module.split(".")[0] or "eflux_core"


@lru_cache(maxsize=None)
def source_digest(package: str) -> str:
    """A hash of the Python (and prompt) sources of an importable top-level package."""
    import importlib.util

    found = importlib.util.find_spec(package)
    if found is None or not found.origin:
        return f"{package}:unknown"
    origin = Path(found.origin)
    root = origin.parent if origin.name == "__init__.py" else None
    files = sorted(root.rglob("*.py")) + sorted(root.rglob("*.md")) if root else [origin]
    digest = hashlib.sha256()
    for path in files:
        if "__pycache__" in path.parts:
            continue
        digest.update(str(path.relative_to(root) if root else path.name).encode())
        digest.update(path.read_bytes())
    return f"{package}:{digest.hexdigest()[:16]}"


class Cache:
    """One JSON file per episode, written atomically; None as directory caches nothing.
    With reuse=False nothing is read back: every episode runs and overwrites its file."""

    def __init__(self, directory: Path | None, *, reuse: bool = True) -> None:
        self.directory, self.reuse = directory, reuse
        if directory is not None:
            try:
                directory.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise InputError(f"cannot create the cache directory {directory}: "
                                 f"{exc.strerror or exc}; choose another with -o") from exc

    def path(self, key: str) -> Path:
        return self.directory / f"{key}.json"

    def get(self, key: str) -> Outcome | None:
        if self.directory is None or not self.reuse:
            return None
        from eflux_core.kernel.codec import from_data

        try:
            return from_data(Outcome, json.loads(self.path(key).read_text(encoding="utf-8")))
        except Exception:  # missing, unreadable or from another layout: run it again
            return None

    def put(self, key: str, outcome: Outcome) -> None:
        if self.directory is None or outcome.status == "error":
            return
        from eflux_core.kernel.codec import to_data

        target = self.path(key)
        tmp = target.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(to_data(outcome), allow_nan=False), encoding="utf-8")
        os.replace(tmp, target)


@define
class Progress:
    """How far a run is; passed to the progress callback after every episode."""

    total: int
    done: int = 0
    cached: int = 0
    errors: int = 0
    ran_since: float | None = None  # when the first episode that was not cached started

    @property
    def ran(self) -> int:
        return self.done - self.cached

    def eta(self) -> float | None:
        """Seconds left at the rate of the episodes run so far (cached ones are free)."""
        if not self.ran or self.ran_since is None:
            return None
        rate = self.ran / max(time.monotonic() - self.ran_since, 1e-9)
        return (self.total - self.done) / rate


# Imported by the fork server once, so each episode's process starts with them loaded.
PRELOAD: tuple[str, ...] = ("eflux_runtime.bench.benchmark", "eflux_runtime.inprocess.navigation",
                            "eflux_core.kernel.registry", "eflux_core.numerics.simulator", "eflux_core.kernel.pipeline",
                            "numpy", "shapely", "casadi", "ompl.base", "ompl.geometric",
                            "ompl.util")


class Runner:
    """Runs episodes, each in a fresh process, `jobs` at a time; cached ones are not run."""

    def __init__(self, registry, settings: Settings, cache: Cache, jobs: int, *,
                 on_progress: Callable[[Progress, EpisodeRecord], None] | None = None,
                 episode_timeout: float = EPISODE_TIMEOUT,
                 adjust: Callable[[EpisodeSpec, Any], Any] | None = None) -> None:
        self.registry, self.settings, self.cache, self.jobs = registry, settings, cache, jobs
        self.on_progress = on_progress
        self.adjust = adjust  # (spec, problem) -> problem: a study's own Θ, e.g. a margin sweep
        self.episode_timeout = episode_timeout
        self.progress = Progress(total=0)
        self.errors: list[tuple[EpisodeSpec, str]] = []

    def run(self, specs: Sequence[EpisodeSpec]) -> list[EpisodeRecord]:
        self.progress = Progress(total=len(specs))
        records: dict[int, EpisodeRecord] = {}
        pending: deque[tuple[int, EpisodeSpec, Any, str]] = deque()
        for k, spec in enumerate(specs):
            problem = episode_problem(spec, self.settings)
            if self.adjust is not None:
                problem = self.adjust(spec, problem)
            choices = stage_choices(spec, self.settings)
            key = episode_key(spec, problem, self.registry.select(choices))
            hit = self.cache.get(key)
            if hit is None:
                pending.append((k, spec, (problem, choices), key))
            else:
                self._done(records, k, EpisodeRecord(spec, key, hit, cached=True))
        if pending:
            self._execute(pending, records)
        return [records[k] for k in sorted(records)]

    def _done(self, records: dict, k: int, record: EpisodeRecord) -> None:
        records[k] = record
        p = self.progress
        p.done += 1
        p.cached += record.cached
        p.errors += record.outcome.status == "error"
        if self.on_progress is not None:
            self.on_progress(p, record)

    def _execute(self, pending: deque, records: dict) -> None:
        import multiprocessing
        from multiprocessing.connection import wait

        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")  # one core per episode; -j says how many
        from eflux_plugins import BUILTIN_PLUGINS

        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(PRELOAD + BUILTIN_PLUGINS))
        running: dict[Any, tuple[Any, int, EpisodeSpec, str, float]] = {}
        self.progress.ran_since = time.monotonic()
        try:
            while pending or running:
                while pending and len(running) < self.jobs:
                    k, spec, (problem, choices), key = pending.popleft()
                    receive, send = ctx.Pipe(duplex=False)
                    process = ctx.Process(target=episode_process,
                                          args=(spec, problem, choices, send),
                                          daemon=True, name=f"eflux-bench-{k}")
                    process.start()
                    send.close()
                    running[receive] = (process, k, spec, key, time.monotonic())
                for conn in wait(list(running), timeout=1.0):
                    process, k, spec, key, _ = running.pop(conn)
                    outcome = self._receive(conn, process, spec)
                    self.cache.put(key, outcome)
                    self._done(records, k, EpisodeRecord(spec, key, outcome))
                self._stop_overdue(running, records)
        finally:
            for conn, (process, *_rest) in running.items():
                process.terminate()
                process.join(5)
                conn.close()

    def _receive(self, conn, process, spec: EpisodeSpec) -> Outcome:
        try:
            data = conn.recv()
        except (EOFError, OSError):
            data = None
        conn.close()
        process.join(30)
        if process.is_alive():  # sent its outcome but hangs on the way out
            process.terminate()
            process.join(5)
        if data is None:
            message = f"the episode's process died (exit code {process.exitcode})"
            self.errors.append((spec, message))
            return Outcome("error", message)
        from eflux_core.kernel.codec import from_data

        outcome = from_data(Outcome, data["outcome"])
        if outcome.status == "error":
            self.errors.append((spec, data.get("traceback") or outcome.message))
        return outcome

    def _stop_overdue(self, running: dict, records: dict) -> None:
        now = time.monotonic()
        for conn in [c for c, v in running.items() if now - v[4] > self.episode_timeout]:
            process, k, spec, key, _ = running.pop(conn)
            process.terminate()
            process.join(5)
            conn.close()
            message = f"stopped after {self.episode_timeout:.0f} s of wall time"
            self.errors.append((spec, message))
            self._done(records, k, EpisodeRecord(spec, key, Outcome("error", message)))


def episode_process(spec: EpisodeSpec, problem, choices: Mapping[str, str], conn) -> None:
    """The body of one episode's process: navigate `problem` (the spec's) with the stage
    `choices`, send the outcome."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops us
    from eflux_core.kernel.codec import to_data

    try:
        outcome = run_episode(problem, choices)
        conn.send({"outcome": to_data(outcome)})
    except BaseException as exc:  # a navigator's bug is the benchmark's result, not its crash
        import traceback

        message = f"{type(exc).__name__}: {exc}"
        conn.send({"outcome": to_data(Outcome("error", message)),
                   "traceback": f"{spec}\n{traceback.format_exc()}"})
    finally:
        conn.close()


def run_episode(problem, choices: Mapping[str, str]) -> Outcome:
    """One episode of `problem` (built by `episode_problem`) with the stage `choices`
    (`stage_choices`) in this process; reproducible when it is the process's first
    (OMPL's seed)."""
    from eflux_core.kernel.errors import PlanningFailed
    from eflux_core.kernel.events import EventBus
    from eflux_runtime.inprocess.navigation import navigate
    from eflux_core.kernel.registry import Registry

    stages = Registry.load().select(choices)
    try:
        result = navigate(problem, stages, EventBus(lambda event: None))
    except PlanningFailed as exc:  # a navigator may raise instead of returning no_plan
        return Outcome("no_plan", exc.message)
    metrics = {k: float(v) for k, v in result.metrics.items() if math.isfinite(float(v))}
    return Outcome(result.status, result.message, metrics)


# ---- cells: episodes aggregated the paper's way ------------------------------------------------


def _mean(values: Iterable[float]) -> float | None:
    import numpy as np

    v = np.asarray(list(values), dtype=float)
    return float(v.mean()) if v.size else None


@frozen
class MainCell:
    """One entry of the main comparison: SR over all trials; T_tr, e_sim and L_total
    averaged over the successful ones (None where there is none)."""

    scenario: str
    formation: str
    method: str
    n: int
    successes: int
    SR: float
    T_tr: float | None
    e_sim: float | None
    L_total: float | None
    statuses: dict[str, int] = field(factory=dict)


@frozen
class PlanningCell:
    """One row of the ablation or scalability table. SR is the paper's: an admissible plan
    within the attempt budget; SR_exec also counts the executed episode's success. T_plan
    is averaged over all trials, N_att and V_1st over those that reached Stage III, N_tok
    over those that used an LLM."""

    suite: str
    cell: str
    n: int
    SR: float
    SR_exec: float
    T_plan: float | None
    N_att: float | None
    V_1st: float | None
    N_tok: float | None
    statuses: dict[str, int] = field(factory=dict)


def _statuses(records: Sequence[EpisodeRecord]) -> dict[str, int]:
    return dict(sorted(Counter(r.outcome.status for r in records).items()))


def _grouped(records: Iterable[EpisodeRecord], key: Callable) -> dict[Any, list[EpisodeRecord]]:
    groups: dict[Any, list[EpisodeRecord]] = {}
    for record in records:
        groups.setdefault(key(record.spec), []).append(record)
    return groups


def main_cells(records: Iterable[EpisodeRecord]) -> list[MainCell]:
    groups = _grouped((r for r in records if r.spec.suite == "main"),
                      lambda s: (s.cell, s.formation, s.method))
    out = []
    for (scenario, formation, method), rs in groups.items():
        ok = [r.outcome.metrics for r in rs if r.outcome.success]
        out.append(MainCell(scenario, formation, method, len(rs), len(ok),
                            100.0 * len(ok) / len(rs),
                            _mean(m["T_tr"] for m in ok if "T_tr" in m),
                            _mean(m["e_sim"] for m in ok if "e_sim" in m),
                            _mean(m["L_total"] for m in ok if "L_total" in m), _statuses(rs)))
    return out


def planning_cells(records: Iterable[EpisodeRecord], suite: str) -> list[PlanningCell]:
    groups = _grouped((r for r in records if r.spec.suite == suite), lambda s: s.cell)
    out = []
    for cell, rs in groups.items():
        metrics = [r.outcome.metrics for r in rs]
        staged = [m for m in metrics if m.get("N_att", 0) >= 1]
        out.append(PlanningCell(
            suite, cell, len(rs), 100.0 * sum(r.outcome.planned for r in rs) / len(rs),
            100.0 * sum(r.outcome.success for r in rs) / len(rs),
            _mean(m["T_plan"] for m in metrics if "T_plan" in m),
            _mean(m["N_att"] for m in staged), _mean(m["V_1st"] for m in staged if "V_1st" in m),
            _mean(m["N_tok"] for m in metrics if m.get("N_tok")), _statuses(rs)))
    return out


def best_marks(values: Sequence[float | None], higher_is_better: bool) -> list[bool]:
    """Which entries are the best of a column (ties all marked; None never)."""
    present = [v for v in values if v is not None]
    if not present:
        return [False] * len(values)
    best = max(present) if higher_is_better else min(present)
    return [v is not None and math.isclose(v, best, rel_tol=1e-9, abs_tol=1e-12) for v in values]
