"""Per-plugin settings: declared by a hook, set by eflux.toml, a scenario's [plugins.<id>]
tables and --option (each over the one before), checked with errors that say where,
recorded with Θ, and given to the implementation."""

from __future__ import annotations

import json

import pytest
from conftest import CORRIDOR

import eflux
from eflux_core.inputs import scenario
from eflux_core.inputs.project import find_project
from eflux_core.inputs.settings import option_layer
from eflux_core.kernel.errors import InputError
from eflux_plugins.ompl_path import OmplSettings
from eflux_plugins.time_optimal_timing import TimeOptimalSettings
from eflux_recordings.reader import read
from eflux_runtime.selection import select_stages


def test_defaults_come_from_the_declared_class(registry):
    stages = eflux.select(scenario.loads(CORRIDOR), registry=registry)
    assert stages.settings_of("path") == OmplSettings()
    assert stages.settings_of("timing") == TimeOptimalSettings()
    # only the selected ids that declare settings
    assert set(stages.settings) == {"ompl", "time-optimal"}


def test_option_over_scenario_over_project_key_by_key(registry, tmp_path):
    (tmp_path / "eflux.toml").write_text("[plugins.ompl]\niterations = 100\nseed = 5\n"
                                         "cost_threshold = 1.5\n")
    problem = scenario.loads(CORRIDOR + "[plugins.ompl]\nseed = 6\niterations = 200\n")
    stages = select_stages(registry, problem, options=[option_layer(["ompl.seed=7"])],
                           project=find_project(tmp_path))
    ompl = stages.settings_of("path")
    assert (ompl.cost_threshold, ompl.iterations, ompl.seed) == (1.5, 200, 7)
    assert ompl.planner == OmplSettings().planner


@pytest.mark.parametrize("table, words", [
    ("[plugins.ompl]\niterations = 0\n", ["line 20: plugins.ompl.iterations", "at least 1", "0"]),
    ("[plugins.ompl]\nplaner = \"rrtstar\"\n", ["line 20: plugins.ompl.planer",
                                              "did you mean 'planner'?", "allowed here"]),
    ("[plugins.ompl]\nplanner = \"rrt\"\n", ["plugins.ompl.planner", "unknown value 'rrt'",
                                            "rrtconnect"]),
    ("[plugins.ompl]\nseed = \"one\"\n", ["plugins.ompl.seed", "must be an integer"]),
    ("[plugins.omlp]\nseed = 1\n", ["line 19: plugins.omlp", "no installed plugin has the id",
                                   "Did you mean 'ompl'?"]),
    ("[plugins.geometric]\nx = 1\n", ["plugins.geometric", "has no settings"]),
])
def test_a_bad_setting_names_the_key_the_line_and_what_is_allowed(registry, table, words):
    problem = scenario.loads(CORRIDOR + table)
    with pytest.raises(InputError) as info:
        eflux.select(problem, registry=registry)
    assert all(w in info.value.message for w in words), info.value.message


def test_an_option_must_be_id_key_value(registry):
    with pytest.raises(InputError, match="expected ID.KEY=VALUE"):
        option_layer(["iterations=5"])
    with pytest.raises(InputError, match=r"--option: plugins.ompl.iterations: must be at least 1"):
        select_stages(registry, scenario.loads(CORRIDOR), options=[option_layer(["ompl.iterations=0"])])


def test_settings_reach_the_implementation_and_are_recorded(eflux, corridor_file, tmp_path):
    run = tmp_path / "run.mcap"
    result = eflux("plan", corridor_file, "-o", run, "--option", "ompl.planner=rrtconnect",
                   "--seed", "4")
    assert result.returncode == 0, result.stderr
    recording = read(run)
    assert recording.last("path").payload.planner == "ompl:rrtconnect"
    started = recording.last("run_started").payload
    assert started.settings["ompl"]["planner"] == "rrtconnect" and started.settings["ompl"]["seed"] == 4
    assert json.loads(recording.eflux["settings"]) == started.settings


def test_a_moved_parameter_is_an_input_error_that_says_where(eflux, corridor_file):
    result = eflux("plan", corridor_file, "--no-record", "--param", "path.iterations=10")
    assert result.returncode == 2
    assert "setting of the 'ompl' plugin" in result.stderr and "--option ompl.iterations" in result.stderr
    assert "Traceback" not in result.stderr


def test_eflux_plugins_lists_every_setting(eflux):
    result = eflux("plugins")
    assert result.returncode == 0, result.stderr
    assert "[plugins.ompl]" in result.stdout and "iterations = 3000 (≥ 1, ≤ 1000000)" in result.stdout
    data = json.loads(eflux("plugins", "--json").stdout)
    assert data["settings"]["anthropic"]["properties"]["retries"]["minimum"] == 0
