"""Scene interpretation plugin `geometric` (Stage I, deterministic): B -> C.

For each narrow region: a severity label from ρ and w^safe, the bottleneck pattern read
off the geometry, an obstacle-grounded description, whether the nominal formation (and
some connected deformation) can pass, and the relations to its neighbours. Every number
it quotes comes from B.

Patterns, checked in this order:
    dual_bypass          another traversable channel lies beside γ's, across one obstacle,
                         and joins γ before and after the region
    funnel               the passage narrows gradually over the way in
    chicane              γ weaves: much turning, little net turn, bounded on both sides
    single_side_squeeze  bounded on one side of γ only
    corridor             bounded on both sides
"""

from __future__ import annotations

from collections.abc import Callable

from eflux_core.kernel.contracts import Registration, SceneRequest, StageContext
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.regions import Channel, NarrowRegion
from eflux_core.model.scene import RegionContext, SceneContext, severity_of
from eflux_core.numerics.bypass import ChannelJoins

Joins = Callable[[NarrowRegion, Channel, Channel], bool]

FUNNEL_SLOPES = (-1.0, -0.1)  # m of width per m of path: steeper is a corridor's mouth
FUNNEL_RUN = 1.0               # m over which a funnel narrows at least
CHICANE_TURN = 0.5             # rad of summed turning


@hookimpl
def eflux_register_scene_interpreters() -> list[Registration]:
    return [Registration("geometric", interpret,
                         "deterministic Stage I: patterns from the geometry of B")]


def interpret(request: SceneRequest, ctx: StageContext) -> SceneContext:
    team = request.problem.team
    regions = request.records.regions
    joins = ChannelJoins(request.problem, request.path) if regions else None
    contexts = []
    for k, region in enumerate(regions):
        previous = regions[k - 1].relation_to_next if k > 0 else None
        contexts.append(region_context(region, team, previous, joins))
    return SceneContext(regions=contexts, overview=overview(request, contexts))


def region_context(region: NarrowRegion, team, relation_to_previous,
                   joins: Joins | None = None) -> RegionContext:
    pattern = classify(region, team.separation, joins)
    channels = region.cross_section.traversable_channels
    return RegionContext(
        region_id=region.id, severity=severity_of(region, team.robot_radius), pattern=pattern,
        description=describe(region, pattern, team),
        nominal_passable=region.safe_width >= region.nominal_width,
        connected_passable=region.safe_width >= 2 * team.robot_radius,
        traversable_channels=len(channels),
        relation_to_previous=relation_to_previous, relation_to_next=region.relation_to_next)


def path_channel(region: NarrowRegion) -> Channel | None:
    """The channel of the cross-section that γ itself runs through."""
    for channel in region.cross_section.channels:
        if channel.offset_min - 1e-6 <= 0.0 <= channel.offset_max + 1e-6:
            return channel
    return None


def bypass_channels(region: NarrowRegion, separation: float,
                    joins: Joins | None = None) -> list[Channel]:
    """γ's channel and the traversable channels next to it that are separated from it by a
    single obstacle (not the boundary) and, with `joins`, that free space really joins to
    γ before and after the region (not the bay beyond a wall's end): the lanes a parallel
    split can use."""
    channels = region.cross_section.channels
    own = path_channel(region)
    if own is None:
        return []
    k = channels.index(own)
    lanes = [own]
    for neighbour in (k - 1, k + 1):
        if 0 <= neighbour < len(channels):
            other = channels[neighbour]
            between = own.right_obstacle if neighbour < k else own.left_obstacle
            if other.width >= separation and between not in ("boundary", "open") and \
                    (joins is None or joins(region, own, other)):
                lanes.append(other)
    return sorted(lanes, key=lambda c: c.offset_min) if len(lanes) > 1 else []


def classify(region: NarrowRegion, separation: float, joins: Joins | None = None) -> str:
    if bypass_channels(region, separation, joins):
        return "dual_bypass"
    steep, gentle = FUNNEL_SLOPES
    if steep < region.width_trend < gentle and \
            region.min_width_s - region.arc_range[0] >= FUNNEL_RUN:
        return "funnel"
    both_sides = bool(region.left_obstacles) and bool(region.right_obstacles)
    if both_sides and region.total_turn > CHICANE_TURN and \
            abs(region.heading_change) < 0.5 * region.total_turn:
        return "chicane"
    if not both_sides:
        return "single_side_squeeze"
    return "corridor"


def _names(ids) -> str:
    named = [("the workspace boundary" if i == "boundary" else i) for i in ids]
    return ", ".join(named) if named else "nothing"


def describe(region: NarrowRegion, pattern: str, team) -> str:
    start, end = region.arc_range
    where = (f"{region.id} (s {start:.2f} to {end:.2f} m along γ, {region.length:.2f} m long): "
             f"{pattern.replace('_', ' ')} bounded on the left by {_names(region.left_obstacles)} "
             f"and on the right by {_names(region.right_obstacles)}")
    if region.context_obstacles:
        where += f", with {_names(region.context_obstacles)} nearby"
    width = (f"; narrowest {region.min_width:.2f} m at s {region.min_width_s:.2f} m "
             f"(ρ = {region.width_ratio:.2f} of W_nom {region.nominal_width:.2f} m, "
             f"w^safe {region.safe_width:.2f} m)")
    if region.safe_width >= region.nominal_width:
        verdict = "; the nominal formation fits if it shifts sideways"
    elif region.safe_width >= 2 * team.robot_radius:
        verdict = "; the nominal formation does not fit, a connected deformation does"
    else:
        verdict = "; no connected formation fits"
    lanes = region.cross_section.traversable_channels
    if pattern == "dual_bypass":
        verdict += (f"; {len(lanes)} traversable channels across it, "
                    + ", ".join(f"{c.width:.2f} m at offset {c.center_offset:+.2f} m" for c in lanes))
    return where + width + verdict + "."


def overview(request: SceneRequest, contexts: list[RegionContext]) -> str:
    path = request.path
    if not contexts:
        return (f"γ is {path.length:.2f} m long and the nominal formation clears every obstacle "
                f"along it: no narrow regions.")
    parts = [f"{c.region_id} {c.severity} {c.pattern.replace('_', ' ')}" for c in contexts]
    relations = [f"{a.region_id}-{b.region_id} {a.relation_to_next}"
                 for a, b in zip(contexts, contexts[1:])]
    text = f"γ is {path.length:.2f} m long with {len(contexts)} narrow region(s): " + "; ".join(parts)
    if relations:
        text += ". Relations: " + ", ".join(relations)
    return text + "."
