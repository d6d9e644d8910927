"""Ablation stages `none`: Stage I and Stage II left out, for the paper's stage-wise ablation.

scene `none` returns a scene context with no region readings, strategy `none` a strategy
with no adaptations. With both, Stage III works from γ, B and the validator's feedback
alone (the paper's "direct waypoint generation"): the deterministic `geometric` generator
then proposes the nominal formation all along γ and, on retries, patches the places the
validator reported. The deterministic Stage II reads Stage I's patterns, so it cannot run
after scene `none`; an LLM strategist can (`--use scene=none --use strategy=anthropic`).
"""

from __future__ import annotations

from eflux_core.kernel.contracts import Registration, SceneRequest, StageContext, StrategyRequest
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.scene import SceneContext
from eflux_core.model.strategy import AdaptationStrategy

PLUGIN_ID = "none"


@hookimpl
def eflux_register_scene_interpreters() -> list[Registration]:
    return [Registration(PLUGIN_ID, no_scene, "ablation: no Stage I (no region readings)")]


@hookimpl
def eflux_register_adaptation_strategies() -> list[Registration]:
    return [Registration(PLUGIN_ID, no_strategy, "ablation: no Stage II (no adaptations; "
                         "Stage III works from γ and feedback)")]


def no_scene(request: SceneRequest, ctx: StageContext) -> SceneContext:
    return SceneContext(regions=(), overview="Stage I left out (ablation)")


def no_strategy(request: StrategyRequest, ctx: StageContext) -> AdaptationStrategy:
    return AdaptationStrategy(adaptations=(), trace=("Stage II left out (ablation)",), checks=())
