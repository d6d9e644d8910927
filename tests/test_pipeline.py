"""The planning pipeline on the embedded default: every benchmark scenario plans an
admissible plan offline, the behaviours the paper describes show in the recorded events,
and Algorithm 1 retries, refines and fails as specified."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eflux_core.inputs import scenario
from eflux_core.kernel.contracts import AnalysisRequest, RefineRequest, ValidationRequest
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner, repair_mode
from eflux_core.model.path import CentroidPath
from eflux_recordings.reader import read
from eflux_recordings.writer import McapRecorder
from eflux_runtime.plugins import load_registry

REGISTRY = load_registry(autoload=False)


def plan_recorded(name: str, path, **overrides):
    """Plan a built-in scenario in-process with the MCAP recorder on the observer hook,
    and read the recording back."""
    problem = scenario.load(name)
    for section, values in overrides.items():
        problem = problem.with_params(problem.params.override(section, **values))
    recorder = McapRecorder(path, {"scenario": name})
    registry = load_registry(autoload=False, extra=[recorder])
    bus = EventBus(registry.notify)
    result = Planner(problem, registry.select({}), bus).run()
    recorder.close()
    return problem, result, read(path)


# the real maps (mrpb-*) are the `maps` benchmark suite, whose results are measured, not
# asserted; tests/test_maps.py plans one of them
SYNTHETIC = [n for n in scenario.builtin_names() if not n.startswith("mrpb-")]


@pytest.mark.parametrize("name", SYNTHETIC)
def test_every_benchmark_scenario_plans_admissibly(name, tmp_path):
    problem, _, recording = plan_recorded(name, tmp_path / "run.mcap")
    final = recording.last("plan").payload
    assert final.admissible, final.verdict.summary()
    assert recording.last("trajectory") is not None
    verdicts = recording.of_kind("verdict")
    assert verdicts[-1].payload.admissible
    # the recorded final plan is what the validator accepted, and it starts and ends right
    x = final.plan.array
    assert np.allclose(x[0], problem.start_positions(), atol=1e-6)
    assert np.linalg.norm(x[-1].mean(axis=0) - problem.task.goal) < 1e-6
    # how fast it plans is benchmarks/bench_planning.py's to measure, not a test's


def _stations_where(plan, predicate):
    centroid = plan.array.mean(axis=1)
    return [k for k, c in enumerate(centroid) if predicate(c)]


def test_the_team_passes_the_0_7_m_corridor_in_a_line(tmp_path):
    problem, _, recording = plan_recorded("corridor-0.7-square", tmp_path / "r.mcap")
    strategy = recording.last("strategy").payload
    assert [a.deformation.mode for a in strategy.adaptations] == ["line"]
    assert strategy.adaptations[0].regions == ("NR1",)
    plan = recording.last("plan").payload.plan
    x = plan.array
    in_corridor = (x[..., 0] > 8.0) & (x[..., 0] < 12.0)
    assert in_corridor.any()
    assert np.all(np.abs(x[..., 1][in_corridor] - 4.0) <= 0.35 - 0.25 + 1e-6)
    # single file: whenever two robots are inside, they are one behind the other
    inside = np.flatnonzero(in_corridor.sum(axis=1) >= 2)
    for k in inside:
        ys = x[k, in_corridor[k], 1]
        assert np.ptp(ys) < 0.2


def test_the_team_splits_around_the_large_obstacle_and_merges(tmp_path):
    problem, _, recording = plan_recorded("large-obstacle-square", tmp_path / "r.mcap")
    strategy = recording.last("strategy").payload
    (adaptation,) = strategy.adaptations
    assert adaptation.kind == "reconfiguration"
    split = adaptation.reconfiguration
    assert split.split in ("parallel", "hybrid") and len(split.subgroups) == 2
    assert sorted(r for g in split.subgroups for r in g.robots) == list(problem.team.robot_ids)
    plan = recording.last("plan").payload.plan
    partitions = [len(s.groups) for s in plan.stations]
    assert partitions[0] == 1 and partitions[-1] == 1 and max(partitions) == 2
    split_at = partitions.index(2)
    merge_at = len(partitions) - 1 - partitions[::-1].index(2)
    assert all(p == 2 for p in partitions[split_at:merge_at + 1])
    # while split, the subgroups pass on both sides of the block (y 1.3 .. 3.9 at x 9 .. 11)
    x = plan.array
    beside = np.flatnonzero(np.abs(x[:, :, 0].mean(axis=1) - 10.0) < 0.5)
    for k in beside:
        above = x[k, :, 1] > 3.9
        below = x[k, :, 1] < 1.3
        assert above.any() and below.any() and np.all(above | below)
        groups = plan.stations[k].groups
        for group in groups:
            members = [problem.team.robot_ids.index(r) for r in group]
            assert np.all(above[members]) or np.all(below[members])


def test_the_1_2_m_corridor_keeps_the_shape_by_scaling(tmp_path):
    _, _, recording = plan_recorded("corridor-1.2-square", tmp_path / "r.mcap")
    (adaptation,) = recording.last("strategy").payload.adaptations
    assert adaptation.deformation.mode == "scale"
    verdict = recording.last("plan").payload.verdict
    assert verdict.shape_error < 0.01  # uniform scaling preserves L^


def test_the_challenge_map_splits_then_compresses_then_goes_single_file(tmp_path):
    _, _, recording = plan_recorded("challenge-square", tmp_path / "r.mcap")
    adaptations = recording.last("strategy").payload.adaptations
    assert [a.kind for a in adaptations] == ["reconfiguration", "deformation", "deformation"]
    assert [a.deformation.mode for a in adaptations[1:]] == ["scale", "line"]


def test_no_refine_and_one_attempt_is_open_loop_and_fails_with_the_best_candidate(eflux, tmp_path):
    plan = tmp_path / "plan.json"
    run = tmp_path / "r.mcap"
    result = eflux("plan", "corridor-0.7-triangle", "--no-refine", "--attempts", "1",
                   "--plan-json", plan, "-o", run)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "no admissible plan after 1 attempt(s)" in result.stderr
    data = json.loads(plan.read_text())
    assert data["admissible"] is False and data["stations"]
    recording = read(run)
    kinds = [e.kind for e in recording.events]
    assert kinds.count("candidate") == 1 and "refined" not in kinds
    assert recording.last("run_finished").payload.outcome == "no_admissible_plan"
    assert recording.last("plan").payload.verdict.blocking >= 1


def test_feedback_drives_the_next_attempt(eflux, tmp_path):
    run = tmp_path / "r.mcap"
    result = eflux("plan", "corridor-0.7-triangle", "--no-refine", "-o", run)
    assert result.returncode == 0, result.stderr
    recording = read(run)
    candidates = recording.of_kind("candidate")
    feedback = recording.of_kind("feedback")
    assert len(candidates) == 2 and len(feedback) == 1
    entry = feedback[0].payload
    assert entry.attempt == 1 and entry.blocking >= 1 and entry.mode == "local-fix"
    assert feedback[0].seq in candidates[1].derived_from
    assert "escalated A1+" in candidates[1].payload.note
    final = recording.last("plan").payload
    assert final.admissible and final.attempts == 2
    metrics = recording.last("run_finished").payload.metrics
    assert metrics["N_att"] == 2 and metrics["V_1st"] == entry.blocking


def test_the_refiner_repairs_small_violations_within_its_trust_region(tmp_path):
    problem = scenario.load("corridor-0.7-triangle")
    path = CentroidPath.from_points([problem.task.start, problem.task.goal], clearance=0.25)
    planner = Planner(problem.with_params(problem.params.override("planning", refine=False, attempts=1)),
                      REGISTRY.select({}), EventBus(lambda e: None), path=path)
    result = planner.run()
    assert not result.admissible
    candidate, verdict = result.final.plan, result.final.verdict
    validator = planner.call("validation", ValidationRequest(problem, path))
    refined = planner.call("refine", RefineRequest(problem, candidate, verdict, validator))
    after = validator.validate(refined.plan)
    assert refined.status == "solved" and after.admissible and after.score < verdict.score
    moved = np.abs(refined.plan.array - candidate.array)
    assert moved.max() <= problem.params.refine.trust_region + 1e-6
    assert np.allclose(moved[[0, -1]], 0.0)
    assert [s.groups for s in refined.plan.stations] == [s.groups for s in candidate.stations]


def test_repair_mode_is_local_for_nearly_feasible_candidates():
    from eflux_core.kernel.verdict import Verdict, Violation

    def verdict(kinds, stations=None):
        violations = [Violation(kind=k, blocking=True, robots=(), obstacle=None,
                                stations=stations, segments=None, required=None, actual=None,
                                error=0.1, message=k)
                      for k in kinds]
        return Verdict(admissible=False, blocking=len(kinds), score=len(kinds) + 0.1,
                       violations=violations, min_clearance=None, min_separation=None,
                       shape_error=None)

    assert repair_mode(None, 6) == "full-replan"
    assert repair_mode(verdict(["separation"] * 3), 6) == "local-fix"
    assert repair_mode(verdict(["separation"] * 7), 6) == "full-replan"
    assert repair_mode(verdict(["schema"]), 6) == "full-replan"  # the plan as a whole
    assert repair_mode(verdict(["schema"], stations=(4, 4)), 6) == "local-fix"  # one station


def test_the_synchronized_parameterization_cruises_within_the_limits(tmp_path):
    """The old `synchronized` plugin (the default is `time-optimal`, tests/test_timing.py)."""
    from eflux_core.kernel.contracts import StageContext, TimingRequest
    from eflux_plugins import synchronized_timing

    problem, result, _ = plan_recorded("challenge-square", tmp_path / "r.mcap")
    limits = problem.params.limits
    ctx = StageContext(problem=problem, stage="timing", plugin_id="synchronized",
                       plugin_version="", bus=EventBus(REGISTRY.notify))
    timed = synchronized_timing.parameterize(TimingRequest(problem, result.final.plan), ctx)
    times = timed.plan.times
    x = timed.plan.array
    dt = np.diff(times)
    assert times[0] == 0.0 and np.all(dt > 0)
    speed = np.linalg.norm(np.diff(x, axis=0), axis=-1) / dt[:, None]
    assert speed.max() <= limits.v_max * limits.cruise_fraction * (1 + 1e-4)  # times are rounded to µs
    assert timed.peak_speed == pytest.approx(speed.max(), rel=1e-4)
    length = np.linalg.norm(np.diff(x, axis=0), axis=-1).max(axis=1)
    lead = length / dt
    # from rest and to rest: the mean speed of the end segments is what a_max allows
    for k in (0, -1):
        assert lead[k] <= 0.5 * np.sqrt(2 * limits.a_max * length[k]) * (1 + 1e-4)
    accel = np.abs(np.diff(lead)) / (0.5 * (dt[:-1] + dt[1:]))
    assert np.percentile(accel, 95) <= limits.a_max * 1.5


class _SequentialStrategist:
    """A third-party Stage II: the deterministic strategy, but the corridor is passed by
    two pairs one after the other (a sequential split), to check that Stage III and the
    rest of Algorithm 1 take any valid A, not just the deterministic one's."""

    from eflux_core.kernel.hookspec import hookimpl

    @hookimpl
    def eflux_register_adaptation_strategies(self):
        from eflux_core.kernel.contracts import Registration

        return [Registration("pairs-in-turn", self.adapt)]

    @staticmethod
    def adapt(request, ctx):
        import attrs

        from eflux_core.model.strategy import Deformation, Reconfiguration, Subgroup
        from eflux_plugins.geometric_strategy import adapt

        strategy = adapt(request, ctx)
        (a,) = strategy.adaptations
        squeeze = Deformation(mode="compress", axis="lateral", target_width=0.95)
        pairs = Reconfiguration(split="sequential", subgroups=[
            Subgroup(id="G1", robots=("r1", "r4"), channel_offset=0.0, channel_width=1.2,
                     order=0, deformation=squeeze),
            Subgroup(id="G2", robots=("r2", "r3"), channel_offset=0.0, channel_width=1.2,
                     order=1, deformation=squeeze)])
        split = attrs.evolve(a, kind="reconfiguration", deformation=None, reconfiguration=pairs)
        return attrs.evolve(strategy, adaptations=[split])


def test_a_sequential_split_from_another_strategist_is_planned():
    problem = scenario.load("corridor-1.2-square")
    registry = load_registry(autoload=False, extra=[_SequentialStrategist()])
    bus = EventBus(lambda e: None)
    result = Planner(problem, registry.select({"strategy": "pairs-in-turn"}), bus).run()
    assert result.admissible
    plan = result.final.plan
    assert max(len(s.groups) for s in plan.stations) == 2
    x = plan.array
    inside = np.flatnonzero(np.abs(x[:, :, 0].mean(axis=1) - 10.0) < 1.0)
    front = x[inside][:, [0, 3]]
    back = x[inside][:, [1, 2]]
    # in the corridor the pairs pass one behind the other, each squeezed abreast
    assert np.all(front[..., 0].min(axis=1) - back[..., 0].max(axis=1) >= problem.team.separation)
    for pair in (front, back):
        assert np.all(np.ptp(pair[..., 1], axis=1) <= 0.95 - 2 * 0.15 + 1e-6)


@pytest.mark.parametrize("count", [12, 16])
def test_a_long_team_holds_two_columns_in_the_wide_corridor_and_a_line_only_in_the_narrow(count):
    """Twelve or sixteen robots on the challenge map: the 1.2 m corridor (w^safe 1.0 m)
    holds two files 2(r+δ) apart, so the team passes it in 2 columns, and in a line only
    through the 0.7 m one. In single file the team is longer than the gap between the
    corridors, so the two adaptations overlap: each robot holds the shape of the region it
    is in, and Stage II's own consistency check accepts that."""
    from eflux_core.kernel.contracts import PathQuery, SceneRequest, StrategyRequest
    from eflux_runtime.bench.episodes import with_team_size

    problem = with_team_size(scenario.load("challenge-square"), count, 1.5)
    planner = Planner(problem, load_registry(autoload=False).select({}), EventBus(lambda e: None))
    path = planner.call("path", PathQuery.for_centroid(problem))
    records = planner.call("analysis", AnalysisRequest(problem, path))
    scene = planner.call("scene", SceneRequest(problem, path, records))
    strategy = planner.call("strategy", StrategyRequest(problem, path, records, scene))
    assert [a.regions for a in strategy.adaptations] == [("NR1",), ("NR2",), ("NR3",)]
    split, wide, narrow = strategy.adaptations
    assert split.kind == "reconfiguration"
    assert (wide.deformation.mode, wide.deformation.columns) == ("columns", 2)
    r, separation = problem.team.robot_radius, problem.team.separation
    assert wide.deformation.target_width <= records.regions[1].safe_width
    assert wide.deformation.target_width >= separation + 2 * r
    assert narrow.deformation.mode == "line"
    assert narrow.s_begin < wide.s_end  # the adaptations overlap, and that is consistent


def test_a_team_longer_than_the_way_to_its_first_regions_holds_them_from_where_it_stands():
    """128 robots on the challenge map: the grid reaches past the first two regions'
    lead-ins, so both holds begin at γ's start. Stage II's own check takes two holds
    that begin together there as in path order (it used to refuse them)."""
    from eflux_core.kernel.contracts import PathQuery, SceneRequest, StrategyRequest
    from eflux_runtime.bench.episodes import FOOTPRINT, SCALABILITY_SCENARIO, with_team_size

    problem = with_team_size(scenario.load(SCALABILITY_SCENARIO), 128, FOOTPRINT)
    planner = Planner(problem, load_registry(autoload=False).select({}), EventBus(lambda e: None))
    path = planner.call("path", PathQuery.for_centroid(problem))
    records = planner.call("analysis", AnalysisRequest(problem, path))
    scene = planner.call("scene", SceneRequest(problem, path, records))
    strategy = planner.call("strategy", StrategyRequest(problem, path, records, scene))
    holds = [a.s_hold for a in strategy.adaptations]
    assert holds[:2] == [0.0, 0.0]
    assert all(a.s_release < b.s_release for a, b in zip(strategy.adaptations,
                                                         strategy.adaptations[1:]))
