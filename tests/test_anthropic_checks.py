"""The checks the `anthropic` stages apply to the model's Stage I and II answers: the
deterministic reference answers pass them on every built-in scenario, and answers that
break the decision rule, the schedule or the partition do not."""

from __future__ import annotations

import attrs
import pytest
from anthropic_answers import deterministic_c_and_a, ground

from eflux_core.inputs import scenario
from eflux_core.kernel.contracts import SceneRequest
from eflux_core.model.strategy import AdaptationStrategy, Deformation
from eflux_core.numerics.strategy_checks import check_strategy
from eflux_plugins import prompts
from eflux_plugins.anthropic import AnthropicSettings
from eflux_plugins.anthropic import scene as stage_i


def deterministic(name: str):
    """γ, B, C and A of a built-in scenario from the default (deterministic) stages."""
    g = ground(scenario.load(name))
    _, scene, request, strategy = deterministic_c_and_a(g)
    return g, scene, request, strategy


# the synthetic built-ins: on the real maps (mrpb-*) γ alone takes seconds to plan
@pytest.mark.parametrize("name", [n for n in scenario.builtin_names() if not n.startswith("mrpb-")])
def test_the_deterministic_answers_pass_the_checks(name):
    g, scene, request, strategy = deterministic(name)
    template = prompts.load("scene")
    for k, (region, context) in enumerate(zip(g.records.regions, scene.regions)):
        previous = g.records.regions[k - 1].relation_to_next if k else None
        system, parts = stage_i.scene_prompt(template, SceneRequest(g.problem, g.path, g.records),
                                             region, AnthropicSettings())
        prompt = system + "".join(parts)
        assert stage_i.region_consistency(context, region, previous, g.problem, prompt) == []
    problems, checks = check_strategy(strategy, request.records, request.problem.team, request.path.length)
    assert problems == [] and checks[0].startswith("every narrow region is covered")


@pytest.fixture(scope="module")
def split():
    return deterministic("large-obstacle-square")


def _problems(request, adaptation):
    return check_strategy(AdaptationStrategy((adaptation,), (), ()), request.records, request.problem.team, request.path.length)[0]


def test_a_split_that_is_no_partition_or_leaves_b_s_channels_is_rejected(split):
    g, _, request, strategy = split
    a = strategy.adaptations[0]
    groups = a.reconfiguration.subgroups
    assert len(groups) == 2
    lost = attrs.evolve(a, reconfiguration=attrs.evolve(
        a.reconfiguration, subgroups=(attrs.evolve(groups[0], robots=groups[0].robots[:1]), groups[1])))
    assert any("do not partition the team" in p for p in _problems(request, lost))
    beyond = max(c.offset_max for r in g.records.regions for c in r.cross_section.channels) + 1.0
    elsewhere = attrs.evolve(a, reconfiguration=attrs.evolve(
        a.reconfiguration, subgroups=(attrs.evolve(groups[0], channel_offset=beyond), groups[1])))
    assert any("is not a traversable channel of B" in p for p in _problems(request, elsewhere))
    same = attrs.evolve(a, reconfiguration=attrs.evolve(
        a.reconfiguration, subgroups=(groups[0], attrs.evolve(
            groups[1], channel_offset=groups[0].channel_offset,
            channel_width=groups[0].channel_width))))
    assert any("a channel of its own" in p for p in _problems(request, same))


def test_a_connected_deformation_where_it_cannot_fit_is_rejected(split):
    g, _, request, strategy = split
    a = strategy.adaptations[0]
    region = g.records.regions[0]
    squeezed = attrs.evolve(region, safe_width=0.2)  # below 2r = 0.3 m
    records = attrs.evolve(g.records, regions=(squeezed,))
    narrow = attrs.evolve(request, records=records)
    deform = attrs.evolve(a, kind="deformation", reconfiguration=None,
                          deformation=Deformation(mode="line", axis="lateral", target_width=0.3))
    problems = _problems(narrow, deform)
    assert any("connected deformation is not width-admissible in NR1" in p for p in problems)
    assert any("target_width 0.3 m must lie between 2r = 0.3 m and the smallest w^safe" in p
               for p in problems)
    mixed = attrs.evolve(a, kind="deformation")
    assert _problems(request, mixed) == [
        f"{a.id}: a deformation gives `deformation` and no `reconfiguration`"]


def test_a_schedule_out_of_order_or_off_its_region_is_rejected(split):
    g, _, request, strategy = split
    a = strategy.adaptations[0]
    backwards = attrs.evolve(a, s_hold=a.s_release + 1.0)
    assert any("needs 0 <= s_begin <= s_hold" in p for p in _problems(request, backwards))
    end = request.path.length
    away = attrs.evolve(a, s_begin=end - 0.3, s_hold=end - 0.2, s_release=end - 0.1, s_end=end)
    problems = _problems(request, away)
    assert any("which misses NR1" in p for p in problems)
    assert any("outside its regions" in p for p in problems)
    twice = check_strategy(AdaptationStrategy((a, attrs.evolve(a, id="A2")), (), ()),
                           request.records, request.problem.team, request.path.length)[0]
    assert any("NR1 is covered twice, by A1 and A2" in p for p in twice)
    assert any("overlap or are out of path order" in p for p in twice)
