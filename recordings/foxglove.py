"""A visual scene for the Foxglove app, written next to the events of a recording.

`FoxgloveScene` is an observer: it turns events into messages of Foxglove's well-known
types, built with the foxglove-sdk (`foxglove.messages`, protobuf), and writes them to an
outlet on channels of their own: the MCAP recorder, so a recording opened in Foxglove
shows the run in its 3D panel with no set-up, or the live view (`eflux run --live`),
which serves the same bytes over Foxglove's WebSocket protocol:

    /foxglove/map      obstacles (filled, outlined, labelled), boundary, start and goal
    /foxglove/path     the centroid path γ
    /foxglove/regions  the narrow regions, shaded along γ
    /foxglove/plan     each robot's planned stations and the lines between them
    /foxglove/robots   the robots (discs with heading arrows) and the formation edges
    /foxglove/trails   the executed trajectories so far (once a second)
    /foxglove/poses    every robot's pose (foxglove.PosesInFrame), at the control rate

Planning messages are stamped with the wall time of their event; execution messages
with the episode's start plus its simulated time, so Foxglove plays the episode at its
real pace (a coordinator's robot states: the time it received them). The static layers
are written again at the episode's start so they are there whichever way the timeline
is entered. The schemas are the SDK's own (`get_schema()`), so the file and the live
view cannot drift from Foxglove's definitions. Stage plugins never write these.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import numpy as np

from eflux_core import __version__
from eflux_core.kernel.hookspec import hookimpl
from eflux_recordings.channels import ChannelSchema, Outlet

FRAME = "world"
TRAIL_EVERY = 10  # control steps between trail updates
STATIC_TOPICS = ("/foxglove/map", "/foxglove/path", "/foxglove/regions", "/foxglove/plan")


def fx():
    """foxglove.messages, imported when a scene is first built (`eflux --help` stays fast)."""
    import foxglove.messages

    return foxglove.messages


@cache
def schema_of(type_name: str) -> ChannelSchema:
    return ChannelSchema.of_foxglove(getattr(fx(), type_name))


# ---- message pieces --------------------------------------------------------------------------

PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
           (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5),
           (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)]


def color(rgb, a: float = 1.0):
    r, g, b = rgb
    return fx().Color(r=float(r), g=float(g), b=float(b), a=float(a))


def robot_color(k: int, a: float = 1.0):
    return color(PALETTE[k % len(PALETTE)], a)


def stamp(ns: int):
    return fx().Timestamp(int(ns // 1_000_000_000), int(ns % 1_000_000_000))


def point(x, y, z: float = 0.0):
    return fx().Point3(x=float(x), y=float(y), z=float(z))


def vector(x, y, z: float = 0.0):
    return fx().Vector3(x=float(x), y=float(y), z=float(z))


def pose(x=0.0, y=0.0, z=0.0, yaw=0.0):
    """A pose from a position and a yaw about z."""
    m = fx()
    return m.Pose(position=vector(x, y, z),
                  orientation=m.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def points(xy, z: float = 0.0) -> list:
    return [point(x, y, z) for x, y in np.asarray(xy, dtype=float).reshape(-1, 2)]


LINE_STRIP, LINE_LOOP, LINE_LIST = "LineStrip", "LineLoop", "LineList"


def line(xy, rgba, thickness: float, kind: str = LINE_STRIP, z: float = 0.0):
    m = fx()
    return m.LinePrimitive(type=getattr(m.LinePrimitiveLineType, kind), pose=pose(),
                           thickness=thickness, points=points(xy, z), color=rgba)


def triangles(xy, rgba, z: float = 0.0):
    return fx().TriangleListPrimitive(pose=pose(), points=points(xy, z), color=rgba)


def fan(polygon: np.ndarray) -> np.ndarray:
    """Triangles (3K, 2) covering a convex polygon."""
    p = np.asarray(polygon, dtype=float)
    k = np.arange(1, len(p) - 1)
    return np.stack([np.repeat(p[:1], len(k), 0), p[k], p[k + 1]], axis=1).reshape(-1, 2)


def strip(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Triangles (6K, 2) covering the band between two polylines of K+1 points."""
    a, b, c, d = left[:-1], right[:-1], right[1:], left[1:]
    return np.stack([a, b, c, a, c, d], axis=1).reshape(-1, 2)


def text(x, y, z, words: str, rgba, size: float = 0.25):
    return fx().TextPrimitive(pose=pose(x, y, z), billboard=True, font_size=size, color=rgba,
                              text=words)


def sphere(x, y, z, diameter: float, rgba):
    return fx().SpherePrimitive(pose=pose(x, y, z), size=vector(diameter, diameter, diameter),
                                color=rgba)


def entity(id: str, ns: int, **primitives):
    m = fx()
    return m.SceneEntity(timestamp=stamp(ns), frame_id=FRAME, id=id, lifetime=m.Duration(0, 0),
                         **primitives)


def scene_update(*entities):
    return fx().SceneUpdate(entities=list(entities))


def poses_in_frame(ns: int, poses: np.ndarray):
    return fx().PosesInFrame(timestamp=stamp(ns), frame_id=FRAME,
                             poses=[pose(x, y, 0.1, th) for x, y, th in poses])


# ---- the observer ----------------------------------------------------------------------------


class FoxgloveScene:
    """Writes the Foxglove scene of a run to `outlet` (a McapRecorder, or the live view)."""

    version = __version__

    def __init__(self, outlet: Outlet) -> None:
        self.outlet = outlet
        self.problem = None
        self.path = None
        self.static: dict[str, bytes] = {}     # topic -> its latest static scene update
        self.episode_start_ns: int | None = None
        self.episode_t0 = 0.0                  # the world time of the first team state
        self.trail: list[np.ndarray] = []
        self.robots: tuple[str, ...] = ()
        #: trails of the robots before the team changed (a robot failed and the others
        #: replanned): (T, 2) per robot, shown before the current trail
        self.earlier: dict[str, np.ndarray] = {}
        self.steps = 0
        self.latest: dict[str, tuple[float, tuple[float, float, float]]] = {}  # robot states

    @hookimpl
    def eflux_event(self, event) -> None:
        handler = getattr(self, f"on_{event.kind}", None)
        if handler is not None:
            handler(event.payload, int(event.time * 1e9))

    def write(self, topic: str, message: Any, ns: int, type_name: str = "SceneUpdate") -> None:
        self.write_bytes(topic, message.encode(), ns, type_name)

    def write_bytes(self, topic: str, data: bytes, ns: int, type_name: str = "SceneUpdate") -> None:
        self.outlet.write_raw(topic, schema_of(type_name), data, ns)

    def write_static(self, topic: str, message: Any, ns: int) -> None:
        self.static[topic] = message.encode()
        self.write_bytes(topic, self.static[topic], ns)

    # ---- planning ---------------------------------------------------------------------------

    def on_run_started(self, payload, ns: int) -> None:
        from eflux_core.inputs import scenario

        try:
            self.problem = scenario.loads(payload.scenario_text)
        except Exception:  # a scene is a courtesy; a run must not fail for it
            self.problem = None
            return
        self.write_static("/foxglove/map", self.map_update(ns), ns)

    def map_update(self, ns: int):
        from eflux_core.numerics.convex import convex_parts

        problem = self.problem
        grey, dark = color((0.55, 0.55, 0.6), 0.9), color((0.2, 0.2, 0.25))
        obstacles = [entity(f"obstacle/{o.id}", ns,
                            triangles=[triangles(np.concatenate([fan(p) for p in convex_parts(o)]),
                                                 grey)],
                            lines=[line(np.asarray(ring, dtype=float), dark, 0.03, kind=LINE_LOOP,
                                        z=0.01)
                                   for ring in (o.vertices, *o.holes)],
                            texts=[text(*o.centroid, 0.3, o.id, dark, 0.2)])
                     for o in problem.obstacles]
        (sx, sy), (gx, gy) = problem.task.start, problem.task.goal
        marks = entity("task", ns, spheres=[sphere(sx, sy, 0.05, 0.2, color((0.2, 0.6, 0.2))),
                                            sphere(gx, gy, 0.05, 0.2, color((0.8, 0.2, 0.2)))],
                       texts=[text(sx, sy, 0.35, "start", dark), text(gx, gy, 0.35, "goal", dark)])
        boundary = entity("boundary", ns, lines=[line(problem.workspace.array, dark, 0.05,
                                                      kind=LINE_LOOP)])
        return scene_update(boundary, marks, *obstacles)

    def on_path(self, payload, ns: int) -> None:
        self.path = payload
        gamma = entity("gamma", ns, lines=[line(payload.array, color((0.1, 0.1, 0.1), 0.8), 0.04,
                                                z=0.02)])
        self.write_static("/foxglove/path", scene_update(gamma), ns)

    def on_regions(self, payload, ns: int) -> None:
        if self.path is None:
            return
        half = 0.5 * payload.nominal_width
        entities = []
        for region in payload.regions:
            s = np.linspace(region.arc_range[0], region.arc_range[1],
                            max(2, int((region.arc_range[1] - region.arc_range[0]) / 0.1) + 1))
            centre, tangent = self.path.at(s), self.path.tangent(s)
            normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
            band = strip(centre + half * normal, centre - half * normal)
            mid = self.path.at(0.5 * sum(region.arc_range))
            entities.append(entity(f"region/{region.id}", ns,
                                   triangles=[triangles(band, color((0.9, 0.2, 0.2), 0.25), 0.005)],
                                   texts=[text(mid[0], mid[1], 0.4,
                                               f"{region.id} w={region.min_width:.2f} m",
                                               color((0.6, 0.1, 0.1)), 0.2)]))
        self.write_static("/foxglove/regions", scene_update(*entities), ns)

    def on_plan(self, payload, ns: int) -> None:
        self.write_plan(payload.plan, ns)

    def on_plan_published(self, payload, ns: int) -> None:
        self.write_plan(payload.timed.plan, ns)

    def write_plan(self, plan, ns: int) -> None:
        if plan is None or not plan.stations:
            return
        xy = plan.array
        entities = [entity(f"plan/{rid}", ns,
                           lines=[line(xy[:, k], robot_color(k, 0.7), 0.02, z=0.03)],
                           spheres=[sphere(x, y, 0.03, 0.08, robot_color(k, 0.9)) for x, y in xy[:, k]])
                    for k, rid in enumerate(plan.robots)]
        self.write_static("/foxglove/plan", scene_update(*entities), ns)

    # ---- execution --------------------------------------------------------------------------

    def on_team_state(self, payload, ns: int) -> None:
        if self.episode_start_ns is None:
            self.episode_start_ns, self.episode_t0 = ns, payload.t
            for topic, data in self.static.items():  # the static layers, at t = 0
                self.write_bytes(topic, data, ns)
        at = self.episode_start_ns + int(round((payload.t - self.episode_t0) * 1e9))
        self.write_robots(tuple(payload.robots), np.asarray(payload.poses, dtype=float).reshape(-1, 3),
                          at)

    def on_robot_state(self, payload, ns: int) -> None:
        """Before a coordinator's mission (its team states) starts, the robots are drawn
        from their states, which come one robot at a time: when the last of the robots
        reporting (one silent for half a second is not waited for) has reported the
        newest world time."""
        if self.episode_start_ns is not None:
            return
        self.latest[payload.robot] = (payload.t, tuple(payload.pose))
        newest = max(t for t, _ in self.latest.values())
        if all(t == newest for t, _ in self.latest.values() if t >= newest - 0.5):
            self.draw_latest(ns)

    def draw_latest(self, ns: int) -> None:
        robots = tuple(sorted(self.latest))
        self.write_robots(robots, np.array([self.latest[r][1] for r in robots], dtype=float), ns)

    def write_robots(self, robots: tuple[str, ...], poses: np.ndarray, ns: int) -> None:
        if robots != self.robots and self.trail:
            self.keep_earlier_trails()  # the team changed: its trail starts again
        self.write("/foxglove/robots", scene_update(self.robots_entity(robots, poses, ns)), ns)
        self.write("/foxglove/poses", poses_in_frame(ns, poses), ns, "PosesInFrame")
        self.trail.append(poses[:, :2].copy())
        self.robots = robots
        self.steps += 1
        if self.steps % TRAIL_EVERY == 0:
            self.write_trails(robots, ns)

    def robots_entity(self, robots, poses: np.ndarray, ns: int):
        m = fx()
        radius = self.problem.team.robot_radius if self.problem is not None else 0.15
        cylinders, arrows = [], []
        for k, (x, y, th) in enumerate(poses):
            cylinders.append(m.CylinderPrimitive(pose=pose(x, y, 0.1),
                                                 size=vector(2 * radius, 2 * radius, 0.2),
                                                 bottom_scale=1.0, top_scale=1.0,
                                                 color=robot_color(k)))
            arrows.append(m.ArrowPrimitive(pose=pose(x, y, 0.22, th), shaft_length=1.2 * radius,
                                           shaft_diameter=0.04, head_length=0.1,
                                           head_diameter=0.1, color=color((0.1, 0.1, 0.1))))
        lines = []
        if self.problem is not None:
            index = {rid: k for k, rid in enumerate(robots)}
            pairs = [(index[a], index[b]) for a, b in self.problem.team.formation.edges
                     if a in index and b in index]
            if pairs:
                ends = poses[np.array(pairs).reshape(-1), :2]
                lines.append(line(ends, color((0.3, 0.3, 0.3), 0.5), 0.015, kind=LINE_LIST, z=0.2))
        labels = [text(x, y, 0.45, rid, robot_color(k), 0.18)
                  for k, (rid, (x, y, _)) in enumerate(zip(robots, poses))]
        return entity("robots", ns, cylinders=cylinders, arrows=arrows, lines=lines, texts=labels)

    def keep_earlier_trails(self) -> None:
        history = self.sampled_trail()
        for k, rid in enumerate(self.robots):
            self.earlier[rid] = np.concatenate([self.earlier.get(rid, np.zeros((0, 2))),
                                                history[:, k]])
        self.trail = []

    def sampled_trail(self) -> np.ndarray:
        """(T, N, 2): the current team's trail at 5 Hz, and the latest pose."""
        return np.stack(self.trail[::2] + ([self.trail[-1]] if len(self.trail) % 2 == 0 else []))

    def write_trails(self, robots, ns: int) -> None:
        """The whole trail so far (at 5 Hz, and the latest pose), in one self-contained
        message: a scene entered by seeking shows all of it."""
        history = self.sampled_trail()
        entities = [entity(f"trail/{rid}", ns, lines=[line(
            np.concatenate([self.earlier.get(rid, np.zeros((0, 2))), history[:, k]]),
            robot_color(k), 0.03, z=0.04)]) for k, rid in enumerate(robots)]
        self.write("/foxglove/trails", scene_update(*entities), ns)

    def on_episode(self, payload, ns: int) -> None:
        if self.episode_start_ns is None or not self.trail:
            return
        self.write_trails(self.robots, self.episode_start_ns +
                          int(round((payload.duration - self.episode_t0) * 1e9)))
