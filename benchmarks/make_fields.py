"""Writes the obstacle-field scenarios (sparse and dense) into scenarios/.

The fields are random but fixed: a seed per map, obstacles rejected until every pair of
obstacles leaves at least `gap` metres free between them (so a line formation can always
pass) and the start and goal areas stay open. Run it again only to change the maps:

    python benchmarks/make_fields.py
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent.parent / "scenarios"
TEAMS = {"triangle": 'formation = "triangle"\nsize = 1.5\n',
         "square": 'formation = "square"\nsize = 1.5\n'}


def field(seed: int | None, count: int, size: tuple[float, float], gap: float,
          start: tuple[float, float], goal: tuple[float, float], *, rng=None,
          keep_clear: float = 2.0) -> list[str]:
    """[[obstacles]] blocks: circles and rectangles at least `gap` apart (by their
    circumcircles) and `keep_clear` metres beyond their reach from the start and goal;
    drawn from `rng`, or from a generator seeded with `seed`."""
    rng = np.random.default_rng(seed) if rng is None else rng
    placed: list[tuple[np.ndarray, float]] = []
    blocks: list[str] = []
    tries = 0
    while len(placed) < count and tries < 20000:
        tries += 1
        center = rng.uniform([3.5, 0.6], [size[0] - 3.5, size[1] - 0.6])
        if rng.random() < 0.5:
            radius = float(rng.uniform(0.35, 0.8))
            shape = f"circle = {{ center = [{center[0]:.3f}, {center[1]:.3f}], radius = {radius:.3f} }}"
            reach = radius
        else:
            w, h = rng.uniform(0.5, 1.6, 2)
            angle = float(rng.uniform(0, math.pi))
            shape = (f"rectangle = {{ center = [{center[0]:.3f}, {center[1]:.3f}], "
                     f"size = [{w:.3f}, {h:.3f}], angle = {angle:.3f} }}")
            reach = 0.5 * math.hypot(w, h)
        if min(math.dist(center, start), math.dist(center, goal)) < reach + keep_clear:
            continue
        if any(np.linalg.norm(center - c) < reach + r + gap for c, r in placed):
            continue
        placed.append((center, reach))
        blocks.append(f'[[obstacles]]\nid = "o{len(placed)}"\n{shape}\n')
    return blocks


def write(name: str, description: str, size, blocks, shape: str, start, goal) -> None:
    text = (f'name = "{name}"\ndescription = "{description}"\n\n[workspace]\n'
            f"size = [{size[0]}, {size[1]}]\n\n" + "\n".join(blocks) +
            f"\n[team]\nrobot_radius = 0.15\nsafety_margin = 0.1\n{TEAMS[shape]}\n"
            f"[task]\nstart = [{start[0]}, {start[1]}]\ngoal = [{goal[0]}, {goal[1]}]\n")
    (OUT / f"{name}.toml").write_text(text, encoding="utf-8")


def main() -> None:
    size, start, goal = (30.0, 10.0), (2.0, 5.0), (28.0, 5.0)
    sparse = field(seed=7, count=12, size=size, gap=1.6, start=start, goal=goal)
    for shape in TEAMS:
        write(f"sparse-field-{shape}", "The paper's sparse obstacle field: 12 convex obstacles in a "
              "30 x 10 m room, at least 1.6 m apart; repeated local bottlenecks.", size, sparse,
              shape, start, goal)
    size, start, goal = (30.0, 12.0), (2.0, 6.0), (28.0, 6.0)
    for k, seed in enumerate((11, 23, 37, 51), start=1):
        dense = field(seed=seed, count=30, size=size, gap=0.9, start=start, goal=goal)
        for shape in TEAMS:
            write(f"dense-field-{k}-{shape}", f"The paper's dense obstacle field, map {k} of 4: "
                  f"{len(dense)} convex obstacles in a 30 x 12 m room, at least 0.9 m apart.",
                  size, dense, shape, start, goal)


if __name__ == "__main__":
    main()
