"""Property-based tests (hypothesis, with a bounded example budget) over the inputs eflux
reads: any scenario document loads or fails with an InputError; any plan file reads or
fails with an InputError; the validator answers any station times with a verdict; none of
them lets a numpy warning through."""

from __future__ import annotations

import warnings

import numpy as np
from conftest import CORRIDOR, scenario_text
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from eflux_cli.check_plan_command import read_plan
from eflux_core.inputs import scenario
from eflux_core.kernel.contracts import PathQuery, ValidationRequest
from eflux_core.kernel.errors import InputError
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner
from eflux_core.model.plan import WaypointPlan
from eflux_runtime.plugins import load_registry

BUDGET = settings(max_examples=120, deadline=None,
                  suppress_health_check=[HealthCheck.function_scoped_fixture,
                                         HealthCheck.too_slow])

#: TOML values a hostile file might put anywhere
LITERALS = ["0", "-1", "1", "1e300", "-1e300", "1e-300", "nan", "inf", "-inf",
            "9223372036854775807", "-9223372036854775808", "true", '"x"', '""', "[]", "{}",
            "[1, 2]", "[[1, 2], [3]]", "[1e300, 1e300]", "[nan, 0.0]", "{ a = 1 }",
            "1979-05-27T07:32:00Z", '"\\u0000"', "[" * 40 + "]" * 40]


def loads_or_input_error(text: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a numpy warning would reach the terminal
        try:
            scenario.loads(text, source_name="fuzz.toml")
        except InputError as exc:
            assert exc.exit_code == 2 and exc.message


@st.composite
def mutated_scenarios(draw) -> str:
    """A valid scenario with some values replaced by hostile literals and some lines
    dropped or repeated."""
    lines = draw(st.sampled_from([CORRIDOR, scenario_text("open-room")])).splitlines()
    for _ in range(draw(st.integers(1, 4))):
        k = draw(st.integers(0, len(lines) - 1))
        action = draw(st.sampled_from(["value", "drop", "repeat", "table"]))
        if action == "value" and "=" in lines[k]:
            lines[k] = lines[k].split("=", 1)[0] + "= " + draw(st.sampled_from(LITERALS))
        elif action == "drop":
            del lines[k]
        elif action == "repeat":
            lines.insert(k, lines[k])
        else:
            section = draw(st.sampled_from(["sim", "analysis", "waypoints", "tracking",
                                            "limits", "path"]))
            key = draw(st.sampled_from(["substeps", "measure_step", "ray_pairs",
                                        "station_spacing", "rate", "horizon", "v_max",
                                        "turn_spacing", "time_limit", "seed"]))
            lines.append(f"[params.{section}]\n{key} = {draw(st.sampled_from(LITERALS))}")
        if not lines:
            break
    return "\n".join(lines) + "\n"


@BUDGET
@given(text=mutated_scenarios())
def test_any_mutated_scenario_loads_or_is_an_input_error(text):
    loads_or_input_error(text)


@BUDGET
@given(text=st.text(max_size=400))
def test_any_text_loads_or_is_an_input_error(text):
    loads_or_input_error(text)


@BUDGET
@given(content=st.one_of(st.binary(max_size=400), st.text(max_size=400).map(str.encode),
                         st.recursive(st.none() | st.booleans() | st.floats() | st.text(max_size=5),
                                      lambda inner: st.lists(inner, max_size=4)
                                      | st.dictionaries(st.text(max_size=5), inner, max_size=4),
                                      max_leaves=20).map(lambda v: repr(v).encode())))
def test_any_plan_file_reads_or_is_an_input_error(tmp_path, content):
    path = tmp_path / "plan.json"
    path.write_bytes(content)
    try:
        assert isinstance(read_plan(path), dict)
    except InputError as exc:
        assert exc.exit_code == 2 and exc.message


REGISTRY = load_registry(autoload=False)
PROBLEM = scenario.loads(scenario_text("pair-in-the-open"))
_PLANNER = Planner(PROBLEM, REGISTRY.select({}), EventBus(lambda e: None))
VALIDATOR = _PLANNER.call("validation", ValidationRequest(
    PROBLEM, _PLANNER.call("path", PathQuery.for_centroid(PROBLEM))))
COUNT = 17
X = np.linspace(2.0, 18.0, COUNT)
STATIONS = np.stack([np.column_stack([X, np.full(COUNT, 5.5)]),
                     np.column_stack([X, np.full(COUNT, 4.5)])], axis=1)


@BUDGET
@given(times=st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                                st.sampled_from([0.0, 1e-300, 1e308, -1e308, 1.0])),
                      min_size=COUNT, max_size=COUNT))
def test_the_validator_answers_any_station_times(times):
    ids = PROBLEM.team.robot_ids
    plan = WaypointPlan.from_array(ids, STATIONS, [[list(ids)]] * COUNT, times=times)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        verdict = VALIDATOR.validate(plan)
    t = np.asarray(times)
    with np.errstate(all="ignore"):
        sane = bool((np.abs(t) <= 1e7).all() and abs(t[0]) <= 1e-6 and (np.diff(t) > 0).all())
    if not sane:
        assert not verdict.admissible
        assert any(v.kind == "timing" for v in verdict.violations)
    if verdict.admissible:  # then every robot is within the limits
        limits = PROBLEM.params.limits
        assert (np.diff(X) / np.diff(t)).max() <= limits.v_max * 1.001
