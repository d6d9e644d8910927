"""A visual scene for the Foxglove app, written next to the events of a recording.

`FoxgloveScene` is an observer: it turns events into messages of Foxglove's well-known
JSON types and writes them through the MCAP recorder on channels of their own, so a
recording opened in Foxglove shows the run in its 3D panel with no set-up:

    /foxglove/map      obstacles (filled, outlined, labelled), boundary, start and goal
    /foxglove/path     the centroid path γ
    /foxglove/regions  the narrow regions, shaded along γ
    /foxglove/plan     each robot's planned stations and the lines between them
    /foxglove/robots   the robots (discs with heading arrows) and the formation edges
    /foxglove/trails   the executed trajectories so far (once a second)
    /foxglove/poses    every robot's pose (foxglove.PosesInFrame), at the control rate

Planning messages are stamped with the wall time of their event; execution messages
with the episode's start plus its simulated time, so Foxglove plays the episode at its
real pace. The static layers are written again at the episode's start so they are there
whichever way the timeline is entered.

The JSON schemas are written here from Foxglove's published definitions
(github.com/foxglove/foxglove-sdk, schemas/jsonschema): the same fields, every field
required, as Foxglove's own schemas mark them. Stage plugins never write these.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from eflux_core import __version__
from eflux_core.kernel.hookspec import hookimpl

FRAME = "world"
TRAIL_EVERY = 10  # control steps between trail updates

# ---- schemas ---------------------------------------------------------------------------------

_NUMBER = {"type": "number"}
_STRING = {"type": "string"}
_BOOL = {"type": "boolean"}


def _object(title: str, properties: dict[str, Any], description: str = "") -> dict:
    out = {"title": title, "type": "object", "properties": properties,
           "required": list(properties)}
    if description:
        out["description"] = description
    return out


def _array(items: dict) -> dict:
    return {"type": "array", "items": items}


def _enum(title: str, names: list[str]) -> dict:
    return {"title": title, "oneOf": [{"title": n, "const": k} for k, n in enumerate(names)]}


TIME = {"type": "object", "title": "time",
        "properties": {"sec": {"type": "integer", "minimum": 0},
                       "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
        "required": ["sec", "nsec"]}
DURATION = {"type": "object", "title": "duration",
            "properties": {"sec": {"type": "integer"},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
            "required": ["sec", "nsec"]}
VECTOR3 = _object("foxglove.Vector3", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER})
POINT3 = _object("foxglove.Point3", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER})
QUATERNION = _object("foxglove.Quaternion", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER,
                                             "w": _NUMBER})
POSE = _object("foxglove.Pose", {"position": VECTOR3, "orientation": QUATERNION})
COLOR = _object("foxglove.Color", {"r": _NUMBER, "g": _NUMBER, "b": _NUMBER, "a": _NUMBER})
KEY_VALUE = _object("foxglove.KeyValuePair", {"key": _STRING, "value": _STRING})

ARROW = _object("foxglove.ArrowPrimitive", {
    "pose": POSE, "shaft_length": _NUMBER, "shaft_diameter": _NUMBER, "head_length": _NUMBER,
    "head_diameter": _NUMBER, "color": COLOR})
CUBE = _object("foxglove.CubePrimitive", {"pose": POSE, "size": VECTOR3, "color": COLOR})
SPHERE = _object("foxglove.SpherePrimitive", {"pose": POSE, "size": VECTOR3, "color": COLOR})
CYLINDER = _object("foxglove.CylinderPrimitive", {
    "pose": POSE, "size": VECTOR3, "bottom_scale": _NUMBER, "top_scale": _NUMBER,
    "color": COLOR})
LINE = _object("foxglove.LinePrimitive", {
    "type": _enum("foxglove.LineType", ["LINE_STRIP", "LINE_LOOP", "LINE_LIST"]),
    "pose": POSE, "thickness": _NUMBER, "scale_invariant": _BOOL, "points": _array(POINT3),
    "color": COLOR, "colors": _array(COLOR),
    "indices": _array({"type": "integer", "minimum": 0})})
TRIANGLES = _object("foxglove.TriangleListPrimitive", {
    "pose": POSE, "points": _array(POINT3), "color": COLOR, "colors": _array(COLOR),
    "indices": _array({"type": "integer", "minimum": 0})})
TEXT = _object("foxglove.TextPrimitive", {
    "pose": POSE, "billboard": _BOOL, "font_size": _NUMBER, "scale_invariant": _BOOL,
    "color": COLOR, "text": _STRING})
MODEL = _object("foxglove.ModelPrimitive", {
    "pose": POSE, "scale": VECTOR3, "color": COLOR, "override_color": _BOOL, "url": _STRING,
    "media_type": _STRING, "data": {"type": "string", "contentEncoding": "base64"}})
ENTITY = _object("foxglove.SceneEntity", {
    "timestamp": TIME, "frame_id": _STRING, "id": _STRING, "lifetime": DURATION,
    "frame_locked": _BOOL, "metadata": _array(KEY_VALUE), "arrows": _array(ARROW),
    "cubes": _array(CUBE), "spheres": _array(SPHERE), "cylinders": _array(CYLINDER),
    "lines": _array(LINE), "triangles": _array(TRIANGLES), "texts": _array(TEXT),
    "models": _array(MODEL)},
    "A visual element in a 3D scene. An entity may be composed of multiple primitives "
    "which all share the same frame of reference.")
DELETION = _object("foxglove.SceneEntityDeletion", {
    "timestamp": TIME, "type": _enum("foxglove.SceneEntityDeletionType", ["MATCHING_ID", "ALL"]),
    "id": _STRING})


def _schema(body: dict) -> dict:
    """A standalone schema; Foxglove knows it by its MCAP schema name, the `$id` is ours."""
    name = body["title"].split(".", 1)[1]
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"https://eflux.dev/schemas/foxglove/{name}.json",
            "$comment": "Written by eflux from Foxglove's published schema", **body}


SCENE_UPDATE = ("foxglove.SceneUpdate", _schema(_object(
    "foxglove.SceneUpdate", {"deletions": _array(DELETION), "entities": _array(ENTITY)},
    "An update to the entities displayed in a 3D scene")))
POSES_IN_FRAME = ("foxglove.PosesInFrame", _schema(_object(
    "foxglove.PosesInFrame", {"timestamp": TIME, "frame_id": _STRING, "poses": _array(POSE)},
    "An array of timestamped poses for an object or reference frame in 3D space")))
# ---- message pieces --------------------------------------------------------------------------

PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
           (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5),
           (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)]


def color(rgb, a: float = 1.0) -> dict:
    r, g, b = rgb
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def robot_color(k: int, a: float = 1.0) -> dict:
    return color(PALETTE[k % len(PALETTE)], a)


def stamp(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def point(x, y, z: float = 0.0) -> dict:
    return {"x": float(x), "y": float(y), "z": float(z)}


def pose(x=0.0, y=0.0, z=0.0, yaw=0.0) -> dict:
    """A pose from a position and a yaw about z."""
    return {"position": point(x, y, z),
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}}


def line(points, rgba: dict, thickness: float, kind: int = 0, z: float = 0.0) -> dict:
    return {"type": kind, "pose": pose(), "thickness": thickness, "scale_invariant": False,
            "points": [point(x, y, z) for x, y in np.asarray(points, dtype=float).reshape(-1, 2)],
            "color": rgba, "colors": [], "indices": []}


def triangles(points, rgba: dict, z: float = 0.0) -> dict:
    return {"pose": pose(), "points": [point(x, y, z) for x, y in np.asarray(points).reshape(-1, 2)],
            "color": rgba, "colors": [], "indices": []}


def fan(polygon: np.ndarray) -> np.ndarray:
    """Triangles (3K, 2) covering a convex polygon."""
    p = np.asarray(polygon, dtype=float)
    k = np.arange(1, len(p) - 1)
    return np.stack([np.repeat(p[:1], len(k), 0), p[k], p[k + 1]], axis=1).reshape(-1, 2)


def strip(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Triangles (6K, 2) covering the band between two polylines of K+1 points."""
    a, b, c, d = left[:-1], right[:-1], right[1:], left[1:]
    return np.stack([a, b, c, a, c, d], axis=1).reshape(-1, 2)


def text(x, y, z, words: str, rgba: dict, size: float = 0.25) -> dict:
    return {"pose": pose(x, y, z), "billboard": True, "font_size": size,
            "scale_invariant": False, "color": rgba, "text": words}


def sphere(x, y, z, diameter: float, rgba: dict) -> dict:
    return {"pose": pose(x, y, z), "size": point(diameter, diameter, diameter), "color": rgba}


def entity(id: str, ns: int, **primitives) -> dict:
    out = {"timestamp": stamp(ns), "frame_id": FRAME, "id": id,
           "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": []}
    for key in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                "models"):
        out[key] = primitives.get(key, [])
    return out


def scene_update(*entities: dict) -> dict:
    return {"deletions": [], "entities": list(entities)}


# ---- the observer ----------------------------------------------------------------------------


class FoxgloveScene:
    """Writes the Foxglove scene of a run through `recorder` (a McapRecorder)."""

    version = __version__

    def __init__(self, recorder) -> None:
        self.recorder = recorder
        self.problem = None
        self.path = None
        self.static: dict[str, dict] = {}      # topic -> its latest static scene update
        self.episode_start_ns: int | None = None
        self.trail: dict[str, list[np.ndarray]] = {}
        self.robots: tuple[str, ...] = ()
        self.steps = 0

    @hookimpl
    def eflux_event(self, event) -> None:
        handler = getattr(self, f"on_{event.kind}", None)
        if handler is not None:
            handler(event.payload, int(event.time * 1e9))

    def write(self, topic: str, message: dict, ns: int, schema=SCENE_UPDATE) -> None:
        data = json.dumps(message, allow_nan=False, separators=(",", ":")).encode()
        self.recorder.write_raw(topic, schema, data, ns)

    def write_static(self, topic: str, message: dict, ns: int) -> None:
        self.static[topic] = message
        self.write(topic, message, ns)

    # ---- planning ---------------------------------------------------------------------------

    def on_run_started(self, payload, ns: int) -> None:
        from eflux_core.inputs import scenario

        try:
            self.problem = scenario.loads(payload.scenario_text)
        except Exception:  # a scene is a courtesy; a run must not fail for it
            self.problem = None
            return
        self.write_static("/foxglove/map", self.map_update(ns), ns)

    def map_update(self, ns: int) -> dict:
        problem = self.problem
        grey, dark = color((0.55, 0.55, 0.6), 0.9), color((0.2, 0.2, 0.25))
        obstacles = [entity(f"obstacle/{o.id}", ns,
                            triangles=[triangles(fan(o.array), grey)],
                            lines=[line(o.array, dark, 0.03, kind=1, z=0.01)],
                            texts=[text(*o.centroid, 0.3, o.id, dark, 0.2)])
                     for o in problem.obstacles]
        (sx, sy), (gx, gy) = problem.task.start, problem.task.goal
        marks = entity("task", ns, spheres=[sphere(sx, sy, 0.05, 0.2, color((0.2, 0.6, 0.2))),
                                            sphere(gx, gy, 0.05, 0.2, color((0.8, 0.2, 0.2)))],
                       texts=[text(sx, sy, 0.35, "start", dark), text(gx, gy, 0.35, "goal", dark)])
        boundary = entity("boundary", ns, lines=[line(problem.workspace.array, dark, 0.05, kind=1)])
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
        plan = payload.plan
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
            self.episode_start_ns = ns
            for topic, message in self.static.items():  # the static layers, at t = 0
                self.write(topic, message, ns)
        at = self.episode_start_ns + int(round(payload.t * 1e9))
        poses = np.asarray(payload.poses, dtype=float).reshape(-1, 3)
        self.write("/foxglove/robots", scene_update(self.robots_entity(payload.robots, poses, at)), at)
        self.write("/foxglove/poses", {"timestamp": stamp(at), "frame_id": FRAME,
                                       "poses": [pose(x, y, 0.1, th) for x, y, th in poses]},
                   at, POSES_IN_FRAME)
        for rid, xy in zip(payload.robots, poses[:, :2]):  # a robot's trail is its own: the
            self.trail.setdefault(rid, []).append(xy.copy())  # team may change on the way
        self.robots = tuple(payload.robots)
        self.steps += 1
        if self.steps % TRAIL_EVERY == 0:
            self.write_trails(payload.robots, at)

    def robots_entity(self, robots, poses: np.ndarray, ns: int) -> dict:
        radius = self.problem.team.robot_radius if self.problem is not None else 0.15
        cylinders, arrows = [], []
        for k, (x, y, th) in enumerate(poses):
            cylinders.append({"pose": pose(x, y, 0.1), "size": point(2 * radius, 2 * radius, 0.2),
                              "bottom_scale": 1.0, "top_scale": 1.0, "color": robot_color(k)})
            arrows.append({"pose": pose(x, y, 0.22, th), "shaft_length": 1.2 * radius,
                           "shaft_diameter": 0.04, "head_length": 0.1, "head_diameter": 0.1,
                           "color": color((0.1, 0.1, 0.1))})
        lines = []
        if self.problem is not None:
            index = {rid: k for k, rid in enumerate(robots)}
            pairs = [(index[a], index[b]) for a, b in self.problem.team.formation.edges
                     if a in index and b in index]
            if pairs:
                ends = poses[np.array(pairs).reshape(-1), :2]
                lines.append(line(ends, color((0.3, 0.3, 0.3), 0.5), 0.015, kind=2, z=0.2))
        labels = [text(x, y, 0.45, rid, robot_color(k), 0.18)
                  for k, (rid, (x, y, _)) in enumerate(zip(robots, poses))]
        return entity("robots", ns, cylinders=cylinders, arrows=arrows, lines=lines, texts=labels)

    def write_trails(self, robots, ns: int) -> None:
        """The whole trail so far (at 5 Hz, and the latest pose), in one self-contained
        message: a scene entered by seeking shows all of it."""
        entities = []
        for k, rid in enumerate(robots):
            trail = self.trail.get(rid, [])
            history = np.stack(trail[::2] + ([trail[-1]] if len(trail) % 2 == 0 else []))
            entities.append(entity(f"trail/{rid}", ns, lines=[line(history, robot_color(k), 0.03,
                                                                   z=0.04)]))
        self.write("/foxglove/trails", scene_update(*entities), ns)

    def on_episode(self, payload, ns: int) -> None:
        if self.episode_start_ns is None or not self.trail:
            return
        self.write_trails(self.robots, self.episode_start_ns + int(round(payload.duration * 1e9)))
