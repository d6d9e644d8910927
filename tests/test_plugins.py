"""Plugins: registration by id, selection per stage, third-party plugins by entry point."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from conftest import CORRIDOR, REPO

from eflux_core.inputs import scenario
from eflux_core.kernel.contracts import DEFAULT_IDS, STAGES, Registration
from eflux_core.kernel.errors import PluginError
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.kernel.registry import AUTOLOAD_ENV
from eflux_runtime.plugins import load_registry


def test_every_stage_has_its_default_registered():
    registry = load_registry(autoload=False)
    selected = registry.select({})
    for stage in STAGES:
        assert selected[stage] is not None, stage
        assert selected[stage].id == DEFAULT_IDS[stage]


def test_unknown_id_lists_the_known_ones():
    registry = load_registry(autoload=False)
    with pytest.raises(PluginError) as info:
        registry.select({"path": "omlp"})
    assert "unknown path implementation 'omlp'" in info.value.message
    assert "known path implementations: ompl" in info.value.message
    assert "Did you mean 'ompl'" in info.value.message


def test_unknown_stage_is_an_error():
    with pytest.raises(PluginError) as info:
        load_registry(autoload=False).select({"scenes": "geometric"})
    assert "unknown stage 'scenes'" in info.value.message and "Did you mean 'scene'" in info.value.message


class _Twin:
    """A runtime plugin that registers an id the built-ins already use."""

    @hookimpl
    def eflux_register_path_planners(self):
        return [Registration("ompl", lambda query, ctx: None)]


def test_a_second_registration_of_an_id_names_both_plugins():
    with pytest.raises(PluginError) as info:
        load_registry(autoload=False, extra=[_Twin()])
    assert "'ompl_path'" in info.value.message and "both register the path implementation 'ompl'" in info.value.message


class _Alternative:
    @hookimpl
    def eflux_register_scene_interpreters(self):
        return [Registration("alt", lambda request, ctx: None, "another interpreter")]


def test_selection_does_not_depend_on_registration_order():
    registry = load_registry(autoload=False, extra=[_Alternative()])
    assert registry.select({})["scene"].id == "geometric"
    chosen = registry.select({"scene": "alt"})["scene"]
    assert (chosen.plugin, chosen.description) == ("_Alternative", "another interpreter")


class _Auditor:
    """A pluggy wrapper around a registration hook: it sees every plugin's list."""

    def __init__(self) -> None:
        self.seen: list[str] = []

    @hookimpl(wrapper=True)
    def eflux_register_scene_interpreters(self):
        lists = yield
        self.seen = sorted(r.id for registrations in lists for r in registrations)
        return lists


def test_registration_goes_through_pluggys_hook_caller_so_wrappers_see_it():
    auditor = _Auditor()
    registry = load_registry(autoload=False, extra=[auditor])
    assert auditor.seen == sorted(registry.implementations["scene"]) == [
        "anthropic", "geometric", "none", "recorded"]
    assert registry.implementations["scene"]["geometric"].plugin == "geometric_scene"


def test_a_registration_hook_must_return_a_list():
    class Forgetful:
        @hookimpl
        def eflux_register_refiners(self):
            Registration("mine", lambda request, ctx: None)  # no return

    with pytest.raises(PluginError, match="must return its registrations as a list"):
        load_registry(autoload=False, extra=[Forgetful()])


def test_choices_merge_command_line_over_scenario_over_project(tmp_path):
    from eflux_core.inputs.project import find_project
    from eflux_runtime.selection import merge_choices

    (tmp_path / "eflux.toml").write_text('[plugins]\nscene = "alt"\nstrategy = "alt"\n')
    project = find_project(tmp_path).choices
    problem = scenario.loads(CORRIDOR + '[plugins]\nstrategy = "from-scenario"\nwaypoints = "w"\n')
    merged = merge_choices(problem, {"waypoints": "cli"}, project)
    assert merged == {"scene": "alt", "strategy": "from-scenario", "waypoints": "cli"}


@pytest.fixture(scope="module")
def installed_example(tmp_path_factory):
    """docs/example-plugin, really installed (pip --target) into a folder of its own."""
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--no-build-isolation", "--target", str(target),
                    str(REPO / "docs" / "example-plugin")], check=True, capture_output=True)
    return target


def with_example(site) -> dict:
    return {"PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}


def test_an_installed_plugin_is_listed_with_its_version(eflux, installed_example):
    result = eflux("plugins", env=with_example(installed_example))
    assert result.returncode == 0, result.stderr
    assert "straight" in result.stdout and "0.3.0" in result.stdout
    assert "entry point of eflux-straight" in result.stdout
    assert "register_path_planners" in result.stdout
    assert "[plugins.straight]" in result.stdout and "samples = 20 (≥ 2)" in result.stdout


def test_an_installed_plugin_is_selected_by_the_scenario(eflux, installed_example, write_scenario, tmp_path):
    path = write_scenario(CORRIDOR + '[plugins]\npath = "straight"\n[plugins.straight]\nsamples = 7\n')
    run = tmp_path / "run.mcap"
    result = eflux("plan", path, "-o", run, env=with_example(installed_example))
    assert result.returncode == 0, result.stderr
    from eflux_recordings.reader import read

    recording = read(run)
    assert recording.last("path").plugin == "straight"
    assert recording.last("path").payload.planner == "straight"
    assert len(recording.last("path").payload.points) == 7  # its own setting reached it
    # its own event, decoded where the plugin is installed, with a generated schema
    listed = eflux("inspect", run, "--kind", "straight_check", "--json",
                   env=with_example(installed_example))
    (check,) = json.loads(listed.stdout)
    assert check["plugin"] == "straight" and check["payload"]["required"] == pytest.approx(0.25)
    from mcap.reader import make_reader

    with open(run, "rb") as handle:
        schemas = {s.name: s for s in make_reader(handle).get_summary().schemas.values()}
    assert "eflux.straight_check.v1" in schemas
    assert recording.last("run_started").payload.settings["straight"] == {"samples": 7, "margin": 0.0}
    assert recording.last("plan").payload.admissible
    bad = eflux("plan", path, "--no-record", "--option", "straight.margin=-1",
                env=with_example(installed_example))
    assert bad.returncode == 2 and "straight.margin: must be at least 0" in bad.stderr


def test_autoload_can_be_switched_off(eflux, installed_example, corridor_file):
    env = {**with_example(installed_example), AUTOLOAD_ENV: "1"}
    result = eflux("plan", corridor_file, "--use", "path=straight", "--no-record", env=env)
    assert result.returncode == 2
    assert "unknown path implementation 'straight'; known path implementations: ompl" in result.stderr


def test_a_plugin_adds_a_command(eflux, installed_example, corridor_file):
    result = eflux("straight", corridor_file, env=with_example(installed_example))
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("clear: 15.00 m")
    listed = eflux("--help")
    assert "straight" not in listed.stdout  # only where the plugin is installed


def test_a_broken_plugin_is_reported_not_a_traceback(eflux, tmp_path):
    site = tmp_path / "site"
    dist = site / "broken_plugin-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[eflux]\nbroken = broken_plugin_module\n")
    (site / "broken_plugin_module.py").write_text("raise RuntimeError('boom at import')\n")
    result = eflux("plugins", env={"PYTHONPATH": str(site)})
    assert result.returncode == 2
    assert "the plugin 'broken'" in result.stderr and "boom at import" in result.stderr
    assert AUTOLOAD_ENV in result.stderr and "Traceback" not in result.stderr
