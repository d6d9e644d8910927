"""Large teams on maps no suite was tuned on: seeded fields, serpentine mazes and combs.

    python benchmarks/bench_large_teams.py [--kinds field,tight,maze,comb] [--seeds 1,2]
                                           [--robots 12,16,24,32] [--timeout 900] [-j 2]

Each case is written as a scenario file and run as a user would, `eflux run FILE` in a
process of its own: plan, then execute in the simulator. A case succeeds when the run
exits 0 (an admissible plan, executed to the goal without contact). The kinds:

- field: a 50 x 24 m room with 45 convex obstacles at least 1.2-1.4 m apart;
- tight: a 30 x 12 m room with 34 obstacles 0.7-1.0 m apart;
- maze:  a serpentine of three walls across the room, 4 m corridors, turns through 1.6-2.4 m
         openings at alternate ends;
- comb:  four walls rising in turn from the south and north sides, 1.2-2.0 m openings.

Teams: 12 robots on the 1.5 m square's perimeter (neighbours exactly 2(r+δ) apart), 16 as
a 1.5 m grid, 24 as a 2.0 m grid and 32 as a 2.5 m grid. The table lists every case with
its exit code and wall time; the figures are the success counts per kind. --save and
--baseline compare them with an earlier run.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from benchlib import Report, arguments
from make_fields import field

KINDS = ("field", "tight", "maze", "comb")
TEAMS = {12: ("square", 1.5), 16: ("grid", 1.5), 24: ("grid", 2.0), 32: ("grid", 2.5)}
KEEP_CLEAR = 2.5  # m beyond an obstacle's reach kept free round the start and goal (a 2.5 m grid)


def main() -> int:
    parser = arguments(__doc__.splitlines()[0])
    parser.add_argument("--kinds", default=",".join(KINDS))
    parser.add_argument("--seeds", default="1,2", help="comma-separated seeds per kind and team")
    parser.add_argument("--robots", default="12,16,24,32")
    parser.add_argument("--timeout", type=float, default=900.0, help="wall seconds per run")
    parser.add_argument("-j", type=int, default=1, help="runs at once")
    args = parser.parse_args()
    cases = [(kind, n, seed) for kind in args.kinds.split(",")
             for n in map(int, args.robots.split(",")) for seed in map(int, args.seeds.split(","))]
    report = Report("large teams on unseen maps: eflux run exits 0", args.baseline)
    wins: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as folder, ThreadPoolExecutor(args.j) as pool:
        outcomes = pool.map(lambda c: run_case(Path(folder), *c, args.timeout), cases)
        for (kind, n, seed), (code, seconds, last) in zip(cases, outcomes):  # as they end
            wins[kind] = wins.get(kind, 0) + (code == 0)
            print(f"{kind:6s} N={n:<3d} seed {seed:<3d} exit {code:>4d} {seconds:7.1f} s  "
                  f"{'' if code == 0 else last[:150]}", flush=True)
    for kind in dict.fromkeys(k for k, _, _ in cases):
        total = sum(1 for k, _, _ in cases if k == kind)
        report.add(f"{kind}: succeeded (of {total})", float(wins.get(kind, 0)))
    report.print(unit="runs", scale=1.0)
    report.save(args.save)
    return 0


def run_case(folder: Path, kind: str, n: int, seed: int, timeout: float) -> tuple[int, float, str]:
    file = folder / f"{kind}-{n}-{seed}.toml"
    file.write_text(scenario_text(kind, n, seed), encoding="utf-8")
    started = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-m", "eflux_cli.main", "run", str(file),
                               "--no-record", "-q"], capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return -1, time.perf_counter() - started, f"no answer in {timeout:g} s"
    lines = (done.stderr or done.stdout).strip().splitlines()
    return done.returncode, time.perf_counter() - started, lines[-1] if lines else ""


def scenario_text(kind: str, n: int, seed: int) -> str:
    formation, size = TEAMS[n]
    rng = np.random.default_rng(1000 * KINDS.index(kind) + 10 * n + seed)
    if kind == "field":
        room, start, goal = (50.0, 24.0), (4.0, 12.0), (46.0, 12.0)
        blocks = field(None, 45, room, float(rng.uniform(1.2, 1.4)), start, goal, rng=rng,
                       keep_clear=KEEP_CLEAR)
    elif kind == "tight":
        room, start, goal = (30.0, 12.0), (3.0, 6.0), (27.0, 6.0)
        blocks = field(None, 34, room, float(rng.uniform(0.7, 1.0)), start, goal, rng=rng,
                       keep_clear=KEEP_CLEAR)
    elif kind == "maze":
        room, start, goal, blocks = serpentine(float(rng.uniform(1.6, 2.4)))
    else:
        room, start, goal, blocks = comb(float(rng.uniform(1.2, 2.0)))
    return (f'name = "{kind}-{n}-{seed}"\n[workspace]\nsize = [{room[0]:.2f}, {room[1]:.2f}]\n\n'
            + "\n".join(blocks) +
            f'\n[team]\nrobot_radius = 0.15\nsafety_margin = 0.1\nformation = "{formation}"\n'
            f'size = {size}\ncount = {n}\n\n[task]\nstart = [{start[0]:.2f}, {start[1]:.2f}]\n'
            f'goal = [{goal[0]:.2f}, {goal[1]:.2f}]\n')


def _wall(k: int, cx: float, cy: float, w: float, h: float) -> str:
    return (f'[[obstacles]]\nid = "wall{k + 1}"\n'
            f'rectangle = {{ center = [{cx:.3f}, {cy:.3f}], size = [{w:.3f}, {h:.3f}] }}\n')


def serpentine(opening: float, corridor: float = 4.0, walls: int = 3, width: float = 30.0):
    height = walls * (corridor + 0.4) + corridor
    blocks = []
    for k in range(walls):
        y = corridor + 0.2 + k * (corridor + 0.4)
        cx = (width - opening) / 2 + (0.0 if k % 2 == 0 else opening)
        blocks.append(_wall(k, cx, y, width - opening, 0.4))
    goal_x = width - 3.0 if walls % 2 == 1 else 3.0
    return (width, height), (3.0, corridor / 2), (goal_x, height - corridor / 2), blocks


def comb(opening: float, bay: float = 4.0, walls: int = 4, height: float = 12.0):
    length = walls * (bay + 0.4) + bay
    blocks = []
    for k in range(walls):
        h = height - opening
        blocks.append(_wall(k, bay + 0.2 + k * (bay + 0.4), h / 2 if k % 2 == 0 else opening + h / 2,
                            0.4, h))
    return (length, height), (bay / 2, height / 2), (length - bay / 2, height / 2), blocks


if __name__ == "__main__":
    raise SystemExit(main())
