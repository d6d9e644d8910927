"""The grounding as prompt text: the problem I, the path γ and the records B, with every
number written the way the checks read it back (`num`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np
from attrs import frozen

from eflux_core.kernel.codec import to_data
from eflux_core.model.path import CentroidPath
from eflux_core.model.problem import Obstacle, Problem
from eflux_core.model.regions import EnvironmentRecords, NarrowRegion
from eflux_core.numerics.geometry import World
from eflux_core.numerics.strategy_checks import num


def pt(p: Sequence[float]) -> str:
    return f"[{num(p[0])}, {num(p[1])}]"


def pts(points: Sequence[Sequence[float]]) -> str:
    return "[" + ", ".join(pt(p) for p in points) + "]"


def workspace_text(problem: Problem) -> str:
    return pts(problem.workspace.boundary)


def team_text(problem: Problem, records: EnvironmentRecords) -> str:
    team = problem.team
    formation = team.formation
    n = formation.count
    offsets = ", ".join(f"{rid} {pt(o)}" for rid, o in zip(formation.robot_ids, formation.offsets))
    complete = len(formation.edges) == n * (n - 1) // 2
    topology = "the complete graph" if complete else \
        "edges " + ", ".join(f"{a}-{b}" for a, b in formation.edges)
    return (f"{n} robots ({', '.join(formation.robot_ids)}) of radius r = {num(team.robot_radius)} m "
            f"with safety margin δ = {num(team.safety_margin)} m: every robot centre keeps "
            f"r+δ = {num(team.clearance)} m from obstacles and the boundary, every pair of centres "
            f"keeps 2(r+δ) = {num(team.separation)} m, and 2r = {num(2 * team.robot_radius)} m. "
            f"Nominal formation F `{formation.name}` (team frame: x forward along γ, y to the "
            f"left, centroid at the origin): {offsets}; topology E_nom: {topology}. Its "
            f"path-lateral footprint width W_nom = {num(records.nominal_width)} m.")


def obstacles_text(obstacles: Sequence[Obstacle]) -> str:
    if not obstacles:
        return "none"
    lines = []
    for o in obstacles:
        if o.shape == "circle":
            lines.append(f"- {o.id}: circle, centre {pt(o.center)}, radius {num(o.radius)}")
        else:
            lines.append(f"- {o.id}: {o.shape}, vertices {pts(o.vertices)}")
    return "\n".join(lines)


def path_text(path: CentroidPath, samples: Sequence[int] | None = None) -> str:
    """γ's samples (all of them, or those indexed), one `s: point` per line."""
    keep = range(len(path.points)) if samples is None else samples
    return "\n".join(f"- s {num(path.arc_lengths[k])}: {pt(path.points[k])}" for k in keep)


@frozen
class Neighbourhood:
    """What Stage I shows of the world around one narrow region: γ's samples and the
    obstacles within `radius` of the region's stretch of γ."""

    radius: float
    samples: tuple[int, ...]
    obstacles: tuple[Obstacle, ...]


def neighbourhood(problem: Problem, path: CentroidPath, region: NarrowRegion,
                  radius: float, step: float = 0.1) -> Neighbourhood:
    s0, s1 = region.arc_range
    stretch = path.at(np.linspace(s0, s1, max(2, int(np.ceil((s1 - s0) / step)) + 1)))
    gap = np.linalg.norm(path.array[:, None] - stretch[None], axis=-1).min(axis=1)
    near = np.flatnonzero(gap <= radius)
    world = World(problem.workspace, problem.obstacles)
    _, parts, distance = world.near(stretch, radius)
    close = set(world.owner_obstacle(parts[distance <= radius]).tolist())
    named = {*region.left_obstacles, *region.right_obstacles, *region.context_obstacles}
    obstacles = tuple(o for k, o in enumerate(problem.obstacles) if k in close or o.id in named)
    return Neighbourhood(radius, tuple(int(k) for k in near), obstacles)


def _ids(ids: Sequence[str]) -> str:
    return ", ".join("the workspace boundary" if i == "boundary" else i for i in ids) or "nothing"


def region_list_text(records: EnvironmentRecords) -> str:
    if not records.regions:
        return "none"
    lines = []
    for r in records.regions:
        relation = (f"then {r.relation_to_next} with the next region (gap {num(r.gap_to_next)} m)"
                    if r.relation_to_next else "the last region")
        lines.append(f"- {r.id}: s {num(r.arc_range[0])} to {num(r.arc_range[1])} m, "
                     f"ρ = {num(r.width_ratio)}, w^safe = {num(r.safe_width)} m; {relation}")
    return "\n".join(lines)


def region_text(region: NarrowRegion, problem: Problem) -> str:
    r2 = 2 * problem.team.robot_radius
    cs = region.cross_section
    channels = "\n".join(
        f"    - channel {k + 1}: lateral offsets {num(c.offset_min)} to {num(c.offset_max)} m "
        f"(centre {num(c.center_offset)} m, width {num(c.width)} m, "
        f"{'traversable' if c.traversable else 'too narrow for one robot'}), bounded left by "
        f"{_ids([c.left_obstacle])}, right by {_ids([c.right_obstacle])}"
        for k, c in enumerate(cs.channels)) or "    - none"
    nominal = region.safe_width >= region.nominal_width
    connected = region.safe_width >= r2
    gap = (f"{num(region.gap_to_next)} m of free path to the next region, relation "
           f"`{region.relation_to_next}`" if region.relation_to_next else "none (the last region)")
    return (f"{region.id}:\n"
            f"  - extent: s {num(region.arc_range[0])} to {num(region.arc_range[1])} m along γ "
            f"(length {num(region.length)} m)\n"
            f"  - narrowest: w_j = {num(region.min_width)} m at s {num(region.min_width_s)} m, "
            f"point {pt(region.min_width_point)}\n"
            f"  - bounded on the left of γ by {_ids(region.left_obstacles)}; on the right by "
            f"{_ids(region.right_obstacles)}; nearby context: {_ids(region.context_obstacles)}\n"
            f"  - W_nom = {num(region.nominal_width)} m, ρ_j = w_j / W_nom = "
            f"{num(region.width_ratio)}, w_j^safe = w_j - 2δ = {num(region.safe_width)} m\n"
            f"  - smallest formation margin c_m {num(region.min_margin)} m; width trend "
            f"{num(region.width_trend)} m per m; net heading change {num(region.heading_change)} "
            f"rad, total turning {num(region.total_turn)} rad\n"
            f"  - cross-section at s {num(cs.s)} m, heading {num(cs.heading)} rad, reaching "
            f"{num(cs.half_range)} m each side of γ (left positive), "
            f"{len(cs.traversable_channels)} traversable channel(s):\n{channels}\n"
            f"  - gap to the next region: {gap}\n"
            f"  - precomputed: w^safe >= W_nom (nominal formation fits)? "
            f"{'yes' if nominal else 'no'} ({num(region.safe_width)} vs {num(region.nominal_width)} m); "
            f"w^safe >= 2r (a connected deformation fits)? {'yes' if connected else 'no'} "
            f"({num(region.safe_width)} vs {num(r2)} m)")


def records_text(records: EnvironmentRecords, problem: Problem) -> str:
    if not records.regions:
        return "no narrow regions: the nominal formation clears every obstacle along γ"
    return "\n".join(region_text(r, problem) for r in records.regions)


def as_json(value: Any) -> str:
    return json.dumps(to_data(value), indent=1, ensure_ascii=False)

def positions_text(robots: Sequence[str], xy) -> str:
    return ", ".join(f"{r} {pt(p)}" for r, p in zip(robots, xy))
