"""Validation plugin `geometric`: the deterministic validator M of the paper's Table II.

Tool-calling checks (plain functions of the validator, also offered to LLMs):
    Point     clearance to obstacles and the boundary >= r + δ
    Path      smallest clearance along one segment or all segments of a polyline
    Snapshot  pairwise separation >= 2(r + δ), the realized L^ and λ2 of each subgroup

Plan checks on a whole candidate Π. Blocking: schema (parseable, the team's robot ids,
the same stations for every robot, finite numbers, groups that partition the team),
endpoints (start where the robots are, end in the nominal formation at the goal),
separation at every station and along every synchronized segment (closest approach of
two robots moving linearly between the same two stations), obstacle clearance, boundary
containment, segment clearance, progress along γ, centroid direction, and subgroup
connectivity. Diagnostics: temporal order, formation-shape error e_sim, smoothness.
Each violation record covers a run of consecutive stations (or segments) for one robot,
pair or obstacle, with its worst value.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from eflux_core.kernel.codec import describe_error, from_data
from eflux_core.kernel.contracts import Registration, StageContext, ValidationRequest
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.kernel.verdict import Verdict, Violation
from eflux_core.model.path import CentroidPath
from eflux_core.model.plan import WaypointPlan
from eflux_core.model.problem import Problem
from eflux_core.numerics.dynamics import segment_speeds, station_accelerations, turn_rates
from eflux_core.numerics.geometry import GEOMETRIC_TOLERANCE, World
from eflux_core.numerics.metrics import (
    algebraic_connectivity,
    disconnected,
    near_pairs,
    normalized_laplacian,
    shape_error,
    swept_pair_distances,
)

REACH_MARGIN = 0.5  # m: clearances are exact up to required + this, lower bounds beyond
SCHEMA_LIMIT = 20   # schema records kept per plan
COORDINATE_LIMIT = 1e6  # m; beyond this a coordinate is garbage, not geometry
TIME_LIMIT = 1e7  # s; beyond this a station time is garbage (and differences overflow)
PROGRESS_SLACK = 1.0  # m: a robot's progress may jump this much beyond its move and shape
LIMIT_SLACK = 1.001  # station times are written to the microsecond: limits hold to 0.1 %
#: Station times give each segment's mean speed only. A profile within ω_max and a_max at
#: every instant (the time-optimal timing slows into a corner and speeds up along a
#: segment) shows up to 1.41 ω_max and 1.83 a_max in these estimates on the built-in
#: scenarios, so turn rates and accelerations are refused beyond these multiples only.
ESTIMATE_ALLOWANCE = {"omega_max": 1.5, "a_max": 2.0}
REMEMBERED = 4  # verdicts kept for plans validated again (`GeometricValidator.validate`)


@hookimpl
def eflux_register_validators() -> list[Registration]:
    return [Registration("geometric", build_validator, "clearance, separation (swept), "
                         "progress, direction, connectivity checks")]


def build_validator(request: ValidationRequest, ctx: StageContext) -> GeometricValidator:
    return GeometricValidator(request.problem, request.path)


class GeometricValidator:
    """M, built once per problem and centroid path."""

    def __init__(self, problem: Problem, path: CentroidPath) -> None:
        self.problem = problem
        self.path = path
        self.params = problem.params.validation
        self.world = World(problem.workspace, problem.obstacles)
        team = problem.team
        self.robots = team.robot_ids
        self.clearance = team.clearance
        self.separation = team.separation
        # what the comparisons use: the scenario loader's tolerance, so that a formation it
        # accepts with robots exactly 2(r+δ) apart is not rejected by rounding here
        self._clearance_limit = team.clearance - GEOMETRIC_TOLERANCE
        self._separation_limit = team.separation - GEOMETRIC_TOLERANCE
        self.nominal = team.formation.array
        self.adjacency = team.formation.adjacency
        self.start = problem.start_positions()
        self.reach = self.clearance + REACH_MARGIN
        self._verdicts: dict[tuple, Verdict] = {}

    # ---- tool-calling checks -------------------------------------------------------------

    def check_point(self, point: Sequence[float]) -> dict[str, Any]:
        p = _finite_array(point, (2,), "point")
        obstacle = self.world.obstacle_clearance(p[None])[0]
        boundary = float(self.world.boundary_distances(p[None])[0])
        clearance, owner = self.world.clearance(p[None], self.reach)
        return {"point": p.round(4).tolist(), "ok": bool(clearance[0] >= self._clearance_limit),
                "clearance": round(float(clearance[0]), 4), "required": self.clearance,
                "nearest": self.world.owner_id(int(owner[0])),
                "obstacle_clearance": round(float(obstacle[0]), 4) if self.world.obstacles else None,
                "boundary_clearance": round(boundary, 4)}

    def check_path(self, points: Sequence[Sequence[float]]) -> dict[str, Any]:
        p = _finite_array(points, (-1, 2), "points")
        if len(p) < 2:
            raise ValueError("a path needs at least two points")
        clearance, owner = self.world.segment_clearance(p[:-1], p[1:], self.reach)
        bad = np.flatnonzero(clearance < self._clearance_limit)
        worst = int(np.argmin(clearance))
        return {"ok": not bad.size, "min_clearance": round(float(clearance[worst]), 4),
                "required": self.clearance, "worst_segment": worst,
                "violating_segments": [{"segment": int(k), "clearance": round(float(clearance[k]), 4),
                                        "nearest": self.world.owner_id(int(owner[k]))}
                                       for k in bad[:20]]}

    def check_snapshot(self, positions: Mapping[str, Sequence[float]],
                       groups: Sequence[Sequence[str]] | None = None) -> dict[str, Any]:
        ids = list(positions)
        unknown = sorted(set(ids) - set(self.robots))
        if unknown:
            raise ValueError(f"unknown robot ids {unknown}; the team is {list(self.robots)}")
        p = _finite_array([positions[r] for r in ids], (-1, 2), "positions")
        index = [self.robots.index(r) for r in ids]
        adjacency = self.adjacency[np.ix_(index, index)]
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        i, j = np.triu_indices(len(ids), 1)
        close = [{"robots": [ids[a], ids[b]], "distance": round(float(d[a, b]), 4)}
                 for a, b in zip(i, j) if d[a, b] < self._separation_limit]
        out: dict[str, Any] = {
            "ok": not close, "min_separation": round(float(d[i, j].min()), 4) if len(i) else None,
            "required": self.separation, "too_close": close,
            "laplacian": normalized_laplacian(p, adjacency).round(4).tolist(),
            "robot_order": ids}
        if len(ids) == len(self.robots):
            order = np.argsort(index)
            out["shape_error"] = round(float(shape_error(p[order], self.nominal, self.adjacency)), 5)
        lambdas = {}
        for group in groups or [ids]:
            members = [ids.index(r) for r in group if r in ids]
            lambdas[",".join(group)] = round(algebraic_connectivity(
                p[members], adjacency[np.ix_(members, members)]), 5) if len(members) > 1 else None
        out["lambda2"] = lambdas
        return out

    # ---- plan checks ---------------------------------------------------------------------

    def validate(self, plan: WaypointPlan | Mapping[str, Any]) -> Verdict:
        """The verdict on a plan; a WaypointPlan validated lately (the candidate Stage III
        chose by its score, the refiner's last pass) is not checked again. A plan that
        does not fit the schema (a robot missing at a station) is not remembered."""
        parsed, problems = self._parse(plan)
        if problems:
            return _verdict(problems[:SCHEMA_LIMIT], None, None, None)
        key = _plan_key(parsed)
        if key not in self._verdicts:
            self._verdicts[key] = self._checked(parsed)
            while len(self._verdicts) > REMEMBERED:
                self._verdicts.pop(next(iter(self._verdicts)))
        return self._verdicts[key]

    def _checked(self, parsed: WaypointPlan) -> Verdict:
        column = {r: k for k, r in enumerate(parsed.robots)}
        x = parsed.array[:, [column[r] for r in self.robots]]  # team order from here on
        violations: list[Violation] = []
        violations += self._endpoints(x)
        violations += self._timing(parsed, x)
        # pairs farther apart than this throughout cannot matter (min_separation is exact
        # below it); for large teams they are left out before anything is computed
        pairs = near_pairs(x, self.separation + REACH_MARGIN)
        station_sep, sep_records = self._separation(x, pairs)
        violations += sep_records
        swept = swept_pair_distances(x, *pairs) if len(x) > 1 else np.zeros((0, len(pairs[0])))
        violations += self._swept_separation(x, pairs, swept)
        station_ok, station_limits, clearance_records, min_clearance = self._station_clearance(x)
        violations += clearance_records
        violations += self._segment_clearance(x, station_ok, station_limits)
        violations += self._progress_and_direction(x)
        violations += self._connectivity(parsed, x)
        errors = shape_error(x, self.nominal, self.adjacency)
        violations += self._diagnostics(parsed, x, errors)
        least = swept.min(initial=np.inf) if x.shape[0] > 1 and x.shape[1] > 1 else None
        min_sep = float(min(station_sep.min(), least)) if least is not None else None
        return _verdict(violations, min_clearance, min_sep, float(errors.mean()))

    # -- parsing

    def _parse(self, plan) -> tuple[WaypointPlan | None, list[Violation]]:
        if not isinstance(plan, WaypointPlan):
            if not isinstance(plan, Mapping):
                return None, [_schema(f"a plan must be an object with robots and stations, got "
                                      f"{type(plan).__name__}")]
            data = {"robots": plan.get("robots", list(self.robots)),
                    "stations": plan.get("stations")}
            try:
                plan = from_data(WaypointPlan, data)
            except Exception as exc:
                return None, [_schema(f"the plan does not fit the schema: {describe_error(exc)}")]
        return plan, self._schema_problems(plan)

    def _schema_problems(self, plan: WaypointPlan) -> list[Violation]:
        team = set(self.robots)
        out = []
        unknown = [r for r in plan.robots if r not in team]
        missing = [r for r in self.robots if r not in set(plan.robots)]
        if unknown or missing or len(plan.robots) != len(set(plan.robots)):
            out.append(_schema(f"the plan's robots {list(plan.robots)} are not the team "
                               f"{list(self.robots)}" + (f"; unknown: {unknown}" if unknown else "")
                               + (f"; missing: {missing}" if missing else ""),
                               robots=unknown + missing))
        if len(plan.stations) < 2:
            out.append(_schema(f"a plan needs at least 2 stations, got {len(plan.stations)}"))
        for k, station in enumerate(plan.stations):
            keys = set(station.positions)
            if keys != set(plan.robots):
                odd = sorted(keys ^ set(plan.robots))
                out.append(_schema(f"station {k} has positions for {sorted(keys)}, not for exactly "
                                   f"the plan's robots (differs in {odd})", stations=(k, k),
                                   robots=odd))
                continue
            coords = np.array(list(station.positions.values()), dtype=float)
            if not np.isfinite(coords).all():
                out.append(_schema(f"station {k} has a coordinate that is not a finite number",
                                   stations=(k, k)))
            elif np.abs(coords).max(initial=0.0) > COORDINATE_LIMIT:
                out.append(_schema(f"station {k} has a coordinate beyond ±{COORDINATE_LIMIT:g} m, "
                                   f"far outside any workspace", stations=(k, k)))
            members = [r for g in station.groups for r in g]
            if sorted(members) != sorted(plan.robots):
                out.append(_schema(f"station {k}: groups {[list(g) for g in station.groups]} do "
                                   f"not partition the team {list(plan.robots)}", stations=(k, k)))
        return out

    # -- blocking geometric checks

    def _endpoints(self, x: np.ndarray) -> list[Violation]:
        out = []
        tol = self.params.endpoint_tolerance
        start_err = np.linalg.norm(x[0] - self.start, axis=1)
        far = np.flatnonzero(start_err > tol)
        if far.size:
            out.append(Violation(
                kind="endpoints", blocking=True, robots=[self.robots[i] for i in far],
                obstacle=None, stations=(0, 0), segments=None, required=tol,
                actual=_round(start_err.max()), error=_round(start_err.max() - tol),
                message=f"the first station must put every robot at its start position; "
                        f"{', '.join(self.robots[i] for i in far)} are up to "
                        f"{start_err.max():.3f} m away"))
        goal = np.asarray(self.problem.task.goal)
        centroid_err = float(np.linalg.norm(x[-1].mean(axis=0) - goal))
        residual = _rigid_residual(x[-1], self.nominal)
        last = len(x) - 1
        if centroid_err > tol or residual.max() > tol:
            worst = float(max(centroid_err, residual.max()))
            out.append(Violation(
                kind="endpoints", blocking=True, robots=[], obstacle=None, stations=(last, last),
                segments=None, required=tol, actual=_round(worst), error=_round(worst - tol),
                message=f"the last station must be the nominal formation centred on the goal "
                        f"(any orientation): its centroid is {centroid_err:.3f} m from the goal "
                        f"and a robot is {residual.max():.3f} m from its nominal slot"))
        return out

    def _separation(self, x: np.ndarray, pairs: tuple[np.ndarray, np.ndarray]
                    ) -> tuple[np.ndarray, list[Violation]]:
        i, j = pairs
        d = np.linalg.norm(x[:, i] - x[:, j], axis=-1) if len(i) else np.full((len(x), 0), np.inf)
        records = []
        for col, first, last in _runs(d < self._given_start_limits(d, self._separation_limit)):
            worst = float(d[first:last + 1, col].min())
            a, b = self.robots[i[col]], self.robots[j[col]]
            records.append(_record("separation", (a, b), None, (first, last), None,
                                   self.separation, worst,
                                   f"robots {a} and {b} are {worst:.3f} m apart at stations "
                                   f"{_span(first, last)}; they must keep 2(r+δ) = "
                                   f"{self.separation:.3f} m"))
        return (d.min(axis=1) if d.size else np.full(len(x), np.inf)), records

    def _given_start_limits(self, value: np.ndarray, limit: float) -> np.ndarray:
        """(S, K) limits on `value` (per station and pair or robot): `limit`, except where
        a start the task gives (robots stopped where they were, closer than 2(r+δ) to each
        other or r+δ to an obstacle) is already below it: there, until the value first
        reaches the limit, it may not drop below where it started."""
        limits = np.full(value.shape, limit)
        if self.problem.task.positions is None or not len(value):
            return limits
        low = value[0] < limit
        if not low.any():
            return limits
        parted = np.maximum.accumulate(value >= limit, axis=0)
        start = np.broadcast_to(value[0] - GEOMETRIC_TOLERANCE, value.shape)
        return np.where(low & ~parted, np.minimum(start, limit), limits)

    def _swept_separation(self, x: np.ndarray, pairs: tuple[np.ndarray, np.ndarray],
                          swept: np.ndarray) -> list[Violation]:
        """Pairs closer than 2(r+δ) between stations where both stations are fine;
        `swept` (S-1, P) is the closest approach of `pairs` on every segment."""
        if x.shape[0] < 2 or x.shape[1] < 2:
            return []
        i, j = pairs
        ends = np.linalg.norm(x[:, i] - x[:, j], axis=-1)
        only_between = (ends[:-1] >= self._separation_limit) & (ends[1:] >= self._separation_limit)
        records = []
        for col, first, last in _runs((swept < self._separation_limit) & only_between):
            worst = float(swept[first:last + 1, col].min())
            a, b = self.robots[i[col]], self.robots[j[col]]
            records.append(_record("swept_separation", (a, b), None, None, (first, last),
                                   self.separation, worst,
                                   f"robots {a} and {b} come within {worst:.3f} m of each other "
                                   f"while moving along segments {_span(first, last)} (both "
                                   f"stations are fine); they must keep {self.separation:.3f} m"))
        return records

    def _station_clearance(self, x: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, list[Violation], float]:
        """Whether each station keeps its clearance, the limits (S, N) it keeps to (a
        given start's own where it stopped inside the margin), the violations, and the
        least clearance."""
        s, n = x.shape[:2]
        clearance, owner = self.world.clearance(x.reshape(-1, 2), self.reach)
        clearance, owner = clearance.reshape(s, n), owner.reshape(s, n)
        limits = self._given_start_limits(clearance, self._clearance_limit)
        ok = clearance >= limits
        records = []
        for robot in range(n):
            for first, last, who in _owner_runs(~ok[:, robot], owner[:, robot]):
                worst = float(clearance[first:last + 1, robot].min())
                what = self.world.owner_id(who)
                boundary = what == "boundary"
                kind = "boundary" if boundary else "obstacle_clearance"
                where = ("outside the workspace" if boundary and worst < 0 else
                         f"inside obstacle {what}" if worst < 0 else
                         f"{worst:.3f} m from {'the boundary' if boundary else 'obstacle ' + what}")
                records.append(_record(kind, (self.robots[robot],), what, (first, last), None,
                                       self.clearance, worst,
                                       f"robot {self.robots[robot]} is {where} at stations "
                                       f"{_span(first, last)}; it must keep r+δ = "
                                       f"{self.clearance:.3f} m"))
        return ok, limits, records, float(clearance.min())

    def _segment_clearance(self, x: np.ndarray, station_ok: np.ndarray,
                           station_limits: np.ndarray) -> list[Violation]:
        """Segments between clear stations that pass closer: a segment keeps the lower of
        its stations' limits (a robot stepping out of the margin it stopped in may pass
        as close as it started, no closer)."""
        s, n = x.shape[:2]
        if s < 2:
            return []
        a = x[:-1].reshape(-1, 2)
        b = x[1:].reshape(-1, 2)
        clearance, owner = self.world.segment_clearance(a, b, self.reach)
        clearance, owner = clearance.reshape(s - 1, n), owner.reshape(s - 1, n)
        between = station_ok[:-1] & station_ok[1:]
        limit = np.minimum(station_limits[:-1], station_limits[1:])
        records = []
        for robot in range(n):
            bad = (clearance[:, robot] < limit[:, robot]) & between[:, robot]
            for first, last, who in _owner_runs(bad, owner[:, robot]):
                worst = float(clearance[first:last + 1, robot].min())
                what = self.world.owner_id(who)
                records.append(_record("segment_clearance", (self.robots[robot],), what, None,
                                       (first, last), self.clearance, worst,
                                       f"robot {self.robots[robot]} passes {worst:.3f} m from "
                                       f"{'the boundary' if what == 'boundary' else 'obstacle ' + what} "
                                       f"between stations along segments {_span(first, last)} "
                                       f"(the stations themselves are clear); it must keep "
                                       f"{self.clearance:.3f} m"))
        return records

    def _progress_and_direction(self, x: np.ndarray) -> list[Violation]:
        centroid = x.mean(axis=1)
        s = self.path.project(centroid)
        records = []
        tol = self.params.progress_tolerance
        # the team's progress is its robots' mean progress along γ: in a U-turn a long
        # team's centroid lies between the legs, and its projection flips from one to the
        # other while every robot goes on along its own way
        slack = float(np.abs(self.nominal).max(initial=0.0)) + PROGRESS_SLACK
        mean = robot_progress(self.path, self.world, x, slack).mean(axis=1)
        behind = np.maximum.accumulate(mean) - mean
        for _, first, last in _runs((behind > tol)[:, None]):
            worst = float(behind[first:last + 1].max())
            records.append(_record("progress", (), None, (first, last), None, tol, -worst,
                                   f"the team goes back along γ by {worst:.2f} m at "
                                   f"stations {_span(first, last)} (at most {tol:.2f} m allowed)",
                                   error=worst - tol))
        motion = np.diff(centroid, axis=0)
        length = np.linalg.norm(motion, axis=1)
        tangent = self.path.advance_directions(s)
        cos = np.einsum("ij,ij->i", motion, tangent) / np.maximum(length, 1e-12)
        angle = np.arccos(np.clip(cos, -1.0, 1.0))
        limit = self.params.direction_tolerance
        bad = (angle > limit) & (length > 0.02)
        for _, first, last in _runs(bad[:, None]):
            # not a few centimetres astray, nor the centroid crossing between the legs of a
            # U-turn while the robots go on along γ all the same
            if float(length[first:last + 1].sum()) <= tol or mean[last + 1] > mean[first]:
                continue
            worst = float(angle[first:last + 1].max())
            records.append(_record("direction", (), None, None, (first, last), limit, -worst,
                                   f"the team centroid moves {math.degrees(worst):.0f} degrees "
                                   f"away from γ's direction along segments {_span(first, last)} "
                                   f"(at most {math.degrees(limit):.0f} allowed)",
                                   error=worst - limit))
        return records

    def _connectivity(self, plan: WaypointPlan, x: np.ndarray) -> list[Violation]:
        records = []
        team_index = {r: k for k, r in enumerate(self.robots)}
        by_group: dict[tuple[str, ...], list[int]] = {}
        for k, station in enumerate(plan.stations):
            for group in station.groups:
                if len(group) > 1:
                    by_group.setdefault(tuple(sorted(group)), []).append(k)
        for group, stations in by_group.items():
            members = [team_index[r] for r in group]
            adjacency = self.adjacency[np.ix_(members, members)]
            bad = np.zeros(len(plan.stations), dtype=bool)
            bad[stations] = disconnected(x[np.ix_(stations, members)], adjacency)
            for _, first, last in _runs(bad[:, None]):
                records.append(_record("connectivity", group, None, (first, last), None, 0.0, 0.0,
                                       f"subgroup {', '.join(group)} is not connected under the "
                                       f"formation topology at stations {_span(first, last)} "
                                       f"(λ2 = 0); add edges or regroup", error=1.0))
        return records

    # -- time, where the plan has station times

    def _timing(self, plan: WaypointPlan, x: np.ndarray) -> list[Violation]:
        """Times finite, from 0 and increasing; then every robot within v_max, ω_max and
        a_max of Θ.limits on every segment."""
        times = plan.times
        if times is None:
            untimed = [k for k, s in enumerate(plan.stations) if s.t is None]
            if len(untimed) == len(plan.stations):
                return []
            return [_record("timing", (), None, (untimed[0], untimed[-1]), None, 0.0, 0.0,
                            f"stations {', '.join(map(str, untimed[:10]))} have no time t "
                            f"while the others have one; time every station or none",
                            error=1.0)]
        out = [_record("timing", (), None, (first, last), None, 0.0, 0.0,
                       f"the time of stations {_span(first, last)} is not a finite number "
                       f"of seconds up to {TIME_LIMIT:g}", error=1.0)
               for _, first, last in _runs(~(np.abs(times) <= TIME_LIMIT))]
        if out:
            return out
        if abs(times[0]) > 1e-6:
            out.append(_record("timing", (), None, (0, 0), 0.0, float(times[0]), 0.0,
                               f"the first station's time is {times[0]:g} s; times start at 0",
                               error=abs(float(times[0]))))
        for _, first, last in _runs(np.diff(times) <= 0):
            out.append(_record("timing", (), None, (first, last + 1), None, 0.0, 0.0,
                               f"station times do not increase over segments "
                               f"{_span(first, last)}", error=1.0))
        return out or self._dynamics(x, times)

    def _dynamics(self, x: np.ndarray, times: np.ndarray) -> list[Violation]:
        limits, out = self.problem.params.limits, []
        with np.errstate(over="ignore"):  # a speed of inf is above v_max, and says so
            rates = (segment_speeds(x, times), turn_rates(x, times),
                     station_accelerations(x, times))
        for values, limit, what, unit, key, per_segment in (
                (rates[0], limits.v_max, "speed", "m/s", "v_max", True),
                (rates[1], limits.omega_max, "turn rate", "rad/s", "omega_max", True),
                (rates[2], limits.a_max, "acceleration", "m/s^2", "a_max", False)):
            allowed = limit * ESTIMATE_ALLOWANCE.get(key, 1.0) * LIMIT_SLACK
            for col, first, last in _runs(values > allowed):
                worst, rid = float(values[first:last + 1, col].max()), self.robots[col]
                where = (f"over segments {_span(first, last)}" if per_segment
                         else f"at stations {_span(first, last)}")
                out.append(_record(
                    "dynamics", (rid,), None, (first, last + 1) if per_segment else (first, last),
                    (first, last) if per_segment else None, limit, worst,
                    f"robot {rid}'s {what} reaches {worst:.4g} {unit} {where}, above "
                    f"Θ.limits.{key} = {limit:g} {unit}"
                    + (f" (by more than the {allowed / limit:.2g}x that station times leave "
                       f"open)" if key in ESTIMATE_ALLOWANCE else ""), error=worst - limit))
        return out

    # -- diagnostics

    def _diagnostics(self, plan: WaypointPlan, x: np.ndarray, errors: np.ndarray) -> list[Violation]:
        out = []
        limit = self.problem.params.strategy.max_distortion
        for _, first, last in _runs((errors > limit)[:, None]):
            worst = float(errors[first:last + 1].max())
            out.append(_diagnostic("formation_shape", (), (first, last), limit, worst,
                                   f"formation-shape error e_sim reaches {worst:.3f} at stations "
                                   f"{_span(first, last)} (above {limit:.3f})"))
        out += self._smoothness(x)
        return out

    def _smoothness(self, x: np.ndarray) -> list[Violation]:
        if len(x) < 3:
            return []
        step = np.diff(x, axis=0)                               # (S-1, N, 2)
        length = np.linalg.norm(step, axis=-1)
        heading = np.arctan2(step[..., 1], step[..., 0])
        turn = np.abs(np.angle(np.exp(1j * np.diff(heading, axis=0))))   # (S-2, N)
        moving = (length[:-1] > 0.01) & (length[1:] > 0.01)
        sharp = (turn > self.params.turn_limit) & moving
        ratio = np.maximum(length[1:], 1e-9) / np.maximum(length[:-1], 1e-9)
        jump = ((ratio > 4) | (ratio < 0.25)) & (np.maximum(length[1:], length[:-1]) > 0.1)
        out = []
        for robot in range(x.shape[1]):
            rid = self.robots[robot]
            for _, first, last in _runs(sharp[:, robot:robot + 1]):
                worst = float(turn[first:last + 1, robot].max())
                out.append(_diagnostic("smoothness", (rid,), (first + 1, last + 1),
                                       self.params.turn_limit, worst,
                                       f"robot {rid} turns by up to {math.degrees(worst):.0f} "
                                       f"degrees at stations {_span(first + 1, last + 1)}"))
            jumps = int(jump[:, robot].sum())
            if jumps:
                out.append(_diagnostic("smoothness", (rid,), None, None, float(jumps),
                                       f"robot {rid}'s step length changes more than fourfold "
                                       f"at {jumps} station(s)"))
        return out


# ---- helpers ---------------------------------------------------------------------------------


def robot_progress(path: CentroidPath, world: World, x: np.ndarray, slack: float) -> np.ndarray:
    """(S, N) each robot's arc length along γ at each station: its closest point of γ,
    except where that jumps, through an obstacle, by more than the robot moved plus
    `slack` since the last station; then the closest point in sight within that reach of
    where it was (a robot beside a thin wall keeps to its own leg of γ, not the leg
    behind the wall)."""
    arc = path.project(x.reshape(-1, 2)).reshape(x.shape[:2])
    reach = np.linalg.norm(np.diff(x, axis=0), axis=-1) + slack
    for k in range(1, len(x)):
        jumps = np.flatnonzero(np.abs(arc[k] - arc[k - 1]) > reach[k - 1])
        if not len(jumps):
            continue
        jumps = jumps[~world.sees(x[k, jumps], path.at(arc[k, jumps]))]
        if len(jumps):
            arc[k, jumps] = _in_sight_near(path, world, x[k, jumps], arc[k - 1, jumps],
                                           reach[k - 1, jumps], arc[k, jumps])
    return arc


def _in_sight_near(path: CentroidPath, world: World, points: np.ndarray, near: np.ndarray,
                   reach: np.ndarray, otherwise: np.ndarray) -> np.ndarray:
    """Arc length of the closest point of γ within `reach` of arc length `near` that
    each point sees; `otherwise` where none does."""
    a, b = path.array[:-1], path.array[1:]
    ab = b - a
    length = np.maximum(np.linalg.norm(ab, axis=1), 1e-12)
    low = np.clip((near - reach)[:, None] - path.s[:-1], 0.0, length) / length   # (P, M)
    high = np.clip((near + reach)[:, None] - path.s[:-1], 0.0, length) / length
    f = np.einsum("pmj,mj->pm", points[:, None, :] - a, ab) / length ** 2
    f = np.clip(f, low, high)
    closest = a + f[..., None] * ab
    d2 = np.sum((points[:, None, :] - closest) ** 2, axis=-1)
    inside = (path.s[1:] >= (near - reach)[:, None]) & (path.s[:-1] <= (near + reach)[:, None])
    seen = world.sees(np.repeat(points, len(a), axis=0), closest.reshape(-1, 2))
    d2 = np.where(inside & seen.reshape(d2.shape), d2, np.inf)
    k = np.argmin(d2, axis=1)
    rows = np.arange(len(points))
    found = np.isfinite(d2[rows, k])
    return np.where(found, path.s[k] + f[rows, k] * length[k], otherwise)


def _finite_array(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float).reshape(shape)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be {'[x, y]' if shape == (2,) else 'a list of [x, y]'}") from exc
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must hold finite numbers")
    return a


def _runs(mask: np.ndarray) -> list[tuple[int, int, int]]:
    """(column, first, last) of every maximal run of True down each column of (S, C)."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim == 1:
        mask = mask[:, None]
    out = []
    for col in np.flatnonzero(mask.any(axis=0)):
        padded = np.concatenate([[0], mask[:, col].astype(np.int8), [0]])
        edges = np.diff(padded)
        for first, end in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
            out.append((int(col), int(first), int(end - 1)))
    return out


def _owner_runs(mask: np.ndarray, owner: np.ndarray) -> list[tuple[int, int, int]]:
    """Runs of True in mask (S,) during which the owner stays the same."""
    out = []
    for _, first, last in _runs(mask[:, None]):
        k = first
        for m in range(first + 1, last + 2):
            if m > last or owner[m] != owner[k]:
                out.append((k, m - 1, int(owner[k])))
                k = m
    return out


def _rigid_residual(points: np.ndarray, nominal: np.ndarray) -> np.ndarray:
    """Distance of each point from the nominal offsets after the best rotation and
    translation (2-D Kabsch, no scaling)."""
    p = points - points.mean(axis=0)
    q = nominal - nominal.mean(axis=0)
    h = q.T @ p
    u, _, vt = np.linalg.svd(h)
    rotation = (u @ vt).T
    if np.linalg.det(rotation) < 0:
        vt[-1] *= -1
        rotation = (u @ vt).T
    fitted = q @ rotation.T
    return np.linalg.norm(p - fitted, axis=1)


def _round(v: float) -> float:
    return round(float(v), 5)


def _span(first: int, last: int) -> str:
    return str(first) if first == last else f"{first}-{last}"


def _record(kind: str, robots, obstacle, stations, segments, required: float, actual: float,
            message: str, error: float | None = None) -> Violation:
    return Violation(kind=kind, blocking=True, robots=tuple(robots), obstacle=obstacle,
                     stations=stations, segments=segments, required=_round(required),
                     actual=_round(actual),
                     error=_round(required - actual if error is None else error), message=message)


def _diagnostic(kind: str, robots, stations, required, actual, message: str) -> Violation:
    return Violation(kind=kind, blocking=False, robots=tuple(robots), obstacle=None,
                     stations=stations, segments=None,
                     required=None if required is None else _round(required),
                     actual=None if actual is None else _round(actual), error=0.0, message=message)


def _schema(message: str, *, stations=None, robots=()) -> Violation:
    return Violation(kind="schema", blocking=True, robots=tuple(robots), obstacle=None,
                     stations=stations, segments=None, required=None, actual=None, error=1.0,
                     message=message)


def _verdict(violations: list[Violation], min_clearance, min_separation, shape) -> Verdict:
    blocking = [v for v in violations if v.blocking]
    total = sum(max(v.error, 0.0) for v in blocking)
    score = len(blocking) + total / (1.0 + total)
    return Verdict(admissible=not blocking, blocking=len(blocking), score=_round(score),
                   violations=violations,
                   min_clearance=None if min_clearance is None else _round(min_clearance),
                   min_separation=None if min_separation is None else _round(min_separation),
                   shape_error=None if shape is None else _round(shape))


def _plan_key(plan: WaypointPlan) -> tuple:
    """What a verdict depends on: the robots, every station's positions (digested), groups
    and time."""
    digest = hashlib.blake2b(np.ascontiguousarray(plan.array).tobytes(), digest_size=16)
    return (plan.robots, digest.digest(), tuple(s.groups for s in plan.stations),
            tuple(s.t for s in plan.stations))
