"""A rogue process for the tests: it records every sample of a team it can see on the
network, then keeps re-publishing what it captured, in four ways: as it was (a replay of
genuine, signed messages), with its ids and positions changed (plan ids +100, robot ids
swapped, positions shifted 3 m, speeds raised, holds turned into orders to execute)
under the original signature, the same without a signature, and genuine messages of one
robot under another robot's key.

    python tests/rogue.py TEAM ENDPOINT SECONDS

It needs no key and holds none: it is anyone else on the network.
"""

from __future__ import annotations

import json
import sys
import time

SWAP = {"r1": "r2", "r2": "r1", "r3": "r4", "r4": "r3"}


def altered(data):
    """The captured JSON with its ids and positions changed."""
    if isinstance(data, dict):
        out = {}
        for key, value in data.items():
            if key == "plan_id" and isinstance(value, int):
                out[key] = value + 100
            elif key == "robot" and isinstance(value, str):
                out[key] = SWAP.get(value, value)
            elif key == "v" and isinstance(value, (int, float)):
                out[key] = 2.0
            elif key == "mode" and value in ("hold", "done"):
                out[key] = "executing"
            else:
                out[key] = altered(value)
        return out
    if isinstance(data, list):
        if len(data) in (2, 3) and all(isinstance(x, (int, float)) for x in data):
            return [data[0] + 3.0, data[1] - 3.0, *data[2:]]
        return [altered(x) for x in data]
    return data


def other_robot(key: str) -> str:
    for a, b in SWAP.items():
        if f"/{a}/" in key:
            return key.replace(f"/{a}/", f"/{b}/")
    return key


def main(team: str, endpoint: str, seconds: float) -> int:
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    session = zenoh.open(config)
    captured: dict[str, list[tuple[bytes, bytes | None]]] = {}

    def capture(sample) -> None:
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        captured.setdefault(str(sample.key_expr), []).append((sample.payload.to_bytes(), attachment))

    subscriber = session.declare_subscriber(f"eflux/{team}/**", capture)
    sent = 0
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for key, samples in list(captured.items()):
            if key.endswith("/events"):
                continue
            for payload, attachment in samples[:2] + samples[-2:]:
                try:
                    changed = json.dumps(altered(json.loads(payload))).encode()
                except ValueError:
                    continue
                for where, data, seal in ((key, payload, attachment), (key, changed, attachment),
                                          (key, changed, None), (other_robot(key), payload, attachment)):
                    if seal is None:
                        session.put(where, data)
                    else:
                        session.put(where, data, attachment=seal)
                    sent += 1
        time.sleep(0.02)
    print(f"rogue: re-published {sent} messages captured on {len(captured)} keys", flush=True)
    subscriber.undeclare()
    session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1], sys.argv[2], float(sys.argv[3])))
