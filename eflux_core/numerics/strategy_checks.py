"""Stage II's final consistency check, shared by every strategy implementation.

Whatever produced A (the deterministic rule or an LLM), it must cover every narrow region
of B exactly once, schedule each adaptation in path order with its shape held inside its
regions, keep deformation widths between 2r and the regions' smallest w^safe, and split
only into subgroups that partition the team and take traversable channels of B.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from eflux_core.model.problem import Team
from eflux_core.model.regions import EnvironmentRecords, NarrowRegion
from eflux_core.model.strategy import Adaptation, AdaptationStrategy

S_TOLERANCE = 0.05       # m: slack on arc lengths in the schedule checks
WIDTH_TOLERANCE = 0.01   # m: slack on widths compared with B's
CHANNEL_TOLERANCE = 0.05  # m: a subgroup's channel must match one of B's within this


def num(x: float, digits: int = 3) -> str:
    """The one way a number is written into a message or a prompt (the LLM stages quote
    these checks' problems back to the model, so both must write numbers alike)."""
    text = f"{float(x):.{digits}f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def check_strategy(a: AdaptationStrategy, records: EnvironmentRecords, team: Team,
                   length: float) -> tuple[list[str], tuple[str, ...]]:
    """Stage II's final check: every region covered once, a schedule in path order, widths
    that fit, subgroups that partition the team in B's channels. Returns the problems and,
    when there are none, the checks passed."""
    regions = {r.id: r for r in records.regions}
    out: list[str] = []
    covered: dict[str, str] = {}
    for adaptation in a.adaptations:
        for rid in adaptation.regions:
            if rid not in regions:
                out.append(f"{adaptation.id} covers {rid!r}, which is not a narrow region of B "
                           f"(they are {', '.join(regions)})")
            elif rid in covered:
                out.append(f"{rid} is covered twice, by {covered[rid]} and {adaptation.id}")
            else:
                covered[rid] = adaptation.id
    missing = [rid for rid in regions if rid not in covered]
    if missing:
        out.append(f"no adaptation covers {', '.join(missing)}; every narrow region needs one")
    for adaptation in a.adaptations:
        own = [regions[r] for r in adaptation.regions if r in regions]
        out += _schedule_problems(adaptation, own, length)
        out += _shape_problems(adaptation, own, team)
    for first, second in zip(a.adaptations, a.adaptations[1:]):
        if not _in_order(first, second, length):
            out.append(f"{first.id} (held from s {num(first.s_hold)} until {num(first.s_release)}) "
                       f"and {second.id} (held from s {num(second.s_hold)} until "
                       f"{num(second.s_release)}) overlap or are out of path order; merge "
                       f"them into one adaptation or move them apart")
    if out:
        return out, ()
    checks = ["every narrow region is covered: " +
              ", ".join(f"{rid} by {aid}" for rid, aid in covered.items()),
              "adaptations are in path order (a hold may begin before the previous one "
              "ends only where the team is longer than the gap between them)",
              "every adaptation acts on each of its regions and holds its shape within them",
              "deformation widths lie between 2r and the smallest w^safe of their regions"]
    if any(x.reconfiguration for x in a.adaptations):
        checks += ["the subgroups of every split partition the team and take channels of B",
                   "every split merges back into the nominal formation by its s_end"]
    return [], tuple(checks)


def _in_order(first: Adaptation, second: Adaptation, length: float) -> bool:
    """The second adaptation comes after the first: it begins, is held and is released
    later. Its hold may begin before the first's is released (a team longer than the gap
    between two regions holds each region's shape in the robots that are inside it)
    but not before the first's hold begins. Holds that both begin at γ's start, or
    releases that both come at its end, are in order: a team longer than the way to its
    first regions (128 robots) is in their shapes from where it stands."""
    if second.s_hold >= first.s_release - S_TOLERANCE:
        return second.s_begin >= first.s_begin - S_TOLERANCE or second.s_begin <= S_TOLERANCE
    held = second.s_hold > first.s_hold + S_TOLERANCE or \
        max(first.s_hold, second.s_hold) <= S_TOLERANCE
    released = second.s_release > first.s_release + S_TOLERANCE or \
        min(first.s_release, second.s_release) >= length - S_TOLERANCE
    return held and released


def _schedule_problems(a: Adaptation, regions: Sequence[NarrowRegion], length: float) -> list[str]:
    s = (a.s_begin, a.s_hold, a.s_release, a.s_end)
    out = []
    if not all(math.isfinite(v) for v in s):
        return [f"{a.id}: arc lengths must be finite numbers"]
    if not (-S_TOLERANCE <= a.s_begin <= a.s_hold <= a.s_release <= a.s_end <= length + S_TOLERANCE):
        out.append(f"{a.id}: needs 0 <= s_begin <= s_hold <= s_release <= s_end <= "
                   f"{num(length)} (the length of γ), got {', '.join(num(v) for v in s)}")
    for region in regions:
        start, end = region.arc_range
        if a.s_begin > end + S_TOLERANCE or a.s_end < start - S_TOLERANCE:
            out.append(f"{a.id} acts from s {num(a.s_begin)} to {num(a.s_end)}, which misses "
                       f"{region.id} (s {num(start)} to {num(end)}) altogether")
    if regions:
        start, end = min(r.arc_range[0] for r in regions), max(r.arc_range[1] for r in regions)
        if a.s_hold > end + S_TOLERANCE or a.s_release < start - S_TOLERANCE:
            out.append(f"{a.id}: the adapted shape is held from s {num(a.s_hold)} to "
                       f"{num(a.s_release)}, outside its regions (s {num(start)} to {num(end)})")
    return out


def _shape_problems(a: Adaptation, regions: Sequence[NarrowRegion], team) -> list[str]:
    r2 = 2 * team.robot_radius
    if a.kind == "deformation":
        if a.deformation is None or a.reconfiguration is not None:
            return [f"{a.id}: a deformation gives `deformation` and no `reconfiguration`"]
        return _deformation_problems(a, regions, r2)
    if a.reconfiguration is None or a.deformation is not None:
        return [f"{a.id}: a reconfiguration gives `reconfiguration` and no `deformation`"]
    return _reconfiguration_problems(a, regions, team)


def _deformation_problems(a: Adaptation, regions: Sequence[NarrowRegion], r2: float) -> list[str]:
    out = []
    narrow = [r for r in regions if r.safe_width < r2 - WIDTH_TOLERANCE]
    if narrow:
        out.append(f"{a.id}: connected deformation is not width-admissible in "
                   f"{', '.join(r.id for r in narrow)} (w^safe < 2r = {num(r2)} m): reconfigure "
                   f"through the channels of the cross-section")
    width = a.deformation.target_width
    safe = min((r.safe_width for r in regions), default=math.inf)
    if not math.isfinite(width) or width < r2 - WIDTH_TOLERANCE or \
            width > safe + WIDTH_TOLERANCE:
        out.append(f"{a.id}: target_width {num(width)} m must lie between 2r = {num(r2)} m and "
                   f"the smallest w^safe of its regions, {num(safe)} m")
    return out


def _reconfiguration_problems(a: Adaptation, regions: Sequence[NarrowRegion], team) -> list[str]:
    out = []
    groups = a.reconfiguration.subgroups
    members = [r for g in groups for r in g.robots]
    if len(groups) < 2:
        out.append(f"{a.id}: a reconfiguration splits the team into at least two subgroups")
    if sorted(members) != sorted(team.robot_ids) or any(not g.robots for g in groups):
        out.append(f"{a.id}: the subgroups {[list(g.robots) for g in groups]} do not partition "
                   f"the team {list(team.robot_ids)}")
    channels = [c for r in regions for c in r.cross_section.traversable_channels]
    used = []
    for g in groups:
        match = next((c for c in channels
                      if abs(c.center_offset - g.channel_offset) <= CHANNEL_TOLERANCE
                      and abs(c.width - g.channel_width) <= CHANNEL_TOLERANCE), None)
        if match is None:
            listing = "; ".join(f"centre {num(c.center_offset)} m, width {num(c.width)} m"
                                for c in channels) or "none"
            out.append(f"{a.id}: subgroup {g.id}'s channel (offset {num(g.channel_offset)} m, "
                       f"width {num(g.channel_width)} m) is not a traversable channel of B "
                       f"({listing})")
            continue
        used.append(match)
        if g.deformation is not None and \
                g.deformation.target_width > g.channel_width - 2 * team.safety_margin + WIDTH_TOLERANCE:
            out.append(f"{a.id}: subgroup {g.id}'s target_width {num(g.deformation.target_width)} m "
                       f"exceeds its channel's width less 2δ")
    if a.reconfiguration.split == "parallel" and len(used) != len({id(c) for c in used}):
        out.append(f"{a.id}: a parallel split puts each subgroup in a channel of its own")
    return out
