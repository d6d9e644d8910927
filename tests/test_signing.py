"""Team keys and signed messages: what a receiver accepts and what it refuses, with real
Ed25519 keys (cryptography) written to disk by the code `eflux team init` runs, and
signed samples crossing a real Zenoh session on loopback."""

from __future__ import annotations

import json
import os
import stat

import pytest
from conftest import free_port
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from waiting import wait_until

from eflux_core.kernel import codec
from eflux_core.kernel.errors import InputError
from eflux_runtime.distributed.keys import (
    OPERATOR_KEY,
    TEAM_KEY,
    fingerprint,
    init_team,
    member_keys,
    operator_keys,
)
from eflux_runtime.distributed.messages import Keys, MissionState, RobotState
from eflux_runtime.distributed.signing import Refused, Security, SecurityLog, Signer, Verifier
from eflux_runtime.distributed.transport import NetworkOptions, open_transport


@pytest.fixture
def team(tmp_path):
    folder = tmp_path / "keys"
    init_team("demo", folder)
    return member_keys("demo", folder)


def state_bytes(t: float = 1.0, x: float = 2.0) -> bytes:
    return codec.dumps(RobotState(robot="r1", t=t, pose=(x, 3.0, 0.0), v=0.5))


def test_team_init_writes_ssh_style_keys_and_refuses_readable_ones(tmp_path, eflux):
    folder = tmp_path / "keys"
    result = eflux("team", "init", "demo", "--keys", folder)
    assert result.returncode == 0, result.stderr
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    for name in (TEAM_KEY, OPERATOR_KEY):
        assert stat.S_IMODE((folder / name).stat().st_mode) == 0o600
        assert (folder / name).read_text().startswith("-----BEGIN OPENSSH PRIVATE KEY-----")
    team = member_keys("demo", folder)
    assert fingerprint(team.team_public) in result.stdout
    assert (folder / "team.pub").read_text().startswith("ssh-ed25519 ")
    operator = operator_keys("demo", folder)
    assert [fingerprint(k) for k in team.operators] == [fingerprint(operator.operator.public_key())]
    again = eflux("team", "init", "demo", "--keys", folder)
    assert again.returncode == 2 and "already has a key" in again.stderr
    shown = eflux("team", "show", "demo", "--keys", folder)
    assert shown.returncode == 0 and "1 operator(s)" in shown.stdout
    os.chmod(folder / TEAM_KEY, 0o644)
    with pytest.raises(InputError, match="chmod 600"):
        member_keys("demo", folder)
    missing = eflux("tracker", "--team", "other", "--robot", "r1", "--keys", tmp_path / "none",
                    "--connect", f"tcp/127.0.0.1:{free_port()}")
    assert missing.returncode == 2 and "eflux team init other" in missing.stderr
    assert "Traceback" not in missing.stderr


def test_a_receiver_takes_genuine_new_messages_only(team, tmp_path):
    signer = Signer(team.signing, "world")
    verifier = Verifier(team.team_public)
    key = "eflux/demo/robot/r1/state"
    first, second = state_bytes(1.0), state_bytes(1.1)
    seal1, seal2 = signer.seal(key, first), signer.seal(key, second)
    assert verifier.open(key, first, seal1).sender == "world"
    assert verifier.open(key, first, seal1) is None  # the same message again: quietly dropped
    assert verifier.open(key, second, seal2).seq == 2
    with pytest.raises(Refused, match="replay"):
        verifier.open(key, first, seal1)  # an older genuine message, re-published
    with pytest.raises(Refused, match="forged or altered"):  # altered under a genuine seal
        verifier.open(key, state_bytes(1.2, x=5.0), signer.seal(key, state_bytes(1.2)))
    with pytest.raises(Refused, match="forged or altered"):  # a genuine message on another key
        verifier.open("eflux/demo/robot/r2/state", second, signer.seal(key, second))
    with pytest.raises(Refused, match="not signed"):
        verifier.open(key, second, None)
    outsider = new_key()
    with pytest.raises(Refused, match="forged or altered"):
        verifier.open(key, first, Signer(outsider, "world").seal(key, first))
    header = json.loads(seal2[:-64])
    assert header == {"s": "world", "n": signer.session, "q": 2, "k": "team"}


def new_key():
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    return Ed25519PrivateKey.generate()


def test_operators_sign_with_their_own_key_which_may_not_send_team_messages(tmp_path):
    folder = tmp_path / "keys"
    init_team("demo", folder)
    team, operator = member_keys("demo", folder), operator_keys("demo", folder)
    name = f"operator:{fingerprint(operator.operator.public_key())}"
    signer = Signer(operator.operator, "operator", signer=name)
    verifier = Verifier(team.team_public, team.operators)
    request = b'{"kind": "goal", "goal": [1, 2]}'
    key = "eflux/demo/control/goal"
    assert verifier.open(key, request, signer.seal(key, request, to="abc"),
                         signers=("operator",)).to == "abc"
    with pytest.raises(Refused, match="may not send"):  # an operator cannot plan
        verifier.open("eflux/demo/plan", request, signer.seal("eflux/demo/plan", request))
    stranger = Signer(new_key(), "operator", signer="operator:SHA256:x")
    with pytest.raises(Refused, match="unknown key"):
        verifier.open(key, request, stranger.seal(key, request), signers=("operator",))


def test_refusals_are_reported_once_then_counted():
    notes = []
    log = SecurityLog("tracker r1", notes.append, every=60.0)
    for _ in range(50):
        log.refused("eflux/t/plan", Refused("not signed"))
    log.refused("eflux/t/mission", Refused("a replay: message 3", "coordinator"))
    assert [(n.reason, n.count) for n in notes] == [("not signed", 1), ("a replay: message 3", 1)]
    log.flush()
    assert notes[-1].count == 49 and notes[-1].reason == "not signed" and log.total == 51


def test_signed_samples_cross_zenoh_and_forged_ones_never_reach_the_handler(team):
    port = free_port()
    security = Security(Signer(team.signing, "world"), Verifier(team.team_public))
    refused: list[str] = []
    a = open_transport(NetworkOptions(listen=[f"tcp/127.0.0.1:{port}"]), "a",
                       security=Security(Signer(team.signing, "tracker"),
                                         Verifier(team.team_public)),
                       on_refused=lambda key, r: refused.append(r.reason))
    b = open_transport(NetworkOptions(connect=[f"tcp/127.0.0.1:{port}"]), "b", security=security)
    try:
        keys = Keys("demo")
        got: list = []
        a.subscribe(keys.state("r1"), RobotState, lambda m, key, e: got.append((m.t, e.sender)))
        wait_until(lambda: b.put(keys.state("r1"), RobotState(robot="r1", t=0.0, pose=(0, 0, 0)))
                   or got, 30, what="the subscription to reach b")
        b.session.put(keys.state("r1"), state_bytes(9.0))  # unsigned, straight on the session
        b.put(keys.state("r1"), RobotState(robot="r1", t=2.0, pose=(1, 1, 0)))
        wait_until(lambda: any(t == 2.0 for t, _ in got), 10, what="the signed state")
        assert all(t != 9.0 for t, _ in got) and {s for _, s in got} == {"world"}
        assert "not signed" in refused
    finally:
        a.close()
        b.close()


def test_a_publisher_s_messages_out_of_order_are_taken_once_and_replays_still_refused(team):
    """Two threads of one coordinator sign 42 then 43 and publish 43 first: 42 is taken
    (once); a copy of either, and anything older than the window, is refused."""
    from eflux_runtime.distributed.signing import WINDOW

    signer = Signer(team.signing, "coordinator")
    verifier = Verifier(team.team_public)
    key = "eflux/demo/mission"
    messages = [(b"m%d" % k, signer.seal(key, b"m%d" % k)) for k in range(WINDOW + 5)]
    assert verifier.open(key, *messages[1]).seq == 2
    assert verifier.open(key, *messages[2]).seq == 3
    assert verifier.open(key, *messages[0]).seq == 1  # signed first, arrived last: taken
    for k in (0, 1):  # re-published copies of genuine messages
        with pytest.raises(Refused, match="replay"):
            verifier.open(key, *messages[k])
    assert verifier.open(key, *messages[-1]).seq == WINDOW + 5
    with pytest.raises(Refused, match="replay"):  # never seen, but older than the window
        verifier.open(key, *messages[3])
    assert verifier.open(key, *messages[-2]).seq == WINDOW + 4  # inside it: taken


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(order=st.permutations(range(5)), signed=st.booleans())
def test_the_newest_mission_state_stands_whatever_order_the_states_arrive_in(team, order, signed):
    """Taken out of order (as above), a hold arriving after the execution that follows it
    would set the team going again, and a stale execution after a hold would undo it: a
    tracker keeps the newest state, by sequence number, or unsigned by plan and mode."""
    signer = Signer(team.signing, "coordinator")
    verifier = Verifier(team.team_public)
    key = "eflux/demo/mission"
    sent = [MissionState("demo", 1, "executing", 0.5), MissionState("demo", 1, "hold", 2.0),
            MissionState("demo", 2, "executing", 2.0),
            MissionState("demo", 2, "hold", 1.95),  # world time of the latest state, not monotone
            MissionState("demo", 2, "done", 1.95, outcome="success")]
    seals = [signer.seal(key, codec.dumps(m)) for m in sent]
    kept, kept_envelope = None, None
    for k in order:
        envelope = verifier.open(key, codec.dumps(sent[k]), seals[k]) if signed else None
        if sent[k].supersedes(kept, envelope, kept_envelope):
            kept, kept_envelope = sent[k], envelope
    assert kept == sent[-1]


def test_a_flood_of_one_publisher_s_messages_is_never_refused_but_a_replay_is(tmp_path):
    """A real process floods the mission and plan keys from four threads (two per key,
    express and plain: Zenoh may deliver them out of signing order); every message
    arrives and none is refused as a replay. Re-published by another session, a captured
    one still is."""
    import subprocess
    import sys
    from pathlib import Path

    folder = tmp_path / "keys"
    init_team("demo", folder)
    team = member_keys("demo", folder)
    port, count, names = free_port(), 300, Keys("demo")
    refused: list[str] = []
    got: list[str] = []
    captured: list = []
    a = open_transport(NetworkOptions(listen=[f"tcp/127.0.0.1:{port}"]), "a",
                       security=Security(Signer(team.signing, "tracker"),
                                         Verifier(team.team_public)),
                       on_refused=lambda key, r: refused.append(r.reason))
    try:
        for key in (names.mission, names.plan):
            a.subscribe(key, RobotState, lambda m, key, e: got.append(key))
            a.session.declare_subscriber(key, lambda s: captured.append(
                (str(s.key_expr), s.payload.to_bytes(), s.attachment.to_bytes())))
        script = Path(__file__).parent / "flood_publisher.py"
        done = subprocess.run([sys.executable, str(script), str(folder), "demo",
                               f"tcp/127.0.0.1:{port}", str(count)],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 0 and f"sent {4 * count}" in done.stdout, done.stderr
        wait_until(lambda: len(got) + len(refused) >= 4 * count, 60,
                   what="every flooded message to arrive")
        assert refused == [] and len(got) == 4 * count, (refused[:3], len(refused), len(got))
        key, payload, attachment = captured[len(captured) // 2]
        rogue = open_transport(NetworkOptions(connect=[f"tcp/127.0.0.1:{port}"]), "rogue")
        try:
            wait_until(lambda: rogue.session.put(key, payload, attachment=attachment)
                       or refused, 30, what="the replayed capture to be refused")
        finally:
            rogue.close()
        assert all("replay" in reason for reason in refused) and len(got) == 4 * count
    finally:
        a.close()
