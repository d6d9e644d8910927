"""A hostile corpus: scenario, map and plan files meant to break the loaders, the planner
and the validator (sizes that ask for terabytes, non-finite and overflowing numbers,
recursion, binary content, degenerate tasks, contradictory plans).

    python benchmarks/hostile/make_corpus.py OUT_DIR

writes OUT_DIR/scenarios/*.toml (with the maps they name), OUT_DIR/plans/*.json and
OUT_DIR/MANIFEST.txt. `benchmarks/hostile_inputs.py` runs every file through `eflux
scenario check`, `eflux plan` and `eflux check-plan` under a memory cap. The corpus is
generated here, not kept as test fixtures: the tests have their own cases, and a
held-out set should stay different from both.
"""

from __future__ import annotations

import json
import math
import random
import sys
from pathlib import Path


def team_and_task(size: float = 1.5, start: str = "[2.5, 4.0]", goal: str = "[15.0, 4.0]") -> str:
    """The [team] and [task] tables every hostile scenario shares."""
    return (f"[team]\nrobot_radius = 0.15\nsafety_margin = 0.1\nformation = \"square\"\n"
            f"size = {size}\n\n[task]\nstart = {start}\ngoal = {goal}\n")


BASE = """\
name = "{name}"
description = "hostile case"

[workspace]
size = [20.0, 8.0]

[[obstacles]]
id = "box"
rectangle = {{ center = [10.0, 7.2], size = [2.0, 1.0] }}

""" + team_and_task().replace("{", "{{").replace("}", "}}")


def base(name: str, **replace: str) -> str:
    text = BASE.format(name=name)
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    return text


def with_params(name: str, section: str, key: str, value: str) -> str:
    return base(name) + f"\n[params.{section}]\n{key} = {value}\n"


def with_settings(name: str, plugin: str, body: str) -> str:
    return base(name) + f"\n[plugins.{plugin}]\n{body}\n"


def scenarios(out: Path) -> dict[str, bytes | str]:
    s: dict[str, bytes | str] = {}
    # -- degenerate tasks
    s["goal-at-start"] = base("goal-at-start", **{"goal = [15.0, 4.0]": "goal = [2.5, 4.0]"})
    s["goal-1e-7"] = base("goal-1e-7", **{"goal = [15.0, 4.0]": "goal = [2.5000001, 4.0]"})
    s["goal-3mm"] = base("goal-3mm", **{"goal = [15.0, 4.0]": "goal = [2.503, 4.0]"})
    s["goal-4cm"] = base("goal-4cm", **{"goal = [15.0, 4.0]": "goal = [2.5, 4.04]"})
    s["goal-30cm"] = base("goal-30cm", **{"goal = [15.0, 4.0]": "goal = [2.8, 4.0]"})
    # -- sizes that drive allocations
    for count in ("9223372036854775807", "100000000", "100000", "5000"):
        s[f"count-{count[:6]}"] = base(f"count-{count}", **{
            'formation = "square"': 'formation = "grid"',
            "size = 1.5": f"size = 1.5\ncount = {count}"})
    s["line-count-huge"] = base("line", **{'formation = "square"': 'formation = "line"',
                                         "size = 1.5": "size = 1e6\ncount = 1000000"})
    s["circle-count-huge"] = base("circle", **{'formation = "square"': 'formation = "circle"',
                                             "size = 1.5": "size = 1e5\ncount = 300000"})
    for section, key, value in [
        ("waypoints", "station_spacing", "1e-9"), ("waypoints", "station_spacing", "1e300"),
        ("analysis", "measure_step", "1e-9"), ("analysis", "measure_step", "1e300"),
        ("analysis", "ray_pairs", "100000000"), ("analysis", "ray_pairs", "9223372036854775807"),
        ("analysis", "ray_range", "1e300"), ("analysis", "cross_section_range", "1e300"),
        ("analysis", "context_radius", "1e300"), ("analysis", "continuous_gap", "1e300"),
        ("sim", "substeps", "1000000000"), ("sim", "time_limit", "1e300"),
        ("sim", "deadlock_time", "1e300"), ("sim", "seed", "9223372036854775807"),
        ("sim", "progress_step", "1e-300"), ("sim", "goal_tolerance", "1e300"),
        ("path", "turn_spacing", "1e-9"), ("path", "straight_spacing", "1e-12"),
        ("planning", "attempts", "1000000000"), ("planning", "local_fix_violations", "1e9"),
        ("refine", "max_iterations", "1000000000"), ("refine", "trust_region", "1e300"),
        ("refine", "slack_weight", "1e308"),
        ("tracking", "rate", "1e9"), ("tracking", "rate", "1e-9"), ("tracking", "horizon", "100000000"),
        ("tracking", "max_iterations", "1000000000"), ("tracking", "late_after", "1e300"),
        ("limits", "v_max", "1e-300"), ("limits", "v_max", "1e300"), ("limits", "a_max", "1e-300"),
        ("limits", "omega_max", "1e300"), ("limits", "cruise_fraction", "1e-300"),
        ("strategy", "lead_in", "1e300"), ("strategy", "max_distortion", "1e300"),
        ("validation", "endpoint_tolerance", "1e300"), ("validation", "turn_limit", "1e-300"),
        ("sim", "actuation_noise", "1e300"), ("sim", "sensing_noise", "1e300"),
    ]:
        s[f"param-{section}-{key}-{value[:8]}"] = with_params(f"{section}.{key}", section, key, value)
    # -- plugin choices and settings
    s["plugin-path-nope"] = base("p") + '\n[plugins]\npath = "nope"\n'
    s["plugin-stage-typo"] = base("p") + '\n[plugins]\npaht = "ompl"\n'
    s["plugin-validation-nope"] = base("p") + '\n[plugins]\nvalidation = "geometric2"\n'
    s["plugin-settings-unknown-id"] = with_settings("p", "nope", "x = 1")
    s["plugin-settings-unknown-key"] = with_settings("p", "ompl", "sed = 3")
    s["plugin-settings-negative-seed"] = with_settings("p", "ompl", "seed = -1")
    s["plugin-settings-huge-iterations"] = with_settings("p", "ompl", "iterations = 9223372036854775807")
    s["plugin-settings-huge-budget"] = with_settings("p", "ompl", "time_budget = 1e300")
    s["plugin-settings-nan-budget"] = with_settings("p", "ompl", "time_budget = nan")
    s["plugin-settings-tiny-budget"] = with_settings("p", "ompl", "time_budget = 1e-300")
    s["plugin-settings-string"] = with_settings("p", "ompl", 'seed = "three"')
    s["plugin-settings-not-table"] = base("p") + '\n[plugins]\nompl = 3\n'
    s["plugin-settings-anthropic-retries"] = with_settings("p", "anthropic", "max_retries = 1000000")
    s["plugin-settings-anthropic-tokens"] = with_settings("p", "anthropic", "max_tokens = 9223372036854775807")
    s["plugin-settings-mpc"] = with_settings("p", "mpc", "x = 1")
    s["plugin-settings-recorded-missing"] = base("p") + ('\n[plugins]\nscene = "recorded"\n'
                                                         '[plugins.recorded]\nrecording = "/nonexistent.mcap"\n')
    s["plugin-settings-recorded-dev-zero"] = base("p") + ('\n[plugins]\nscene = "recorded"\n'
                                                          '[plugins.recorded]\nrecording = "/dev/zero"\n')
    # -- numbers
    s["coord-nan"] = base("nan", **{"start = [2.5, 4.0]": "start = [nan, 4.0]"})
    s["coord-inf"] = base("inf", **{"goal = [15.0, 4.0]": "goal = [inf, 4.0]"})
    s["coord-1e300"] = base("big", **{"goal = [15.0, 4.0]": "goal = [1e300, 4.0]"})
    s["workspace-1e300"] = base("big", **{"size = [20.0, 8.0]": "size = [1e300, 1e300]"})
    s["workspace-1e154"] = base("big", **{"size = [20.0, 8.0]": "size = [1e154, 1e154]"})
    s["workspace-1e7"] = base("big", **{"size = [20.0, 8.0]": "size = [1e7, 8.0]",
                                        "goal = [15.0, 4.0]": "goal = [9999990.0, 4.0]"})
    s["workspace-tiny"] = base("tiny", **{"size = [20.0, 8.0]": "size = [1e-9, 1e-9]"})
    s["workspace-negative"] = base("neg", **{"size = [20.0, 8.0]": "size = [-20.0, 8.0]"})
    s["radius-1e300"] = base("r", **{"robot_radius = 0.15": "robot_radius = 1e300"})
    s["radius-1e-300"] = base("r", **{"robot_radius = 0.15": "robot_radius = 1e-300",
                                      "safety_margin = 0.1": "safety_margin = 1e-300",
                                      "size = 1.5": "size = 1e-290"})
    s["size-1e300"] = base("s", **{"size = 1.5": "size = 1e300"})
    s["heading-1e300"] = base("h", **{"goal = [15.0, 4.0]": "goal = [15.0, 4.0]\nheading = 1e300"})
    s["heading-nan"] = base("h", **{"goal = [15.0, 4.0]": "goal = [15.0, 4.0]\nheading = nan"})
    s["int-overflow"] = base("i", **{"size = [20.0, 8.0]": "size = [99999999999999999999, 8.0]"})
    s["circle-radius-1e300"] = base("c") + '\n[[obstacles]]\ncircle = { center = [5.0, 1.0], radius = 1e300 }\n'
    s["circle-radius-1e-300"] = base("c") + '\n[[obstacles]]\ncircle = { center = [5.0, 1.0], radius = 1e-300 }\n'
    s["rect-angle-1e300"] = base("c") + '\n[[obstacles]]\nrectangle = { center = [5.0, 1.0], size = [1.0, 1.0], angle = 1e300 }\n'
    s["rect-zero"] = base("c") + '\n[[obstacles]]\nrectangle = { center = [5.0, 1.0], size = [0.0, 0.0] }\n'
    s["polygon-1e300"] = base("c") + '\n[[obstacles]]\npolygon = [[1e300, 1.0], [-1e300, 1.0], [0.0, 1e300]]\n'
    s["polygon-degenerate"] = base("c") + '\n[[obstacles]]\npolygon = [[5.0, 1.0], [6.0, 1.0], [7.0, 1.0]]\n'
    s["polygon-duplicate-vertices"] = base("c") + '\n[[obstacles]]\npolygon = [[5.0, 1.0], [5.0, 1.0], [6.0, 1.0], [6.0, 2.0]]\n'
    s["polygon-wrong-arity"] = base("c") + '\n[[obstacles]]\npolygon = [[5.0, 1.0, 3.0], [6.0, 1.0], [6.0, 2.0]]\n'
    s["polygon-tiny-coords"] = base("c") + '\n[[obstacles]]\npolygon = [[5.0, 1.0], [5.000000000000001, 1.0], [5.0, 1.000000000000001]]\n'
    s["hole-outside"] = base("c") + ('\n[[obstacles]]\npolygon = [[4.0, 0.5], [6.0, 0.5], [6.0, 2.0], [4.0, 2.0]]\n'
                                     'holes = [[[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]]]\n')
    # -- counts of geometry
    rng = random.Random(14)
    many = [base("many-obstacles")]
    for _ in range(20000):
        x, y = rng.uniform(0, 20), rng.uniform(0, 8)
        many.append(f"[[obstacles]]\ncircle = {{ center = [{x:.3f}, {y:.3f}], radius = 0.01 }}\n")
    s["obstacles-20000"] = "\n".join(many)
    n = 200000
    ring = ", ".join(f"[{10 + 0.5 * math.cos(2 * math.pi * k / n):.9f}, "
                     f"{1.5 + 0.5 * math.sin(2 * math.pi * k / n):.9f}]" for k in range(n))
    s["polygon-200k-vertices"] = base("poly") + f"\n[[obstacles]]\npolygon = [{ring}]\n"
    wall = ", ".join(f"[{20 * k / n:.6f}, {8 * (k % 2):.1f}]" for k in range(0, 60000))
    s["boundary-zigzag"] = base("zig", **{"size = [20.0, 8.0]": f"boundary = [{wall}]"})
    robots = "\n".join(f'[[team.robots]]\nid = "r{k}"\noffset = [{(k % 100) * 0.6:.1f}, '
                       f'{(k // 100) * 0.6:.1f}]' for k in range(3000))
    s["robots-3000"] = base("robots", **{'formation = "square"\nsize = 1.5\n': robots + "\n",
                                         "size = [20.0, 8.0]": "size = [200.0, 200.0]",
                                         "goal = [15.0, 4.0]": "goal = [150.0, 150.0]"})
    edges = ", ".join(f'["r{a % 4 + 1}", "r{(a + 1) % 4 + 1}"]' for a in range(200000))
    s["edges-200k"] = base("edges", **{"size = 1.5": f"size = 1.5\nedges = [{edges}]"})
    # -- structure
    s["deep-tables"] = base("deep") + "\n[params." + ".".join(["a"] * 5000) + "]\nx = 1\n"
    s["deep-arrays"] = base("deep") + "\nextra = " + "[" * 100000 + "]" * 100000 + "\n"
    s["deep-inline"] = base("deep") + "\nextra = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n"
    s["long-name"] = base("x" * 5_000_000)
    s["name-control-chars"] = base("x\\u001b[31mred\\u0007\\u0000")
    s["empty"] = ""
    s["only-bom"] = "\ufeff"
    s["bom-prefixed"] = "\ufeff" + base("bom")
    s["not-utf8"] = base("latin").encode("utf-8") + b"\n# caf\xe9\n"
    s["utf16"] = base("utf16").encode("utf-16")
    s["binary-png"] = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 40
    s["binary-random"] = bytes(random.Random(1).randrange(256) for _ in range(50000))
    s["null-bytes"] = base("nul").replace("hostile case", "a\x00b")
    s["toml-array-of-everything"] = base("t") + "\n[params]\nsim = [1, 2, 3]\n"
    s["params-not-table"] = base("t") + "\nparams = 3\n"
    s["workspace-string"] = base("w", **{"size = [20.0, 8.0]": 'size = "big"'})
    s["datetime-values"] = base("d", **{"robot_radius = 0.15": "robot_radius = 1979-05-27T07:32:00Z"})
    s["boolean-count"] = base("b", **{"size = 1.5": "size = 1.5\ncount = true"})
    s["moved-key"] = with_params("m", "path", "time_budget", "1.0")
    # -- maps
    maps = out / "maps"
    maps.mkdir(parents=True, exist_ok=True)
    (maps / "ok.pgm").write_bytes(b"P5\n40 20\n255\n" + bytes([254]) * 800)
    (maps / "garbage.pgm").write_bytes(b"P5\n" + bytes(random.Random(2).randrange(256) for _ in range(3000)))
    (maps / "huge-header.pgm").write_bytes(b"P5\n100000000 100000000\n255\n" + bytes(100))
    (maps / "medium-header.pgm").write_bytes(b"P5\n39000 1600\n255\n" + bytes(100))
    (maps / "truncated.pgm").write_bytes(b"P5\n400 200\n255\n" + bytes([254]) * 100)
    (maps / "not-an-image.png").write_bytes(b"hello, world\n" * 20)
    yaml = "image: {image}\nresolution: {res}\norigin: [{ox}, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    for name, image, res, ox in [("ok", "ok.pgm", "0.5", "0.0"), ("tiny-res", "ok.pgm", "1e-300", "0.0"),
                                 ("huge-res", "ok.pgm", "1e300", "0.0"), ("nan-res", "ok.pgm", ".nan", "0.0"),
                                 ("inf-origin", "ok.pgm", "0.5", ".inf"), ("garbage", "garbage.pgm", "0.5", "0.0"),
                                 ("huge-header", "huge-header.pgm", "0.5", "0.0"),
                                 ("medium-header", "medium-header.pgm", "0.05", "0.0"),
                                 ("truncated", "truncated.pgm", "0.05", "0.0"),
                                 ("not-an-image", "not-an-image.png", "0.5", "0.0"),
                                 ("dev-zero", "/dev/zero", "0.5", "0.0"),
                                 ("missing-image", "nope.pgm", "0.5", "0.0")]:
        (maps / f"{name}.yaml").write_text(yaml.format(image=image, res=res, ox=ox))
    (maps / "recursive.yaml").write_text("a: &a [*a]\n")
    (maps / "billion-laughs.yaml").write_text(
        'a: &a ["x","x","x","x","x","x","x","x","x"]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\n'
        'c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]\nd: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]\n'
        'e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]\nf: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]\n'
        'g: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f]\nimage: *g\nresolution: 0.5\norigin: [0,0,0]\n'
        'negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n')
    (maps / "python-tag.yaml").write_text("image: !!python/object/apply:os.system ['true']\n")
    (maps / "deep.yaml").write_text("image: " + "[" * 50000 + "]" * 50000 + "\n")
    (maps / "moving.map").write_text("type octile\nheight 2000000000\nwidth 2000000000\nmap\n....\n")
    (maps / "moving-bad-rows.map").write_text("type octile\nheight 3\nwidth 4\nmap\n....\n..\n")
    task_small = {"start = [2.5, 4.0]": "start = [5.0, 5.0]", "goal = [15.0, 4.0]": "goal = [15.0, 5.0]"}
    for m in ["ok.yaml", "tiny-res.yaml", "huge-res.yaml", "nan-res.yaml", "inf-origin.yaml",
              "garbage.yaml", "huge-header.yaml", "medium-header.yaml", "truncated.yaml",
              "not-an-image.yaml", "dev-zero.yaml", "missing-image.yaml", "recursive.yaml",
              "billion-laughs.yaml", "python-tag.yaml", "deep.yaml", "moving.map",
              "moving-bad-rows.map", "/dev/zero", ""]:
        ref = m if m.startswith("/") else f"maps/{m}"
        s[f"map-{Path(m).name or 'directory'}"] = base(
            f"map-{m}", **{"size = [20.0, 8.0]": f'map = "{ref}"'}, **task_small)
    s["map-resolution-1e-300"] = base("m", **{"size = [20.0, 8.0]": 'map = "maps/moving-bad-rows.map"\nresolution = 1e-300'})
    s["map-simplify-1e300"] = base("m", **{"size = [20.0, 8.0]": 'map = "maps/ok.yaml"\nsimplify = 1e300'}, **task_small)
    s["map-simplify-tiny"] = base("m", **{"size = [20.0, 8.0]": 'map = "maps/ok.yaml"\nsimplify = 1e-300'}, **task_small)
    return s


def plan_base() -> dict:
    """A plan of the open-room task: the formation at the start, then at the goal."""
    start = {"r1": [3.25, 4.75], "r2": [1.75, 4.75], "r3": [1.75, 3.25], "r4": [3.25, 3.25]}
    stations = []
    for k in range(31):
        dx = 12.5 * k / 30
        stations.append({"positions": {r: [p[0] + dx, p[1]] for r, p in start.items()},
                         "groups": [["r1", "r2", "r3", "r4"]], "t": 1.2 * k})
    return {"scenario": "open-room", "robots": ["r1", "r2", "r3", "r4"], "stations": stations}


def plans() -> dict[str, bytes | str]:
    p: dict[str, bytes | str] = {}

    def edit(name, fn):
        data = plan_base()
        fn(data)
        p[name] = json.dumps(data)

    p["ok"] = json.dumps(plan_base())
    edit("times-400mps", lambda d: [s.update(t=0.001 * k) for k, s in enumerate(d["stations"])])
    edit("time-nan", lambda d: d["stations"][5].update(t=float("nan")))
    edit("time-negative", lambda d: [s.update(t=-1.0 - k) for k, s in enumerate(d["stations"])])
    edit("time-not-from-zero", lambda d: [s.update(t=s["t"] + 5) for s in d["stations"]])
    edit("time-equal", lambda d: d["stations"][3].update(t=d["stations"][2]["t"]))
    edit("time-string", lambda d: d["stations"][3].update(t="soon"))
    edit("time-1e300", lambda d: d["stations"][-1].update(t=1e300))
    edit("time-missing-some", lambda d: d["stations"][3].pop("t"))
    edit("time-bool", lambda d: d["stations"][3].update(t=True))
    edit("turn-too-fast", lambda d: d["stations"][10]["positions"].update(
        r1=[d["stations"][10]["positions"]["r1"][0], 6.5]))
    edit("accel-too-high", lambda d: [s.update(t=0.0 if k == 0 else 5.0 + 0.5 * k) for k, s in enumerate(d["stations"])])
    edit("positions-nan", lambda d: d["stations"][4]["positions"].update(r1=[float("nan"), 1.0]))
    edit("positions-inf", lambda d: d["stations"][4]["positions"].update(r1=[float("inf"), 1.0]))
    edit("positions-1e300", lambda d: d["stations"][4]["positions"].update(r1=[1e300, -1e300]))
    edit("positions-3d", lambda d: d["stations"][4]["positions"].update(r1=[1.0, 2.0, 3.0]))
    edit("positions-string", lambda d: d["stations"][4]["positions"].update(r1="here"))
    edit("positions-dict", lambda d: d["stations"][4]["positions"].update(r1={"x": 1}))
    edit("positions-unknown-robot", lambda d: d["stations"][4]["positions"].update(r9=[1.0, 1.0]))
    edit("positions-missing-robot", lambda d: d["stations"][4]["positions"].pop("r2"))
    edit("positions-list", lambda d: d["stations"][4].update(positions=[[1, 2]] * 4))
    edit("robots-duplicate", lambda d: d.update(robots=["r1", "r1", "r3", "r4"]))
    edit("robots-unknown", lambda d: d.update(robots=["a", "b", "c", "d"]))
    edit("robots-not-list", lambda d: d.update(robots="r1"))
    edit("robots-ints", lambda d: d.update(robots=[1, 2, 3, 4]))
    edit("robots-nested", lambda d: d.update(robots=[["r1"], {"r2": 1}, None, 3.5]))
    edit("stations-empty", lambda d: d.update(stations=[]))
    edit("stations-one", lambda d: d.update(stations=d["stations"][:1]))
    edit("stations-null", lambda d: d.update(stations=None))
    edit("stations-dict", lambda d: d.update(stations={"a": 1}))
    edit("stations-of-numbers", lambda d: d.update(stations=[1, 2, 3]))
    edit("groups-unknown", lambda d: d["stations"][4].update(groups=[["r1", "zz"], ["r2", "r3", "r4"]]))
    edit("groups-overlap", lambda d: d["stations"][4].update(groups=[["r1", "r2"], ["r2", "r3", "r4"]]))
    edit("groups-string", lambda d: d["stations"][4].update(groups="all"))
    edit("groups-empty", lambda d: d["stations"][4].update(groups=[[]]))
    edit("groups-deep", lambda d: d["stations"][4].update(groups=[[[["r1"]]]]))
    edit("no-robots-key", lambda d: d.pop("robots"))
    edit("radius-string", lambda d: d.update(robot_radius="big"))
    edit("radius-negative", lambda d: d.update(robot_radius=-1.0, safety_margin=-1.0))
    data = plan_base()
    last = data["stations"][-1]
    data["stations"] = [dict(last, t=float(k)) for k in range(200000)]
    p["stations-200k"] = json.dumps(data)
    data = plan_base()
    data["robots"] = [f"r{k}" for k in range(200000)]
    p["robots-200k"] = json.dumps(data)
    p["deep-arrays"] = "[" * 200000 + "]" * 200000
    p["deep-objects"] = '{"a":' * 100000 + "1" + "}" * 100000
    p["deep-in-station"] = json.dumps(plan_base()).replace('"t": 0.0', '"t": ' + "[" * 50000 + "]" * 50000, 1)
    p["number-1e400"] = json.dumps(plan_base()).replace('"t": 1.2', '"t": 1e400', 1)
    p["huge-int"] = json.dumps(plan_base()).replace('"t": 1.2', '"t": ' + "9" * 5000, 1)
    p["nan-literal"] = json.dumps(plan_base()).replace('"t": 1.2', '"t": NaN', 1)
    p["infinity-literal"] = json.dumps(plan_base()).replace('"t": 1.2', '"t": -Infinity', 1)
    p["empty"] = ""
    p["array-top"] = "[1, 2, 3]"
    p["string-top"] = '"plan"'
    p["null-top"] = "null"
    p["not-utf8"] = json.dumps(plan_base()).encode() + b"\xff\xfe"
    p["utf16"] = json.dumps(plan_base()).encode("utf-16")
    p["bom"] = "\ufeff" + json.dumps(plan_base())
    p["binary-png"] = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 40
    p["binary-zeros"] = bytes(10000)
    p["duplicate-keys"] = '{"robots": ["r1"], "robots": ["r1","r2","r3","r4"], "stations": []}'
    p["trailing-garbage"] = json.dumps(plan_base()) + "}}}"
    p["surrogates"] = '{"robots": ["\\ud800"], "stations": []}'
    return p


def main(out: Path) -> None:
    (out / "scenarios").mkdir(parents=True, exist_ok=True)
    (out / "plans").mkdir(parents=True, exist_ok=True)
    lines = []
    for kind, items, suffix in (("scenarios", scenarios(out / "scenarios"), ".toml"),
                                ("plans", plans(), ".json")):
        for name, content in items.items():
            path = out / kind / (name + suffix)
            if isinstance(content, str):
                path.write_text(content, encoding="utf-8", errors="surrogatepass")
            else:
                path.write_bytes(content)
            lines.append(f"{kind}/{path.name}")
    (out / "MANIFEST.txt").write_text("\n".join(lines) + "\n")
    print(f"{len(lines)} files in {out}")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "hostile-corpus"))
