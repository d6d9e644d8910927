"""EFLUX as a library: what the `eflux` command does, as functions that return values.

    >>> import eflux
    >>> problem = eflux.load_scenario("corridor-0.7-square")
    >>> planned = eflux.plan(problem)
    >>> planned.admissible
    True

`plan` and `run` take the stage choices of `--use` (``use={"scene": "anthropic"}``), plugin
settings as `--option` and `[plugins.<id>]` tables give them (``options={"ompl": {"seed":
3}}``), observers of the run's events (plugin objects with an `eflux_event` hook, or plain
functions of an Event) and a recording path; they return the values the command line
prints from (`PlanRun`, `ExecutedRun`). Unlike the command line, the library reads no
eflux.toml unless given one (``project="path/to/eflux.toml"``).

This package is the top of the layers: it wires the runtime (`eflux_runtime`) over the
plugins and the core (`eflux_core`), exactly as the command line (`eflux_cli`) does.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from eflux_core import __version__

if TYPE_CHECKING:
    from eflux_core.inputs.project import Project
    from eflux_core.kernel.contracts import Selection
    from eflux_core.kernel.registry import Registry
    from eflux_core.model.problem import Problem
    from eflux_recordings.reader import Recording
    from eflux_runtime.bench.tables import Report, Table
    from eflux_runtime.inprocess.runs import ExecutedRun, PlanRun

__all__ = ["__version__", "registry", "load_scenario", "select", "plan", "run", "replay",
           "read_recording", "render", "bench", "bench_tables"]

Progress = Callable[[str, str], None]


def registry(*, autoload: bool | None = None, extra: Iterable[Any] = ()) -> Registry:
    """The plugin registry: the built-ins and, unless `autoload` is False (or
    EFLUX_DISABLE_PLUGIN_AUTOLOAD is set), every installed plugin; `extra` plugin objects
    too. Without arguments the same registry is returned every time."""
    if autoload is None and not extra:
        return _default_registry()
    from eflux_runtime.plugins import load_registry

    return load_registry(autoload=autoload, extra=extra)


@cache
def _default_registry() -> Registry:
    from eflux_runtime.plugins import load_registry

    return load_registry()


def load_scenario(name_or_path: str | Path) -> Problem:
    """A scenario file, or the name of a built-in scenario (`eflux scenario list`), read
    and checked into a Problem; a ScenarioError names the key and the line."""
    from eflux_core.inputs import scenario

    return scenario.load(name_or_path)


def select(problem: Problem | str | Path, *, use: Mapping[str, str] | None = None,
           options: Mapping[str, Mapping[str, Any]] | None = None,
           registry: Registry | None = None, project: str | Path | None = None) -> Selection:
    """The stages a run of `problem` uses: `use` over the scenario's [plugins] (over the
    project file's, when given), each with its settings: `options` over the scenario's
    [plugins.<id>] tables over the project's, over the defaults."""
    from eflux_runtime.selection import select_stages, settings_options

    return select_stages(registry or _default_registry(), _problem(problem), uses=use or {},
                         options=settings_options(options), project=_project(project))


def plan(problem: Problem | str | Path, *, use: Mapping[str, str] | None = None,
         options: Mapping[str, Mapping[str, Any]] | None = None, observers: Iterable[Any] = (),
         record: str | Path | None = None, registry: Registry | None = None,
         project: str | Path | None = None, on_progress: Progress | None = None) -> PlanRun:
    """Plan `problem` as `eflux plan` does: Algorithm 1 and the time parameterization.
    Raises PlanningFailed when there is no path or a stage gives up; an inadmissible
    best candidate is a result (`.admissible` False, `.message` says why)."""
    from eflux_runtime.inprocess.runs import plan_problem

    registry = registry or _default_registry()
    problem = _problem(problem)
    stages = select(problem, use=use, options=options, registry=registry, project=project)
    return plan_problem(registry, problem, stages, observers=observers, record=record,
                        on_progress=on_progress)


def run(problem: Problem | str | Path, *, use: Mapping[str, str] | None = None,
        options: Mapping[str, Mapping[str, Any]] | None = None, observers: Iterable[Any] = (),
        record: str | Path | None = None, registry: Registry | None = None,
        project: str | Path | None = None, on_progress: Progress | None = None) -> ExecutedRun:
    """Plan and execute `problem` as `eflux run` does: one episode on the simulator, with
    the selected trackers, or the navigator of ``use={"navigation": ...}`` (a baseline)."""
    from eflux_runtime.inprocess.runs import run_problem

    registry = registry or _default_registry()
    problem = _problem(problem)
    stages = select(problem, use=use, options=options, registry=registry, project=project)
    return run_problem(registry, problem, stages, observers=observers, record=record,
                       on_progress=on_progress)


def replay(recording: Recording | str | Path, from_stage: str, *,
           use: Mapping[str, str] | None = None,
           options: Mapping[str, Mapping[str, Any]] | None = None, observers: Iterable[Any] = (),
           record: str | Path | None = None, registry: Registry | None = None,
           on_progress: Progress | None = None) -> PlanRun:
    """Plan a recorded run again from `from_stage` (analysis, scene, strategy, waypoints,
    validation), reusing what the recording holds upstream, as `eflux replay --from`."""
    from eflux_runtime.offline.replay import replay as replay_from
    from eflux_runtime.selection import settings_options

    registry = registry or _default_registry()
    if isinstance(recording, (str, Path)):
        recording = read_recording(recording)
    return replay_from(registry, recording, from_stage, uses=use,
                       options=settings_options(options), observers=observers, record=record,
                       on_progress=on_progress)


def read_recording(path: str | Path) -> Recording:
    """Every event and the metadata of a recording (also of one whose writer was killed)."""
    from eflux_recordings.reader import read

    return read(path, _default_registry().kinds)


def render(recording: str | Path, output: str | Path, *, snapshots: int = 6, fps: int = 10,
           speed: float = 2.0) -> Path:
    """Draw a recording as `eflux render` does: .png or .svg (with `snapshots` formation
    snapshots), or an animated .gif. Returns the path written."""
    from eflux_runtime.offline.render import render as draw

    draw(recording, output, snapshots=snapshots, fps=fps, speed=speed,
         kinds=_default_registry().kinds)
    return Path(output)


def bench(*, suites: Iterable[str] = ("main", "ablation", "scalability"), trials: int = 1,
          jobs: int = 1, cache: str | Path | None = None, fresh: bool = False,
          registry: Registry | None = None,
          on_progress: Callable[[Any, Any], None] | None = None, **cells: Any) -> Report:
    """Run the paper's validation experiments as `eflux bench` does and return their
    `Report` (`bench_tables(report)`, `report.text()`, `report.write(directory)`).
    `cells` narrows the selection (methods, scenarios, formations, variants, robots) or
    sets what every episode shares (seed, jitter, noise, uses, options); `cache` is a
    folder of per-episode results to continue from (None: nothing cached)."""
    import time

    from eflux_runtime.bench.episodes import Selection, Settings, episodes
    from eflux_runtime.bench.runner import Cache, Runner
    from eflux_runtime.bench.tables import Report

    shared = {k: cells.pop(k) for k in ("seed", "jitter", "noise", "uses", "options")
              if k in cells}
    selection = Selection(suites=tuple(suites), settings=Settings(trials=trials, **shared),
                          **cells)
    registry = registry or _default_registry()
    runner = Runner(registry, selection.settings,
                    Cache(Path(cache) if cache is not None else None, reuse=not fresh), jobs,
                    on_progress=on_progress)
    started = time.monotonic()
    records = runner.run(episodes(selection))
    return Report(selection, records, time.monotonic() - started, jobs, runner.progress,
                  runner.errors, command=["eflux.bench"])


def bench_tables(report: Report) -> list[Table]:
    """The tables of a benchmark report, each with `.text()` and `.markdown()`."""
    return report.tables()


def _problem(problem: Problem | str | Path) -> Problem:
    return load_scenario(problem) if isinstance(problem, (str, Path)) else problem


def _project(path: str | Path | None) -> Project:
    from eflux_core.inputs.project import Project, read_project

    return Project() if path is None else read_project(Path(path))
