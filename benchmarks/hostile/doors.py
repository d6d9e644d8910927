"""Hostile inputs through every door but the scenario's body (which make_corpus.py covers):
map files (ROS YAML and image, MovingAI), `--param`, `--option`, `eflux.toml` and its
`[plugins.<id>]` tables, the numeric flags of plan/run/launch/goal/coordinator/sim/
tracker/ros2, seeds, names (team names, robot ids), key files, special files (FIFO,
device, directory, sparse huge files) and recordings (zstd bombs).

    python benchmarks/hostile/doors.py OUT_DIR [--seed N] [--sample K]

Each case is generated, not kept: `cases(root, rng)` writes the files a case needs under
`root` and yields (door, name, argv, cwd). Random values are drawn from `rng`, so a seed
gives another corpus of the same shape. `benchmarks/hostile_doors.py` runs them.
"""

from __future__ import annotations

import io
import os
import random
import struct
import sys
import zlib
from collections.abc import Iterator
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from make_corpus import BASE, team_and_task  # noqa: E402

NUMBERS = ["nan", "inf", "-inf", "1e300", "-1e300", "-1", "0", "1e9", "2**64", "1e-300",
           "18446744073709551616", "340282366920938463463374607431768211456", "'x'", "true",
           "[1, 2]", "{a = 1}", "9" * 5000]
FLAG_NUMBERS = ["nan", "inf", "-inf", "1e300", "-1", "0", "1e-300", "x", "", "1e9",
                "18446744073709551616", "0x10", "9" * 5000]
NAMES = ["..", ".", "**", "*", "r/../x", "$(id)", "a b", "", "-x", "é", "x" * 300, "a/b",
         "r1\nr2", "@", "../../etc", "~", "r$", "a:b", "\x00"]

# what the Θ sections and plugin settings hold, to aim values at real keys
PARAMS = {
    "limits": ["v_max", "a_max", "omega_max", "cruise_fraction"],
    "planning": ["attempts", "refine", "local_fix_violations"],
    "analysis": ["ray_range", "ray_pairs", "measure_step", "cross_section_range"],
    "waypoints": ["station_spacing"],
    "path": ["turn_spacing", "straight_spacing"],
    "refine": ["trust_region", "max_iterations", "slack_weight"],
    "tracking": ["rate", "horizon", "late_after", "max_iterations"],
    "sim": ["seed", "time_limit", "substeps", "deadlock_time", "sensing_noise"],
    "strategy": ["lead_in", "max_distortion"],
    "validation": ["endpoint_tolerance", "turn_limit"],
}
SETTINGS = {
    "ompl": ["iterations", "time_budget", "simplify_time", "cost_threshold", "seed"],
    "time-optimal": ["reference_fraction"],
    "sf": ["knots", "knot_time", "commit", "iterations", "trust_region", "lead", "stall_time"],
    "vrb": ["attraction", "obstacle_range", "station_spacing", "turn_window", "heading_gain"],
    "deform": ["width_step", "lookahead", "line_spacing", "station_spacing"],
    "anthropic": ["temperature", "retries", "scene_radius", "deadline"],
}
NAVIGATOR = {"sf": "sf", "vrb": "vrb", "deform": "deform"}
#: what the recording's zstd bomb inflates to (its file is about 1/30000 of it)
BOMB_BYTES = 1024**3


def scenario(root: Path, name: str, extra: str = "") -> Path:
    path = root / f"{name}.toml"
    path.write_text(BASE.format(name=name) + extra)
    return path


def png(width: int, height: int, rows: list[bytes] | None = None, *, cut: int | None = None,
        color: int = 0) -> bytes:
    """A grey PNG; `rows` (raw, filter byte included) or white; `cut` truncates the IDAT."""
    raw = b"".join(rows) if rows is not None else b"".join(
        b"\x00" + b"\xff" * width for _ in range(height))
    data = zlib.compress(raw, 9)
    if cut is not None:
        data = data[:cut]

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(
            ">I", zlib.crc32(kind + body) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 8, color, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", data) + chunk(b"IEND", b"")


def ros_yaml(image: str, **over: str) -> str:
    keys = {"image": image, "resolution": "0.05", "origin": "[0.0, 0.0, 0.0]", "negate": "0",
            "occupied_thresh": "0.65", "free_thresh": "0.196"}
    keys.update(over)
    return "".join(f"{k}: {v}\n" for k, v in keys.items())


def map_scenario(root: Path, name: str, map_file: str, extra_ws: str = "") -> Path:
    text = (f'name = "{name}"\n[workspace]\nmap = "{map_file}"\n{extra_ws}\n'
            + team_and_task(size=1.0, start="[2.0, 2.0]", goal="[8.0, 8.0]"))
    path = root / f"{name}.toml"
    path.write_text(text)
    return path


def speckle_rows(rng: random.Random, width: int, height: int, fraction: float) -> list[bytes]:
    rows = []
    for _ in range(height):
        row = bytearray(b"\xff" * width)
        for i in range(width):
            if rng.random() < fraction:
                row[i] = 0
        rows.append(b"\x00" + bytes(row))
    return rows


def map_cases(root: Path, rng: random.Random) -> Iterator[tuple]:
    d = root / "maps"
    d.mkdir(exist_ok=True)
    (d / "ok.png").write_bytes(png(200, 200))
    alias = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    for k in range(2, 9):
        alias += f"{chr(97 + k)}: &{chr(97 + k)} [" + ",".join([f"*{chr(96 + k)}"] * 9) + "]\n"
    yamls = {
        "laughs-image": alias + ros_yaml("*i"),
        "laughs-origin": alias + ros_yaml("ok.png", origin="*h"),
        "laughs-negate": alias + ros_yaml("ok.png", negate="*h"),
        "alias-simple": "x: &x 0.05\n" + ros_yaml("ok.png", resolution="*x"),
        "resolution-huge": ros_yaml("ok.png", resolution="1e300"),
        "resolution-tiny": ros_yaml("ok.png", resolution="1e-300"),
        "resolution-nan": ros_yaml("ok.png", resolution=".nan"),
        "origin-huge": ros_yaml("ok.png", origin="[1e300, 1e300, 0]"),
        "origin-inf": ros_yaml("ok.png", origin="[.inf, 0, 0]"),
        "yaw-huge": ros_yaml("ok.png", origin="[0, 0, 1e300]"),
        "threshold-nan": ros_yaml("ok.png", occupied_thresh=".nan"),
        "image-dir": ros_yaml("."),
        "image-dev": ros_yaml("/dev/zero"),
        "image-eps": ros_yaml("eps.png"),
        "image-truncated": ros_yaml("truncated.png"),
        "image-cut-rows": ros_yaml("cut-rows.png"),
        "image-huge-header": ros_yaml("huge.png"),
        "image-bomb-header": ros_yaml("bomb.png"),
        "image-gif": ros_yaml("img.gif"),
        "mode-bad": ros_yaml("ok.png") + "mode: [1, 2]\n",
        "tags": "!!python/object:os.system\n" + ros_yaml("ok.png"),
        "deep": "[" * 100_000 + "]" * 100_000 + "\n",
        "binary": "\x00\x01\x02garbage\xff",
    }
    (d / "eps.png").write_bytes(b"%!PS-Adobe-3.0 EPSF-3.0\n%%BoundingBox: 0 0 10 10\nshowpage\n")
    (d / "truncated.png").write_bytes(png(200, 200)[:300])
    rows = [b"\x00" + b"\xff" * 200 for _ in range(150)]
    (d / "cut-rows.png").write_bytes(png(200, 200, rows))
    (d / "huge.png").write_bytes(png(100_000, 100_000, rows=[], cut=0))
    (d / "bomb.png").write_bytes(png(9000, 9000, rows=[], cut=0))
    (d / "img.gif").write_bytes(b"GIF89a\x0a\x00\x0a\x00\x00\x00\x00;")
    for name, text in yamls.items():
        (d / f"{name}.yaml").write_text(text, errors="surrogateescape") if "\xff" not in text \
            else (d / f"{name}.yaml").write_bytes(text.encode("latin-1"))
        yield "map", name, ["scenario", "check", str(map_scenario(d, f"s-{name}", f"{name}.yaml"))]
    # MovingAI
    movingai = {
        "mai-huge-header": "type octile\nheight 99999999\nwidth 99999999\nmap\n",
        "mai-negative": "type octile\nheight -5\nwidth 5\nmap\n",
        "mai-short": "type octile\nheight 10\nwidth 10\nmap\n" + "." * 10 + "\n",
        "mai-binary": "type octile\nheight 2\nwidth 2\nmap\n\x00\xff\n..\n",
        "mai-long-line": "type octile\nheight 1\nwidth 1\nmap\n" + "." * 10_000_000 + "\n",
    }
    for name, text in movingai.items():
        (d / f"{name}.map").write_bytes(text.encode("latin-1"))
        yield "map", name, ["scenario", "check", str(map_scenario(
            d, f"s-{name}", f"{name}.map", "resolution = 0.5"))]
    sparse = d / "sparse.map"
    with open(sparse, "wb") as f:
        f.truncate(2 * 1024**3)
    yield "map", "mai-sparse", ["scenario", "check", str(map_scenario(
        d, "s-mai-sparse", "sparse.map", "resolution = 0.5"))]
    sparse_yaml = d / "sparse.yaml"
    with open(sparse_yaml, "wb") as f:
        f.truncate(2 * 1024**3)
    yield "map", "yaml-sparse", ["scenario", "check", str(map_scenario(d, "s-yaml-sparse",
                                                                       "sparse.yaml"))]
    for name, target in (("map-fifo.yaml", None), ("map-dev.yaml", "/dev/zero")):
        p = d / name
        if target:
            p.symlink_to(target)
        else:
            os.mkfifo(p)
        yield "special", name, ["scenario", "check", str(map_scenario(d, f"s-{p.stem}", name))]
    # a speckled grid of 400 x 400 (small enough for CI): cleaned, it plans
    (d / "speckle.png").write_bytes(png(400, 400, speckle_rows(rng, 400, 400, 0.03)))
    (d / "speckle.yaml").write_text(ros_yaml("speckle.png", resolution="0.025"))
    yield "map", "speckle-400", ["plan", str(map_scenario(d, "s-speckle", "speckle.yaml")),
                                 "--no-record", "-q"]


def param_cases(root: Path, rng: random.Random) -> Iterator[tuple]:
    s = str(scenario(root, "base"))
    for section, keys in PARAMS.items():
        for key in keys:
            for value in rng.sample(NUMBERS, 3):
                yield "param", f"{section}.{key}={value[:12]}", [
                    "plan", s, "--no-record", "-q", "--param", f"{section}.{key}={value}"]
    for text in ("limits", "limits.=1", ".v_max=1", "x" * 100_000 + "=1", "limits.v_max",
                 "limits.v_max=" + "[" * 10_000):
        yield "param", f"shape {text[:12]}", ["plan", s, "--no-record", "-q", "--param", text]


def option_cases(root: Path, rng: random.Random) -> Iterator[tuple]:
    s = str(scenario(root, "base-opt"))
    for plugin, keys in SETTINGS.items():
        for key in keys:
            for value in rng.sample(NUMBERS, 2):
                argv = ["plan", s, "--no-record", "-q", "--option", f"{plugin}.{key}={value}"]
                if plugin in NAVIGATOR:
                    argv = ["run", s, "--no-record", "-q", "--use", f"navigation={plugin}",
                            "--option", f"{plugin}.{key}={value}"]
                yield "option", f"{plugin}.{key}={value[:12]}", argv
    levels = "[" + ", ".join(["0.5"] * 20_000) + "]"  # an argument holds at most 128 KB
    yield "option", "deform.compress_levels=20000", [
        "run", s, "--no-record", "-q", "--use", "navigation=deform", "--option",
        f"deform.compress_levels={levels}"]
    yield "option", "deform.compress_levels=[nan]", [
        "run", s, "--no-record", "-q", "--use", "navigation=deform", "--option",
        "deform.compress_levels=[nan]"]


def project_cases(root: Path, rng: random.Random) -> Iterator[tuple]:
    bodies = {
        "plugin-singular": "[plugin]\nscene = 'geometric'\n",
        "params-table": "[params.limits]\nv_max = 1.0\n",
        "plugns": "[plugns]\nscene = 'geometric'\n",
        "ompl-nan": "[plugins.ompl]\ntime_budget = nan\n",
        "ompl-seed-huge": "[plugins.ompl]\nseed = 18446744073709551616\n",
        "sf-knots": "[plugins.sf]\nknots = 1000000000\n",
        "unknown-id": "[plugins.omlp]\nseed = 1\n",
        "binary": "\x00\xff\xfe garbage",
        "deep": "a = " + "[" * 50_000 + "]" * 50_000 + "\n",
        "stage-bad": "[plugins]\nscene = 5\n",
    }
    for name, body in bodies.items():
        d = root / "projects" / name
        d.mkdir(parents=True, exist_ok=True)
        (d / "eflux.toml").write_bytes(body.encode("utf-8", "surrogateescape")
                                       if "\xff" not in body else body.encode("latin-1"))
        scenario(d, "p")
        yield "project", name, ["plan", "p.toml", "--no-record", "-q"], d
    for name, kind in (("fifo", "fifo"), ("dev", "dev"), ("dir", "dir"), ("sparse", "sparse")):
        d = root / "projects" / f"special-{name}"
        d.mkdir(parents=True, exist_ok=True)
        p = d / "eflux.toml"
        if kind == "fifo":
            os.mkfifo(p)
        elif kind == "dev":
            p.symlink_to("/dev/zero")
        elif kind == "dir":
            p.mkdir()
        else:
            with open(p, "wb") as f:
                f.truncate(2 * 1024**3)
        scenario(d, "p")
        yield "special", f"eflux.toml {name}", ["plan", "p.toml", "--no-record", "-q"], d


def scenario_table_cases(root: Path, rng: random.Random) -> Iterator[tuple]:
    for plugin, keys in SETTINGS.items():
        key = rng.choice(keys)
        value = rng.choice(["nan", "inf", "1e300", "-1", "18446744073709551616"])
        path = scenario(root, f"tab-{plugin}-{key}", f"\n[plugins.{plugin}]\n{key} = {value}\n")
        argv = ["plan", str(path), "--no-record", "-q"]
        if plugin in NAVIGATOR:
            argv = ["run", str(path), "--no-record", "-q", "--use", f"navigation={plugin}"]
        yield "plugins-table", f"{plugin}.{key}={value[:12]}", argv
    for rid in rng.sample(NAMES, 8):
        esc = rid.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace(
            "\x00", "\\u0000")
        path = scenario(root, f"ids-{abs(hash(rid)) % 10**8}", "").read_text().replace(
            'size = 1.5\n', f'size = 1.5\nids = ["{esc}", "b", "c", "d"]\n')
        p = root / f"ids-{abs(hash(rid)) % 10**8}.toml"
        p.write_text(path)
        yield "name", f"scenario id {rid[:12]!r}", ["scenario", "check", str(p)]


def flag_cases(root: Path, rng: random.Random) -> Iterator[tuple]:
    s = str(scenario(root, "base-flags"))
    quick = ["--connect", "tcp/127.0.0.1:1"]
    flags = [
        ("plan", ["plan", s, "--no-record", "-q"], ["--seed", "--attempts"]),
        ("run", ["run", s, "--no-record", "-q"], ["--seed", "--attempts", "--pace"]),
        ("goal", ["goal", "5", "4", "--team", "t", *quick], ["--timeout", "--lease"]),
        ("coordinator", ["coordinator", s, "--team", "t", "--no-record", *quick],
         ["--start-timeout", "--state-timeout", "--lead", "--lease"]),
        ("sim", ["sim", s, "--team", "t", *quick], ["--step-timeout", "--seed", "--lease"]),
        ("tracker", ["tracker", s, "--robot", "r1", "--team", "t", *quick], ["--lease"]),
        ("launch", ["launch", s, "--no-record"], ["--lease", "--trackers", "--port"]),
        ("ros2", ["tracker", s, "--robot", "r1", "--team", "t", "--ros2", *quick],
         ["--ros2-lease", "--ros2-domain"]),
        ("render", ["render", "none.mcap", "-o", str(root / "x.png")],
         ["--fps", "--speed", "--snapshots"]),
    ]
    for door, argv, names in flags:
        for flag in names:
            for value in rng.sample(FLAG_NUMBERS, 3):
                yield "flag", f"{door} {flag} {value[:12]}", argv + [f"{flag}={value}"]
    for value in ("nan", "inf", "1e300"):
        yield "flag", f"goal x={value}", ["goal", value, "1", "--team", "t", *quick,
                                          "--timeout", "1"]
    for robot in ("r9@nan,1", "r9@1,inf", "r9@1e300,1", "**@1,1", "r9@1,2,3,4", "r9@", "@1,1",
                  "$(id)@1,1"):
        yield "flag", f"launch --robot {robot}", ["launch", s, "--no-record", "--robot", robot]
    for offset in ("r1=1.2.3,4", "r1=nan,1", "r1=1,2,3,4", "**=1,1", "r1=", "r1=1e300,1"):
        yield "flag", f"--ros2-offset {offset}", ["tracker", s, "--robot", "r1", "--team", "t",
                                                  "--ros2", "--ros2-offset", offset, *quick]
    for topic in ("{robot}/odom/{robot}/{}", "/odom", "/{robot}/{x}", "/{robot}/" + "a" * 5000,
                  "{robot}"):
        yield "flag", f"--ros2-pose-topic {topic[:16]}", [
            "tracker", s, "--robot", "r1", "--team", "t", "--ros2", "--ros2-pose-topic", topic,
            *quick]
    for name in rng.sample(NAMES, 10):
        yield "name", f"team {name[:12]!r}", ["goal", "1", "1", "--team", name, *quick,
                                              "--timeout", "1"]
        yield "name", f"tracker robot {name[:12]!r}", [
            "tracker", s, "--robot", name, "--team", "t", *quick]
    for name in ("..", ".", "../x", "a/b", "", "x" * 300, "-", "$(id)"):
        yield "name", f"team init {name[:12]!r}", ["team", "init", name, "--keys",
                                                   str(root / "k" / "keys")] if name == "-" \
            else ["team", "init", name]


def key_cases(root: Path, rng: random.Random) -> Iterator[tuple]:
    contents = {
        "garbage": bytes(rng.randrange(256) for _ in range(400)),
        "empty": b"",
        "text": b"hello\n",
        "huge-line": b"ssh-ed25519 " + b"A" * 3_000_000 + b"\n",
    }
    for which in ("team.pub", "authorized_operators", "team.key", "operator.key"):
        for name, data in contents.items():
            d = root / "keys" / f"{which}-{name}"
            d.mkdir(parents=True, exist_ok=True)
            p = d / which
            p.write_bytes(data)
            p.chmod(0o600)
            yield "key", f"{which} {name}", ["team", "show", "t", "--keys", str(d)]
        d = root / "keys" / f"{which}-dev"
        d.mkdir(parents=True, exist_ok=True)
        (d / which).symlink_to("/dev/zero")
        yield "special", f"{which} /dev/zero", ["team", "show", "t", "--keys", str(d)]
        d = root / "keys" / f"{which}-fifo"
        d.mkdir(parents=True, exist_ok=True)
        os.mkfifo(d / which)
        yield "special", f"{which} fifo", ["team", "show", "t", "--keys", str(d)]


def special_cases(root: Path, rng: random.Random) -> Iterator[tuple]:
    d = root / "special"
    d.mkdir(exist_ok=True)
    os.mkfifo(d / "fifo.toml")
    (d / "zero.toml").symlink_to("/dev/zero")
    (d / "urandom.toml").symlink_to("/dev/urandom")
    (d / "dir.toml").mkdir()
    with open(d / "sparse.toml", "wb") as f:
        f.truncate(2 * 1024**3)
    os.mkfifo(d / "fifo.mcap")
    (d / "zero.mcap").symlink_to("/dev/zero")
    os.mkfifo(d / "fifo.json")
    (d / "zero.json").symlink_to("/dev/zero")
    ok = str(scenario(d, "ok"))
    for name in ("fifo.toml", "zero.toml", "urandom.toml", "dir.toml", "sparse.toml"):
        yield "special", f"scenario {name}", ["scenario", "check", str(d / name)]
        yield "special", f"plan {name}", ["plan", str(d / name), "--no-record", "-q"]
    for name in ("fifo.mcap", "zero.mcap"):
        for command in ("inspect", "audit", "replay"):
            yield "special", f"{command} {name}", [command, str(d / name)]
    for name in ("fifo.json", "zero.json"):
        yield "special", f"check-plan {name}", ["check-plan", ok, str(d / name)]


def zstd_bomb(size: int) -> bytes:
    """An MCAP file whose one zstd chunk inflates to `size` bytes of a JSON message."""
    import zstandard
    from mcap.writer import CompressionType, Writer

    buffer = io.BytesIO()
    writer = Writer(buffer, compression=CompressionType.ZSTD, chunk_size=2 * size)
    writer.start(profile="", library="hostile")
    schema = writer.register_schema("eflux.x", "jsonschema", b"{}")
    channel = writer.register_channel("/eflux/x", "json", schema)
    writer.add_message(channel, 0, b" " * size, 0)
    writer.finish()
    del zstandard
    return buffer.getvalue()


def recording_cases(root: Path, rng: random.Random) -> Iterator[tuple]:
    d = root / "recordings"
    d.mkdir(exist_ok=True)
    bomb = d / "bomb.mcap"
    bomb.write_bytes(zstd_bomb(BOMB_BYTES))
    for command in ("inspect", "audit", "replay"):
        yield "recording", f"{command} zstd bomb", [command, str(bomb)]
    yield "recording", "render zstd bomb", ["render", str(bomb), "-o", str(d / "b.png")]
    junk = d / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + bytes(rng.randrange(256) for _ in range(5000)))
    for command in ("inspect", "audit"):
        yield "recording", f"{command} junk", [command, str(junk)]


GENERATORS = (map_cases, param_cases, option_cases, project_cases, scenario_table_cases,
              flag_cases, key_cases, special_cases, recording_cases)


def cases(root: Path, rng: random.Random) -> list[tuple]:
    """Every case as (door, name, argv, cwd or None)."""
    out = []
    for generate in GENERATORS:
        for case in generate(root, rng):
            out.append(case if len(case) == 4 else (*case, None))
    return out


if __name__ == "__main__":
    root = Path(sys.argv[1])
    root.mkdir(parents=True, exist_ok=True)
    for door, name, _, _ in cases(root, random.Random(1)):
        print(f"{door:12s} {name}")
