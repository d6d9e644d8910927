"""The eflux command: help everywhere, plugin listing, the stable plan file, exit codes."""

from __future__ import annotations

import json

import pytest

from eflux_core import __version__
from eflux_core.kernel.contracts import STAGES


def _commands() -> list[str]:
    """Every command and sub-command of the real parser, so new ones are covered."""
    from eflux_cli.main import build_parser
    from eflux_runtime.plugins import load_registry

    out = []

    def walk(parser, prefix):
        for action in parser._subparsers._group_actions if parser._subparsers else ():
            for name, sub in action.choices.items():
                out.append(f"{prefix} {name}".strip())
                walk(sub, f"{prefix} {name}")

    walk(build_parser(load_registry(autoload=False)), "")
    return out


COMMANDS = _commands()


def test_version(eflux):
    result = eflux("--version")
    assert result.returncode == 0 and result.stdout.strip() == f"eflux {__version__}"


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(eflux, command):
    result = eflux(*command.split(), "--help")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage: eflux")
    assert len(result.stdout.splitlines()) > 4


def test_no_command_prints_help_and_exits_2(eflux):
    result = eflux()
    assert result.returncode == 2 and "COMMAND" in result.stdout


def test_plugins_lists_every_stage_id_and_the_defaults(eflux):
    result = eflux("plugins")
    assert result.returncode == 0
    for stage, default in [("path", "ompl"), ("analysis", "geometric"), ("refine", "casadi"),
                           ("timing", "time-optimal"), ("tracking", "mpc")]:
        assert [stage, "*", default] in _stage_rows(result.stdout), stage
    data = json.loads(eflux("plugins", "--json").stdout)
    assert data["stages"]["scene"]["default"] == "geometric"
    assert "geometric" in data["stages"]["scene"]["ids"]
    names = {p["name"] for p in data["plugins"]}
    assert {"ompl_path", "geometric_validator", "casadi_refiner"} <= names


def _stage_rows(listing: str) -> list[list[str]]:
    """[stage, mark, id] of every implementation line of `eflux plugins`; a line that
    continues a stage's list leaves its stage column blank."""
    rows, stage = [], None
    for line in listing.splitlines():
        words = line.split()
        if not words:
            continue
        if words[0] in STAGES:
            stage, words = words[0], words[1:]
        elif not line.startswith(" " * 6):
            stage = None
        if stage is not None and words:
            mark = "*" if words[0] == "*" else ""
            rows.append([stage, mark, words[1] if mark else words[0]])
    return rows


def test_plan_writes_the_stable_plan_file(eflux, corridor_file, tmp_path):
    plan = tmp_path / "plan.json"
    result = eflux("plan", corridor_file, "--plan-json", plan, "-o", tmp_path / "r.mcap", "-q")
    assert result.returncode == 0, result.stderr
    data = json.loads(plan.read_text())
    assert set(data) == {"scenario", "admissible", "robot_radius", "safety_margin", "robots",
                         "stations"}
    assert data["scenario"] == "test-corridor" and data["admissible"] is True
    assert data["robots"] == ["r1", "r2", "r3", "r4"]
    first, last = data["stations"][0], data["stations"][-1]
    assert first["t"] == 0.0 and last["t"] > 0
    assert set(first) == {"t", "positions", "groups"}
    assert set(first["positions"]) == set(data["robots"])
    assert first["groups"] == [data["robots"]]
    times = [s["t"] for s in data["stations"]]
    assert times == sorted(times) and len(set(times)) == len(times)
    assert "admissible plan" in result.stdout and "T_plan" in result.stdout
    assert result.stderr == ""  # -q after the command silences progress


def test_unknown_plugin_id_is_exit_2_listing_the_known(eflux, corridor_file):
    result = eflux("plan", corridor_file, "--use", "scene=nope", "--no-record")
    assert result.returncode == 2
    assert "unknown scene implementation 'nope'" in result.stderr and "geometric" in result.stderr
    bad = eflux("plan", corridor_file, "--use", "scene:nope", "--no-record")
    assert bad.returncode == 2 and "expected STAGE=ID" in bad.stderr


def test_an_impossible_task_fails_with_exit_1_and_is_recorded(eflux, write_scenario, tmp_path):
    from conftest import CORRIDOR

    from eflux_recordings.reader import read

    dam = '[[obstacles]]\nid = "dam"\nrectangle = { center = [14.0, 4.0], size = [0.6, 8.0] }\n'
    path = write_scenario(CORRIDOR.replace("[team]", dam + "[team]"))
    run = tmp_path / "r.mcap"
    result = eflux("plan", path, "-o", run)
    assert result.returncode == 1
    assert "a single robot of radius r with margin δ" in result.stderr
    assert "cannot get from the start (2.5, 4) to the goal (17.5, 4)" in result.stderr
    assert "Traceback" not in result.stderr
    recording = read(run)
    assert recording.complete
    failure = recording.last("stage_failed").payload
    assert failure.stage == "path" and failure.reason == "NoPathFound"
    assert recording.last("run_finished").payload.outcome == "no_path"
