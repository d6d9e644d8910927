"""Synthetic office occupancy grids for the benchmarks (reproducible from a seed).

    python benchmarks/make_maps.py OUT_DIR [--size 50] [--resolution 0.05]

writes OUT_DIR/office.pgm and office.yaml (ROS map_server) and a scenario office.toml
with a 4-robot square crossing the floor from the lower-left room to the upper-right one.
The floor: outer walls, a grid of rooms about 8 m wide joined by 1.2 m doors, a desk in
most rooms, SLAM-like speckle on the walls, and an unexplored (unknown) strip outside.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

FREE, OCCUPIED, UNKNOWN = 254, 0, 205


def office_image(size_m: float = 50.0, resolution: float = 0.05, seed: int = 3,
                 room: float = 8.0, wall: float = 0.2, door: float = 1.2) -> np.ndarray:
    """A square office floor (uint8 image, row 0 at the top, map_server shades)."""
    rng = np.random.default_rng(seed)
    n = int(round(size_m / resolution))
    img = np.full((n, n), FREE, dtype=np.uint8)
    cells = lambda m: int(round(m / resolution))  # noqa: E731

    def block(x0, y0, x1, y1, value=OCCUPIED):
        c0, c1 = max(cells(x0), 0), min(cells(x1), n)
        r0, r1 = max(cells(y0), 0), min(cells(y1), n)
        img[n - r1:n - r0, c0:c1] = value

    margin = 1.0
    block(0, 0, size_m, margin, UNKNOWN), block(0, size_m - margin, size_m, size_m, UNKNOWN)
    block(0, 0, margin, size_m, UNKNOWN), block(size_m - margin, 0, size_m, size_m, UNKNOWN)
    lo, hi = margin, size_m - margin
    block(lo, lo, hi, lo + wall), block(lo, hi - wall, hi, hi)
    block(lo, lo, lo + wall, hi), block(hi - wall, lo, hi, hi)
    count = max(int((hi - lo) // room), 1)
    span = (hi - lo) / count
    for k in range(1, count):
        x = lo + k * span
        block(x - wall / 2, lo, x + wall / 2, hi)        # vertical walls
        block(lo, x - wall / 2, hi, x + wall / 2)        # horizontal walls
    for i in range(count):
        for j in range(count):
            x0, y0 = lo + i * span, lo + j * span
            if i + 1 < count:  # a door in the wall to the east
                y = y0 + rng.uniform(1.0, span - 1.0 - door)
                block(x0 + span - wall, y, x0 + span + wall, y + door, FREE)
            if j + 1 < count:  # and to the north
                x = x0 + rng.uniform(1.0, span - 1.0 - door)
                block(x, y0 + span - wall, x + door, y0 + span + wall, FREE)
            if rng.random() < 0.7:  # a desk against a wall
                w, d = rng.uniform(1.0, 2.0), rng.uniform(0.6, 0.9)
                block(x0 + 0.5, y0 + span - 0.5 - d, x0 + 0.5 + w, y0 + span - 0.5)
    walls = img == OCCUPIED
    speckle = rng.random(img.shape) < 0.02
    near = np.zeros_like(walls)
    near[1:-1, 1:-1] = walls[:-2, 1:-1] | walls[2:, 1:-1] | walls[1:-1, :-2] | walls[1:-1, 2:]
    img[speckle & near & ~walls] = OCCUPIED
    return img


def write_office(out: Path, size_m: float = 50.0, resolution: float = 0.05, seed: int = 3) -> Path:
    """office.pgm, office.yaml and office.toml in `out`; the scenario's path."""
    from PIL import Image

    out.mkdir(parents=True, exist_ok=True)
    Image.fromarray(office_image(size_m, resolution, seed)).save(out / "office.pgm")
    (out / "office.yaml").write_text(
        f"image: office.pgm\nresolution: {resolution}\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n", encoding="utf-8")
    room = (size_m - 2.0) / max(int((size_m - 2.0) // 8.0), 1)
    start, goal = 1.0 + room / 2, size_m - 1.0 - room / 2
    (out / "office.toml").write_text(
        f'name = "office-{size_m:g}m"\n[workspace]\nmap = "office.yaml"\n[team]\n'
        'robot_radius = 0.15\nsafety_margin = 0.1\nformation = "square"\nsize = 0.8\n'
        f"[task]\nstart = [{start:.2f}, {start - 1.0:.2f}]\ngoal = [{goal:.2f}, {goal - 1.0:.2f}]\n",
        encoding="utf-8")
    return out / "office.toml"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--size", type=float, default=50.0, help="side of the floor, m")
    parser.add_argument("--resolution", type=float, default=0.05, help="m per cell")
    args = parser.parse_args()
    print(write_office(args.out, args.size, args.resolution))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
