"""Adaptation strategy plugin `geometric` (Stage II, deterministic): C -> A.

The paper's decision rule, made exact. Neighbouring regions that are `continuous` form
one adaptation, so the team does not adapt and recover back and forth; `progressive`
neighbours are chained (the shape changes from one to the next without recovering).
For each adaptation, with w^safe the safe width of its narrowest region:

1. deformation is the default. The candidates, least distorting first: shift the nominal
   formation sideways inside γ's channel (scale 1); scale it uniformly; compress it
   laterally (stretching it along γ just enough to keep 2(r+δ) between robots; sheared
   in a chicane); k columns side by side, as many as fit (the tightest lattice of the
   formation a passage of that width holds: (k-1)·(2(r+δ) + slack) + 2r <= w^safe less
   the slack); a single-file line. Connected deformation is width-admissible when
   w^safe >= 2r; a candidate fits when its footprint is at most w^safe minus the slack.
2. the first candidate that fits is kept if its shape error e_sim is at most
   Θ.strategy.max_distortion.
3. otherwise, where the region is a dual bypass (traversable channels on both sides of
   one obstacle), the team reconfigures: a parallel split, robots grouped by the channel
   nearest their lateral slot, each subgroup deformed to fit its channel (columns where
   it holds more than one file, a hybrid split when a subgroup must go single file),
   merging behind the obstacle.
4. otherwise the first candidate that fits is kept anyway: columns before a line, which
   only goes where nothing wider fits (a line always fits along γ, whose clearance is
   r + δ).

Funnels get progressive scaling: the hold starts at the narrowest point, so the shape
shrinks along with the passage. Each adaptation is scheduled with Θ.strategy.lead_in
before and Θ.strategy.recovery after the region, plus the extra length of the adapted
shape, so it is held whenever any robot is in the region. A team longer than the gap
between two regions holds both at once (their holds overlap): each robot is in the
shape of the region it is in (Stage III gives every robot its own lane), so the team
does not take the tighter region's shape through both.
"""

from __future__ import annotations

import attrs
import numpy as np
from attrs import frozen

from eflux_core.kernel.contracts import Registration, StageContext, StrategyRequest
from eflux_core.kernel.errors import PlanningFailed
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.regions import Channel, NarrowRegion
from eflux_core.model.scene import RegionContext
from eflux_core.model.strategy import (
    Adaptation,
    AdaptationStrategy,
    Deformation,
    Reconfiguration,
    Subgroup,
)
from eflux_core.numerics.bypass import ChannelJoins
from eflux_core.numerics.shapes import (
    columns_fitting,
    columns_width,
    deformed,
    distortion,
    footprint_width,
)
from eflux_core.numerics.strategy_checks import check_strategy
from eflux_plugins.geometric_scene import Joins, bypass_channels, path_channel

CHICANE_SHEAR = 0.4  # shear factor tried in chicanes


@hookimpl
def eflux_register_adaptation_strategies() -> list[Registration]:
    return [Registration("geometric", adapt, "deterministic Stage II: the paper's decision rule")]


@frozen
class Cluster:
    """Neighbouring regions handled by one adaptation."""

    regions: tuple[NarrowRegion, ...]
    contexts: tuple[RegionContext, ...]

    @property
    def start(self) -> float:
        return self.regions[0].arc_range[0]

    @property
    def end(self) -> float:
        return self.regions[-1].arc_range[1]

    @property
    def binding(self) -> NarrowRegion:
        return min(self.regions, key=lambda r: r.safe_width)

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.regions)

    def context(self, region: NarrowRegion) -> RegionContext:
        return self.contexts[self.regions.index(region)]


def adapt(request: StrategyRequest, ctx: StageContext) -> AdaptationStrategy:
    problem, records, scene = request.problem, request.records, request.scene
    params = ctx.params.strategy
    trace = [f"path: γ {request.path.length:.2f} m, {len(records.regions)} narrow region(s); "
             f"W_nom {problem.team.nominal_width():.2f} m, 2r {2 * problem.team.robot_radius:.2f} m"]
    clusters = cluster_regions(records.regions, scene.regions)
    if any(len(c.regions) > 1 for c in clusters):
        trace.append("grouping: " + "; ".join("+".join(c.ids) for c in clusters if len(c.regions) > 1)
                     + " are continuous and adapt once")
    clusters, adaptations = plan_clusters(clusters, problem, params, request.path.length, trace,
                                          ChannelJoins(problem, request.path))
    adaptations = chain_progressive(adaptations, clusters)
    strategy = AdaptationStrategy(adaptations=adaptations, trace=trace, checks=())
    problems, checks = check_strategy(strategy, records, problem.team, request.path.length)
    if problems:  # the rule above should never produce these: report, don't execute
        raise PlanningFailed("the deterministic strategy failed its own consistency check: "
                             + "; ".join(problems))
    return attrs.evolve(strategy, checks=checks)


def cluster_regions(regions, contexts) -> list[Cluster]:
    clusters: list[list[int]] = []
    for k in range(len(regions)):
        if clusters and regions[k - 1].relation_to_next == "continuous":
            clusters[-1].append(k)
        else:
            clusters.append([k])
    return [Cluster(tuple(regions[i] for i in c), tuple(contexts[i] for i in c)) for c in clusters]


def plan_clusters(clusters: list[Cluster], problem, params, length: float,
                  trace: list[str], joins: Joins | None = None
                  ) -> tuple[list[Cluster], list[Adaptation]]:
    """One adaptation per cluster. Where a team is longer than the gap between two
    regions, the two holds overlap: each robot then holds the shape of the region it is
    in (Stage III gives every robot its own lane), so the team need not take the tighter
    region's shape through both."""
    adaptations = [plan_cluster(k, c, problem, params, length, trace, joins)
                   for k, c in enumerate(clusters)]
    return clusters, adaptations


# ---- one adaptation ---------------------------------------------------------------------------


def plan_cluster(k: int, cluster: Cluster, problem, params, length: float,
                 trace: list[str], joins: Joins | None = None) -> Adaptation:
    team = problem.team
    offsets = team.formation.array
    binding = cluster.binding
    pattern = cluster.context(binding).pattern
    limit = binding.safe_width - params.width_slack
    options = deformation_candidates(offsets, binding, pattern, team, params)
    fitting = [(d, shape, e) for d, shape, e in options if footprint_width(shape, team.robot_radius) <= limit + 1e-9]
    note = (f"{'+'.join(cluster.ids)}: {pattern.replace('_', ' ')}, w^safe {binding.safe_width:.2f} m "
            f"(ρ {binding.width_ratio:.2f})")
    tried = ", ".join(f"{_mode_name(d)} e_sim {e:.3f}" for d, _, e in fitting) or "none fits"
    if fitting and fitting[0][2] <= params.max_distortion:
        chosen = fitting[0]
        trace.append(f"{note}; candidates {tried}; keep the connected {_mode_name(chosen[0])} "
                     f"(e_sim {chosen[2]:.3f} <= {params.max_distortion:.2f})")
        return deformation_adaptation(k, cluster, chosen, offsets, pattern, params, length)
    lanes = bypass_channels(binding, team.separation, joins)
    if lanes:
        trace.append(f"{note}; candidates {tried}; the connected shape would distort too much "
                     f"and {len(lanes)} channels pass the obstacle: split")
        return reconfiguration_adaptation(k, cluster, lanes, problem, params, length, trace)
    if not fitting:
        raise PlanningFailed(f"no connected deformation fits {'+'.join(cluster.ids)} (w^safe "
                             f"{binding.safe_width:.2f} m) and it offers no bypass channels")
    chosen = fitting[0]
    trace.append(f"{note}; candidates {tried}; no bypass channels, so keep the first that fits "
                 f"of scale, compress, shear, columns (most first) and line: the "
                 f"{_mode_name(chosen[0])}, despite e_sim {chosen[2]:.3f}")
    return deformation_adaptation(k, cluster, chosen, offsets, pattern, params, length)


def deformation_candidates(offsets: np.ndarray, region: NarrowRegion, pattern: str, team,
                           params) -> list[tuple[Deformation, np.ndarray, float]]:
    """(deformation, held offsets, e_sim) for each mode that keeps the separation, least
    distorting first; the lateral bias centres the shape in γ's channel where needed."""
    r = team.robot_radius
    target = min(team.nominal_width(), region.safe_width - params.width_slack)
    modes: list[tuple[str, str, float, float, int]] = [
        ("scale", "both", team.nominal_width(), 0.0, 0), ("scale", "both", target, 0.0, 0),
        ("compress", "lateral", target, 0.0, 0)]
    if pattern == "chicane":
        turn = np.sign(region.heading_change) or 1.0
        modes.append(("shear", "lateral", target, -turn * CHICANE_SHEAR, 0))
    most = min(columns_fitting(target, r, team.separation), len(offsets) // 2)
    modes += [("columns", "lateral", columns_width(k, r, team.separation), 0.0, k)
              for k in range(most, 1, -1)]
    modes.append(("line", "lateral", 2 * r, 0.0, 0))
    out = []
    adjacency = team.formation.adjacency
    for mode, axis, width, shear, files in modes:
        trial = Deformation(mode=mode, axis=axis, target_width=round(width, 6), shear=shear,
                            columns=files)
        shape = deformed(offsets, trial, r, team.separation)
        if shape is None:
            continue
        bias = lateral_bias(path_channel(region), footprint_width(shape, r), team.safety_margin,
                            params.width_slack)
        trial = attrs.evolve(trial, target_width=round(footprint_width(shape, r), 6),
                             lateral_bias=round(bias, 6))
        out.append((trial, shape, distortion(offsets, shape, adjacency)))
    return out


def _mode_name(d: Deformation) -> str:
    return f"{d.columns} columns" if d.mode == "columns" else d.mode


def lateral_bias(channel: Channel | None, width: float, margin: float, slack: float) -> float:
    """The smallest sideways shift that puts a footprint of `width` inside the channel with
    the safety margin on both sides (0 if it already fits)."""
    if channel is None:
        return 0.0
    lo = channel.offset_min + margin + slack + width / 2
    hi = channel.offset_max - margin - slack - width / 2
    if lo > hi:  # too wide for the channel: centring it is the best it can do
        return float(channel.center_offset)
    return float(np.clip(0.0, lo, hi))


def _extent(shape: np.ndarray) -> tuple[float, float]:
    """How far the shape reaches ahead of and behind its centre along γ."""
    return float(shape[:, 0].max()), float(-shape[:, 0].min())


def deformation_adaptation(k: int, cluster: Cluster, chosen, offsets: np.ndarray, pattern: str,
                           params, length: float) -> Adaptation:
    deformation, shape, e = chosen
    front_nom, back_nom = _extent(offsets)
    front, back = _extent(shape)
    s_hold = cluster.start + front_nom - front
    first = cluster.regions[0]
    if pattern == "funnel" and cluster.binding is first and first.left_obstacles and \
            first.right_obstacles:
        # a funnel may be entered nominal and reshaped where it is narrowest; not when
        # earlier regions of the cluster need the shape first, nor where a wall bounds it
        # on one side only: there γ runs close to that wall, not between two that close
        # in, and the shape is short of room from the region's start (maze-10)
        s_hold = max(s_hold, cluster.binding.min_width_s - front)
    s_release = cluster.end - back_nom + back
    s_hold, s_release = min(s_hold, s_release), max(s_hold, s_release)
    s_begin = max(0.0, s_hold - params.lead_in - (front - front_nom if front > front_nom else 0.0))
    s_end = min(length, s_release + params.recovery + max(back - back_nom, 0.0))
    return Adaptation(id=f"A{k + 1}", regions=cluster.ids, kind="deformation",
                      s_begin=round(s_begin, 6), s_hold=round(max(s_hold, s_begin), 6),
                      s_release=round(min(s_release, s_end), 6), s_end=round(s_end, 6),
                      deformation=deformation,
                      rationale=f"{deformation.mode} to a {deformation.target_width:.2f} m footprint "
                                f"(bias {deformation.lateral_bias:+.2f} m), e_sim {e:.3f}")


def reconfiguration_adaptation(k: int, cluster: Cluster, lanes: list[Channel], problem, params,
                               length: float, trace: list[str]) -> Adaptation:
    team = problem.team
    offsets = team.formation.array
    if len(lanes) > 2:  # keep γ's lane and its wider neighbour
        own = path_channel(cluster.binding)
        others = sorted((c for c in lanes if c is not own), key=lambda c: -c.width)
        lanes = sorted([own, others[0]], key=lambda c: c.offset_min)
    own = path_channel(cluster.binding)
    keys = lateral_keys(problem, cluster.binding, offsets)
    groups = (problem.task.positions is not None and lanes_standing_in(keys, lanes)) or \
        split_by_lane(keys, lanes, lanes.index(own) if own in lanes else 0)
    subgroups, hybrid = [], False
    for g, (lane, members) in enumerate(zip(lanes, groups)):
        ids = tuple(team.robot_ids[i] for i in members)
        local = subgroup_deformation(offsets[members], lane, team, params)
        hybrid = hybrid or (local is not None and local.mode == "line")
        subgroups.append(Subgroup(id=f"G{g + 1}", robots=ids, channel_offset=round(lane.center_offset, 6),
                                  channel_width=round(lane.width, 6), order=0, deformation=local))
    split = "hybrid" if hybrid else "parallel"
    trace.append(f"{'+'.join(cluster.ids)}: {split} split " + "; ".join(
        f"{s.id} {','.join(s.robots)} through the {s.channel_width:.2f} m channel at "
        f"{s.channel_offset:+.2f} m" + (f" as {_mode_name(s.deformation)}" if s.deformation else "")
        for s in subgroups))
    s_begin = max(0.0, cluster.start - params.lead_in)
    s_end = min(length, cluster.end + params.recovery)
    return Adaptation(id=f"A{k + 1}", regions=cluster.ids, kind="reconfiguration",
                      s_begin=round(s_begin, 6), s_hold=round(max(cluster.start, s_begin), 6),
                      s_release=round(min(cluster.end, s_end), 6), s_end=round(s_end, 6),
                      reconfiguration=Reconfiguration(split=split, subgroups=subgroups),
                      rationale=f"{split} split into {len(subgroups)} subgroups around "
                                f"{_splitting_obstacle(lanes)}, merging at s {s_end:.2f} m")


def lateral_keys(problem, region: NarrowRegion, offsets: np.ndarray) -> np.ndarray:
    """How far left each robot is: its nominal slot, or, when the team replans from where
    it stopped, its actual offset across γ at the bottleneck (so nobody crosses over)."""
    if problem.task.positions is None:
        return offsets[:, 1]
    section = region.cross_section
    normal = np.array([-np.sin(section.heading), np.cos(section.heading)])
    actual = np.array([problem.task.positions[r] for r in problem.team.robot_ids])
    return (actual - np.asarray(section.point)) @ normal


def lanes_standing_in(keys: np.ndarray, lanes: list[Channel]) -> list[np.ndarray] | None:
    """Robot indices per lane when each robot keeps the lane it stands across from (a
    team replanning from where it stopped, already split around the obstacle, does not
    send a robot through it to the other side); None when a lane would stay empty."""
    centre = np.array([lane.center_offset for lane in lanes])
    inside = np.array([[lane.offset_min <= k <= lane.offset_max for lane in lanes] for k in keys])
    nearest = np.where(inside.any(axis=1), inside.argmax(axis=1),
                       np.abs(keys[:, None] - centre[None]).argmin(axis=1))
    groups = [np.flatnonzero(nearest == g) for g in range(len(lanes))]
    return groups if all(len(g) for g in groups) else None


def split_by_lane(keys: np.ndarray, lanes: list[Channel], own: int) -> list[np.ndarray]:
    """Robot indices per lane (lanes right to left): robots ordered by how far left they
    are, shared in proportion to the lanes' widths, at least one each; a robot left over
    by the proportion goes to γ's own lane (`own`), the one the team is already heading for."""
    order = np.argsort(keys, kind="stable")  # right to left
    n = len(order)
    share = n * np.array([lane.width for lane in lanes]) / sum(lane.width for lane in lanes)
    counts = np.maximum(1, np.floor(share + 1e-9).astype(int))
    while counts.sum() > n:
        counts[np.argmax(counts)] -= 1
    while counts.sum() < n:
        remainder = share - counts
        best = np.flatnonzero(remainder >= remainder.max() - 1e-9)
        counts[own if own in best else best[0]] += 1
    return np.split(order, np.cumsum(counts)[:-1])


def subgroup_deformation(offsets: np.ndarray, lane: Channel, team, params) -> Deformation | None:
    """None if the subgroup fits its lane as it is, else the least distorting fitting shape."""
    local = offsets - offsets.mean(axis=0)
    limit = lane.width - 2 * team.safety_margin - params.width_slack
    if footprint_width(local, team.robot_radius) <= limit:
        return None
    r, separation = team.robot_radius, team.separation
    most = min(columns_fitting(limit, r, separation), len(local) // 2)
    trials = [Deformation(mode="compress", axis="lateral", target_width=round(limit, 6))]
    trials += [Deformation(mode="columns", axis="lateral", columns=k,
                           target_width=round(columns_width(k, r, separation), 6))
               for k in range(most, 1, -1)]
    trials.append(Deformation(mode="line", axis="lateral", target_width=round(2 * r, 6)))
    for trial in trials:
        shape = deformed(local, trial, r, separation)
        if shape is not None and footprint_width(shape, r) <= limit + 1e-9:
            return trial
    return Deformation(mode="line", axis="lateral", target_width=round(2 * team.robot_radius, 6))


def _splitting_obstacle(lanes: list[Channel]) -> str:
    return lanes[0].left_obstacle if len(lanes) > 1 else "the obstacle"


# ---- schedule and checks ---------------------------------------------------------------------


def chain_progressive(adaptations: list[Adaptation], clusters: list[Cluster]) -> list[Adaptation]:
    """Progressive neighbours change shape from one to the next without recovering: the
    first's release window becomes the second's lead-in."""
    out = list(adaptations)
    for k in range(len(out) - 1):
        if clusters[k].regions[-1].relation_to_next != "progressive":
            continue
        if "reconfiguration" in (out[k].kind, out[k + 1].kind):
            continue
        a, b = out[k], out[k + 1]
        if b.s_hold <= a.s_release:
            continue
        out[k] = attrs.evolve(a, s_end=b.s_hold)
        out[k + 1] = attrs.evolve(b, s_begin=a.s_release)
    return out
