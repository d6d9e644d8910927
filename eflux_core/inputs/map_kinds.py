"""Seeded maps of named kinds for the failure benchmark (`bench_failures.py --unseen`).

Each kind draws its dimensions from a generator seeded with (kind, seed), so a seed not
run before gives a map no one has tuned on: funnel, neck, chicane, L-turn, U-turn,
bypasses round a block, comb, field, dense field, maze (serpentine) and narrow line
(single file only). Teams of 4 to 16. Every map is written as scenario text and read by
the scenario loader, so it is checked like any scenario file.

`way_exists` is the independent judge of a failure's outcome: the free space (the room
less the obstacles and the failed robots' discs) eroded by r + δ, and whether each
survivor stands in (or within reach of) a part of it that comes to the goal area. It uses
shapely only, none of the planner's code.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
from attrs import frozen

from eflux_core.inputs import stress
from eflux_core.model.problem import Problem

Polygon = tuple[tuple[float, float], ...]
Layout = tuple[tuple[float, float], tuple[float, float], tuple[float, float], list[Polygon]]

#: (count, formation, size): the teams drawn from
TEAMS = ((4, "square", 1.5), (4, "diamond", 1.5), (5, "wedge", 1.5), (6, "square", 1.5),
         (6, "hexagon", 1.5), (8, "square", 1.5), (8, "circle", 1.6), (12, "square", 1.5),
         (16, "grid", 1.5))
#: teams drawn for a map before its scenario is kept as it is (a team that does not fit
#: its start or goal, as a 3 m hexagon in an L-turn's 3 m leg, is drawn again)
TEAM_DRAWS = 8
#: how often each team is drawn: small teams more often (they are most of a benchmark's runs)
TEAM_WEIGHTS = (3, 2, 1, 2, 1, 2, 1, 1, 1)


@frozen
class KindMap:
    """One map of a kind: its scenario text and the team on it."""

    kind: str
    seed: int
    text: str
    count: int

    @property
    def name(self) -> str:
        return f"{self.kind}-{self.seed}"


def _box(x0: float, y0: float, x1: float, y1: float) -> Polygon:
    return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))


def funnel(rng: np.random.Generator) -> Layout:
    """Two walls converging to a throat of 0.8-1.2 m, a short neck, then open again."""
    height, throat = rng.uniform(7.0, 9.0), rng.uniform(0.8, 1.2)
    a, taper, neck = rng.uniform(6.0, 7.5), rng.uniform(3.0, 5.0), rng.uniform(0.4, 1.5)
    b, c, mid = a + taper, a + taper + neck, height / 2 + rng.uniform(-0.5, 0.5)
    width = c + rng.uniform(6.0, 8.0)
    top = ((a, height), (a, height - 0.3), (b, mid + throat / 2), (c, mid + throat / 2),
           (c, height))
    bottom = ((a, 0.0), (c, 0.0), (c, mid - throat / 2), (b, mid - throat / 2), (a, 0.3))
    return (width, height), (3.0, height / 2), (width - 3.0, height / 2), [top, bottom]


def neck(rng: np.random.Generator) -> Layout:
    """A wall across the room with one opening of 0.8-1.6 m."""
    width, height = rng.uniform(18.0, 22.0), rng.uniform(7.0, 9.0)
    x, t, w = width / 2 + rng.uniform(-1.5, 1.5), rng.uniform(0.3, 1.2), rng.uniform(0.8, 1.6)
    y = rng.uniform(1.5, height - 1.5 - w)
    walls = [_box(x, 0.0, x + t, y), _box(x, y + w, x + t, height)]
    return (width, height), (3.0, height / 2), (width - 3.0, height / 2), walls


def chicane(rng: np.random.Generator) -> Layout:
    """Two walls from opposite sides, 2.5-4 m apart, gaps of 1.2-2.0 m: an S."""
    width, height = rng.uniform(20.0, 24.0), rng.uniform(7.0, 9.0)
    x1, s = width / 2 - rng.uniform(1.5, 2.5), rng.uniform(2.5, 4.0)
    g1, g2, t = rng.uniform(1.2, 2.0), rng.uniform(1.2, 2.0), 0.4
    walls = [_box(x1, 0.0, x1 + t, height - g1), _box(x1 + s, g2, x1 + s + t, height)]
    return (width, height), (3.0, height / 2), (width - 3.0, height / 2), walls


def l_turn(rng: np.random.Generator) -> Layout:
    """A corridor 3.0-3.8 m wide along the floor, turning up the right side."""
    width, height, c = rng.uniform(14.0, 18.0), rng.uniform(12.0, 16.0), rng.uniform(3.0, 3.8)
    block = _box(0.0, c, width - c, height)
    return (width, height), (3.0, c / 2), (width - c / 2, height - 3.0), [block]


def u_turn(rng: np.random.Generator) -> Layout:
    """A wall from the left along the middle; the way turns round its end (2-3 m free)."""
    width, height, end = rng.uniform(16.0, 22.0), rng.uniform(11.0, 13.0), rng.uniform(2.0, 3.0)
    wall = _box(0.0, height / 2 - 0.2, width - end, height / 2 + 0.2)
    return (width, height), (3.0, height / 4), (3.0, 3 * height / 4), [wall]


def bypasses(rng: np.random.Generator) -> Layout:
    """A block in a corridor with a bypass of 0.8-1.6 m on each side."""
    width, length = rng.uniform(20.0, 24.0), rng.uniform(3.0, 5.0)
    b1, b2, core = rng.uniform(0.8, 1.6), rng.uniform(0.8, 1.6), rng.uniform(1.5, 3.0)
    height = max(b1 + b2 + core, 6.0)
    core = height - b1 - b2
    x = width / 2 - length / 2
    return ((width, height), (3.0, height / 2), (width - 3.0, height / 2),
            [_box(x, b1, x + length, b1 + core)])


def comb(rng: np.random.Generator) -> Layout:
    """Walls from alternate sides (openings of 1.2-2.0 m), bays of 4 m between them."""
    opening, walls, bay, height = rng.uniform(1.2, 2.0), int(rng.integers(3, 5)), 4.0, 10.0
    length = walls * (bay + 0.4) + bay
    blocks = []
    for k in range(walls):
        x = bay + k * (bay + 0.4)
        y0, y1 = (0.0, height - opening) if k % 2 == 0 else (opening, height)
        blocks.append(_box(x, y0, x + 0.4, y1))
    return (length, height), (bay / 2, height / 2), (length - bay / 2, height / 2), blocks


def _field(gap: tuple[float, float], count: tuple[int, int]) -> Callable:
    def make(rng: np.random.Generator) -> Layout:
        level = stress.level(round(float(rng.uniform(*gap)), 2), int(rng.integers(*count)))
        f = stress.generate(level, int(rng.integers(1 << 30)))
        return stress.ROOM, f.start, f.goal, list(f.polygons)

    make.__doc__ = f"A seeded field of convex obstacles at least {gap[0]}-{gap[1]} m apart."
    return make


def maze(rng: np.random.Generator) -> Layout:
    """A serpentine: 2 or 3 walls with openings of 1.6-2.4 m at alternate ends."""
    opening, walls, corridor = rng.uniform(1.6, 2.4), int(rng.integers(2, 4)), 4.0
    width = rng.uniform(18.0, 24.0)
    height = walls * (corridor + 0.4) + corridor
    blocks = []
    for k in range(walls):
        y = corridor + k * (corridor + 0.4)
        x0, x1 = (0.0, width - opening) if k % 2 == 0 else (opening, width)
        blocks.append(_box(x0, y, x1, y + 0.4))
    goal_x = width - 3.0 if walls % 2 == 1 else 3.0
    return (width, height), (3.0, corridor / 2), (goal_x, height - corridor / 2), blocks


def narrow_line(rng: np.random.Generator) -> Layout:
    """A corridor of 0.6-0.75 m, 3-6 m long: only single file passes."""
    width, height = rng.uniform(18.0, 22.0), rng.uniform(7.0, 9.0)
    w, length = rng.uniform(0.6, 0.75), rng.uniform(3.0, 6.0)
    x, y = width / 2 - length / 2, height / 2 + rng.uniform(-1.0, 1.0)
    walls = [_box(x, 0.0, x + length, y - w / 2), _box(x, y + w / 2, x + length, height)]
    return (width, height), (3.0, height / 2), (width - 3.0, height / 2), walls


KINDS: dict[str, Callable[[np.random.Generator], Layout]] = {
    "funnel": funnel, "neck": neck, "chicane": chicane, "l-turn": l_turn, "u-turn": u_turn,
    "bypasses": bypasses, "comb": comb, "field": _field((1.0, 1.4), (16, 24)),
    "dense-field": _field((0.6, 0.8), (30, 40)), "maze": maze, "narrow-line": narrow_line,
}


def generate(kind: str, seed: int, count: int | None = None) -> KindMap:
    """The map of `kind` for `seed`, with a team drawn from TEAMS (or of `count` robots)."""
    rng = np.random.default_rng([sorted(KINDS).index(kind), seed])
    room, start, goal, polygons = KINDS[kind](rng)
    weights = np.asarray(TEAM_WEIGHTS, dtype=float)
    if count is not None:
        weights = weights * np.array([n == count for n, _, _ in TEAMS])
    blocks = [f'[[obstacles]]\nid = "o{k + 1}"\npolygon = [{", ".join(f"[{x!r}, {y!r}]" for x, y in p)}]\n'
              for k, p in enumerate(polygons)]
    for _ in range(TEAM_DRAWS):  # a team whose nominal formation fits at the start and goal
        n, formation, size = TEAMS[int(rng.choice(len(TEAMS), p=weights / weights.sum()))]
        text = (f'name = "{kind}-{seed}"\ndescription = "A seeded {kind} (map_kinds, seed {seed})."\n\n'
                f"[workspace]\nsize = [{room[0]!r}, {room[1]!r}]\n\n" + "\n".join(blocks)
                + f'\n[team]\nrobot_radius = 0.15\nsafety_margin = 0.1\nformation = "{formation}"\n'
                  f"size = {size}\ncount = {n}\n\n[task]\nstart = [{start[0]!r}, {start[1]!r}]\n"
                  f"goal = [{goal[0]!r}, {goal[1]!r}]\n")
        kind_map = KindMap(kind, seed, text, n)
        if _loads(kind_map):
            break
    return kind_map


def _loads(kind_map: KindMap) -> bool:
    from eflux_core.kernel.errors import ScenarioError

    try:
        problem(kind_map)
    except ScenarioError:
        return False
    return True


def problem(kind_map: KindMap) -> Problem:
    """The map's scenario, loaded (and so checked) like a scenario file."""
    from eflux_core.inputs import scenario

    return scenario.loads(kind_map.text, source_name=kind_map.name)


# ---- the independent judge ------------------------------------------------------------------


def way_exists(problem: Problem, failed: Sequence[tuple[float, float]],
               survivors: Mapping[str, tuple[float, float]], *, reach: float = 0.3) -> dict[str, bool]:
    """Whether each survivor has a way of width 2(r+δ) to the goal area with the failed
    robots standing at `failed`: shapely only. A survivor may stand inside the eroded
    free space's margin (it braked near a wall); it counts as in the part within `reach`
    metres of it. The goal area is the disc of the goal formation's reach round the goal."""
    import shapely
    from shapely import Point

    r = problem.team.robot_radius
    margin = r + problem.team.safety_margin
    room = shapely.Polygon(problem.workspace.boundary)
    blocked = [shapely.Polygon(o.vertices, o.holes) for o in problem.obstacles]
    blocked += [Point(p).buffer(r, 32) for p in failed]
    free = room.difference(shapely.union_all(blocked)).buffer(-margin, 16)
    parts = list(getattr(free, "geoms", [free]))
    goal_area = Point(problem.task.goal).buffer(goal_reach(problem))
    good = [p for p in parts if not p.is_empty and p.intersects(goal_area)]
    out = {}
    for robot, (x, y) in survivors.items():
        here = Point(x, y)
        out[robot] = any(p.distance(here) <= reach for p in good)
    return out


def goal_reach(problem: Problem) -> float:
    """The goal area's radius: the goal formation's reach round the goal, at least r + δ."""
    team = problem.team
    return max(float(np.max(np.linalg.norm(team.formation.array, axis=1))), team.clearance)


def robots_to_fail(robots: Sequence[str]) -> tuple[str, ...]:
    """The first, a middle and the last robot."""
    return tuple(dict.fromkeys((robots[0], robots[len(robots) // 2], robots[-1])))


def moments(duration: float, fractions: Sequence[float] = (0.25, 0.55, 0.85)) -> tuple[float, ...]:
    return tuple(round(f * duration, 3) for f in fractions)


