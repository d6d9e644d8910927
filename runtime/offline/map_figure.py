"""Drawing a workspace: the occupancy grid a map scenario came from (occupied dark,
unknown grey, free white) under the obstacles extracted from it, holes included.

Used by `eflux render` (under the plan and the executed run) and `eflux scenario show -o`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: pixels a side at most when a grid is drawn (larger grids are shown subsampled)
DRAW_SIDE = 2000


def obstacle_path(obstacle):
    """A matplotlib Path of an obstacle's outline and holes (even-odd filled)."""
    from matplotlib.path import Path as MplPath

    rings = [np.asarray(obstacle.vertices, dtype=float)]
    rings += [np.asarray(h, dtype=float)[::-1] for h in obstacle.holes]
    return MplPath.make_compound_path(*[MplPath(np.vstack([r, r[:1]]), closed=True) for r in rings])


def draw_grid(ax, source) -> bool:
    """The grid image of a map workspace under everything else; False if it cannot be read
    (a recording whose map file has moved: the obstacles are drawn all the same)."""
    import matplotlib.transforms as transforms

    from eflux_core.inputs import maps
    from eflux_core.kernel.errors import ScenarioError

    try:
        resolution = source.resolution if source.format == "movingai" else None
        origin = source.origin[:2] if source.format == "movingai" else None
        grid = maps.load_grid(Path(source.path), resolution=resolution, origin=origin,
                              unknown=source.unknown)
    except ScenarioError:
        return False
    shade = np.where(grid.unknown, 0.78, np.where(grid.blocked, 0.2, 1.0))
    step = max(1, int(np.ceil(max(shade.shape) / DRAW_SIDE)))
    h, w = shade.shape
    ox, oy, yaw = source.origin
    r = source.resolution
    placed = transforms.Affine2D().rotate(yaw).translate(ox, oy) + ax.transData
    ax.imshow(shade[::step, ::step], cmap="gray", vmin=0.0, vmax=1.0, origin="lower",
              extent=(0.0, w * r, 0.0, h * r), interpolation="nearest", transform=placed,
              zorder=0)
    return True


def draw_workspace(ax, problem) -> None:
    """Boundary, grid (for a map workspace) and obstacles."""
    from matplotlib.patches import PathPatch, Polygon

    grid = problem.workspace.map is not None and draw_grid(ax, problem.workspace.map)
    ax.add_patch(Polygon(problem.workspace.array, closed=True, fill=False, edgecolor="black",
                         linewidth=1.5))
    face = (0.55, 0.55, 0.6, 0.35) if grid else "0.6"
    width = 0.5 if len(problem.obstacles) > 50 else 0.8
    for obstacle in problem.obstacles:
        ax.add_patch(PathPatch(obstacle_path(obstacle), facecolor=face, edgecolor="0.25",
                               linewidth=width))


def frame(ax, bounds) -> None:
    """Equal axes in metres around a workspace's bounds (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = bounds
    ax.set_aspect("equal")
    ax.set_xlim(x0 - 0.3, x1 + 0.3)
    ax.set_ylim(y0 - 0.3, y1 + 0.3)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def draw_endpoints(ax, problem) -> None:
    """The task's start (of the centroid) and goal."""
    (sx, sy), (gx, gy) = problem.task.start, problem.task.goal
    ax.plot([sx], [sy], marker="o", color="tab:green", markersize=7, zorder=5, label="start")
    ax.plot([gx], [gy], marker="*", color="tab:red", markersize=12, zorder=5, label="goal")


def scenario_figure(problem, out: Path, passage=None) -> None:
    """A picture of a scenario: workspace, start, goal and, if known, the narrowest passage."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    x0, y0, x1, y1 = problem.workspace.bounds
    scale = 10.0 / max(x1 - x0, y1 - y0, 1e-9)
    fig = Figure(figsize=(max(4.0, (x1 - x0) * scale + 1.5), max(3.0, (y1 - y0) * scale + 1.0)))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    frame(ax, problem.workspace.bounds)
    draw_workspace(ax, problem)
    ax.plot(problem.start_positions()[:, 0], problem.start_positions()[:, 1], "o",
            color="tab:green", markersize=3, zorder=5)
    draw_endpoints(ax, problem)
    if passage is not None:
        ax.plot([passage.point[0]], [passage.point[1]], marker="x", color="tab:purple",
                markersize=10, zorder=6, label=f"narrowest passage {passage.width:.2f} m")
    ax.set_title(f"{problem.name}: {len(problem.obstacles)} obstacles")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=150)
