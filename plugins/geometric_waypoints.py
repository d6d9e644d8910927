"""Waypoint generation plugin `geometric` (Stage III, deterministic): A -> Π.

Synchronized stations every Θ.waypoints.station_spacing along γ. At each station every
robot's position is the nominal formation, placed on γ and turned with γ's smoothed
heading, blended with the shape each active adaptation holds there (smoothstep ramps
over its lead-in and recovery):

- a deformation places its held offsets rigidly (scale, compress, shear, with the lateral
  bias) or, for a line, in single file along γ itself so the file bends with the path;
- a reconfiguration moves each subgroup along its own channel path, planned with the
  selected path planner from the split point to the merge point with the other channels
  gated off, all subgroups kept in step by arc-length fraction, each deformed inside its
  channel as A says; a sequential split makes later subgroups trail along γ.

Robots keep their slots: the line orders them front to back and left to right, subgroups
take robots by lateral slot, so paths do not cross when the shape changes.

That is the rigid layout, used whenever A holds one shape at a time. Where two holds
overlap (a team longer than the gap between two regions: 12 robots or more on the
challenge map), the first attempt uses the stream layout instead
(`eflux_plugins.geometric_lanes`): every robot on a lane path of its own, spaced by a
prioritized schedule, so each robot takes the shape of the region it is in and files
form where a passage begins. Every retry builds both layouts and keeps the one the
validator scores better (a rigid shape that the refiner could not clear is often a
stream that fits, on cluttered fields and in mazes).

Retries (Algorithm 1): the feedback buffer H says where earlier attempts had blocking
violations. Each adaptation covering one is escalated (longer lead-in and recovery, a
narrower target, the next mode on the ladder scale -> compress -> line, columns taking
compress's rung, a wider line); violations outside every adaptation get a local patch. In full-replan mode every
adaptation is escalated; in local-fix mode only the ones that failed, and a Π* from the
last attempt competes as it stands, for the refiner to take on from a trust region
centred on Π* itself.
"""

from __future__ import annotations

import math

import attrs
import numpy as np

from eflux_core.inputs import sizes
from eflux_core.kernel.contracts import PathQuery, Registration, StageContext, WaypointRequest
from eflux_core.kernel.errors import NoPathFound
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.path import CentroidPath
from eflux_core.model.plan import WaypointPlan
from eflux_core.model.problem import Obstacle, Problem
from eflux_core.model.strategy import Adaptation, Deformation, Subgroup
from eflux_core.numerics.geometry import GEOMETRIC_TOLERANCE, World, rings
from eflux_core.numerics.metrics import DENSE_PAIRS
from eflux_core.numerics.shapes import LINE_SLACK, deformed, line_offsets
from eflux_core.numerics.shortest_path import FreeSpace, obstacles_near
from eflux_core.numerics.streams import MAX_WINDOW, SmoothCurve, smoothstep
from eflux_plugins.geometric_lanes import stream_stations, way_round

HEADING_WINDOW = 1.0   # m of γ averaged for the formation's heading
#: a subgroup's route through its channel may be at most this much longer than γ there
DETOUR_FACTOR, DETOUR_SLACK = 1.5, 1.0  # (factor, m)
TURN_IN = 1.0          # m over which the team turns from its start heading onto γ
REFINED_GAIN = 0.9  # Π* is refined again after an attempt that scored below this share of the one before
LADDER = ("scale", "compress", "line")  # columns escalate as compress does, then to a line
GATE_THICKNESS = 0.1   # m, the bar that closes a channel to a subgroup's path planner
FIT_SLACK = 0.03       # m beyond r + δ kept when shifting a shape sideways
FIT_RANGE = 4.0        # m looked across γ for room to shift into
FIT_SMOOTHING = 1.2    # m of γ over which the sideways shift is averaged
REPLAN_SEGMENTS = 12   # stations at least of a replan's short γ (spaced no closer than 0.1 m)
#: m beyond r + δ a survivor's way into the plan keeps, tried in turn; last none: all a
#: throat a failed robot narrows may leave (funnel-17: 0.515 m beside it, 2(r+δ) 0.5 m)
ROUTE_SLACK = (0.06, 0.03, 0.01, 0.0)
STEP_OUT_STEP = 0.02        # m: the step-out's lengths, up to STEP_OUT_REACH
STEP_OUT_REACH = 0.6        # m: how far a survivor stopped inside r + δ may step out
STEP_OUT_DIRECTIONS = 72    # directions a step-out tries
SUBGROUP_RAMP = 0.5    # fraction of the lead-in a subgroup uses to deform in its channel
#: robots above which the first attempt builds both layouts (a large team's rigid shapes
#: often fit far worse than its streams) and Π* is refined on after a full replan too:
#: the size at which the validator and the refiner take their large-team paths
LARGE_TEAM = DENSE_PAIRS


@hookimpl
def eflux_register_waypoint_generators() -> list[Registration]:
    return [Registration("geometric", generate,
                         "deterministic Stage III: blended adapted shapes along γ")]


def generate(request: WaypointRequest, ctx: StageContext) -> WaypointPlan:
    problem, path = request.problem, request.path
    sizes.require(problem, path.length)  # before the stations are allocated
    spacing = ctx.params.waypoints.station_spacing
    if problem.task.positions is not None:  # survivors a few steps from the goal may have
        # to wind round a failed robot into their slots: stations close enough to follow
        spacing = min(spacing, max(path.length / REPLAN_SEGMENTS, 0.1))
    s = station_arc_lengths(path.length, spacing)
    adaptations, note = tuned_adaptations(request, s)
    frame = Frame(path, problem)
    ids = problem.team.robot_ids
    if request.attempt > 1 or len(ids) > LARGE_TEAM:
        # retries, and a large team's first attempt, try both layouts and keep the one the
        # validator scores better
        layout = "both"
    else:
        layout = "rigid" if rigid_fits(adaptations) else "stream"
    candidates = []
    if layout in ("both", "rigid"):
        placed = [(a, _place(a, frame, s, problem, ctx)) for a in adaptations]
        x = _blend(frame.rigid(s, problem.team.formation.array), [p for _, p in placed])
        x = _pinned_ends(x, s, problem, frame, ctx.params.validation.endpoint_tolerance)
        groups = [_partition(sk, placed, ids) for sk in s]
        candidates.append(WaypointPlan.from_array(ids, x, groups, attempt=request.attempt,
                                                  note=note + "; rigid shapes"))
    if layout in ("both", "stream"):
        # the first retry of a rigid attempt streams A as given: each robot already takes
        # its own lane, which the rigid shapes' escalation (longer ramps, narrower
        # targets) only pushes into the walls round a maze's turns (a large team's first
        # attempt has streamed A already)
        plain = layout == "both" and request.attempt == 2 and len(ids) <= LARGE_TEAM and \
            rigid_fits(list(request.strategy.adaptations))
        streamed = list(request.strategy.adaptations) if plain else adaptations
        x, groups = stream_stations(problem, frame, streamed, request.records, ctx, spacing)
        candidates.append(WaypointPlan.from_array(
            ids, x, groups, attempt=request.attempt,
            note=("attempt 2: A as given" if plain else note) + "; streams"))
    if ctx.params.planning.refine and _refine_again(request):
        candidates.append(attrs.evolve(request.best, attempt=request.attempt,
                                       note=f"attempt {request.attempt}: Π* refined again"))
    if len(candidates) == 1:
        return candidates[0]
    return _better(candidates, request)


def _refine_again(request: WaypointRequest) -> bool:
    """Whether Π* is worth offering as it stands, for the refiner to take from there: it is
    nearly feasible (local-fix) and came from the last attempt, so its trust region was
    centred on the candidate before it; a large team's refined plan often ends a few
    millimetres short, and a fresh trust region clears it where a new layout starts
    over (so a large team's Π* is offered after a full replan too, where escalating
    every adaptation of hundreds of robots only starts further off). Offered once per
    improvement: for a team of up to LARGE_TEAM robots, not after an attempt that left as
    many blocking violations and lowered the score by less than 1 - REFINED_GAIN (maze-28:
    four refinements of one robot in a wall, 1.31 -> 1.29, while an escalated layout
    clears it), nor without the refiner, which alone could make anything of it."""
    feedback = request.feedback
    large = len(request.problem.team.robot_ids) > LARGE_TEAM
    improved = large or len(feedback) < 2 or feedback[-1].blocking < feedback[-2].blocking \
        or feedback[-1].score < REFINED_GAIN * feedback[-2].score
    return (request.best is not None and bool(feedback) and
            (feedback[-1].mode == "local-fix" or large) and
            request.best.attempt == request.attempt - 1 and improved)


def rigid_fits(adaptations: list[Adaptation]) -> bool:
    """Whether the team can hold A's shapes rigidly, one at a time: no adaptation is held
    while the previous one still is (a team longer than the gap between two regions
    would have to be in both shapes at once)."""
    return all(b.s_hold >= a.s_release - 1e-6 for a, b in zip(adaptations, adaptations[1:]))


def _better(candidates: list[WaypointPlan], request: WaypointRequest) -> WaypointPlan:
    """Whichever the validator scores better (the rigid shapes on a tie)."""
    scores = [request.validator.validate(c).score for c in candidates]
    return candidates[int(np.argmin(scores))]


def _blend(nominal: np.ndarray, placed) -> np.ndarray:
    """Σ α_j P_j + (1 - Σ α_j) P_nom, the weights scaled down where they overlap beyond 1."""
    total = sum((weight for weight, _, _ in placed), np.zeros(len(nominal)))
    scale = np.where(total > 1.0, 1.0 / np.maximum(total, 1e-12), 1.0)
    x = (1.0 - np.minimum(total, 1.0))[:, None, None] * nominal
    for weight, shape, _ in placed:
        x = x + (weight * scale)[:, None, None] * shape
    return x


def station_arc_lengths(length: float, spacing: float) -> np.ndarray:
    count = max(int(math.ceil(length / spacing)), 2)
    return np.linspace(0.0, length, count + 1)


def window(s: np.ndarray, a: Adaptation) -> np.ndarray:
    """Weight of an adaptation at each arc length: 0 outside, 1 while held, smooth ramps."""
    up = smoothstep((s - a.s_begin) / max(a.s_hold - a.s_begin, 1e-9))
    down = 1.0 - smoothstep((s - a.s_release) / max(a.s_end - a.s_release, 1e-9))
    return np.where(s < a.s_hold, up, np.where(s > a.s_release, down, 1.0)) * \
        ((s >= a.s_begin) & (s <= a.s_end))


# ---- the path frame -----------------------------------------------------------------------------


class Frame(SmoothCurve):
    """γ with a smoothed heading, extended straight beyond its ends, turning from the
    team's start heading onto γ over the first TURN_IN metres; and the world around it."""

    def __init__(self, path: CentroidPath, problem: Problem) -> None:
        super().__init__(path, HEADING_WINDOW, problem.task.initial_heading(), TURN_IN,
                         problem.task.goal_heading)
        self.world = World(problem.workspace, problem.obstacles)
        if self.end_heading is None:
            self.end_heading = self.fitting_goal_heading(problem)

    def fitting_goal_heading(self, problem: Problem) -> float | None:
        """Where the nominal formation arriving along γ does not fit at the goal (a hexagon
        across its corners in a corridor a little wider than across its flats), the
        nearest heading at which it does; None: γ's own."""
        from eflux_core.numerics.placement import fitting_heading

        arrival = float(self.heading(np.array(self.length)))
        fitted = fitting_heading(self.world, problem.team, problem.task.goal, arrival)
        return None if fitted is None or fitted == arrival else fitted

    def rigid(self, s: np.ndarray, offsets: np.ndarray, centre: np.ndarray | None = None,
              heading: np.ndarray | None = None) -> np.ndarray:
        """Offsets (N, 2) placed at each γ(s) (or at `centre`), turned by the heading: (S, N, 2)."""
        rotation = _rotations(self.heading(s) if heading is None else heading)
        base = self.point(s) if centre is None else centre
        return np.einsum("nj,sjk->snk", offsets, rotation) + base[:, None, :]

    def placed(self, s: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """`rigid` with each robot at an arc length of its own: offset i (N, 2) at
        γ(s[:, i]), turned by the heading there, for s (U, N): (U, N, 2)."""
        return np.einsum("nj,snjk->snk", offsets, _rotations(self.heading(s))) + self.point(s)

    def along(self, s: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Single file: robot i at γ(s + x_i), shifted left by y_i: (S, N, 2)."""
        u = s[:, None] + offsets[None, :, 0]
        return self.point(u) + offsets[None, :, 1, None] * self.normal(u)


def _rotations(h: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 2, 2) by headings h (...), in row form (offset @ R)."""
    c, sn = np.cos(h), np.sin(h)
    return np.stack([np.stack([c, sn], -1), np.stack([-sn, c], -1)], -2)


# ---- placing one adaptation -----------------------------------------------------------------


def _place(a: Adaptation, frame: Frame, s: np.ndarray, problem: Problem, ctx: StageContext):
    """(weight (S,), positions (S, N, 2), subgroups or None) of an adaptation's held shape."""
    if a.reconfiguration is None:
        return window(s, a), _deformation_positions(a.deformation, frame, s, problem), None
    split = a.reconfiguration
    if split.split == "sequential":
        return window(s, a), _sequential_positions(a, frame, s, problem), split.subgroups
    positions = _parallel_positions(a, frame, s, problem, ctx)
    if positions is None:  # a channel path could not be planned: pass connected, in a line
        line = Deformation(mode="line", axis="lateral", target_width=2 * problem.team.robot_radius)
        return window(s, a), _deformation_positions(line, frame, s, problem), None
    inside = ((s >= a.s_begin) & (s <= a.s_end)).astype(float)
    return inside, positions, split.subgroups


def _deformation_positions(d: Deformation, frame: Frame, s: np.ndarray, problem: Problem) -> np.ndarray:
    team = problem.team
    offsets = team.formation.array
    shape = deformed(offsets, attrs.evolve(d, lateral_bias=0.0), team.robot_radius, team.separation)
    if shape is None or d.mode == "line":  # a line follows γ, whose clearance is r + δ
        # (where A asked for more than the separation allows: the nearest safe shape)
        ordered = _in_standing_order(offsets, problem, frame, range(len(offsets)))
        return frame.along(s, line_offsets(ordered, team.separation + LINE_SLACK))
    bias = fitted_bias(frame, s, shape, d.lateral_bias, team.clearance + FIT_SLACK)
    return frame.rigid(s, shape) + bias[:, None, None] * frame.normal(s)[:, None, :]


def fitted_bias(frame: Frame, s: np.ndarray, shape: np.ndarray, preferred: float,
                clearance: float) -> np.ndarray:
    """The sideways shift at each station that keeps every robot of the shape `clearance`
    from what bounds γ on either side there (measured across γ at each robot's place
    along it), as close to `preferred` as the room allows, smoothed along γ."""
    u = s[:, None] + shape[None, :, 0]
    normal = frame.normal(u)
    left, right = frame.world.ray_pairs(frame.point(u).reshape(-1, 2), normal.reshape(-1, 2),
                                        FIT_RANGE)
    left, right = left.reshape(u.shape), right.reshape(u.shape)
    lo = (clearance - right - shape[None, :, 1]).max(axis=1)
    hi = (left - clearance - shape[None, :, 1]).min(axis=1)
    bias = np.where(lo <= hi, np.clip(preferred, lo, hi), 0.5 * (lo + hi))
    width = min(max(int(round(FIT_SMOOTHING / max(s[1] - s[0], 1e-9))), 1), MAX_WINDOW) | 1
    padded = np.pad(bias, width // 2, mode="edge")
    return np.convolve(padded, np.ones(width) / width, mode="valid")


def _sequential_positions(a: Adaptation, frame: Frame, s: np.ndarray, problem: Problem) -> np.ndarray:
    """Subgroups in `order` trail each other along γ, each in its own shape."""
    team = problem.team
    offsets = team.formation.array
    out = frame.rigid(s, offsets)
    weight = window(s, a)
    lag = 0.0
    for group in sorted(a.reconfiguration.subgroups, key=lambda g: g.order):
        members = [team.robot_ids.index(r) for r in group.robots]
        local = offsets[members] - offsets[members].mean(axis=0)
        shape = _subgroup_shape(local, group, team,
                                _in_standing_order(local, problem, frame, members))
        centre = offsets[members].mean(axis=0)
        reference = s - weight * lag
        placed = frame.along(reference, shape + [0.0, 0.0]) if _is_line(group) else \
            frame.rigid(reference, shape + centre * [0.0, 1.0])
        out[:, members] = placed
        lag += float(np.ptp(shape[:, 0])) + team.separation + LINE_SLACK
    return out


def _parallel_positions(a: Adaptation, frame: Frame, s: np.ndarray, problem: Problem,
                        ctx: StageContext) -> np.ndarray | None:
    team = problem.team
    offsets = team.formation.array
    out = frame.rigid(s, offsets)
    inside = (s >= a.s_begin) & (s <= a.s_end)
    span = max(a.s_end - a.s_begin, 1e-9)
    fraction = np.clip((s - a.s_begin) / span, 0.0, 1.0)
    f_hold = (a.s_hold - a.s_begin) / span
    f_release = (a.s_release - a.s_begin) / span
    lanes = a.reconfiguration.subgroups
    for group in lanes:
        members = [team.robot_ids.index(r) for r in group.robots]
        centre = offsets[members].mean(axis=0)
        try:
            route = _channel_path(a, group, lanes, frame, problem, centre, ctx)
        except NoPathFound:
            return None
        local = offsets[members] - centre
        shape = _subgroup_shape(local, group, team,
                                _in_standing_order(local, problem, frame, members))
        u = fraction * route.length
        heading = _blend_heading(frame.heading(a.s_begin), frame.heading(a.s_end),
                                 route.heading(u), fraction)
        ramp = _local_ramp(fraction, f_hold, f_release)
        nominal_part = _along_route(route, u, heading, local, line=False)
        adapted_part = _along_route(route, u, heading, shape, line=_is_line(group))
        placed = (1 - ramp)[:, None, None] * nominal_part + ramp[:, None, None] * adapted_part
        rows = np.flatnonzero(inside)
        out[np.ix_(rows, members)] = placed[rows]
    return out


def _channel_path(a: Adaptation, group: Subgroup, lanes, frame: Frame, problem: Problem,
                  centre: np.ndarray, ctx: StageContext) -> CentroidPath:
    """The subgroup centroid's path from the split to the merge point through its own
    channel: the other channels are closed by thin gates across the cross-section."""
    team = problem.team
    start = frame.rigid(np.array([a.s_begin]), centre[None])[0, 0]
    if problem.task.positions is not None and a.s_begin <= 1e-9:
        # replanning mid-split: the subgroup's route starts where its robots stopped
        start = np.mean([problem.task.positions[r] for r in group.robots], axis=0)
    goal = frame.rigid(np.array([a.s_end]), centre[None])[0, 0]
    section_s = 0.5 * (a.s_hold + a.s_release)
    gates = [_gate(frame, section_s, other, k) for k, other in enumerate(lanes)
             if other.id != group.id]
    query = PathQuery(start=tuple(start), goal=tuple(goal), clearance=team.clearance,
                      workspace=problem.workspace, obstacles=problem.obstacles + tuple(gates),
                      purpose=f"subgroup {group.id} of {a.id}")
    route = ctx.plan_path(query)
    if route.length > DETOUR_FACTOR * (a.s_end - a.s_begin) + DETOUR_SLACK:
        # the channel is a way round through other rooms (a door further along a wall of a
        # map, seen in the cross-section), not a passage beside γ
        raise NoPathFound(f"subgroup {group.id}'s channel route is {route.length:.1f} m "
                          f"for {a.s_end - a.s_begin:.1f} m along γ")
    return route


def _gate(frame: Frame, s: float, lane: Subgroup, k: int) -> Obstacle:
    centre = frame.point(np.array(s)) + lane.channel_offset * _normal(frame, s)
    return Obstacle.from_rectangle(f"gate-{lane.id}", centre,
                                   (GATE_THICKNESS, lane.channel_width + 0.2),
                                   float(frame.heading(np.array(s))))


def _normal(frame: Frame, s: float) -> np.ndarray:
    h = float(frame.heading(np.array(s)))
    return np.array([-math.sin(h), math.cos(h)])


def _subgroup_shape(local: np.ndarray, group: Subgroup, team, ordered: np.ndarray) -> np.ndarray:
    """The subgroup's shape in its channel; a line takes its robots in `ordered`'s order."""
    if group.deformation is None:
        return local
    basis = ordered if _is_line(group) else local
    shape = deformed(basis, group.deformation, team.robot_radius, team.separation)
    return shape if shape is not None else line_offsets(ordered, team.separation + LINE_SLACK)


def _in_standing_order(offsets: np.ndarray, problem: Problem, frame: Frame,
                       members) -> np.ndarray:
    """Offsets whose front-to-back order (what a line takes its robots in) is the order
    the robots stand in along γ when the plan starts from where they stopped: a file
    re-formed from robots already in single file (or one behind the other in a channel)
    must not ask one to overtake the other. Otherwise the offsets themselves."""
    if problem.task.positions is None:
        return offsets
    ids = [problem.team.robot_ids[k] for k in members]
    u = frame.path.along_track(np.array([problem.task.positions[r] for r in ids], dtype=float))
    ordered = np.array(offsets, dtype=float, copy=True)
    ordered[:, 0] = u - u.mean()
    return ordered


def _is_line(group: Subgroup) -> bool:
    return group.deformation is not None and group.deformation.mode == "line"


def _local_ramp(fraction: np.ndarray, f_hold: float, f_release: float) -> np.ndarray:
    up = smoothstep((fraction - SUBGROUP_RAMP * f_hold) / max((1 - SUBGROUP_RAMP) * f_hold, 1e-9))
    tail = 1.0 - f_release
    down = 1.0 - smoothstep((fraction - f_release) / max((1 - SUBGROUP_RAMP) * tail, 1e-9))
    return np.where(fraction < f_hold, up, np.where(fraction > f_release, down, 1.0))


def _blend_heading(h_start: float, h_end: float, route_heading: np.ndarray,
                   fraction: np.ndarray) -> np.ndarray:
    """The route's heading, eased in from the team's heading at the split and out to it
    at the merge, so the subgroups leave and rejoin the formation smoothly."""
    ease_in = smoothstep(fraction / 0.2)
    ease_out = smoothstep((1.0 - fraction) / 0.2)
    h = h_start + ease_in * np.angle(np.exp(1j * (route_heading - h_start)))
    return h_end + ease_out * np.angle(np.exp(1j * (h - h_end)))


def _along_route(route: CentroidPath, u: np.ndarray, heading: np.ndarray, shape: np.ndarray,
                 *, line: bool) -> np.ndarray:
    if line:
        v = np.clip(u[:, None] + shape[None, :, 0], 0.0, route.length)
        h = route.heading(v)
        normal = np.stack([-np.sin(h), np.cos(h)], -1)
        return route.at(v) + shape[None, :, 1, None] * normal
    c, sn = np.cos(heading), np.sin(heading)
    rotation = np.stack([np.stack([c, sn], -1), np.stack([-sn, c], -1)], -2)
    return np.einsum("nj,sjk->snk", shape, rotation) + route.at(u)[:, None, :]


def _partition(s: float, placed_groups, ids) -> list[list[str]]:
    for adaptation, (_, _, subgroups) in placed_groups:
        if subgroups is not None and adaptation.s_begin < s < adaptation.s_end:
            return [list(g.robots) for g in subgroups]
    return [list(ids)]


def _pinned_ends(x: np.ndarray, s: np.ndarray, problem: Problem, frame: Frame,
                 tolerance: float) -> np.ndarray:
    """Ease from where the robots stand into the plan over the first TURN_IN metres when
    they stand elsewhere (replanning) or an adaptation already holds at the start, and
    into the nominal formation at the goal over the last TURN_IN metres when one still
    holds there (a start or goal inside a narrow region, common on real maps). A team
    whose centroid already stands at the goal (γ of length 0) eases over the stations."""
    start = problem.start_positions()
    into, out_of = _ease_fractions(s)
    if problem.task.positions is not None or np.linalg.norm(x[0] - start, axis=1).max() > tolerance:
        ease = smoothstep(into)
        x = (1 - ease)[:, None, None] * start[None] + ease[:, None, None] * x
        if problem.task.positions is not None:
            x = _around_obstacles(x, s, ease, problem)
    goal = frame.rigid(s[-1:], problem.team.formation.array)[0]
    if np.linalg.norm(x[-1] - goal, axis=1).max() > tolerance:
        ease = smoothstep(out_of)
        x = (1 - ease)[:, None, None] * goal[None] + ease[:, None, None] * x
        if problem.task.positions is not None:  # failed robots may stand by the goal's slots:
            # the same routing as into the plan, run backwards from the goal
            x = _around_obstacles(x[::-1], s[-1] - s[::-1], ease[::-1], problem)[::-1]
    return x


def _ease_fractions(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far into the first and out of the last TURN_IN metres each station is."""
    ramp = min(TURN_IN, 0.5 * float(s[-1]))
    if ramp <= 1e-9:
        u = np.linspace(0.0, 1.0, len(s))
        return u, u[::-1]
    return s / ramp, (s[-1] - s) / ramp


def _around_obstacles(x: np.ndarray, s: np.ndarray, ease: np.ndarray,
                      problem: Problem) -> np.ndarray:
    """A robot stopped where the plan does not pass (beside an obstacle, on its side of a
    split) eases in along a straight blend that can cut an obstacle's corner. Such a robot
    instead follows the shortest path that keeps r + δ (and the most of ROUTE_SLACK it
    can) from every obstacle as the validator checks it (`as_checked`), from where it
    stopped to its place in the plan; a way longer than the ease takes as many metres of
    γ as it is long, so no chord between two stations cuts its arcs."""
    end = min(int(np.searchsorted(ease, 1.0)), len(ease) - 1)
    if end < 1:
        return x
    checked = as_checked(problem.obstacles)
    for robot in range(x.shape[1]):
        blend = x[:end + 1, robot]
        nearby = obstacles_near(checked, blend, 2.0)
        if FreeSpace(problem.workspace, nearby, problem.team.clearance).segments_free(
                blend[:-1], blend[1:]).all():
            continue
        placed = _routed(x[:, robot], s, ease, end, problem, checked)
        if placed is not None:  # else stopped too close to pass at that margin: the blend
            x = x.copy()
            x[:len(placed), robot] = placed
    return x


def _routed(plan: np.ndarray, s: np.ndarray, ease: np.ndarray, end: int,
            problem: Problem, obstacles: tuple[Obstacle, ...]) -> np.ndarray | None:
    """One robot's stations from where it stands along its way into `plan` (S, 2), ending
    where the plan has it at the ease's end (station `end`) or, for a longer way, as far
    along γ as the way is long; None when no way that is not a detour round an obstacle
    keeps r + δ from `obstacles` (`as_checked`)."""
    start, ramp = plan[0], float(s[end])
    world = World(problem.workspace, problem.obstacles)
    for slack in ROUTE_SLACK:
        rho = problem.team.clearance + slack
        out = stepped_out(world, start, rho)
        stop, route = end, None
        for _ in range(3):  # the way's length sets where it ends, which sets its length
            nearby = obstacles_near(obstacles, np.stack([out, plan[stop]]), 2.0)
            route = way_round(problem.workspace, nearby, out, plan[stop], rho)
            if route is None:  # none at this slack, or only round the block
                break
            if s[-1] <= 1e-9:
                break  # the centroid stands at the goal: over the stations, as the others
            longer = min(max(ramp, route.length + float(np.linalg.norm(out - start))),
                         0.5 * float(s[-1]))
            wider = max(min(int(np.searchsorted(s, longer)), len(s) - 1), end)
            if wider == stop:
                break
            stop = wider
        if route is not None:
            pace = ease[:stop + 1] if s[-1] <= 1e-9 else smoothstep(s[:stop + 1] / s[stop])
            points = np.asarray(route.points, dtype=float)
            if np.linalg.norm(out - start) > 1e-9:
                points = np.vstack([start[None], points])
            way = CentroidPath.from_points(points)
            return way.at(np.clip(pace, 0.0, 1.0) * way.length)
    return None


def as_checked(obstacles) -> tuple[Obstacle, ...]:
    """The obstacles as the validator checks them: a circle (a failed robot) as its
    circumscribed polygon, so a way that keeps r + δ from them keeps it where it is
    checked (round the true circle it would need the polygon's excess more)."""
    return tuple(attrs.evolve(o, shape="polygon", center=None, radius=None)
                 if o.shape == "circle" else o for o in obstacles)


def stepped_out(world: World, start: np.ndarray, rho: float) -> np.ndarray:
    """Where a robot stopped within `rho` of an obstacle (braked to rest behind a robot
    that stopped dead, by a wall) steps out to first: the nearest point that keeps `rho`,
    reached straight without coming closer to anything than it stands (the validator lets
    a start inside the margin rise, not sink). `start` itself where it keeps `rho`, or
    where no step of up to STEP_OUT_REACH does."""
    clearance = float(world.clearance(start[None])[0][0])
    if clearance >= rho:
        return start
    around = rings(start, STEP_OUT_STEP, STEP_OUT_REACH, STEP_OUT_DIRECTIONS)
    ends = around.reshape(-1, 2)
    at_end = world.clearance(ends)[0].reshape(around.shape[:2])
    on_way = world.segment_clearance(np.broadcast_to(start, ends.shape), ends)[0]
    fine = (at_end >= rho) & (on_way.reshape(around.shape[:2]) >= clearance - GEOMETRIC_TOLERANCE)
    if not fine.any():
        return start
    first = int(np.argmax(fine.any(axis=1)))  # the shortest step
    return around[first, int(np.argmax(np.where(fine[first], at_end[first], -np.inf)))]


# ---- feedback-driven escalation -------------------------------------------------------------


def tuned_adaptations(request: WaypointRequest, s: np.ndarray) -> tuple[list[Adaptation], str]:
    """A's adaptations escalated where H reports blocking violations, plus patches."""
    adaptations = list(request.strategy.adaptations)
    if not request.feedback:
        return adaptations, "attempt 1: A as given"
    levels = {a.id: 0 for a in adaptations}
    reach = {a.id: _reach(a, request.records) for a in adaptations}
    earliest: dict[str, float] = {}  # where, in each adaptation, the last attempt first hit
    patches: dict[float, int] = {}
    spacing = s[1] - s[0]
    for entry in request.feedback:
        hit: set[str] = set()
        for v in entry.violations:
            if not v.blocking:
                continue
            where = _arc_range(v, s)
            if where is None:
                continue
            owners = [a.id for a in adaptations if reach[a.id][0] - spacing <= where[1] and
                      where[0] <= reach[a.id][1] + spacing]
            if owners:
                hit.update(owners)
                if entry is request.feedback[-1]:
                    for aid in owners:
                        earliest[aid] = min(earliest.get(aid, math.inf), where[0])
            else:
                key = round(0.5 * (where[0] + where[1]), 1)
                patches[key] = patches.get(key, 0) + 1
        for aid in hit:
            levels[aid] += 1
    if request.feedback[-1].mode == "full-replan":
        for aid in levels:
            levels[aid] += 1
    length = float(s[-1])
    tuned = [escalate(a, levels[a.id], request.problem, length, earliest.get(a.id))
             for a in adaptations]
    tuned += [_patch(k, at, level, request.problem, s[-1]) for k, (at, level)
              in enumerate(sorted(patches.items()))]
    changed = [f"{a.id}+{levels[a.id]}" for a in adaptations if levels[a.id]]
    note = (f"attempt {request.attempt}: {request.feedback[-1].mode}; escalated "
            f"{', '.join(changed) or 'nothing'}" + (f"; {len(patches)} patch(es)" if patches else ""))
    return tuned, note


def _reach(a: Adaptation, records) -> tuple[float, float]:
    """The stretch of γ an adaptation answers for: its ramps and its narrow regions."""
    ranges = [r.arc_range for r in records.regions if r.id in a.regions]
    return (min([a.s_begin, *(r[0] for r in ranges)]),
            max([a.s_end, *(r[1] for r in ranges)]))


def _arc_range(v, s: np.ndarray) -> tuple[float, float] | None:
    last = len(s) - 1
    if v.stations is not None:
        a, b = v.stations
        return float(s[min(a, last)]), float(s[min(b, last)])
    if v.segments is not None:
        a, b = v.segments
        return float(s[min(a, last)]), float(s[min(b + 1, last)])
    return None


def escalate(a: Adaptation, level: int, problem: Problem, length: float,
             hit: float | None = None) -> Adaptation:
    """`a` with longer ramps and a narrower shape; held from before `hit`, where the last
    attempt first had a blocking violation, if that lies on its way in (a funnel entered
    nominal whose wall is close long before its narrowest point)."""
    if level <= 0:
        return a
    stretch = 1.0 + 0.5 * level
    margin = 0.3 * level
    s_hold = max(a.s_begin, a.s_hold - margin)
    if hit is not None and hit < s_hold:
        s_hold = max(0.0, hit - margin)
    s_release = min(a.s_end, a.s_release + margin)
    s_begin = max(0.0, s_hold - (a.s_hold - a.s_begin) * stretch)
    s_end = min(length, a.s_release + (a.s_end - a.s_release) * stretch)
    changes = dict(s_begin=round(s_begin, 6), s_hold=round(s_hold, 6),
                   s_release=round(s_release, 6), s_end=round(s_end, 6))
    if a.deformation is not None:
        changes["deformation"] = _escalated_deformation(a.deformation, level, problem)
    elif a.reconfiguration is not None:
        line = Deformation(mode="line", axis="lateral", target_width=2 * problem.team.robot_radius)
        groups = [attrs.evolve(g, deformation=line) if len(g.robots) > 1 else g
                  for g in a.reconfiguration.subgroups]
        changes["reconfiguration"] = attrs.evolve(a.reconfiguration, subgroups=groups)
    return attrs.evolve(a, **changes, rationale=a.rationale + f" (escalated {level})")


def _escalated_deformation(d: Deformation, level: int, problem: Problem) -> Deformation:
    team = problem.team
    width = max(d.target_width * 0.9 ** level, 2 * team.robot_radius)
    start = LADDER.index(d.mode) if d.mode in LADDER else 1
    for mode in LADDER[start + (1 if level >= 2 else 0):] if level < 3 else ("line",):
        trial = attrs.evolve(d, mode=mode, target_width=round(width, 6))
        if mode == "line" or deformed(team.formation.array, trial, team.robot_radius,
                                      team.separation) is not None:
            return trial
    return attrs.evolve(d, mode="line", target_width=round(2 * team.robot_radius, 6))


def _patch(k: int, at: float, level: int, problem: Problem, length: float) -> Adaptation:
    """A local adaptation where an earlier attempt hit something outside every adaptation."""
    team = problem.team
    reach = 1.0 + 0.5 * level
    d = _escalated_deformation(Deformation(mode="scale", axis="both",
                                           target_width=team.nominal_width()), level, problem)
    return Adaptation(id=f"P{k + 1}", regions=(), kind="deformation",
                      s_begin=round(max(0.0, at - 2 * reach), 6), s_hold=round(max(0.0, at - reach / 2), 6),
                      s_release=round(min(length, at + reach / 2), 6), s_end=round(min(length, at + 2 * reach), 6),
                      deformation=d, rationale=f"patch for violations near s {at:.1f} m")
