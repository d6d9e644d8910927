"""A fake team of ROS 2 robots behind zenoh-bridge-ros2dds, written for the tests from the
bridge's convention alone, on eclipse-zenoh and rosbags (none of eflux's code): each robot
publishes nav_msgs/msg/Odometry (CDR, little endian, encapsulation header) on the key
`<robot>/odom` at 20 Hz, stamped with the wall clock, in its own odom frame, and takes
geometry_msgs/msg/Twist on `<robot>/cmd_vel`. It drives like a unicycle, applies a
command for at most half a second, and watches for contact (robots' discs against each
other and against the scenario's obstacles and walls, with shapely).

    python fake_ros2_robots.py PORT SCENARIO.toml REPORT.json ID=X,Y,THETA[@OX,OY,OTH] ...

`@OX,OY,OTH` puts the robot's odom frame at that pose of the map (its odometry then
starts near zero). SIGUSR1 silences the first robot's odometry; SIGTERM writes the
report (final map poses, minimum gaps, the commands received) and exits.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
import tomllib

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore
from shapely.geometry import LinearRing, Point, box

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types


def geometry(path: str):
    data = tomllib.loads(open(path, encoding="utf-8").read())
    width, height = data["workspace"]["size"]
    obstacles = []
    for spec in data.get("obstacles", []):
        (cx, cy), (w, h) = spec["rectangle"]["center"], spec["rectangle"]["size"]
        obstacles.append(box(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2))
    walls = LinearRing(box(0, 0, width, height).exterior.coords)
    return data["team"]["robot_radius"], obstacles, walls


def parse(spec: str):
    rid, rest = spec.split("=")
    pose, _, frame = rest.partition("@")
    pose = [float(v) for v in pose.split(",")]
    frame = [float(v) for v in frame.split(",")] if frame else [0.0, 0.0, 0.0]
    return rid, np.array(pose), np.array(frame)


def odometry(rid: str, stamp: int, local, v: float, omega: float) -> bytes:
    time_msg = T["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
    header = T["std_msgs/msg/Header"](stamp=time_msg, frame_id=f"{rid}/odom")
    x, y, theta = local
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(theta / 2),
                                                      w=math.cos(theta / 2)))
    vec = T["geometry_msgs/msg/Vector3"]
    twist = T["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0),
                                         angular=vec(x=0.0, y=0.0, z=omega))
    message = T["nav_msgs/msg/Odometry"](
        header=header, child_frame_id=f"{rid}/base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))
    return bytes(STORE.serialize_cdr(message, "nav_msgs/msg/Odometry"))


def main(port: str, scenario: str, report: str, *specs: str) -> None:
    radius, obstacles, walls = geometry(scenario)
    robots = [parse(s) for s in specs]
    ids = [r for r, _, _ in robots]
    poses = np.array([p for _, p, _ in robots])
    frames = np.array([f for _, _, f in robots])
    speeds = np.zeros((len(ids), 2))
    commands = {rid: (0.0, 0.0, -math.inf) for rid in ids}
    received = {rid: [] for rid in ids}
    lock, stop, silent = threading.Lock(), threading.Event(), threading.Event()
    gaps = {"min_separation": math.inf, "min_clearance": math.inf}

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    session = zenoh.open(config)

    def on_cmd(sample, rid):
        twist = STORE.deserialize_cdr(sample.payload.to_bytes(), "geometry_msgs/msg/Twist")
        with lock:
            commands[rid] = (twist.linear.x, twist.angular.z, time.monotonic())
            received[rid].append((twist.linear.x, twist.angular.z))

    keep = [session.declare_subscriber(f"{rid}/cmd_vel", lambda s, rid=rid: on_cmd(s, rid))
            for rid in ids]
    publishers = [session.declare_publisher(f"{rid}/odom") for rid in ids]
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    signal.signal(signal.SIGUSR1, lambda *a: silent.set())
    dt = 0.05
    next_tick = time.monotonic()
    while not stop.is_set():
        now = time.monotonic()
        with lock:
            for k, rid in enumerate(ids):
                v, omega, at = commands[rid]
                speeds[k] = (v, omega) if now - at < 0.5 else (0.0, 0.0)
        x, y, theta = poses.T
        v, omega = speeds.T
        poses = np.column_stack([x + v * dt * np.cos(theta + omega * dt / 2),
                                 y + v * dt * np.sin(theta + omega * dt / 2), theta + omega * dt])
        for i in range(len(ids)):
            centre = Point(poses[i, :2])
            clearance = min([o.distance(centre) for o in obstacles] + [walls.distance(centre)])
            gaps["min_clearance"] = min(gaps["min_clearance"], clearance - radius)
            for j in range(i + 1, len(ids)):
                gap = float(np.linalg.norm(poses[i, :2] - poses[j, :2])) - 2 * radius
                gaps["min_separation"] = min(gaps["min_separation"], gap)
        stamp = time.time_ns()
        for k, rid in enumerate(ids):
            if k == 0 and silent.is_set():
                continue
            ox, oy, oth = frames[k]
            dx, dy = poses[k, 0] - ox, poses[k, 1] - oy
            local = (math.cos(oth) * dx + math.sin(oth) * dy,
                     -math.sin(oth) * dx + math.cos(oth) * dy, poses[k, 2] - oth)
            publishers[k].put(odometry(rid, stamp, local, *speeds[k]))
        next_tick += dt
        time.sleep(max(next_tick - time.monotonic(), 0.0))
    with lock:
        out = {"poses": {rid: poses[k].tolist() for k, rid in enumerate(ids)},
               "commands": {rid: received[rid] for rid in ids}, **gaps}
    with open(report, "w", encoding="utf-8") as handle:
        json.dump(out, handle)
    del keep
    session.close()


if __name__ == "__main__":
    main(*sys.argv[1:])
