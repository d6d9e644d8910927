"""Hostile inputs are input errors: every count and size that drives an allocation is
bounded (in the parameter's declaration and the schema) and checked at load time; deep
nesting, other encodings, binary content and non-finite numbers are exit 2 with one
paragraph; a goal at the start is refused clearly; `scenario check` and `plan` agree on
the [plugins] table."""

from __future__ import annotations

import pytest
from conftest import CORRIDOR, run_eflux

from eflux_cli.check_plan_command import read_plan
from eflux_core.inputs import scenario, sizes
from eflux_core.kernel.errors import InputError, ScenarioError


def error_of(text: str) -> str:
    with pytest.raises(ScenarioError) as info:
        scenario.loads(text, source_name="s.toml")
    assert info.value.exit_code == 2
    return info.value.message


def with_params(section: str, key: str, value: str) -> str:
    return CORRIDOR + f"\n[params.{section}]\n{key} = {value}\n"


@pytest.mark.parametrize(("section", "key", "value", "allowed"), [
    ("sim", "substeps", "1000000000", "at most 100"),
    ("analysis", "ray_pairs", "100000000", "at most 720"),
    ("waypoints", "station_spacing", "1e-9", "at least 0.01"),
    ("analysis", "measure_step", "1e300", "at most 10"),
    ("tracking", "horizon", "100000000", "at most 200"),
    ("planning", "attempts", "1000000000", "at most 100"),
    ("limits", "v_max", "1e-300", "at least 0.01"),
])
def test_a_parameter_out_of_its_bounds_names_the_key_line_and_range(section, key, value,
                                                                    allowed):
    message = error_of(with_params(section, key, value))
    line = len(CORRIDOR.splitlines()) + 3
    assert f"line {line}: params.{section}.{key}: must be {allowed}" in message


def test_the_declared_bounds_are_in_the_generated_schema():
    import eflux_schemas

    params = eflux_schemas.load("params.schema.json")
    sim = params["$defs"]["SimParams"]["properties"]
    assert sim["substeps"]["maximum"] == 100 and sim["substeps"]["minimum"] == 1


GRID = CORRIDOR.replace('formation = "square"', 'formation = "grid"')


@pytest.mark.parametrize(("text", "key"), [
    (GRID.replace("size = 1.5", "size = 1.5\ncount = 9223372036854775807"), "team.count"),
    (CORRIDOR.replace("goal = [17.5, 4.0]", "goal = [1e300, 4.0]"), "task.goal[0]"),
    (CORRIDOR.replace("size = [20.0, 8.0]", "size = [1e7, 8.0]"), "workspace.size[0]"),
])
def test_huge_counts_and_coordinates_are_refused_before_anything_is_allocated(text, key):
    assert f"{key}: must be at most" in error_of(text)


def test_spacings_are_bounded_by_what_they_ask_for_together():
    # each within its own bounds, but 10 km at 1 cm spacing is a million stations
    text = (CORRIDOR.replace("size = [20.0, 8.0]", "size = [10000.0, 8.0]")
            .replace("goal = [17.5, 4.0]", "goal = [9990.0, 4.0]")
            + "\n[params.waypoints]\nstation_spacing = 0.01\n")
    message = error_of(text)
    assert "params.waypoints.station_spacing: station_spacing = 0.01 asks for about" in message
    assert "use at least" in message


def test_the_stages_check_the_sizes_again_on_the_path_itself():
    problem = scenario.loads(CORRIDOR)
    sizes.require(problem, 15.0)  # the corridor: fine
    with pytest.raises(InputError, match="station_spacing = 0.4 asks for about 2.5e"):
        sizes.require(problem, 1e5)


@pytest.mark.parametrize(("content", "says"), [
    (CORRIDOR + "\nextra = " + "[" * 50000 + "]" * 50000 + "\n", "too deeply"),
    (CORRIDOR + "\nextra = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n", "too deeply"),
    (CORRIDOR.encode("utf-16"), "is not UTF-8 text (byte 0xff at offset 0)"),
    (CORRIDOR.encode() + b"\n# caf\xe9\n", "is not UTF-8 text (byte 0xe9"),
    (b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4, "is not UTF-8 text"),
    (CORRIDOR.replace("goal = [17.5, 4.0]", "goal = [inf, 4.0]"), "finite"),
])
def test_unreadable_scenario_files_are_input_errors(tmp_path, content, says):
    path = tmp_path / "s.toml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(ScenarioError) as info:
        scenario.load(path)
    assert says in info.value.message
    assert "\n" not in info.value.message


def test_a_byte_order_mark_is_not_an_error(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("\ufeff" + CORRIDOR, encoding="utf-8")
    assert scenario.load(path).name == "test-corridor"


@pytest.mark.parametrize(("content", "says"), [
    ("[" * 200000 + "]" * 200000, "too deeply"),
    ('{"robots": [], "stations": [{"t": NaN}]}', "NaN is not a number JSON allows"),
    ('{"robots": [], "stations": [{"t": ' + "9" * 5000 + "}]}", "too long to read"),
    (b"\x89PNG\r\n\x1a\n" + bytes(range(256)), "is not UTF-8 text (byte 0x89 at offset 0)"),
    ("[1, 2]", "must hold a JSON object"),
])
def test_unreadable_plan_files_are_input_errors(tmp_path, content, says):
    path = tmp_path / "plan.json"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(InputError) as info:
        read_plan(path)
    assert says in info.value.message


def test_a_goal_at_the_start_is_refused_clearly(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(CORRIDOR.replace("goal = [17.5, 4.0]", "goal = [2.5000001, 4.0]"))
    assert run_eflux("scenario", "check", path).returncode == 0  # a valid task ...
    done = run_eflux("plan", path, "--no-record", timeout=120)
    assert done.returncode == 1, done.stderr  # ... with nothing to plan
    assert "the team is already there" in done.stderr
    assert "internal error" not in done.stderr
    plan = tmp_path / "plan.json"
    plan.write_text('{"robots": ["r1", "r2", "r3", "r4"], "stations": []}')
    check = run_eflux("check-plan", path, plan)  # no γ to measure it along either
    assert check.returncode == 1 and "the team is already there" in check.stderr


def test_check_resolves_the_plugins_as_plan_does(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(CORRIDOR + '\n[plugins]\npath = "nope"\n')
    check = run_eflux("scenario", "check", path)
    plan = run_eflux("plan", path, "--no-record")
    assert check.returncode == plan.returncode == 2
    assert "unknown path implementation 'nope'" in check.stderr
    path.write_text(CORRIDOR + "\n[plugins.ompl]\nsed = 3\n")
    assert "did you mean 'seed'" in run_eflux("scenario", "check", path).stderr
