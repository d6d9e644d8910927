"""Seeded maps sized to a large team (128 to 256 robots on a grid 2(r+δ) apart) for
`bench_planning.py --large`: a hall split by a wall with two 1.5 m doors, a field of
convex obstacles at least 1.2 m apart (`make_fields.field`) and MRPB's shopping mall
scaled to hold the grid. Each is scenario text, read by the scenario loader like any
file."""

from __future__ import annotations

import math
from pathlib import Path

from make_fields import field

SEPARATION = 0.5   # m, 2(r + δ) of the team below
DOOR = 1.5         # m, the hall's doors
TEAM = 'robot_radius = 0.15\nsafety_margin = 0.1\nformation = "grid"\n'


def grid_size(count: int) -> float:
    """The edge of the square grid that holds `count` robots SEPARATION apart."""
    return (math.ceil(math.sqrt(count)) - 1) * SEPARATION


def _room(count: int) -> tuple[float, float, float]:
    """(length, height, grid edge) of a room that holds the grid at both ends."""
    size = grid_size(count)
    return 2 * (size + 6.0), max(16.0, size + 8.0), size


def _text(name: str, length: float, height: float, blocks: list[str], count: int,
          size: float, shift: tuple[float, float] = (0.0, 0.0)) -> str:
    return (f'name = "{name}"\n[workspace]\nsize = [{length:.2f}, {height:.2f}]\n'
            + "".join(blocks)
            + f"[team]\n{TEAM}size = {size}\ncount = {count}\n"
            f"[task]\nstart = [{size / 2 + 3.0:.2f}, {height / 2 + shift[0]:.2f}]\n"
            f"goal = [{length - size / 2 - 3.0:.2f}, {height / 2 + shift[1]:.2f}]\n")


def hall(count: int, seed: int = 0) -> str:
    """A wall across the room's middle, 0.4 m thick, with two DOOR-wide doors 2 m either
    side of the centre line. A seed above 0 draws the wall's thickness (0.3-0.6 m), each
    door's distance from the centre line (1.6-3 m) and the start's and goal's heights
    (up to 2 m off it, so γ crosses the wall at a slant)."""
    import numpy as np

    length, height, size = _room(count)
    x, middle = length / 2, height / 2
    thickness, below, above, shift = 0.4, 2.0, 2.0, (0.0, 0.0)
    if seed:
        rng = np.random.default_rng([count, seed])
        thickness = float(rng.uniform(0.3, 0.6))
        below, above = (float(d) for d in rng.uniform(1.6, 3.0, 2))
        room = max(0.0, (height - size) / 2 - 3.0)
        shift = tuple(float(d) for d in rng.uniform(-min(2.0, room), min(2.0, room), 2))
    low, high = middle - below - DOOR / 2, middle + above + DOOR / 2
    spans = [(0.0, low), (low + DOOR, high - DOOR), (high, height)]
    blocks = [f'[[obstacles]]\nid = "wall{k + 1}"\nrectangle = {{ center = [{x:.2f}, '
              f'{(a + b) / 2:.3f}], size = [{thickness:.3f}, {b - a:.3f}] }}\n'
              for k, (a, b) in enumerate(spans)]
    name = f"hall-{count}" + (f"-seed{seed}" if seed else "")
    return _text(name, length, height, blocks, count, size, shift)


def obstacle_field(count: int, seed: int = 1, obstacles: int = 24, gap: float = 1.2) -> str:
    """Convex obstacles between the start and goal areas, at least `gap` apart."""
    length, height, size = _room(count)
    start, goal = (size / 2 + 3.0, height / 2), (length - size / 2 - 3.0, height / 2)
    blocks = field(seed, obstacles, (length, height), gap, start, goal,
                   keep_clear=size * math.sqrt(0.5) + 0.5)
    return _text(f"field-{count}-seed{seed}", length, height, blocks, count, size)


#: MRPB's shopping mall, the widest of its three maps, scaled (its resolution multiplied)
#: until a large team's grid fits in its halls: 3 x for 128 robots, 4 x for 256
MRPB_MAP = Path(__file__).resolve().parents[1] / "scenarios" / "maps" / "mrpb" / "shopping_mall.yaml"
MRPB_RESOLUTION = 0.1      # m per cell of the map as published
MRPB_TASK = ((-16.793, 16.852), (15.114, -4.237))  # MRPB's Test 1, as in mrpb-mall-square
MRPB_HALL = 1.3            # m (as published) of clearance its halls keep in places


def mrpb(count: int) -> str:
    """`count` robots as a grid on MRPB's shopping mall, scaled to hold it, on MRPB's own
    Test 1 (scaled too), start and goal each moved to the nearest place where the grid
    keeps a metre beyond r+δ from every wall."""
    from shapely.geometry import Point, Polygon
    from shapely.ops import nearest_points, unary_union

    from eflux_core.inputs import scenario

    size = grid_size(count)
    reach = size * math.sqrt(0.5) + SEPARATION / 2 + 1.0
    scale = max(1, math.ceil(reach / MRPB_HALL))
    text = f'name = "mrpb-mall-{count}"\n[workspace]\nmap = "{_scaled_map(scale)}"\n'
    problem = scenario.loads(text + _team(count, size, (0.0, 0.0), (1.0, 1.0)))
    blocked = unary_union([Polygon(o.vertices, o.holes) for o in problem.obstacles])
    room = Polygon(problem.workspace.boundary).buffer(-reach).difference(blocked.buffer(reach))
    ends = [nearest_points(room, Point(scale * x, scale * y))[0].coords[0]
            for x, y in MRPB_TASK]
    return text + _team(count, size, *ends)


def _scaled_map(scale: int) -> Path:
    """A ROS map file of the mall at `scale` times its size (the same image, the
    resolution and origin multiplied), written once to the temporary folder."""
    import tempfile

    folder = Path(tempfile.gettempdir()) / "eflux-large-team-maps"
    folder.mkdir(exist_ok=True)
    path = folder / f"shopping_mall-x{scale}.yaml"
    if not path.exists():
        origin = -19.0 * scale
        path.write_text(f"image: {MRPB_MAP.with_suffix('.pgm')}\n"
                        f"resolution: {MRPB_RESOLUTION * scale:g}\n"
                        f"origin: [{origin:g}, {origin:g}, 0.0]\nnegate: 0\n"
                        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    return path


def _team(count: int, size: float, start, goal) -> str:
    return (f"[team]\n{TEAM}size = {size}\ncount = {count}\n[task]\n"
            f"start = [{start[0]:.3f}, {start[1]:.3f}]\ngoal = [{goal[0]:.3f}, {goal[1]:.3f}]\n")


MAPS = {"hall": hall, "field": obstacle_field, "mrpb": mrpb}
