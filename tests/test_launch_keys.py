"""`eflux launch` removes the keys it made for the run, however the run ends."""

from __future__ import annotations

from distributed_harness import OPEN_ROOM, WAIT


def test_launch_removes_the_keys_it_made_for_the_run(tmp_path, write_scenario):
    """A team with no keys of its own gets new ones for the run, in a private temporary
    folder that goes when the launch ends, however it ends (here: the coordinator cannot
    listen on a port that is taken)."""
    import socket

    from conftest import run_eflux

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = run_eflux("launch", write_scenario(OPEN_ROOM, "open-room.toml"), "--team",
                         "keyless-28", "--port", str(port), "--logs", tmp_path / "logs",
                         "--no-record", env={"TMPDIR": str(tmp_path)}, timeout=WAIT)
    assert done.returncode != 0 and "Traceback" not in done.stderr, done.stderr
    assert "--keys" in done.stderr, done.stderr  # it made some and said where
    assert not list(tmp_path.glob("eflux-launch-keys-*")), "the run's keys are gone"
