"""The failure-safe spacing of the time-optimal timing (issue 30): a follower in file
behind a leader on a turn is slowed until it can stop, at a_max along its plan, clear of
where the leader rests if it fails there (braking straight on at a_max)."""

from __future__ import annotations

import numpy as np
import pytest

from eflux_core.numerics.failure_spacing import GUARDS
from eflux_plugins.time_optimal_timing import Spacing, TimeOptimalSettings, TimingLaw

A_MAX = 1.0
GAP = 0.4  # 2(r + δ)


def _in_file_on_a_turn() -> np.ndarray:
    """Stations (61, 2, 2): the leader goes 2 m straight at 0.05 m a station, then a
    quarter turn to the left; the follower, 1.3 m behind it at the turn, runs straight on
    at 0.1 m a station (twice the leader's speed), past where the leader turned off."""
    k = np.arange(61)
    angle = np.clip(k - 40, 0, 20) * (np.pi / 2) / 20
    radius = 1.0 / (np.pi / 2)
    leader = np.column_stack([np.where(k <= 40, -1.0 + 0.05 * k, 1.0 + radius * np.sin(angle)),
                              np.where(k <= 40, 0.0, radius * (1 - np.cos(angle)))])
    follower = np.column_stack([0.1 * k - 4.3, np.zeros(len(k))])
    return np.stack([leader, follower], axis=1)


def _closest_rest_to_stop(x: np.ndarray, law: TimingLaw) -> float:
    """Over the whole timed plan (every 2.5 ms): how close the leader's straight-on rest
    (from its speed and heading at a_max) comes to the point where the follower, braking
    at a_max along its own path, stops. Computed here from the law's progress only."""
    t = np.arange(0.0, law.station_times()[-1], 0.0025)
    sigma = law.progress_at(t)
    rate = np.gradient(sigma, t)
    k = np.clip(np.floor(sigma).astype(int), 0, len(x) - 2)
    step = x[k + 1] - x[k]
    length = np.linalg.norm(step, axis=-1)
    where = x[k] + (sigma - k)[:, None, None] * step
    speed = length * rate[:, None]
    heading = step[:, 0] / length[:, :1]
    rest = where[:, 0] + (speed[:, 0] ** 2 / (2 * A_MAX))[:, None] * heading
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(x[:, 1], axis=0), axis=1))])
    stop_at = arc[k] + (sigma - k) * length[:, 1] + speed[:, 1] ** 2 / (2 * A_MAX)
    stop = np.column_stack([np.interp(stop_at, arc, x[:, 1, 0]),
                            np.interp(stop_at, arc, x[:, 1, 1])])
    return float(np.linalg.norm(stop - rest, axis=1).min())


def test_the_follower_slows_until_it_can_stop_clear_of_the_leaders_rest():
    x = _in_file_on_a_turn()
    assert np.linalg.norm(x[:, 0] - x[:, 1], axis=1).min() > GAP + 0.1  # the plan is clear
    limits = {"v": 2.2, "omega": 2.0, "a": A_MAX}
    free = TimingLaw(x, **limits)
    spaced = TimingLaw(x, **limits, spacing=Spacing(GAP + 0.02, A_MAX))
    assert _closest_rest_to_stop(x, free) < 0.05 * GAP   # it would run into the rest
    assert _closest_rest_to_stop(x, spaced) >= GAP         # it stops short of it
    slower = spaced.station_times()[-1] / free.station_times()[-1]
    assert 1.0 < slower < 1.5, slower
    assert spaced.peak_speed() <= limits["v"] + 1e-9
    # a robot that also may stop dead where it fails asks for more room still
    dead = TimingLaw(x, **limits, spacing=Spacing(GAP + 0.02, A_MAX, GUARDS["brake-or-dead"]))
    assert dead.station_times()[-1] > spaced.station_times()[-1]


def test_the_spacing_is_a_setting_with_its_choices():
    assert TimeOptimalSettings().failure_spacing in GUARDS
    assert GUARDS["off"] == ()
    with pytest.raises(ValueError, match="failure_spacing_share"):
        TimeOptimalSettings(failure_spacing_share=-0.1)
    import eflux
    from eflux_core.kernel.errors import InputError

    stages = eflux.select("corridor-0.7-square", options={"time-optimal": {"failure_spacing": "off"}})
    assert stages.settings["time-optimal"].failure_spacing == "off"
    with pytest.raises(InputError, match="unknown value 'sideways'; known: off, brake"):
        eflux.select("corridor-0.7-square",
                     options={"time-optimal": {"failure_spacing": "sideways"}})
