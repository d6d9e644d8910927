"""What the stage plugins that reason over B share, whether they ask a model (`anthropic`)
or replay its recorded answers (`recorded`): C's overview composed from the region
contexts, and Stage II's answer when γ has no narrow region (nothing to ask)."""

from __future__ import annotations

from collections.abc import Sequence

from eflux_core.model.path import CentroidPath
from eflux_core.model.scene import RegionContext
from eflux_core.model.strategy import AdaptationStrategy
from eflux_core.numerics.strategy_checks import num


def scene_overview(path: CentroidPath, contexts: Sequence[RegionContext]) -> str:
    """C's overview, composed from the region contexts (so a replay composes the same)."""
    if not contexts:
        return (f"γ is {num(path.length)} m long and the nominal formation clears every obstacle "
                f"along it: no narrow regions.")
    parts = [f"{c.region_id} {c.severity} {c.pattern.replace('_', ' ')}" for c in contexts]
    return f"γ is {num(path.length)} m long with {len(contexts)} narrow region(s): " + "; ".join(parts) + "."


def no_region_strategy() -> AdaptationStrategy:
    """A when there is no narrow region along γ: no adaptation, nothing asked of anyone."""
    return AdaptationStrategy(
        adaptations=(), trace=("path-level reading: no narrow regions along γ; the team "
                               "keeps its nominal formation",),
        checks=("every narrow region is covered (there are none)",))
