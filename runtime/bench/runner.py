"""Running the benchmark's episodes: each in a process of its own, forked from a server
that has already imported the heavy dependencies (an episode's result then depends on
nothing else that ran before it, nor a crash of another), `jobs` at a time, and
cached per episode under a hash of everything that determines its result, so an
interrupted run continues where it stopped."""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from functools import cache
from pathlib import Path
from types import ModuleType
from typing import Any

from attrs import define, field, frozen

from eflux_core import __version__
from eflux_core.kernel.errors import InputError
from eflux_runtime.bench.episodes import (
    EPISODE_TIMEOUT,
    EpisodeSpec,
    Settings,
    episode_problem,
    episode_stages,
)


@frozen
class TrialOutcome:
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
    outcome: TrialOutcome
    cached: bool = False


def episode_key(registry, spec: EpisodeSpec, problem, stages) -> str:
    """A hash of everything the episode's result depends on: the problem (scenario text,
    team, jittered start, Θ with the seeds), the selected implementations, versions and
    settings, and the source code they come from (so an edited navigator is not served
    stale)."""
    from eflux_core.kernel.codec import to_data
    from eflux_core.kernel.session import settings_data

    selected = [impl for _, impl in sorted(stages.items()) if impl is not None]
    packages = sorted({"eflux_core"} | {_top_package(registry, impl) for impl in selected})
    data = {"eflux": __version__, "problem": to_data(problem), "seed": spec.seed,
            "stages": {impl.stage: [impl.id, impl.version] for impl in selected},
            "settings": settings_data(stages),
            "code": [source_digest(name) for name in packages]}
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _top_package(registry, impl) -> str:
    """The top-level package of the plugin that registered an implementation."""
    plugin = registry.pm.get_plugin(impl.plugin)
    module = plugin.__name__ if isinstance(plugin, ModuleType) else type(plugin).__module__
    return (module or "").split(".")[0] or "eflux_core"


@cache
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

    def get(self, key: str) -> TrialOutcome | None:
        if self.directory is None or not self.reuse:
            return None
        from eflux_core.kernel.codec import from_data

        try:
            return from_data(TrialOutcome, json.loads(self.path(key).read_text(encoding="utf-8")))
        except Exception:  # missing, unreadable or from another layout: run it again
            return None

    def put(self, key: str, outcome: TrialOutcome) -> None:
        if self.directory is None or outcome.status == "error":
            return
        from eflux_core.kernel.codec import to_data

        target = self.path(key)
        tmp = target.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(to_data(outcome), allow_nan=False), encoding="utf-8")
        os.replace(tmp, target)


@define
class BenchProgress:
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
PRELOAD: tuple[str, ...] = ("eflux_runtime.bench.runner", "eflux_runtime.inprocess.navigation",
                            "eflux_core.kernel.registry", "eflux_core.numerics.simulator", "eflux_core.kernel.pipeline",
                            "numpy", "shapely", "casadi", "ompl.base", "ompl.geometric",
                            "ompl.util")


class Runner:
    """Runs episodes, each in a fresh process, `jobs` at a time; cached ones are not run."""

    def __init__(self, registry, settings: Settings, cache: Cache, jobs: int, *,
                 on_progress: Callable[[BenchProgress, EpisodeRecord], None] | None = None,
                 episode_timeout: float = EPISODE_TIMEOUT) -> None:
        self.registry, self.settings, self.cache, self.jobs = registry, settings, cache, jobs
        self.on_progress = on_progress
        self.episode_timeout = episode_timeout
        self.progress = BenchProgress(total=0)
        self.errors: list[tuple[EpisodeSpec, str]] = []

    def run(self, specs: Sequence[EpisodeSpec]) -> list[EpisodeRecord]:
        self.progress = BenchProgress(total=len(specs))
        records: dict[int, EpisodeRecord] = {}
        pending: deque[tuple[int, EpisodeSpec, Any, str]] = deque()
        from eflux_core.kernel.session import settings_data

        for k, spec in enumerate(specs):
            problem = episode_problem(spec, self.settings)
            stages = episode_stages(self.registry, spec, self.settings, problem)
            key = episode_key(self.registry, spec, problem, stages)
            hit = self.cache.get(key)
            if hit is None:
                choices = {stage: impl.id for stage, impl in stages.items() if impl is not None}
                pending.append((k, spec, (problem, choices, settings_data(stages)), key))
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
        from eflux_runtime.plugins import builtin_modules

        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload([*PRELOAD, *(module for _, module in builtin_modules())])
        running: dict[Any, tuple[Any, int, EpisodeSpec, str, float]] = {}
        self.progress.ran_since = time.monotonic()
        try:
            while pending or running:
                while pending and len(running) < self.jobs:
                    k, spec, (problem, choices, resolved), key = pending.popleft()
                    receive, send = ctx.Pipe(duplex=False)
                    process = ctx.Process(target=episode_process,
                                          args=(spec, problem, choices, resolved, send),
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

    def _receive(self, conn, process, spec: EpisodeSpec) -> TrialOutcome:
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
            return TrialOutcome("error", message)
        from eflux_core.kernel.codec import from_data

        outcome = from_data(TrialOutcome, data["outcome"])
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
            self._done(records, k, EpisodeRecord(spec, key, TrialOutcome("error", message)))


def episode_process(spec: EpisodeSpec, problem, choices: Mapping[str, str],
                    settings: Mapping[str, Any], conn) -> None:
    """The body of one episode's process: navigate `problem` (the spec's) with the stage
    `choices` and their `settings` (id -> data), send the outcome."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops us
    from eflux_core.kernel.codec import to_data

    try:
        outcome = run_episode(problem, choices, settings)
        conn.send({"outcome": to_data(outcome)})
    except BaseException as exc:  # a navigator's bug is the benchmark's result, not its crash
        import traceback

        message = f"{type(exc).__name__}: {exc}"
        conn.send({"outcome": to_data(TrialOutcome("error", message)),
                   "traceback": f"{spec}\n{traceback.format_exc()}"})
    finally:
        conn.close()


def run_episode(problem, choices: Mapping[str, str], settings: Mapping[str, Any]) -> TrialOutcome:
    """One episode of `problem` (built by `episode_problem`) with the stage `choices` and
    their resolved `settings` (`episode_stages`) in this process; reproducible when it is
    the process's first or not (every OMPL query starts from the seed)."""
    from eflux_core.inputs.settings import SettingsLayer
    from eflux_core.kernel.errors import PlanningFailed
    from eflux_core.kernel.events import EventBus
    from eflux_runtime.inprocess.navigation import navigate
    from eflux_runtime.plugins import load_registry
    from eflux_runtime.selection import select_with

    stages = select_with(load_registry(), choices, [SettingsLayer("eflux bench", settings)])
    try:
        result = navigate(problem, stages, EventBus(lambda event: None))
    except PlanningFailed as exc:  # a navigator may raise instead of returning no_plan
        return TrialOutcome("no_plan", exc.message)
    metrics = {k: float(v) for k, v in result.metrics.items() if math.isfinite(float(v))}
    return TrialOutcome(result.status, result.message, metrics)
