"""Processes that end with the mission: a simulator and trackers started by hand exit 0
once their coordinator has said the mission is done and left, and say so; told to --stay
(as `eflux launch` starts them), they stay up for the next coordinator and say that the
last one has left rather than that none appeared."""

from __future__ import annotations

import signal

import pytest
from distributed_harness import OPEN_ROOM, WAIT, Team
from waiting import wait_until

pytestmark = pytest.mark.slow


def _log(team: Team, name: str) -> str:
    return (team.tmp / f"{name}.log").read_text()


def test_the_world_and_the_trackers_end_with_the_mission(tmp_path, write_scenario):
    team = Team(tmp_path, write_scenario(OPEN_ROOM, "open-room.toml"), stay=False)
    try:
        code, out = team.finish()
        assert code == 0 and "episode: success" in out, out + team.log()
        processes = {"sim": team.sim, **{f"tracker-{r}": p for r, p in team.trackers.items()}}
        wait_until(lambda: all(p.poll() is not None for p in processes.values()), WAIT,
                   what="the world and the trackers to exit after the mission")
        for name, process in processes.items():
            assert process.returncode == 0, (name, _log(team, name))
            text = _log(team, name)
            assert "the coordinator ended its mission (success) and left; exiting" in text, text
            assert "Traceback" not in text and "has not appeared" not in text, text
    finally:
        team.close()


def test_told_to_stay_they_stay_for_the_next_coordinator(tmp_path, write_scenario):
    team = Team(tmp_path, write_scenario(OPEN_ROOM, "open-room.toml"))
    try:
        code, out = team.finish()
        assert code == 0, out + team.log()
        tracker = f"tracker-{next(iter(team.trackers))}"
        wait_until(lambda: "and left; staying for the next one" in _log(team, tracker), WAIT,
                   what="the staying tracker to say so")
        assert team.sim.poll() is None and all(p.poll() is None for p in team.trackers.values())
        team.sim.send_signal(signal.SIGTERM)
        assert team.sim.wait(timeout=WAIT) == 128 + signal.SIGTERM
    finally:
        team.close()
