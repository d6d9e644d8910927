"""Environment analysis plugin `geometric`: γ -> narrow-region records B.

At measurement waypoints q_m every Θ.analysis.measure_step along γ it measures the
corridor width w_m (the shortest summed first hit over N_ray opposing ray pairs) and
the formation margin c_m (the nominal formation centred on q_m, aligned with γ: the
smallest robot clearance minus r). Maximal runs with c_m < δ are the narrow regions;
each record names what bounds it on either side, its width ratio ρ = w / W_nom, its safe
width w - 2δ, its relation to the next region, and the lateral free-space profile at its
narrowest point (the channels a reconfiguration could use).
"""

from __future__ import annotations

import math

import numpy as np
from attrs import frozen

from eflux_core.inputs import sizes
from eflux_core.kernel.contracts import AnalysisRequest, Registration, StageContext
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.path import CentroidPath
from eflux_core.model.problem import Problem
from eflux_core.model.regions import Channel, CrossSection, EnvironmentRecords, NarrowRegion
from eflux_core.numerics.geometry import World

MIN_TREND_RUN = 0.3  # m from a region's start to its narrowest point before a trend is fitted
WIDTH_TIE = 1e-3     # m: widths this close to the minimum count as the minimum
MARGIN_REACH = 1.0   # m beyond r + δ up to which formation margins are exact (lower bounds beyond)
SQUARE_TURN = 30.0   # degrees off γ's normal a cross-section may turn to meet the walls square
SQUARE_STEP = 1.0    # degrees between the turns tried
OPENING = 0.9       # an opening between two runs is this much narrower than either
SLANT = 30.0         # degrees within which a section leaving an obstacle runs along its face


@hookimpl
def eflux_register_environment_analysers() -> list[Registration]:
    return [Registration("geometric", analyse,
                         "ray-cast corridor widths and formation margins along γ")]


def analyse(request: AnalysisRequest, ctx: StageContext) -> EnvironmentRecords:
    problem, path = request.problem, request.path
    sizes.require(problem, path.length)  # before the measurements are allocated
    params = ctx.params.analysis
    team = problem.team
    world = World(problem.workspace, problem.obstacles)
    m = measure(world, team, path, params)
    runs = straddled(narrow_runs(m.margins < team.safety_margin), m.s, m.widths,
                     float(np.ptp(team.formation.array[:, 0])), team.nominal_width())
    regions = _with_relations([_region(k, run, problem, path, world, m, params)
                               for k, run in enumerate(runs)], params)
    return EnvironmentRecords(measure_step=params.measure_step, ray_pairs=params.ray_pairs,
                              nominal_width=team.nominal_width(), arc_lengths=m.s.round(6).tolist(),
                              widths=m.widths.round(6).tolist(),
                              margins=m.margins.round(6).tolist(), regions=regions)


@frozen
class Measurements:
    """Everything measured at the waypoints q_m: arc lengths s (M,), points q (M, 2),
    corridor widths (M,), formation margins c_m (M,), and per placed robot (M, N) its
    clearance, nearest owner and position (M, N, 2)."""

    s: np.ndarray
    q: np.ndarray
    widths: np.ndarray
    margins: np.ndarray
    clearance: np.ndarray
    owner: np.ndarray
    positions: np.ndarray


def measure(world: World, team, path: CentroidPath, params) -> Measurements:
    s = measurement_arc_lengths(path.length, params.measure_step)
    q, heading = path.at(s), path.heading(s)
    widths = corridor_widths(world, q, params.ray_pairs, params.ray_range)
    clearance, owner, positions = placed_clearances(world, team, q, heading,
                                                    team.clearance + MARGIN_REACH)
    margins = clearance.min(axis=1) - team.robot_radius
    return Measurements(s, q, widths, margins, clearance, owner, positions)


# ---- measurements -----------------------------------------------------------------------------


def measurement_arc_lengths(length: float, step: float) -> np.ndarray:
    count = max(int(math.ceil(length / step)), 1)
    return np.linspace(0.0, length, count + 1)


def ray_directions(pairs: int) -> np.ndarray:
    """One unit direction per opposing ray pair, spread over 180 degrees."""
    angles = np.pi * np.arange(pairs) / pairs
    return np.column_stack([np.cos(angles), np.sin(angles)])


def corridor_widths(world: World, points: np.ndarray, pairs: int, ray_range: float) -> np.ndarray:
    """w_m: the minimum over opposing ray pairs of the summed first-hit distances."""
    forward, backward = world.line_hits(points, ray_directions(pairs), ray_range)
    return (forward + backward).min(axis=1)


def placed_clearances(world: World, team, q: np.ndarray, heading: np.ndarray, reach: float):
    """Clearance and owner (M, N) of every robot of the nominal formation placed at each
    q_m, aligned with γ, and the positions (M, N, 2)."""
    offsets = team.formation.array
    c, s = np.cos(heading), np.sin(heading)
    rotation = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)  # (M, 2, 2), row form
    positions = np.einsum("nj,mjk->mnk", offsets, rotation) + q[:, None, :]
    clearance, owner = world.clearance(positions.reshape(-1, 2), reach=reach)
    shape = positions.shape[:2]
    return clearance.reshape(shape), owner.reshape(shape), positions


def narrow_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs [first, last] of True in a boolean array."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.diff(padded)
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return list(zip(starts.tolist(), ends.tolist()))


def straddled(runs: list[tuple[int, int]], s: np.ndarray, widths: np.ndarray,
              depth: float, nominal: float) -> list[tuple[int, int]]:
    """Runs joined across a gap shorter than the formation's depth where the corridor is
    narrower than the nominal width W_nom and clearly narrower than in either run (by
    the factor OPENING): an opening in a wall
    thinner than the formation's rows, which the nominal formation straddles (its margin
    clear) while its centroid is in the opening."""
    joined: list[tuple[int, int]] = []
    for run in runs:
        if joined:
            first, last = joined[-1]
            gap = widths[last + 1:run[0]]
            if len(gap) and s[run[0]] - s[last] < depth and gap.min() < min(
                    nominal, OPENING * widths[first:last + 1].min(),
                    OPENING * widths[run[0]:run[1] + 1].min()):
                joined[-1] = (first, run[1])
                continue
        joined.append(run)
    return joined


# ---- one region ---------------------------------------------------------------------------------


def _region(k: int, run: tuple[int, int], problem: Problem, path: CentroidPath, world: World,
            m: Measurements, params) -> NarrowRegion:
    team = problem.team
    s, q, widths, margins = m.s, m.q, m.widths, m.margins
    first, last = run
    rows = np.arange(first, last + 1)
    reached, at_min = narrowest(rows, widths)
    left, right = bounding_obstacles(world, path, s[rows], q[rows], m.clearance[rows],
                                     m.owner[rows], m.positions[rows], team.clearance)
    w = float(widths[at_min])
    nominal = team.nominal_width()
    turns = np.angle(np.exp(1j * np.diff(path.heading(s[rows])))) if len(rows) > 1 else np.zeros(1)
    return NarrowRegion(
        id=f"NR{k + 1}", index_range=(first, last),
        arc_range=(round(float(s[first]), 6), round(float(s[last]), 6)),
        length=round(float(s[last] - s[first]), 6),
        min_width=round(w, 6), min_width_s=round(float(s[reached]), 6),
        min_width_point=q[reached].round(6).tolist(),
        min_margin=round(float(margins[rows].min()), 6),
        left_obstacles=left, right_obstacles=right,
        context_obstacles=context_obstacles(world, q[rows], left + right,
                                            nominal / 2 + params.context_radius),
        nominal_width=round(nominal, 6), width_ratio=round(w / nominal, 6),
        safe_width=round(w - 2 * team.safety_margin, 6),
        width_trend=round(width_trend(s, widths, first, reached), 6),
        heading_change=round(float(turns.sum()), 6), total_turn=round(float(np.abs(turns).sum()), 6),
        gap_to_next=None, relation_to_next=None,
        cross_section=cross_section(world, path, float(s[at_min]), params.cross_section_range,
                                    team.separation))


def narrowest(rows: np.ndarray, widths: np.ndarray) -> tuple[int, int]:
    """Where the width first reaches its minimum, and the middle of the stretch at the
    minimum (a corridor is as narrow all along: its middle, not its mouth, is where to
    take the cross-section)."""
    w = widths[rows]
    at = rows[w <= w.min() + WIDTH_TIE]
    return int(at[0]), int(at[len(at) // 2])


def bounding_obstacles(world: World, path: CentroidPath, s: np.ndarray, q: np.ndarray,
                       clearance: np.ndarray, owner: np.ndarray, positions: np.ndarray,
                       required: float) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Obstacles (or the boundary) that the placed formation comes too close to, split by
    the side of γ their nearest point lies on."""
    hit = clearance < required
    m_idx, n_idx = np.nonzero(hit)
    if not len(m_idx):
        return (), ()
    owners = owner[m_idx, n_idx]
    nearest = world.closest_points(positions[m_idx, n_idx], owners)
    tangent = path.tangent(s[m_idx])
    side = np.sign(tangent[:, 0] * (nearest[:, 1] - q[m_idx, 1])
                   - tangent[:, 1] * (nearest[:, 0] - q[m_idx, 0]))
    left = _ordered_ids(world, owners[side > 0])
    right = _ordered_ids(world, owners[side <= 0])
    return left, right


def _ordered_ids(world: World, owners: np.ndarray) -> tuple[str, ...]:
    """Distinct owner ids in order of first appearance along γ."""
    ids = [world.owner_id(int(k)) for k in owners]
    return tuple(dict.fromkeys(ids))


def context_obstacles(world: World, q: np.ndarray, bounding: tuple[str, ...],
                      radius: float) -> tuple[str, ...]:
    _, parts, distance = world.near(q, radius)
    close = set(world.owner_obstacle(parts[distance < radius]).tolist())
    return tuple(oid for k, oid in enumerate(world.obstacle_ids)
                 if k in close and oid not in bounding)


def width_trend(s: np.ndarray, widths: np.ndarray, first: int, at_min: int) -> float:
    """Slope of the corridor width from the region's start to its narrowest point:
    negative when the passage narrows on the way in (gently for a funnel, steeply at
    the mouth of a corridor)."""
    if s[at_min] - s[first] < MIN_TREND_RUN:
        return 0.0
    return float(np.polyfit(s[first:at_min + 1], widths[first:at_min + 1], 1)[0])


def cross_section(world: World, path: CentroidPath, s: float, half_range: float,
                  separation: float) -> CrossSection:
    """Free intervals of the line through γ(s) perpendicular to γ, within half_range.
    Where that line leaves a wall through the face it runs along into an interval open at
    the range's end, γ crosses the wall at a slant (a door taken at an angle): the line
    would measure the next door as wide as the room behind the wall. There the section is
    turned (up to SQUARE_TURN) to meet the walls square, if a turn closes every interval."""
    point = path.at(s)
    tangent = path.tangent(s)
    heading = float(np.arctan2(tangent[1], tangent[0]))
    channels = _channels(world, point, heading, half_range, separation)
    if _leaves_a_wall_at_a_slant(world, point, heading, channels):
        heading, channels = _squared(world, point, heading, half_range, separation, channels)
    return CrossSection(s=round(s, 6), point=point.round(6).tolist(), heading=round(heading, 6),
                        half_range=half_range, channels=channels)


def _leaves_a_wall_at_a_slant(world: World, point: np.ndarray, heading: float,
                              channels: list[Channel]) -> bool:
    """Whether an interval open at the range's end starts where the line leaves an
    obstacle through a face it meets within SLANT of parallel (it ran along the wall)."""
    along = np.array([-math.sin(heading), math.cos(heading)])
    ends = []
    for c in channels:
        owners = (c.right_obstacle, c.left_obstacle)
        if owners.count("open") == 1 and "boundary" not in owners:
            ends.append(c.offset_max if c.right_obstacle == "open" else c.offset_min)
    if not ends:
        return False
    a, b = world.edges.a, world.edges.b
    face = b - a
    for offset in ends:
        at = point + offset * along
        t = np.clip(((at - a) * face).sum(axis=1) / np.maximum((face * face).sum(axis=1), 1e-18),
                    0.0, 1.0)
        k = int(np.linalg.norm(a + t[:, None] * face - at, axis=1).argmin())
        sine = abs(face[k, 0] * along[1] - face[k, 1] * along[0]) / max(
            float(np.linalg.norm(face[k])), 1e-18)
        if sine < math.sin(math.radians(SLANT)):
            return True
    return False


def _squared(world: World, point: np.ndarray, heading: float, half_range: float,
             separation: float, channels: list[Channel]) -> tuple[float, list[Channel]]:
    """The section turned by up to SQUARE_TURN that closes every interval and keeps γ's
    own the narrowest; (heading, channels) as given when no turn closes them all."""
    best = (heading, channels, math.inf)
    steps = np.arange(SQUARE_STEP, SQUARE_TURN + 0.5 * SQUARE_STEP, SQUARE_STEP)
    for turn in np.deg2rad(np.column_stack([-steps, steps]).reshape(-1)):  # the least first
        turned = _channels(world, point, heading + turn, half_range, separation)
        if any("open" in (c.left_obstacle, c.right_obstacle) for c in turned):
            continue
        own = [c.width for c in turned if c.offset_min <= 0.0 <= c.offset_max]
        width = own[0] if own else math.inf
        if width < best[2] - 1e-9:
            best = (heading + float(turn), turned, width)
    return best[0], best[1]


def _channels(world: World, point: np.ndarray, heading: float, half_range: float,
              separation: float) -> list[Channel]:
    """The free intervals, left to right of `heading`, of the line through `point` across it."""
    from shapely.geometry import LineString

    normal = np.array([-math.sin(heading), math.cos(heading)])
    line = LineString([point - half_range * normal, point + half_range * normal])
    pieces = line.intersection(world.free_space)
    segments = [g for g in getattr(pieces, "geoms", [pieces]) if g.geom_type == "LineString"
                and g.length > 1e-9]
    ends = np.array([np.asarray(g.coords)[[0, -1]] for g in segments]).reshape(-1, 2, 2)
    offsets = (ends - point) @ normal                                  # (C, 2)
    order = np.argsort(offsets, axis=1)
    offsets = np.take_along_axis(offsets, order, 1)
    ends = np.take_along_axis(ends, order[..., None], 1)
    owners = _what_is_at(world, ends.reshape(-1, 2), offsets.reshape(-1), half_range)
    channels = []
    for k, (lo, hi) in enumerate(offsets):
        channels.append(Channel(
            offset_min=round(float(lo), 6), offset_max=round(float(hi), 6),
            width=round(float(hi - lo), 6), traversable=bool(hi - lo >= separation),
            left_obstacle=owners[2 * k + 1], right_obstacle=owners[2 * k]))
    channels.sort(key=lambda c: c.offset_min)
    return channels


def _what_is_at(world: World, ends: np.ndarray, offsets: np.ndarray, half_range: float) -> list[str]:
    """What each end of a free interval touches: an obstacle, the boundary, or "open"
    where the interval runs to the end of the cross-section."""
    if not len(ends):
        return []
    _, owner = world.clearance(ends, reach=0.01)
    return ["open" if abs(abs(o) - half_range) < 1e-6 else world.owner_id(int(k))
            for o, k in zip(offsets, owner)]


def _with_relations(regions: list[NarrowRegion], params) -> list[NarrowRegion]:
    import attrs

    out = []
    for k, region in enumerate(regions):
        if k + 1 < len(regions):
            gap = regions[k + 1].arc_range[0] - region.arc_range[1]
            relation = ("continuous" if gap < params.continuous_gap else
                        "independent" if gap >= params.independent_gap else "progressive")
            region = attrs.evolve(region, gap_to_next=round(gap, 6), relation_to_next=relation)
        out.append(region)
    return out

