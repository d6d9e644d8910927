"""The live view of `eflux run --live`, seen by a WebSocket client written here from the
Foxglove WebSocket protocol (the `websockets` package, subprotocol foxglove.sdk.v1): it
connects while the run goes on, sees the advertised channels (the recording's topics),
subscribes, and receives scene updates before the run ends, byte for byte what the
recording holds."""

from __future__ import annotations

import asyncio
import base64
import json
import subprocess
import sys
import threading
import time

import pytest
from conftest import REPO, run_eflux
from mcap.reader import make_reader

QUICK = "corridor-1.2-triangle"
SUBPROTOCOL = "foxglove.sdk.v1"


class Running:
    """`eflux run ... --live 127.0.0.1:0` in a subprocess; its stderr collected."""

    def __init__(self, *args: str, cwd) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "eflux_cli.main", "run", *args],
                                     cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)

    def url(self, timeout: float = 120.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.lines:
                if line.startswith("live: serving the run on "):
                    return line.split()[5]
            assert self.proc.poll() is None, "".join(self.lines)
            time.sleep(0.05)
        raise AssertionError("the run never said where it serves")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


async def watch(url: str, topics: set[str], proc, want: int, timeout: float = 120.0) -> dict:
    """Subscribe to `topics`; collect binary messages until `want` robot updates came while
    the run was still going on."""
    import websockets

    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        seen: dict = {"channels": {}, "messages": {}, "live_updates": 0}
        subscriptions: dict[int, dict] = {}
        deadline = time.monotonic() + timeout
        # until enough live robot updates came, and a message of every watched topic (a late
        # subscriber's copy of the static map may come after the first updates)
        while seen["live_updates"] < want or not topics <= set(seen["messages"]):
            try:
                frame = await asyncio.wait_for(ws.recv(), max(deadline - time.monotonic(), 0.1))
            except websockets.ConnectionClosed as closed:
                raise AssertionError(
                    f"the server closed ({closed}) before the client had what it waits for: "
                    f"{seen['live_updates']} live robot updates, topics "
                    f"{sorted(set(seen['messages']))} of {sorted(topics)}; subscribed to "
                    f"{sorted(c['topic'] for c in subscriptions.values())}") from closed
            if isinstance(frame, str):
                message = json.loads(frame)
                if message["op"] == "serverInfo":
                    seen["server"] = message
                elif message["op"] == "advertise":
                    fresh = []
                    for channel in message["channels"]:
                        seen["channels"][channel["topic"]] = channel
                        if channel["topic"] in topics:
                            sub = len(subscriptions) + 1
                            subscriptions[sub] = channel
                            fresh.append({"id": sub, "channelId": channel["id"]})
                    if fresh:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": fresh}))
                # a subscription the SDK refuses ("Unknown channel ID") needs nothing of the
                # client: the view advertises the channel again (docs/foxglove.md)
                continue
            if frame[0] == 2:  # the server's time
                seen.setdefault("times", []).append(int.from_bytes(frame[1:9], "little"))
                continue
            assert frame[0] == 1  # message data: opcode, subscription id, log time, payload
            sub = int.from_bytes(frame[1:5], "little")
            log_time = int.from_bytes(frame[5:13], "little")
            topic = subscriptions[sub]["topic"]
            seen["messages"].setdefault(topic, []).append((log_time, frame[13:]))
            if topic == "/foxglove/robots" and proc.poll() is None:
                seen["live_updates"] += 1
        return seen


def scene_class(channel: dict):
    """The protobuf class of an advertised channel, from its base64 FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf"
    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(
            base64.b64decode(channel["schema"])).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


@pytest.mark.slow
def test_a_websocket_client_sees_the_run_live_and_what_it_sees_is_the_recording(tmp_path):
    mcap = tmp_path / "run.mcap"
    # at half real time: the time-optimal run lasts ~10 s, so ~20 s to watch it, which a
    # loaded machine's slow connect and subscribe cannot outlast
    run = Running(QUICK, "--live", "127.0.0.1:0", "-o", str(mcap), "--pace", "0.5", cwd=tmp_path)
    try:
        url = run.url()
        topics = {"/foxglove/robots", "/foxglove/map", "/r1/odom",
                  "/eflux/simulation/team_state"}
        seen = asyncio.run(watch(url, topics, run.proc, want=10))
        assert run.proc.poll() is None  # ten robot updates arrived before the run ended
        run.proc.wait(timeout=300)  # its stderr is the reader thread's; stdout is short
    finally:
        run.stop()
    assert run.proc.returncode == 0, "".join(run.lines)
    assert seen["server"]["name"] == f"eflux run {QUICK}" and "time" in seen["server"]["capabilities"]
    advertised = seen["channels"]
    assert {"/foxglove/map", "/foxglove/plan", "/foxglove/robots", "/foxglove/poses", "/r1/odom",
            "/tf", "/eflux/simulation/team_state", "/eflux/run/run_started"} <= set(advertised)
    assert advertised["/r1/odom"]["schemaName"] == "nav_msgs/msg/Odometry"
    assert advertised["/r1/odom"]["encoding"] == "cdr"
    assert advertised["/eflux/simulation/team_state"]["schemaEncoding"] == "jsonschema"

    robots = scene_class(advertised["/foxglove/robots"])
    updates = [robots.FromString(data) for _, data in seen["messages"]["/foxglove/robots"]]
    xs = [update.entities[0].cylinders[0].pose.position.x for update in updates]
    assert len(set(xs)) > 5  # the robots moved while the client watched
    assert seen["messages"]["/foxglove/map"]  # the static layer, even to a late subscriber
    assert seen["times"] == sorted(seen["times"]) and len(set(seen["times"])) > 5

    with open(mcap, "rb") as handle:
        recorded = {}
        for _, channel, message in make_reader(handle).iter_messages():
            recorded.setdefault(channel.topic, set()).add((message.log_time, message.data))
    for topic in ("/foxglove/robots", "/r1/odom", "/eflux/simulation/team_state"):
        live = set(seen["messages"][topic])
        assert live and live <= recorded[topic], topic  # the same bytes at the same times


def test_a_bad_or_busy_address_is_bad_input(tmp_path):
    bad = run_eflux("run", QUICK, "--live", "127.0.0.1:http", "--no-record", cwd=tmp_path)
    assert bad.returncode == 2 and "the port must be a number" in bad.stderr
    pace = run_eflux("run", QUICK, "--pace", "-1", "--no-record", cwd=tmp_path)
    assert pace.returncode == 2 and "--pace" in pace.stderr
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        taken = run_eflux("run", QUICK, "--live", f"127.0.0.1:{port}", "--no-record",
                          cwd=tmp_path)
    assert taken.returncode == 2 and "cannot serve the live view" in taken.stderr
    for out in (bad, pace, taken):
        assert "Traceback" not in out.stderr


def test_the_help_names_the_live_view_and_imports_no_sdk():
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "eflux_cli.main", "run",
                          "--help"], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0 and "--live" in out.stdout and "--pace" in out.stdout
    imported = {line.split("|")[-1].strip().split(".")[0] for line in out.stderr.splitlines()
                if line.startswith("import time:")}
    assert imported.isdisjoint({"foxglove", "rosbags", "zenoh", "casadi", "ompl"})


@pytest.mark.slow
def test_the_official_protocol_client_receives_the_recording_message_for_message(
        tmp_path, typescript):
    """@foxglove/ws-protocol's client, connected from the start and subscribing to every
    channel as it is advertised, receives exactly the recording's messages: each once
    (same topic, log time and bytes), `run_finished` included, and none lost to a
    subscription the SDK refused (the view advertises such a channel again)."""
    import base64
    import shutil
    from collections import Counter

    mcap = tmp_path / "run.mcap"
    run = Running(QUICK, "--live", "127.0.0.1:0", "-o", str(mcap), "--pace", "2", cwd=tmp_path)
    try:
        client = subprocess.run([shutil.which("node"), "live_client.mjs", run.url()],
                                cwd=typescript, capture_output=True, text=True, timeout=300)
        run.proc.wait(timeout=300)
    finally:
        run.stop()
    assert run.proc.returncode == 0, "".join(run.lines)
    assert client.returncode == 0, client.stderr[-2000:]
    seen = json.loads(client.stdout)
    assert seen["subprotocol"] == SUBPROTOCOL
    live = Counter((topic, int(t), base64.b64decode(data)) for topic, t, data in seen["messages"])
    with open(mcap, "rb") as handle:
        recorded = Counter((channel.topic, message.log_time, bytes(message.data))
                           for _, channel, message in make_reader(handle).iter_messages())
    assert not live - recorded, sorted({k[0] for k in live - recorded})   # nothing twice
    assert not recorded - live, sorted({k[0] for k in recorded - live})   # nothing missing
    assert any(topic == "/eflux/run/run_finished" for topic, _, _ in live)
    sdk = [line for line in run.lines if not line.startswith("live: serving the run on ")
           and ("foxglove" in line.lower() or "ERROR" in line)]
    assert not sdk, sdk  # the SDK's own log lines are kept off the terminal
