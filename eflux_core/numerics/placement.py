"""Where the team's formation fits, and who can get there.

`goal_placement`: the nearest admissible placement of the formation around a point.
`fitting_heading`: the nearest heading at which it fits centred on the point.

The goal X_g names where the team's centroid should end. When the nominal formation
does not fit there (a failed robot now stands in one of its slots, or a wall is too
near), the team ends at the placement nearest to X_g where every slot keeps r + δ from
obstacles and the boundary: shifted on rings around X_g (nearest first), facing the
way it arrives; failing that, turned in steps and shifted again.

`unreachable`: the robots that no motion can bring to a point: the free space of a
disk of clearance r + δ (the workspace shrunk and the obstacles grown by it) falls
apart into pieces, and a robot in another piece than the goal's cannot get there (a
failed robot that blocks a corridor cuts it in two). A goal with no such placement within `reach` has none.
"""

from __future__ import annotations

import math

import numpy as np

from eflux_core.model.problem import Point, Team
from eflux_core.numerics.geometry import World

RING_STEP = 0.1      # m between the rings of shifts tried
RING_POINTS = 0.1    # m between the shifts on a ring
TURN_STEP = math.radians(15.0)
FINE_TURN = math.radians(1.0)  # step of `fitting_heading`, which shifts nothing
MARGIN = 0.02        # m beyond r + δ a placed slot keeps, so rounding does not undo it
#: robot positions tried at most (turns x shifts x robots): a bound on the time a search
#: takes where nothing fits (a formation tens of metres wide, a goal deep in a corridor)
MAX_CHECKS = 10_000_000


def goal_placement(world: World, team: Team, goal: Point, heading: float, *,
                   reach: float | None = None, margin: float = MARGIN, centre: bool = False
                   ) -> tuple[Point, float] | None:
    """(centre, heading) of the formation nearest `goal` that fits (every robot r + δ +
    `margin` from everything, and with `centre` the centroid too: the path γ ends
    there), trying `heading` first; None when nothing within `reach` (default: twice the
    formation's size and 1 m, as far as MAX_CHECKS allows) fits."""
    offsets = team.formation.array
    if centre:
        offsets = np.vstack([offsets, np.zeros((1, 2))])
    size = float(np.ptp(offsets, axis=0).max(initial=0.0)) if len(offsets) else 0.0
    reach = 2.0 * size + 1.0 if reach is None else reach
    need = team.clearance + margin
    turns = [0.0] + [sign * k * TURN_STEP for k in range(1, int(math.pi / TURN_STEP) + 1)
                     for sign in (1, -1)]
    rings = [(0.0, np.asarray(goal, dtype=float)[None])]
    shifts = MAX_CHECKS // max(len(offsets) * len(turns), 1) - 1
    for radius in np.arange(RING_STEP, reach + 1e-9, RING_STEP):
        count = max(int(math.ceil(2 * math.pi * radius / RING_POINTS)), 1)
        shifts -= count
        if shifts < 0:
            break
        angle = np.arange(count) * 2 * math.pi / count
        rings.append((radius, np.asarray(goal, dtype=float)
                      + radius * np.column_stack([np.cos(angle), np.sin(angle)])))
    for turn in turns:
        h = heading + turn
        c, s = math.cos(h), math.sin(h)
        placed = offsets @ np.array([[c, s], [-s, c]])                # (N, 2)
        for _, centres in rings:
            points = centres[:, None, :] + placed[None]               # (C, N, 2)
            value, _ = world.clearance(points.reshape(-1, 2), need + 0.1)
            fits = (value.reshape(points.shape[:2]) >= need).all(axis=1)
            if fits.any():
                k = int(np.flatnonzero(fits)[0])
                return (float(centres[k, 0]), float(centres[k, 1])), float(h)
    return None


def fitting_heading(world: World, team: Team, goal: Point, heading: float, *,
                    margin: float = MARGIN) -> float | None:
    """The heading nearest `heading` at which the formation centred at `goal` fits
    (every slot r + δ + `margin` from everything), in steps of FINE_TURN; None: none
    does. A formation arriving a few degrees off a corridor's axis may not fit where it
    fits square to it (a hexagon across its corners, say)."""
    k = np.arange(1, int(math.pi / FINE_TURN) + 1) * FINE_TURN
    h = heading + np.concatenate([[0.0], np.column_stack([k, -k]).ravel()])
    c, s = np.cos(h), np.sin(h)
    rotation = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)  # (T, 2, 2)
    points = np.einsum("nj,tjk->tnk", team.formation.array, rotation) + np.asarray(goal, float)
    need = team.clearance + margin
    value, _ = world.clearance(points.reshape(-1, 2), need + 0.1)
    fits = (value.reshape(points.shape[:2]) >= need).all(axis=1)
    return float(h[int(np.argmax(fits))]) if fits.any() else None


def unreachable(world: World, clearance: float, positions: dict[str, Point],
                goal: Point) -> list[str]:
    """The robots (by id) whose position is not in the piece of free space the goal is in,
    for a disk keeping `clearance`; [] when the goal itself has no room. A robot that
    stopped inside the margin (closer than `clearance` to an obstacle, a failed robot
    now among them, but not touching it) is in the piece it can step out into: the
    nearest one."""
    from shapely import Point as ShapelyPoint
    from shapely.geometry import Polygon

    from eflux_core.numerics.geometry import obstacles_union

    room = Polygon(world.boundary).buffer(-clearance * (1 - 1e-6))
    if world.obstacles:
        room = room.difference(obstacles_union(world.obstacles).buffer(clearance * (1 - 1e-6)))
    pieces = list(getattr(room, "geoms", [room]))
    home = next((p for p in pieces if p.buffer(1e-6).contains(ShapelyPoint(goal))), None)
    if home is None:
        return []
    stuck = []
    for robot, p in positions.items():
        point = ShapelyPoint(p)
        home_distance = point.distance(home)  # 0 in it; inside the margin, how far out
        if home_distance > 1e-6 and home_distance > min(point.distance(g) for g in pieces):
            stuck.append(robot)  # in another piece, or nearer one
    return stuck
