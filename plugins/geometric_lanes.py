"""The lane field of the deterministic Stage III: every robot's own path through A.

Where the team is long (a file of 32 robots is 20 m), one rigid shape cannot pass a
passage: it would reach behind the start into a wall or ahead into the next narrow
region. Here each robot gets a path of its own, in its own arc length u along γ: its slot
of the nominal formation, blended where the passage needs it into the lane A gives it
there (a file along γ, one of k columns, the held shape's lateral slot, a subgroup's
channel route), and back. The blend depends on where the robot is, not on where the
team is: each robot narrows when it reaches the narrow place, so the shape changes
where there is room for it. Where a robot's ramp into its lane would touch an obstacle,
the ramp moves back along γ until it fits.

The spacing along the lanes comes from `eflux_core.numerics.streams.schedule`: robots
wait their turn in priority order (front to back, the robots nearest their lane
first), so files form where the passage begins.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import attrs
import numpy as np
from attrs import frozen

from eflux_core.kernel.contracts import PathQuery, StageContext
from eflux_core.kernel.errors import NoPathFound
from eflux_core.model.path import CentroidPath
from eflux_core.model.problem import Obstacle, Problem
from eflux_core.model.strategy import Adaptation, Deformation, Subgroup
from eflux_core.numerics.geometry import GEOMETRIC_TOLERANCE
from eflux_core.numerics.metrics import min_pairwise_distance
from eflux_core.numerics.replanning import standing_progress
from eflux_core.numerics.shapes import SEPARATION_SLACK, column_offsets, deformed
from eflux_core.numerics.shortest_path import obstacles_near, shortest_disc_path
from eflux_core.numerics.streams import RobotPath, SmoothCurve, schedule, smoothstep

SAMPLE = 0.05          # m between the samples of a robot's path
SCAN = 0.1             # m between the places scanned for where a lane is needed
HOLD_PAD = 0.3         # m a robot is in its lane before and after the narrow place
MIN_RAMP = 1.0         # m, the shortest ramp into or out of a lane
RAMP_STEP = 0.25       # m a ramp moves back along γ when it does not fit
RAMP_TRIES = 16        # times a ramp may move back
START_EASE = 1.0       # m over which a robot eases from where it stands into its path
LANE_ROOM = 4.0        # m looked across a lane for room to shift it into
LANE_SMOOTHING = 1.2   # m over which a lane's sideways shift is averaged
LANE_MARGIN = 0.03     # m beyond r + δ a lane keeps from what bounds it
BIAS_ROUNDS = 3        # corrections of a lane's sideways shift by its clearance
GATE_THICKNESS = 0.1   # m, the bar that closes a channel to a subgroup's path planner
FACING_AWAY = math.radians(30)  # a start heading this far from γ's first direction
DETOUR_FACTOR, DETOUR_SLACK = 1.5, 1.0  # a channel route at most this much longer than γ
ROUTE_MARGIN = 0.08    # m beyond r + δ a subgroup's route keeps where its channel allows
ROUTE_SLACKS = (0.06, 0.03, 0.01)  # m beyond r + δ a way out of a lane keeps, tried in turn


@frozen
class Window:
    """Where along γ (robot arc lengths) a robot leaves its slot, is in its lane, and is
    back."""

    begin: float
    hold: float
    release: float
    end: float

    def weight(self, u: np.ndarray) -> np.ndarray:
        up = smoothstep((u - self.begin) / max(self.hold - self.begin, 1e-9))
        down = 1.0 - smoothstep((u - self.release) / max(self.end - self.release, 1e-9))
        return np.where(u < self.hold, up, np.where(u > self.release, down, 1.0)) * \
            ((u >= self.begin) & (u <= self.end))


Lanes = Callable[[int, np.ndarray], np.ndarray]  # robot index, u (G,) -> points (G, 2)


@frozen
class LaneSet:
    """One adaptation in lane terms: its window and each robot's lane position."""

    adaptation: Adaptation
    window: Window
    position: Lanes
    offsets: np.ndarray  # (N,) lateral offset of each robot's lane (from γ or its route)


def stream_stations(problem: Problem, frame, adaptations: list[Adaptation], records,
                    ctx: StageContext, spacing: float) -> tuple[np.ndarray, list[list[list[str]]]]:
    """Stations (K, N, 2) and their groups for the team as a stream through A."""
    team = problem.team
    slots = relaxed(team)
    start = problem.start_positions()
    u0 = _start_progress(problem, frame, start, slots)
    # a team standing turned away from γ's first direction leaves in the order it stands
    # along γ, each robot taking the lane of its rank across γ
    facing = _facing_away(problem, frame, start)
    ahead, across = (u0, slots[:, 1]) if facing is None else facing
    sets = _lane_sets(problem, frame, adaptations, records, ctx, slots,
                      None if facing is None else across)
    paths = [robot_path(i, frame, slots, sets, start[i], u0[i], team.clearance)
             for i in range(len(slots))]
    if problem.task.positions is not None:
        ahead = np.array([lead_in(path, u) for path, u in zip(paths, u0)])
    order = priority(across, ahead, sets)
    plan = schedule(paths, order, step=spacing, separation=team.separation + SEPARATION_SLACK,
                    least=team.separation - GEOMETRIC_TOLERANCE / 2)
    positions = np.concatenate([plan.positions, _gathered(plan.positions[-1], frame, team, spacing)])
    progress = np.concatenate([plan.progress, np.repeat(plan.progress[-1:],
                                                        len(positions) - len(plan.progress), 0)])
    groups = [_groups(u, sets, team.robot_ids) for u in progress]
    return positions, groups


def relaxed(team) -> np.ndarray:
    """The nominal offsets scaled up (never down) until every pair is SEPARATION_SLACK
    beyond 2(r+δ) apart: the team travels in this shape (which has the nominal L^, so
    e_sim is unchanged) so that robots of one row that fall out of step never come
    closer than 2(r+δ) as they catch up; it closes to the nominal shape at the goal."""
    offsets = team.formation.array
    if len(offsets) < 2:
        return offsets.copy()
    closest = float(min_pairwise_distance(offsets))
    return offsets * max(1.0, (team.separation + SEPARATION_SLACK) / max(closest, 1e-9))


def _gathered(last: np.ndarray, frame, team, spacing: float) -> np.ndarray:
    """Stations that close the travelling shape to the nominal one at the goal: every
    robot at once, straight towards the goal's centre (a uniform scaling, so no two
    robots come closer than they end)."""
    goal = frame.rigid(np.array([frame.length]), team.formation.array)[0]
    reach = float(np.linalg.norm(goal - last, axis=1).max(initial=0.0))
    if reach <= 1e-9:
        return np.zeros((0,) + last.shape)
    steps = max(int(math.ceil(reach / spacing)), 1)
    f = np.arange(1, steps + 1)[:, None, None] / steps
    return (1 - f) * last[None] + f * goal[None]


def _facing_away(problem: Problem, frame, start: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    """Where each robot stands along and across γ's own first direction, when the team
    stands in its nominal formation turned more than FACING_AWAY from it (a team facing
    its goal beside a γ that leaves sideways); None otherwise."""
    if problem.task.positions is not None:
        return None
    origin = frame.path.at(0.0)
    ahead = frame.path.at(min(1.0, frame.length)) - origin
    if np.linalg.norm(ahead) < 1e-9:
        return None
    t = ahead / np.linalg.norm(ahead)
    h = problem.task.initial_heading()
    turn = abs(math.remainder(math.atan2(t[1], t[0]) - h, 2 * math.pi))
    if turn < FACING_AWAY:
        return None
    rel = start - origin
    return rel @ t, rel @ np.array([-t[1], t[0]])


def _start_progress(problem: Problem, frame, start: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """Each robot's arc length along γ where its path begins: its slot's place for a team
    in its nominal formation at X_s, otherwise where it stands along γ as far as it
    sees (`standing_progress`; one that sees none of γ begins at γ's start, and its
    way in goes round what hides it)."""
    if problem.task.positions is None:
        return slots[:, 0].copy()
    u = standing_progress(frame.world, frame.path, start)
    return np.clip(u, 0.0, frame.length)


# ---- one robot's path ---------------------------------------------------------------------------


def robot_path(i: int, frame, offsets: np.ndarray, sets: list[LaneSet], start: np.ndarray,
               u0: float, clearance: float) -> RobotPath:
    """Robot i's path from where it stands to its slot (of `offsets`) at the goal."""
    x_i = float(offsets[i, 0])
    end = frame.length + x_i
    u = np.linspace(u0, max(end, u0 + SAMPLE), max(int(math.ceil((end - u0) / SAMPLE)), 1) + 1)
    slot = frame.rigid(u - x_i, offsets[i:i + 1])[:, 0]
    points = _blended(slot, [(s.window.weight(u), s.position(i, u)) for s in sets])
    goal = frame.rigid(np.array([frame.length]), offsets[i:i + 1])[0, 0]
    if np.linalg.norm(points[-1] - goal) > 1e-9:  # a lane still held at the goal
        u, points = _into_slot(u, points, goal, end, x_i - float(offsets[:, 0].min()), frame,
                               clearance)
    if np.linalg.norm(points[0] - start) > 1e-9:  # standing elsewhere: ease in
        u, points = _into_lane(u, points, start, u0, frame, clearance)
    return RobotPath(u=u, points=points)


def _into_lane(u: np.ndarray, points: np.ndarray, start: np.ndarray, u0: float, frame,
               clearance: float) -> tuple[np.ndarray, np.ndarray]:
    """A robot standing off its path (a replan from where the team stopped) eases into it
    over START_EASE. Where that straight blend cuts an obstacle the path itself clears
    (it stopped behind a wall's end, the passage's opening round the corner), it takes
    instead the shortest way that keeps r + δ and a slack, to where the ease would have
    ended; that way's length counts back from there in u, so a robot farther round the
    corner comes later in the file."""
    ease = smoothstep((u - u0) / START_EASE)[:, None]
    eased = (1 - ease) * start + ease * points
    join = _eased_in(u, u0)
    if join < 1:
        return u, eased
    lane, _ = frame.world.segment_clearance(points[:join], points[1:join + 1], clearance + 0.1)
    clear, _ = frame.world.segment_clearance(eased[:join], eased[1:join + 1], clearance + 0.1)
    if not ((clear < clearance) & (clear < lane - 1e-6)).any():
        return u, eased
    way = _detour(frame, start, points[join], clearance, bounded=False)
    if way is None:
        return u, eased
    along, route = _sampled(way)
    return (np.concatenate([u[join] - way.length + along[:-1], u[join:]]),
            np.concatenate([route[:-1], points[join:]]))


def lead_in(path: RobotPath, u0: float) -> float:
    """How far along its lane a robot stands, counted back from where it has eased in
    (u0 + START_EASE) by the length of its way there: the order of a file that stopped
    round a corner, where every robot behind γ's start projects onto its first point."""
    join = _eased_in(path.u, u0)
    way = float(np.linalg.norm(np.diff(path.points[:join + 1], axis=0), axis=1).sum())
    return float(path.u[join]) - way


def _eased_in(u: np.ndarray, u0: float) -> int:
    """The index of the first sample past the ease from where a robot stands (u0)."""
    return min(int(np.searchsorted(u, u0 + START_EASE)), len(u) - 1)


def _into_slot(u: np.ndarray, points: np.ndarray, goal: np.ndarray, end: float,
               behind: float, frame, clearance: float) -> tuple[np.ndarray, np.ndarray]:
    """A robot still in its lane at the goal leaves it behind the goal shape's last row
    and comes to its slot straight along its own column, from behind: the robots arrive
    front to back, as the schedule orders them, and none crosses a slot already taken
    (out of the lane straight into the slot, a front robot cut in front of the rows it
    fans out past). `behind` is how far the slot is from the last row. Where the column's
    way in meets an obstacle (a goal just past a wall's end), the robot leaves its lane
    nearer its slot; where even that does, it eases out of its lane straight into its
    slot over its last metre."""
    h = float(frame.heading(np.array(frame.length)))
    forward = np.array([math.cos(h), math.sin(h)])
    column = goal - np.maximum(end - u, 0.0)[:, None] * forward
    lane, _ = frame.world.segment_clearance(points[:-1], points[1:], clearance + 0.1)
    # a slot itself short of r + δ (a relaxed shape's corner at the boundary) lets its
    # way in come as close
    need = min(clearance, float(frame.world.clearance(goal[None], clearance + 0.1)[0][0]) - 1e-6)
    for approach in (behind + HOLD_PAD, 0.5 * (behind + HOLD_PAD), 0.0):
        begin = end - approach - START_EASE
        ease = smoothstep((u - begin) / START_EASE)[:, None]
        along = (1 - ease) * points + ease * column
        first = int(np.searchsorted(u, begin))
        if first >= len(u) - 1:
            break
        clear, _ = frame.world.segment_clearance(along[first:-1], along[first + 1:],
                                                 clearance + 0.1)
        # only the way in's own fault counts: a lane short of room anyway is the refiner's
        if not ((clear < need) & (clear < lane[first:] - 1e-6)).any():
            return u, along
    ramp = min(START_EASE, max(end - float(u[0]), 1e-9))
    ease = smoothstep((end - u) / ramp)[:, None]
    straight = (1 - ease) * goal + ease * points
    return _out_round_obstacles(u, straight, int(np.searchsorted(u, end - ramp)), frame,
                                clearance)


def _out_round_obstacles(u: np.ndarray, points: np.ndarray, first: int, frame,
                         clearance: float) -> tuple[np.ndarray, np.ndarray]:
    """A robot leaving its lane for its slot at the goal eases out along a straight blend,
    which cuts the end of a wall when the goal lies just past a passage (in a maze, the
    file comes out of the last opening and the slots lie beside it). There it follows
    instead the shortest way that keeps r + δ and a slack from every obstacle, as long as
    it is, from where the ease begins to its slot."""
    part = points[first:]
    if len(part) < 2:
        return u, points
    clear, _ = frame.world.segment_clearance(part[:-1], part[1:], clearance + 0.1)
    if (clear >= clearance).all():
        return u, points
    way = _detour(frame, part[0], part[-1], clearance, part)
    if way is None:
        return u, points
    along, route = _sampled(way)
    return np.concatenate([u[:first], u[first] + along]), np.concatenate([points[:first], route])


def _sampled(way: CentroidPath) -> tuple[np.ndarray, np.ndarray]:
    """A way's arc lengths every SAMPLE metres (both ends included) and its points there."""
    along = np.linspace(0.0, way.length, max(int(math.ceil(way.length / SAMPLE)), 1) + 1)
    return along, way.at(along)


def _detour(frame, a: np.ndarray, b: np.ndarray, clearance: float,
            span: np.ndarray | None = None, bounded: bool = True) -> CentroidPath | None:
    """The shortest way from a to b that keeps r + δ and the largest of ROUTE_SLACKS it
    can from the obstacles near `span` (default: the two points), or None. A `bounded`
    way is no detour round an obstacle (`way_round`); an unbounded one is as long as it
    must be (a robot that stopped behind a wall has to come round it)."""
    nearby = obstacles_near(frame.world.obstacles, np.vstack([a, b]) if span is None else span,
                            2.0)
    for slack in ROUTE_SLACKS:
        if bounded:
            route = way_round(frame.world.workspace, nearby, a, b, clearance + slack)
        else:
            route = shortest_disc_path(frame.world.workspace, nearby, a, b, clearance + slack)
            route = route if route is not None and route.exact else None
        if route is not None:
            return CentroidPath.from_points(route.points)
    return None


def way_round(workspace, obstacles, start: np.ndarray, end: np.ndarray, rho: float):
    """The shortest way of a disc of radius `rho` from `start` to `end` among `obstacles`
    (`shortest_disc_path`), or None where there is none, it is only the straight-line
    bound, or it is a detour round an obstacle (longer than DETOUR_FACTOR times the
    straight line plus DETOUR_SLACK)."""
    route = shortest_disc_path(workspace, obstacles, start, end, rho)
    straight = float(np.linalg.norm(np.asarray(end) - np.asarray(start)))
    if route is None or not route.exact or route.length > DETOUR_FACTOR * straight + DETOUR_SLACK:
        return None
    return route


def _blended(slot: np.ndarray, parts: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Σ a_j lane_j + (1 - Σ a_j) slot, the weights scaled down where they sum beyond 1."""
    total = sum((w for w, _ in parts), np.zeros(len(slot)))
    scale = np.where(total > 1.0, 1.0 / np.maximum(total, 1e-12), 1.0)
    out = (1.0 - np.minimum(total, 1.0))[:, None] * slot
    for w, lane in parts:
        out = out + (w * scale)[:, None] * lane
    return out


def priority(across: np.ndarray, ahead: np.ndarray, sets: list[LaneSet]) -> list[int]:
    """Front to back (by `ahead`); within a row, the robots nearest their first lane
    first, then left to right (by `across`)."""
    first = sets[0].offsets if sets else np.zeros(len(across))
    lateral = np.abs(across - first)
    return [int(k) for k in np.lexsort((-across, lateral.round(3), -ahead.round(3)))]


def _groups(u: np.ndarray, sets: list[LaneSet], ids) -> list[list[str]]:
    for lane_set in sets:
        split = lane_set.adaptation.reconfiguration
        w = lane_set.window
        if split is not None and np.any((u > w.begin) & (u < w.end)):
            return [list(g.robots) for g in split.subgroups]
    return [list(ids)]


# ---- lane sets ----------------------------------------------------------------------------------


def _lane_sets(problem: Problem, frame, adaptations: list[Adaptation], records,
               ctx: StageContext, slots: np.ndarray, across: np.ndarray | None = None
               ) -> list[LaneSet]:
    sets: list[LaneSet] = []
    for a in adaptations:
        place = _narrow_place(a, problem, frame, records, slots)
        ramp_in = max(a.s_hold - a.s_begin, MIN_RAMP)
        ramp_out = max(a.s_end - a.s_release, MIN_RAMP)
        window = Window(place[0] - HOLD_PAD - ramp_in, place[0] - HOLD_PAD,
                        place[1] + HOLD_PAD, place[1] + HOLD_PAD + ramp_out)
        position, lateral = _lanes(a, window, problem, frame, ctx, slots, across)
        window = _fitted_window(window, position, problem, frame, slots)
        sets.append(LaneSet(a, window, position, lateral))
    return _ordered(sets)


def _ordered(sets: list[LaneSet]) -> list[LaneSet]:
    """Neighbouring windows that overlap meet halfway between the first's release and the
    second's hold: the robots go from one lane straight into the next."""
    out = list(sets)
    for k in range(1, len(out)):
        a, b = out[k - 1].window, out[k].window
        if b.begin >= a.end:
            continue
        meet = 0.5 * (a.release + b.hold)
        a2 = Window(a.begin, min(a.hold, meet), min(a.release, meet), meet)
        b2 = Window(meet, max(b.hold, meet), max(b.release, meet), b.end)
        out[k - 1] = LaneSet(out[k - 1].adaptation, a2, out[k - 1].position, out[k - 1].offsets)
        out[k] = LaneSet(out[k].adaptation, b2, out[k].position, out[k].offsets)
    return out


def _narrow_place(a: Adaptation, problem: Problem, frame, records, offsets: np.ndarray
                  ) -> tuple[float, float]:
    """The arc lengths between which some robot's nominal slot, carried along γ, lacks
    r + δ: where the robots must be in their lanes. B's regions are where the centroid
    is when some robot lacks it, so they are scanned with the formation's extent."""
    team = problem.team
    regions = [records.region(rid) for rid in a.regions if rid in {r.id for r in records.regions}]
    if not regions:
        return a.s_hold, a.s_release
    lo = min(r.arc_range[0] for r in regions) + offsets[:, 0].min() - 1.0
    hi = max(r.arc_range[1] for r in regions) + offsets[:, 0].max() + 1.0
    u = np.arange(lo, hi + SCAN, SCAN)
    points = frame.beside(u[:, None], offsets[None, :, 1])       # (U, N, 2)
    clearance, _ = frame.world.clearance(points.reshape(-1, 2), team.clearance + 0.1)
    blocked = (clearance.reshape(points.shape[:2]) < team.clearance).any(axis=1)
    if not blocked.any():
        return (min(r.arc_range[0] for r in regions), max(r.arc_range[1] for r in regions))
    hit = np.flatnonzero(blocked)
    return float(u[hit[0]]), float(u[hit[-1]])


def _fitted_window(window: Window, position: Lanes, problem: Problem, frame,
                   offsets: np.ndarray) -> Window:
    """The window with its transitions moved back (into the lanes) and on (out of them)
    along γ until every robot's ramp between its slot and its lane keeps r + δ where
    both ends of the ramp do."""
    team = problem.team
    n = len(offsets)
    back, on = 0.0, 0.0
    for _ in range(RAMP_TRIES):
        trial = Window(window.begin - back, window.hold - back, window.release + on,
                       window.end + on)
        bad_in, bad_out = _ramp_clashes(trial, position, frame, offsets, n, team.clearance)
        if not bad_in and not bad_out:
            return trial
        back += RAMP_STEP if bad_in else 0.0
        on += RAMP_STEP if bad_out else 0.0
    return window


def _ramp_clashes(w: Window, position: Lanes, frame, offsets: np.ndarray, n: int,
                  clearance: float) -> tuple[bool, bool]:
    out = []
    for a, b in ((w.begin, w.hold), (w.release, w.end)):
        u = np.linspace(a, b, max(int((b - a) / SCAN), 1) + 1)
        weight = w.weight(u)[:, None]
        lanes = [position(i, u) for i in range(n)]
        slots = frame.placed(u[:, None] - offsets[None, :, 0], offsets)   # (U, N, 2)
        pts = (1 - weight)[..., None] * slots + weight[..., None] * np.stack(lanes, axis=1)
        value, _ = frame.world.clearance(pts.reshape(-1, 2), clearance + 0.1)
        lanes_ok, _ = frame.world.clearance(np.stack(lanes, 1).reshape(-1, 2), clearance + 0.1)
        # only the blend's own fault counts: a lane that is blocked anyway is not the
        # ramp's to fix
        fault = (value < clearance - 1e-6) & (lanes_ok >= clearance)
        out.append(bool(fault.any()))
    return out[0], out[1]


# ---- the lanes of one adaptation ------------------------------------------------------------


def _lanes(a: Adaptation, window: Window, problem: Problem, frame, ctx: StageContext,
           slots: np.ndarray, across: np.ndarray | None = None) -> tuple[Lanes, np.ndarray]:
    team = problem.team
    offsets = team.formation.array
    if a.reconfiguration is not None and a.reconfiguration.split != "sequential":
        routed = _route_lanes(a, window, problem, frame, ctx, slots)
        if routed is not None:
            return routed
    deformation = a.deformation if a.reconfiguration is None else \
        Deformation(mode="line", axis="lateral", target_width=2 * team.robot_radius)
    lateral = lane_offsets(offsets, deformation, team)
    if across is not None:
        lateral = ranked(lateral, across)
    bias = _fitted_bias(frame, window, lateral, deformation.lateral_bias, team.clearance)

    def position(i: int, u: np.ndarray) -> np.ndarray:
        return frame.beside(u, lateral[i] + bias(u))

    return position, lateral


def ranked(lateral: np.ndarray, across: np.ndarray) -> np.ndarray:
    """The same lanes given out in the order the robots stand across γ (unchanged where
    they already are: ties go by the lane each had)."""
    order = np.lexsort((lateral, across.round(3)))
    out = np.empty_like(lateral)
    out[order] = np.sort(lateral)
    return out


def lane_offsets(offsets: np.ndarray, d: Deformation, team) -> np.ndarray:
    """Each robot's lateral offset in the held shape of a deformation (bias aside)."""
    if d.mode == "line":
        return np.zeros(len(offsets))
    if d.mode == "columns":
        return column_offsets(offsets, d.columns, team.separation)[:, 1]
    shape = deformed(offsets, attrs.evolve(d, lateral_bias=0.0), team.robot_radius,
                     team.separation)
    return np.zeros(len(offsets)) if shape is None else shape[:, 1]


def _fitted_bias(frame, window: Window, lateral: np.ndarray, preferred: float,
                 clearance: float) -> Callable[[np.ndarray], np.ndarray]:
    """The sideways shift of the lanes at each place that keeps them all r + δ (and a
    little) from what bounds them across γ, as near `preferred` as the room allows."""
    u = np.arange(window.begin - 1.0, window.end + 1.0 + SCAN, SCAN)
    left, right = frame.world.ray_pairs(frame.point(u), frame.normal(u), LANE_ROOM)
    need = clearance + LANE_MARGIN
    lo = need - right - lateral.min()
    hi = left - need - lateral.max()
    bias = np.where(lo <= hi, np.clip(preferred, lo, hi), 0.5 * (lo + hi))
    width = max(int(round(LANE_SMOOTHING / SCAN)), 1) | 1
    smooth = _smoothed(bias, width)
    outer = np.array([lateral.min(), lateral.max()])
    for _ in range(BIAS_ROUNDS):  # what the rays across γ miss: corners met at a slant
        points = frame.beside(u[:, None], outer[None] + smooth[:, None])    # (U, 2, 2)
        value, _ = frame.world.clearance(points.reshape(-1, 2), need + 0.1)
        short = np.maximum(need - value.reshape(-1, 2), 0.0)
        if not short.any():
            break
        push = _dilated(short[:, 0] - short[:, 1], width)
        smooth = _smoothed(smooth + push, width) + push * 0.5

    def at(v: np.ndarray) -> np.ndarray:
        return np.interp(v, u, smooth)

    return at


def _smoothed(values: np.ndarray, width: int) -> np.ndarray:
    return np.convolve(np.pad(values, width // 2, mode="edge"), np.ones(width) / width, "valid")


def _dilated(push: np.ndarray, width: int) -> np.ndarray:
    """Each push spread over `width` samples either way, keeping its largest size and its
    sign, so that smoothing afterwards does not undo it."""
    from numpy.lib.stride_tricks import sliding_window_view

    padded = np.pad(push, width // 2, mode="constant")
    windows = sliding_window_view(padded, width)
    k = np.argmax(np.abs(windows), axis=1)
    return windows[np.arange(len(windows)), k]


def _route_lanes(a: Adaptation, window: Window, problem: Problem, frame, ctx: StageContext,
                 offsets: np.ndarray) -> tuple[Lanes, np.ndarray] | None:
    """Each subgroup along its channel route from the window's begin to its end; None
    when a route cannot be planned (the team then passes in a file along γ)."""
    team = problem.team
    groups = a.reconfiguration.subgroups
    routes: dict[int, tuple[SmoothCurve, float]] = {}
    lateral = np.zeros(len(offsets))
    section = 0.5 * (window.hold + window.release)
    for group in groups:
        members = [team.robot_ids.index(r) for r in group.robots]
        centre = offsets[members].mean(axis=0)
        try:
            route = channel_route(frame, problem, ctx, group, groups, window.begin, window.end,
                                  section, centre[1])
        except NoPathFound:
            return None
        curve = SmoothCurve(route)
        local = offsets[members] - centre
        lateral[members] = subgroup_lane_offsets(local, group, team)
        for m in members:
            routes[m] = (curve, route.length)
    span = max(window.end - window.begin, 1e-9)

    def position(i: int, u: np.ndarray) -> np.ndarray:
        curve, length = routes[i]
        v = np.clip((u - window.begin) / span, 0.0, 1.0) * length
        return curve.beside(v, lateral[i])

    return position, lateral


def subgroup_lane_offsets(local: np.ndarray, group: Subgroup, team) -> np.ndarray:
    if group.deformation is None:
        return local[:, 1]
    return lane_offsets(local, group.deformation, team)


def channel_route(frame, problem: Problem, ctx: StageContext, group: Subgroup, groups,
                  s_from: float, s_to: float, section_s: float, lateral: float,
                  start: np.ndarray | None = None) -> CentroidPath:
    """A subgroup's route from beside γ at s_from to beside it at s_to through its own
    channel: the other channels are closed by thin gates across the cross-section at
    section_s."""
    team = problem.team
    begin = frame.beside(np.array(s_from), np.array(lateral)) if start is None else start
    goal = frame.beside(np.array(s_to), np.array(lateral))
    gates = [_gate(frame, section_s, other) for other in groups if other.id != group.id]
    query = PathQuery(start=tuple(begin), goal=tuple(goal), clearance=team.clearance,
                      workspace=problem.workspace, obstacles=problem.obstacles + tuple(gates),
                      purpose=f"subgroup {group.id}")
    try:  # room beyond r + δ where the channel has it, so the stations' chords clear corners
        route = ctx.plan_path(attrs.evolve(query, clearance=team.clearance + ROUTE_MARGIN))
    except NoPathFound:
        route = ctx.plan_path(query)
    if route.length > DETOUR_FACTOR * (s_to - s_from) + DETOUR_SLACK:
        # the channel is a way round through other rooms (a door further along a wall of a
        # map, seen in the cross-section), not a passage beside γ
        raise NoPathFound(f"subgroup {group.id}'s channel route is {route.length:.1f} m "
                          f"for {s_to - s_from:.1f} m along γ")
    return route


def _gate(frame, s: float, lane: Subgroup) -> Obstacle:
    centre = frame.beside(np.array(s), np.array(lane.channel_offset))
    return Obstacle.from_rectangle(f"gate-{lane.id}", centre,
                                   (GATE_THICKNESS, lane.channel_width + 0.2),
                                   float(frame.heading(np.array(s))))
